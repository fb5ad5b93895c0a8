"""The drivable road graph of a SUMO net, for the global planner and route generation.

Built once per net file with sumolib (never libsumo) and cached per process. Lane
positions are arc lengths along the lane's shape polyline [m] in the world frame.
"""

from __future__ import annotations

import functools
import heapq
import os
import xml.sax
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import sumolib

from networks.errors import RouteError

FloatArray = npt.NDArray[np.float64]

VEHICLE_CLASS = "passenger"  # the ego and background cars
OFFROAD_M = 4.0  # a keypoint farther than this from every drivable lane is off the road
CARLA_SNAP_M = float("inf")  # CARLA's map.get_waypoint(project_to_road=True) always snaps
HEADING_PENALTY_M = 6.0  # snap score penalty for a lane facing > 90 deg from the keypoint


@dataclass(frozen=True, slots=True)
class LanePosition:
    """A point on a normal (non-internal) lane: s_m along its shape [m]; dist_m from the
    query point [m]."""

    lane_id: str
    edge_id: str
    lane_index: int
    s_m: float
    dist_m: float
    xy: FloatArray


def sample_polyline(shape: FloatArray, s: FloatArray) -> FloatArray:
    """Points (len(s), 2) at arc lengths ``s`` [m] along the polyline ``shape`` (P, 2)."""
    shape = np.asarray(shape, dtype=np.float64)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape, axis=0), axis=1))])
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, cum[-1])
    return np.stack([np.interp(s, cum, shape[:, 0]), np.interp(s, cum, shape[:, 1])], axis=1)


def polyline_length(shape: FloatArray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(np.asarray(shape), axis=0), axis=1)))


class RoadGraph:
    """Drivable lanes, connections and junctions of one net, with a vectorised lane index."""

    def __init__(self, net_path: str) -> None:
        if not os.path.isfile(net_path):
            raise RouteError(f"{net_path}: net file not found")
        self.net_path = net_path
        try:
            self.net = sumolib.net.readNet(net_path, withInternal=True)
        except xml.sax.SAXException as exc:  # sumolib parses with SAX
            raise RouteError(f"corrupt net file {net_path}: {exc.getMessage()}") from None
        off = self.net.getLocationOffset()
        self.net_offset: tuple[float, float] = (float(off[0]), float(off[1]))
        self._lanes = [lane for edge in self.net.getEdges() for lane in edge.getLanes()
                       if lane.allows(VEHICLE_CLASS)]
        self._build_segments()
        self._junction_nodes = frozenset(
            n.getID() for n in self.net.getNodes() if len(self._neighbour_nodes(n)) >= 3)

    def _build_segments(self) -> None:
        a, b, owner, s0 = [], [], [], []
        for i, lane in enumerate(self._lanes):
            shape = np.asarray(lane.getShape(), dtype=np.float64)[:, :2]
            seg = np.linalg.norm(np.diff(shape, axis=0), axis=1)
            a.append(shape[:-1])
            b.append(shape[1:])
            owner.append(np.full(len(seg), i))
            s0.append(np.concatenate([[0.0], np.cumsum(seg)[:-1]]))
        self._seg_a, self._seg_b = np.concatenate(a), np.concatenate(b)
        self._seg_lane, self._seg_s0 = np.concatenate(owner), np.concatenate(s0)
        d = self._seg_b - self._seg_a
        self._seg_len = np.linalg.norm(d, axis=1)
        self._seg_yaw = np.arctan2(d[:, 1], d[:, 0])

    @property
    def segment_starts(self) -> FloatArray:
        """(M, 2) [m] start of every drivable lane segment (for drawing)."""
        return self._seg_a

    @property
    def segment_ends(self) -> FloatArray:
        return self._seg_b

    @staticmethod
    def _neighbour_nodes(node: sumolib.net.node.Node) -> set[str]:
        out = {e.getToNode().getID() for e in node.getOutgoing() if e.getFunction() != "internal"}
        inc = {e.getFromNode().getID() for e in node.getIncoming() if e.getFunction() != "internal"}
        return out | inc

    # ---- snapping -------------------------------------------------------------------
    def snap(self, xy: FloatArray, yaw_rad: float | None = None,
             max_dist_m: float = OFFROAD_M) -> LanePosition | None:
        """Nearest drivable lane to ``xy`` (heading-aware when yaw given); None if farther
        than max_dist_m. A point on a junction lane snaps to the start of its exit lane."""
        p = np.asarray(xy, dtype=np.float64)
        d = self._seg_b - self._seg_a
        t = np.clip(np.einsum("ij,ij->i", p - self._seg_a, d) / np.maximum(self._seg_len, 1e-9)
                    ** 2, 0.0, 1.0)
        foot = self._seg_a + t[:, None] * d
        dist = np.linalg.norm(foot - p, axis=1)
        score = dist.copy()
        if yaw_rad is not None:
            dyaw = np.abs((self._seg_yaw - yaw_rad + np.pi) % (2 * np.pi) - np.pi)
            score += np.where(dyaw > np.pi / 2, HEADING_PENALTY_M, 0.0)
        best = int(np.argmin(score))
        if dist[best] > max_dist_m:
            return None
        lane = self._lanes[int(self._seg_lane[best])]
        s = float(self._seg_s0[best] + t[best] * self._seg_len[best])
        while lane.getEdge().getFunction() == "internal":
            lane, s = lane.getOutgoing()[0].getToLane(), 0.0
        return self._position(lane, s, float(dist[best]))

    def _position(self, lane: sumolib.net.lane.Lane, s: float, dist: float) -> LanePosition:
        shape = np.asarray(lane.getShape(), dtype=np.float64)[:, :2]
        s = float(np.clip(s, 0.0, polyline_length(shape)))
        return LanePosition(lane.getID(), lane.getEdge().getID(), lane.getIndex(), s, dist,
                            sample_polyline(shape, np.array([s]))[0])

    def heading_at(self, lane_id: str, s_m: float) -> float:
        """Lane direction [rad] at arc length s_m."""
        shape = np.asarray(self.net.getLane(lane_id).getShape(), dtype=np.float64)[:, :2]
        a, b = sample_polyline(shape, np.array([s_m - 0.5, s_m + 0.5]))
        if np.allclose(a, b):
            a, b = shape[0], shape[-1]
        return float(np.arctan2(b[1] - a[1], b[0] - a[0]))

    def position_on(self, lane_id: str, s_m: float) -> LanePosition:
        return self._position(self.net.getLane(lane_id), s_m, 0.0)

    # ---- lanes and connections ---------------------------------------------------------
    def _lane(self, edge: str, index: int) -> sumolib.net.lane.Lane:
        return self.net.getEdge(edge).getLanes()[index]

    def lane_id(self, edge: str, index: int) -> str:
        return f"{edge}_{index}"

    def lane_shape(self, edge: str, index: int) -> FloatArray:
        return np.asarray(self._lane(edge, index).getShape(), dtype=np.float64)[:, :2]

    def lane_length(self, edge: str, index: int) -> float:
        return polyline_length(self.lane_shape(edge, index))

    def lane_speed(self, lane_id: str) -> float:
        return float(self.net.getLane(lane_id).getSpeed())

    def drivable_lane_indices(self, edge: str) -> list[int]:
        return [lane.getIndex() for lane in self.net.getEdge(edge).getLanes()
                if lane.allows(VEHICLE_CLASS)]

    def _connections(self, edge: str, index: int, to_edge: str) -> list:
        lane = self._lane(edge, index)
        return [c for c in lane.getOutgoing()
                if c.getToLane().getEdge().getID() == to_edge
                and c.getToLane().allows(VEHICLE_CLASS)]

    def connected_lanes(self, edge: str, index: int, to_edge: str) -> list[int]:
        """Lane indices of ``to_edge`` that lane ``index`` of ``edge`` connects to."""
        return sorted(c.getToLane().getIndex() for c in self._connections(edge, index, to_edge))

    def connection_chain(self, edge: str, index: int, to_edge: str, to_index: int
                         ) -> tuple[list[tuple[str, FloatArray]], str, bool]:
        """The internal lanes [(id, shape (P, 2))] of a connection, its SUMO direction, and
        whether it crosses a real junction (a node joining three or more roads)."""
        conn = next(c for c in self._connections(edge, index, to_edge)
                    if c.getToLane().getIndex() == to_index)
        chain = []
        via = conn.getViaLaneID()
        while via:
            lane = self.net.getLane(via)
            chain.append((via, np.asarray(lane.getShape(), dtype=np.float64)[:, :2]))
            outs = lane.getOutgoing()
            via = outs[0].getViaLaneID() if outs else ""
        node = self.net.getEdge(edge).getToNode().getID()
        return chain, conn.getDirection(), node in self._junction_nodes

    def link_state(self, from_lane: str, via_lane: str) -> str:
        """SUMO link state of the connection from ``from_lane`` through ``via_lane``
        ('M' major, 'm' minor, '=' equal, 's' stop, 'w' all-way stop, ...); '' if none."""
        try:
            lane = self.net.getLane(from_lane)
        except KeyError:
            return ""
        for c in lane.getOutgoing():
            if c.getViaLaneID() == via_lane:
                return str(c.getState())
        return ""

    def successors(self, edge: str) -> list[tuple[str, float]]:
        """(next edge, metres to drive to its end) for every drivable connection."""
        return self._successors(edge)

    @functools.cache  # noqa: B019 - one graph per net, lives for the process
    def _successors(self, edge: str) -> list[tuple[str, float]]:
        best: dict[str, float] = {}
        for lane in self.net.getEdge(edge).getLanes():
            if not lane.allows(VEHICLE_CLASS):
                continue
            for c in lane.getOutgoing():
                to = c.getToLane()
                if not to.allows(VEHICLE_CLASS):
                    continue
                via = self.net.getLane(c.getViaLaneID()).getLength() if c.getViaLaneID() else 0
                cost = via + to.getLength()
                key = to.getEdge().getID()
                best[key] = min(best.get(key, float("inf")), cost)
        return sorted(best.items())

    def shortest_path(self, start: str, goal: str) -> list[str] | None:
        """Edges [start, ..., goal] of the shortest drive that leaves ``start`` and reaches
        ``goal`` (a loop when start == goal); None if unreachable. Dijkstra, ties by id."""
        dist: dict[str, float] = {}
        back: dict[str, str] = {}
        heap = [(cost, nxt, start) for nxt, cost in self.successors(start)]
        heapq.heapify(heap)
        while heap:
            d, edge, prev = heapq.heappop(heap)
            if edge in dist:
                continue
            dist[edge], back[edge] = d, prev
            if edge == goal:
                break
            for nxt, cost in self.successors(edge):
                if nxt not in dist:
                    heapq.heappush(heap, (d + cost, nxt, edge))
        if goal not in dist:
            return None
        path = [goal]
        while True:
            path.append(back[path[-1]])
            if path[-1] == start:
                break
        return path[::-1]

    # ---- junctions ----------------------------------------------------------------------
    def signal_junctions(self) -> list[tuple[str, FloatArray]]:
        """(tls id, centre (2,) [m]) per traffic-light group: the mean of its nodes."""
        out = []
        for tls in sorted(self.net.getTrafficLights(), key=lambda t: t.getID()):
            nodes = {c[0].getEdge().getToNode() for c in tls.getConnections()}
            coords = np.asarray([n.getCoord()[:2] for n in nodes], dtype=np.float64)
            if len(coords):
                out.append((tls.getID(), coords.mean(axis=0)))
        return out

    def normal_edges(self) -> list[str]:
        return sorted(e.getID() for e in self.net.getEdges()
                      if e.getFunction() != "internal" and self.drivable_lane_indices(e.getID()))


@functools.lru_cache(maxsize=8)
def _cached(path: str) -> RoadGraph:
    return RoadGraph(path)


def road_graph(net_path: str | os.PathLike[str]) -> RoadGraph:
    """The cached :class:`RoadGraph` of a net file (parsed once per process)."""
    return _cached(str(Path(net_path).resolve()))
