"""Global route planner: sparse keypoints -> dense lane-level route with commands.

Steps (CARLA's GlobalRoutePlanner, on a SUMO net read with sumolib):
  1. each keypoint snaps to the nearest drivable lane (heading-aware); a keypoint inside
     a junction snaps to the start of the lane the junction lane leads to;
  2. shortest paths over the edge graph between consecutive keypoints;
  3. lane choice along the edges by dynamic programming (fewest lane changes), so every
     edge pair is joined by a real SUMO connection and its internal junction lane;
  4. points every ~1 m with yaw, lane id, arc length and the high-level command:
     LANEFOLLOW on roads, LEFT/RIGHT/STRAIGHT through junctions from the connection's
     SUMO direction (starting JUNCTION_LEAD_M before the junction, as CARLA's planner
     tags the approach), CHANGELANELEFT/RIGHT where the route must change lanes.

Only sumolib here (never libsumo). The parsed net is cached per process.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from networks.errors import RouteError
from networks.routing.plan import DenseRoute, RoadOption, RouteSpec
from networks.routing.road_graph import (
    CARLA_SNAP_M,
    OFFROAD_M,
    LanePosition,
    RoadGraph,
    polyline_length,
    road_graph,
    sample_polyline,
)

FloatArray = npt.NDArray[np.float64]

POINT_SPACING_M = 1.0  # CARLA global planner hop resolution used by TransFuser
FINE_STEP_M = 0.25  # internal sampling before resampling to POINT_SPACING_M
JUNCTION_LEAD_M = 8.0  # junction command starts this far before the junction (CARLA-like)
LANE_CHANGE_M = 12.0  # length of one lane change manoeuvre [m]
TAIL_TRIM_M = 60.0  # how far back from the route end the goal keypoint is searched
LANE_CHANGE_COST_M = 50.0  # DP cost of one lane change, in metres of detour
# ours: a change squeezed into a too short edge costs this much more (below 2, so a route
# never takes two changes instead of one)
SHORT_CHANGE_FACTOR = 1.9

DIRECTION_COMMAND = {
    "s": RoadOption.STRAIGHT, "l": RoadOption.LEFT, "L": RoadOption.LEFT,
    "t": RoadOption.LEFT, "r": RoadOption.RIGHT, "R": RoadOption.RIGHT,
}


@dataclass(frozen=True, slots=True)
class _Piece:
    """A stretch of the route: points (P, 2), lane id per point, command per point."""

    points: FloatArray
    lanes: tuple[str, ...]
    commands: npt.NDArray[np.int64]


def plan_route(spec: RouteSpec, net: str | os.PathLike[str] | RoadGraph | None = None,
               max_snap_m: float = OFFROAD_M) -> DenseRoute:
    """Plan ``spec`` on ``net`` (a net file, a :class:`RoadGraph`, or None to resolve
    ``spec.town`` through networks.registry). RouteError if a keypoint is farther than
    ``max_snap_m`` from any drivable lane (CARLA_SNAP_M: snap like CARLA, any distance)
    or the route is unreachable."""
    graph = _graph_for(spec, net)
    if len(spec.keypoints) < 2:
        raise RouteError(f"route {spec.route_id!r}: needs at least 2 keypoints")
    snaps = snap_keypoints(spec, graph, max_snap_m)
    edges = _edge_path(graph, spec, snaps)
    lanes = _choose_lanes(graph, edges, snaps[0], snaps[-1])
    pieces = _build_pieces(graph, edges, lanes, snaps[0].s_m, snaps[-1].s_m)
    return _trim_tail(_resample(spec, pieces, tuple(edges)), spec.keypoints[-1])


def _graph_for(spec: RouteSpec, net: str | os.PathLike[str] | RoadGraph | None) -> RoadGraph:
    if isinstance(net, RoadGraph):
        return net
    if net is None:
        from networks.registry import town_net_path

        net = town_net_path(spec.town)
    return road_graph(net)


def snap_keypoints(spec: RouteSpec, net: str | os.PathLike[str] | RoadGraph | None = None,
                   max_snap_m: float = OFFROAD_M) -> list[LanePosition]:
    """Each keypoint's lane position as :func:`plan_route` snaps it (the nearest lane that
    heads its way; ``dist_m`` how far it was moved); RouteError beyond ``max_snap_m``."""
    graph = _graph_for(spec, net)
    return [_snap_or_raise(graph, spec, k, max_snap_m) for k in range(len(spec.keypoints))]


def _snap_or_raise(graph: RoadGraph, spec: RouteSpec, k: int, max_m: float) -> LanePosition:
    xy = spec.keypoints[k]
    yaw = float(spec.keypoint_yaw[k]) if len(spec.keypoint_yaw) > k else None
    snap = graph.snap(xy, yaw, max_m)
    if snap is None:
        nearest = graph.snap(xy, yaw, CARLA_SNAP_M)
        far = f"{nearest.dist_m:.1f} m" if nearest is not None else "far"
        raise RouteError(
            f"route {spec.route_id!r} ({spec.town}): waypoint {k} at ({xy[0]:.1f}, {xy[1]:.1f})"
            f" is off the road ({far} from the nearest drivable lane, limit {max_m:g} m)")
    return snap


def _edge_path(graph: RoadGraph, spec: RouteSpec, snaps: list[LanePosition]) -> list[str]:
    """Edge sequence through all snapped keypoints (consecutive duplicates merged)."""
    path = [snaps[0].edge_id]
    for k in range(1, len(snaps)):
        a, b = snaps[k - 1], snaps[k]
        if a.edge_id == b.edge_id and b.s_m >= a.s_m - 0.5:
            continue
        hop = graph.shortest_path(a.edge_id, b.edge_id)
        if hop is None:
            raise RouteError(
                f"route {spec.route_id!r} ({spec.town}): waypoint {k} is unreachable from "
                f"waypoint {k - 1} (no drivable path from edge {a.edge_id} to {b.edge_id})")
        path.extend(hop[1:])
    return path


def _choose_lanes(graph: RoadGraph, edges: list[str], start: LanePosition,
                  end: LanePosition) -> list[tuple[int, int]]:
    """(entry lane index, exit lane index) per edge, minimising lane changes; the route
    starts on the start keypoint's lane and ends on the end keypoint's lane."""
    n = len(edges)
    inf = float("inf")
    # cost[k][lane] = best cost arriving at edge k on entry lane; back pointers
    entry_cost: list[dict[int, float]] = [{start.lane_index: 0.0}]
    exit_back: list[dict[int, int]] = []
    entry_back: list[dict[int, int]] = [{}]
    for k in range(n):
        lanes = graph.drivable_lane_indices(edges[k])
        exits: dict[int, float] = {}
        back: dict[int, int] = {}
        targets = [end.lane_index] if k == n - 1 else lanes
        room = polyline_length(graph.lane_shape(edges[k], lanes[0])) if lanes else 0.0
        for b in targets:
            best, arg = inf, -1
            for a, c in sorted(entry_cost[k].items()):
                cost = c + _lane_change_cost(abs(a - b), room)
                if cost < best:
                    best, arg = cost, a
            exits[b], back[b] = best, arg
        exit_back.append(back)
        if k == n - 1:
            break
        nxt: dict[int, float] = {}
        nback: dict[int, int] = {}
        for b, c in sorted(exits.items()):
            for a2 in graph.connected_lanes(edges[k], b, edges[k + 1]):
                if c < nxt.get(a2, inf):
                    nxt[a2], nback[a2] = c, b
        if not nxt:
            raise RouteError(f"no lane connection from edge {edges[k]} to {edges[k + 1]}")
        entry_cost.append(nxt)
        entry_back.append(nback)
    choice: list[tuple[int, int]] = []
    b = end.lane_index
    for k in range(n - 1, -1, -1):
        a = exit_back[k][b]
        choice.append((a, b))
        if k:
            b = entry_back[k][a]
    return choice[::-1]


def _lane_change_cost(lanes: int, room_m: float) -> float:
    """DP cost of changing ``lanes`` lanes on an edge ``room_m`` long: LANE_CHANGE_COST_M
    a lane, SHORT_CHANGE_FACTOR times that where the edge is too short for the manoeuvre
    (a connector a few metres long before a junction): among routes with as few changes,
    the change then happens on a road long enough for it, not squeezed before a stop line."""
    if not lanes:
        return 0.0
    factor = 1.0 if room_m >= LANE_CHANGE_M * lanes else SHORT_CHANGE_FACTOR
    return LANE_CHANGE_COST_M * lanes * factor


def _build_pieces(graph: RoadGraph, edges: list[str], lanes: list[tuple[int, int]],
                  s_start: float, s_end: float) -> list[_Piece]:
    pieces: list[_Piece] = []
    for k, (edge, (a, b)) in enumerate(zip(edges, lanes, strict=True)):
        s0 = s_start if k == 0 else 0.0
        s1 = s_end if k == len(edges) - 1 else None
        pieces.append(_road_piece(graph, edge, a, b, s0, s1))
        if k + 1 < len(edges):
            nxt_entry = lanes[k + 1][0]
            pieces.append(_junction_piece(graph, edge, b, edges[k + 1], nxt_entry))
    _apply_junction_lead(pieces)
    return pieces


def _road_piece(graph: RoadGraph, edge: str, a: int, b: int, s0: float,
                s1: float | None) -> _Piece:
    """A normal edge from s0 to s1 (None: its end), changing from lane a to lane b."""
    shape_a, shape_b = graph.lane_shape(edge, a), graph.lane_shape(edge, b)
    length = polyline_length(shape_a)
    s1 = length if s1 is None else min(s1, length)
    span = max(s1 - s0, 0.0)
    n = max(int(np.ceil(span / FINE_STEP_M)) + 1, 2)
    s = np.linspace(s0, s0 + span, n)
    pa = sample_polyline(shape_a, s)
    if a == b:
        return _Piece(pa, (graph.lane_id(edge, a),) * n, np.full(n, RoadOption.LANEFOLLOW))
    pb = sample_polyline(shape_b, s * (polyline_length(shape_b) / max(length, 1e-9)))
    change = min(LANE_CHANGE_M * abs(b - a), 0.8 * span)
    mid = s0 + span / 2.0
    t = np.clip((s - (mid - change / 2.0)) / max(change, 1e-9), 0.0, 1.0)
    w = t * t * (3.0 - 2.0 * t)  # smoothstep lateral blend
    pts = pa * (1.0 - w[:, None]) + pb * w[:, None]
    lane_idx = np.rint(a + (b - a) * w).astype(int)
    lane_ids = tuple(graph.lane_id(edge, int(i)) for i in lane_idx)
    cmd = RoadOption.CHANGELANELEFT if b > a else RoadOption.CHANGELANERIGHT
    commands = np.where((t > 0.0) & (t < 1.0), int(cmd), int(RoadOption.LANEFOLLOW))
    return _Piece(pts, lane_ids, commands.astype(np.int64))


def _junction_piece(graph: RoadGraph, edge: str, lane: int, to_edge: str,
                    to_lane: int) -> _Piece:
    """The internal lane(s) of the connection, tagged with the junction command."""
    chain, direction, node_is_junction = graph.connection_chain(edge, lane, to_edge, to_lane)
    command = DIRECTION_COMMAND.get(direction, RoadOption.STRAIGHT) if node_is_junction \
        else RoadOption.LANEFOLLOW
    points, lane_ids = [], []
    for lane_id, shape in chain:
        s = np.arange(0.0, polyline_length(shape), FINE_STEP_M)
        pts = sample_polyline(shape, s) if len(s) else shape[:1]
        points.append(pts)
        lane_ids.extend([lane_id] * len(pts))
    if not points:
        return _Piece(np.zeros((0, 2)), (), np.zeros(0, np.int64))
    pts = np.concatenate(points)
    return _Piece(pts, tuple(lane_ids), np.full(len(pts), int(command), np.int64))


def _apply_junction_lead(pieces: list[_Piece]) -> None:
    """Junction commands start JUNCTION_LEAD_M before the junction (on the road piece)."""
    for i in range(1, len(pieces), 2):
        junction = pieces[i]
        if not len(junction.commands) or junction.commands[0] == RoadOption.LANEFOLLOW:
            continue
        road = pieces[i - 1]
        seg = np.linalg.norm(np.diff(road.points, axis=0), axis=1)
        dist_to_end = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
        road.commands[dist_to_end <= JUNCTION_LEAD_M] = junction.commands[0]


def _trim_tail(route: DenseRoute, goal: FloatArray) -> DenseRoute:
    """End the route at its point nearest the goal keypoint within the last TAIL_TRIM_M
    (a goal inside a junction snaps to the exit lane; the route should stop at the goal)."""
    tail = np.flatnonzero(route.s_m >= route.length_m - TAIL_TRIM_M)
    d = np.linalg.norm(route.points[tail] - goal, axis=1)
    end = int(tail[int(np.argmin(d))]) + 1
    if end >= len(route.points) or end < 2:
        return route
    return DenseRoute(
        spec=route.spec, points=route.points[:end], yaw_rad=route.yaw_rad[:end],
        lane_ids=route.lane_ids[:end], commands=route.commands[:end], s_m=route.s_m[:end],
        edges=route.edges)


def _resample(spec: RouteSpec, pieces: list[_Piece], edges: tuple[str, ...]) -> DenseRoute:
    pts = np.concatenate([p.points for p in pieces if len(p.points)])
    lanes = [lane for p in pieces for lane in p.lanes]
    cmds = np.concatenate([p.commands for p in pieces if len(p.commands)])
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], step > 1e-6])
    pts, cmds = pts[keep], cmds[keep]
    lanes = [lane for lane, k in zip(lanes, keep, strict=True) if k]
    s_fine = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    total = float(s_fine[-1])
    n = max(int(round(total / POINT_SPACING_M)), 1)
    s = np.linspace(0.0, total, n + 1)
    x, y = np.interp(s, s_fine, pts[:, 0]), np.interp(s, s_fine, pts[:, 1])
    idx = np.clip(np.searchsorted(s_fine, s, side="right") - 1, 0, len(pts) - 1)
    dense = np.stack([x, y], axis=1)
    grad = np.gradient(dense, axis=0) if len(dense) > 1 else np.array([[1.0, 0.0]])
    yaw = np.arctan2(grad[:, 1], grad[:, 0])
    return DenseRoute(
        spec=spec, points=dense, yaw_rad=yaw, lane_ids=tuple(lanes[i] for i in idx),
        commands=cmds[idx].astype(np.int64), s_m=s, edges=edges)

