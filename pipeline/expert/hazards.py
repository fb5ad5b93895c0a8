"""What makes the expert slow down or stop: route progress, curvature, and hazards.

Every hazard becomes a stopping point at a distance d [m] ahead of the ego's front along
the route; its speed limit is the stopping profile v = sqrt(v_end^2 + 2 a max(d, 0)), so
the expert brakes smoothly and halts at the point (v_end = a leader's speed, else 0).
Vectorised over actors and route points with numpy.
"""

from __future__ import annotations

import bisect
import math
import os
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from model.controller import clamp
from networks.geometry import MapGeometry
from networks.polylines import squared_distances
from networks.routing.plan import LANE_CHANGES, DenseRoute
from sumo_bridge.scenarios import junction_of
from sumo_bridge.snapshot import (
    SIM_STEP_S,
    ActorKind,
    ActorRegion,
    Actors,
    EgoState,
    LightState,
    Snapshot,
)

FloatArray = npt.NDArray[np.float64]

VEHICLE_MIN_M = 10.0  # auto_pilot.py: vehicles within max(10, 3 v) m
VEHICLE_SPEED_FACTOR_S = 3.0  # auto_pilot.py: the 3 v of max(10, 3 v)
MIN_GAP_M = 4.0  # ours: bumper-to-bumper gap kept to a leader
QUEUE_MPS = 2.0  # ours: a leader slower than this beyond a junction is a queue to wait out
STATIC_EXTRA_GAP_M = 5.0  # ours: wait farther back behind a parked obstacle (room to nudge)
CORRIDOR_MARGIN_M = 0.4  # ours: lateral slack of the route corridor
PREDICT_S = 1.0  # ours: actors are also checked where they will be in 1 s
ONCOMING_REACTION_S = 1.0  # ours: extra time an oncoming car keeps closing in
MAX_ACTOR_SPEED_MPS = 20.0  # ours: bound for the pre-filter radius of predicted positions
WALKER_HORIZON_S = 2.0  # ours: a walker's path segment is 2 s of its motion (>= 1.5 m)
WALKER_STILL_MPS = 0.3  # ours: slower walkers are taken as standing
WALKER_CLEAR_M = 0.8  # ours: lateral room kept to a walking pedestrian's path
WALKER_STILL_CLEAR_M = 0.5  # ours: and to a standing one
WALKER_GAP_M = 3.0  # ours: stop this far before a crossing walker
WALKER_NEAR_EXTRA_M = 10.0  # ours: pre-filter radius beyond the walker look-ahead
REGION_SLACK_M = 1.0  # ours: the actor region reaches this much beyond every radius used
LIGHT_LOOKAHEAD_M = 45.0  # ours: lights further ahead are ignored
STOP_LINE_MARGIN_M = 1.0  # ours: halt with the bumper this far before the line
HARD_DECEL_MPS2 = 6.0  # ours: a yellow that needs more than this to stop is run
STOP_SPEED_MPS = 0.1  # Leaderboard 1.0 stop-sign criterion
STOP_CLEAR_M = 6.0  # ours: a halt this close to the stop line clears the stop sign
YIELD_LOOKAHEAD_M = 20.0  # ours: minor links closer than this are checked for priority traffic
YIELD_RADIUS_M = 35.0  # ours: priority vehicles within this of the junction centre
YIELD_TIME_S = 4.0  # ours: ... that reach it within this time
YIELD_NEAR_M = 80.0  # ours: the actor region covers yield junctions this close to the ego
LANE_CHANGE_LOOK_M = 40.0  # ours: lane changes starting this close ahead are checked
LANE_CHANGE_BEHIND_M = 50.0  # ours: vehicles this far behind a lane change's start count
LANE_CHANGE_MIN_MPS = 3.0  # ours: the ego's speed assumed for crossing over from a stop
LANE_CHANGE_MARGIN_S = 1.5  # ours: a car in the target lane arrives this much after the ego
LANE_CHANGE_WAIT_S = 15.0  # ours: after waiting this long for a gap the ego goes anyway
INSIDE_MOVING_MPS = 0.05  # ours: a car inside the junction faster than this may go on
MINOR_STATES = frozenset("m=sw")  # SUMO link states that must yield (minor, equal, stop)


@dataclass(frozen=True, slots=True)
class JunctionEntry:
    """Where the route enters a junction: s_m [m] at the stop line, the approach lane, the
    first internal lane, the junction id, and exit_s_m [m] where the route leaves it."""

    s_m: float
    from_lane: str
    via_lane: str
    junction_id: str
    exit_s_m: float


class RouteIndex:
    """Arc-length bookkeeping on a dense route: monotonic progress, curvature, entries."""

    SEARCH_BACK, SEARCH_AHEAD = 3, 40  # points searched around the last progress index

    def __init__(self, route: DenseRoute) -> None:
        self.route = route
        self.points = route.points.copy()  # the expert's path (the nudger may shift it)
        self.s_m = route.s_m
        self._s_list = [float(v) for v in route.s_m]  # for bisect: ~10 lookups a tick
        self._i = 0
        self._memo: tuple[float, float, int, float] | None = None  # see progress()
        dyaw = np.abs(np.diff(np.unwrap(route.yaw_rad)))
        ds = np.maximum(np.diff(route.s_m), 1e-6)
        kappa = np.concatenate([dyaw / ds, [0.0]])
        self.kappa = np.convolve(kappa, np.ones(3) / 3.0, mode="same")  # 3 m smoothing
        internal = np.array([lane.startswith(":") for lane in route.lane_ids])
        starts = np.flatnonzero(internal[1:] & ~internal[:-1]) + 1
        ends = np.flatnonzero(internal[:-1] & ~internal[1:]) + 1  # first point past one
        exit_s = np.append(route.s_m[ends], math.inf)[np.searchsorted(ends, starts)]
        self.entries = tuple(
            JunctionEntry(float(route.s_m[i]), route.lane_ids[i - 1], route.lane_ids[i],
                          junction_of(route.lane_ids[i].rsplit("_", 1)[0]), float(out))
            for i, out in zip(starts, exit_s, strict=True))

    def progress(self, xy: FloatArray) -> float:
        """Arc length [m] of the ego's projection; never moves backwards.

        The expert asks up to three times a tick for the same position: a call that left
        the search window where it was is remembered, and the next call with the same
        position and path gets its answer (the same the search would give again)."""
        x, y = float(xy[0]), float(xy[1])
        memo = self._memo
        if memo is not None and memo[0] == x and memo[1] == y and memo[2] == self._i:
            return memo[3]
        before = self._i
        s = self._search(xy)
        self._memo = (x, y, before, s) if self._i == before else None
        return s

    def path_changed(self) -> None:
        """Call after writing ``points`` (the nudger): forget the remembered progress."""
        self._memo = None

    def _search(self, xy: FloatArray) -> float:
        lo = max(self._i - self.SEARCH_BACK, 0)
        hi = min(self._i + self.SEARCH_AHEAD, len(self.points))
        d = np.sqrt(squared_distances(self.points[lo:hi], xy))
        self._i = max(self._i, lo + int(np.argmin(d)))
        i = self._i
        if i + 1 < len(self.points):
            seg = self.points[i + 1] - self.points[i]
            t = clamp(np.dot(xy - self.points[i], seg) / max(seg @ seg, 1e-9), 0.0, 1.0)
            return float(self.s_m[i] + t * (self.s_m[i + 1] - self.s_m[i]))
        return float(self.s_m[i])

    def index_at(self, s: float) -> int:
        return min(bisect.bisect_left(self._s_list, s), len(self._s_list) - 1)  # searchsorted

    def max_curvature(self, s0: float, s1: float) -> float:
        return float(self.kappa[self.index_at(s0): self.index_at(s1) + 1].max(initial=0.0))

    def project(self, xy: FloatArray, s0: float, s1: float) -> tuple[FloatArray, FloatArray]:
        """For points (N, 2): lateral distance to the route between s0 and s1 and the arc
        length of the nearest route point, (N,) each [m]."""
        i0, i1 = self.index_at(s0), self.index_at(s1) + 1
        pts = self.points[i0:i1]
        if not len(pts) or not len(xy):
            return np.full(len(xy), np.inf), np.zeros(len(xy))
        # (N, M) squared distances written out: the values an einsum over the coordinate
        # axis gives, 3-8x faster at these sizes (numpy's einsum loops are generic)
        dx = xy[:, 0:1] - pts[:, 0]
        dy = xy[:, 1:2] - pts[:, 1]
        d2 = dx * dx + dy * dy
        j = d2.argmin(axis=1)
        return np.sqrt(d2[np.arange(len(xy)), j]), self.s_m[i0 + j]


@dataclass(frozen=True, slots=True)
class Hazard:
    """What limits the expert's speed: the limit [m/s], its kind ("vehicle", "static",
    "walker", "red light", "yellow light", "stop sign", "yield", "lane change"), the actor
    or junction id and its distance [m] along the route ahead of the ego's front."""

    limit_mps: float
    kind: str
    other_id: str
    distance_m: float


NO_HAZARD = Hazard(math.inf, "", "", math.inf)


@dataclass(frozen=True, slots=True)
class LaneChange:
    """A lane change of the route: where it starts and ends [m], the lane it goes into,
    the route point where it starts (2,) [m], the direction of travel there (2,) and
    every lane it enters on the way (the lanes between and the target lane)."""

    s_start: float
    s_end: float
    target_lane: str
    start_xy: FloatArray
    direction: FloatArray
    lanes: frozenset[str]


class _NearDiscs:
    """Discs of ``radius_m`` around those of ``centres`` (N, 2) that lie within
    ``near_m`` of the ego, as one ActorRegion, built again only when that set changes
    (a few times a route)."""

    def __init__(self, centres: FloatArray, near_m: float, radius_m: float) -> None:
        self._centres, self._near2, self._radius = centres, near_m * near_m, radius_m
        self._key, self._region = b"", ActorRegion()

    def around(self, position: FloatArray) -> ActorRegion:
        if not len(self._centres):
            return self._region
        near = squared_distances(self._centres, position) < self._near2
        key = near.tobytes()
        if key != self._key:
            self._key = key
            self._region = ActorRegion(tuple((float(x), float(y), self._radius)
                                             for x, y in self._centres[near]))
        return self._region


def _lane_changes(route: DenseRoute) -> list[LaneChange]:
    """Every lane change of a route (runs of lane-change commands)."""
    changing = np.isin(route.commands, list(LANE_CHANGES))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], changing.astype(np.int8), [0]])))
    out = []
    for i0, i1 in zip(edges[::2], edges[1::2] - 1, strict=True):
        after = min(int(i1) + 1, len(route.points) - 1)
        ahead = route.points[min(int(i0) + 1, len(route.points) - 1)] - route.points[i0]
        norm = float(np.hypot(*ahead))
        if norm < 1e-9:
            continue
        entered = frozenset(route.lane_ids[i0:after + 1]) - {route.lane_ids[i0]}
        out.append(LaneChange(float(route.s_m[i0]), float(route.s_m[i1]),
                              route.lane_ids[after], route.points[i0].copy(), ahead / norm,
                              entered | {route.lane_ids[after]}))
    return out


def _in_junction(lane_id: str, junction_id: str) -> bool:
    """Whether a SUMO lane id is an internal lane of the junction (':J_link_lane')."""
    return lane_id.startswith(":") and junction_of(lane_id.rsplit("_", 1)[0]) == junction_id


def stop_speed(distance_m: float, decel_mps2: float, end_mps: float = 0.0) -> float:
    """Highest speed [m/s] from which braking at decel stops (or slows to end_mps) in d."""
    return math.sqrt(end_mps * end_mps + 2.0 * decel_mps2 * max(distance_m, 0.0)) \
        if distance_m > 0 else 0.0


def _outline(centre: FloatArray, heading: FloatArray, size: FloatArray) -> FloatArray:
    """(C, 7, 2) points on each box: centre, 4 corners, front and rear middle [m]."""
    fwd = heading * (0.5 * size[:, 0])[:, None]
    left = np.stack([-heading[:, 1], heading[:, 0]], axis=1) * (0.5 * size[:, 1])[:, None]
    offsets = np.stack([0 * fwd, fwd + left, fwd - left, -fwd + left, -fwd - left, fwd, -fwd], 1)
    return centre[:, None, :] + offsets


def actors_near(snap: Snapshot, mask: npt.NDArray[np.bool_], radius_m: float
                ) -> npt.NDArray[np.int64]:
    """Indices of actors selected by mask within radius_m of the ego and on its level
    (cheap pre-filter: a car on a bridge above is no hazard)."""
    assert snap.ego is not None
    d2 = squared_distances(snap.actors.position, snap.ego.position)
    return np.flatnonzero(mask & (d2 < radius_m * radius_m) & snap.actors.on_level(snap.ego.z_m))


def _leader_look(v: float, decel: float) -> float:
    """How far along the route [m] the leader check looks at ego speed v [m/s]."""
    return max(VEHICLE_MIN_M, VEHICLE_SPEED_FACTOR_S * v) + v * v / (2 * decel) + MIN_GAP_M


def _walker_look(v: float, decel: float) -> float:
    """How far along the route [m] the walker check looks at ego speed v [m/s]."""
    return max(VEHICLE_MIN_M, 2.0 * v) + v ** 2 / (2 * decel)


def _leader_radius(look: float, ego: EgoState) -> float:
    """Vehicles whose centre is farther than this [m] from the ego's are not leaders
    (``look`` from :func:`_leader_look`)."""
    return look + ego.length_m + PREDICT_S * MAX_ACTOR_SPEED_MPS


def _walker_radius(look: float, ego: EgoState) -> float:
    """Walkers whose centre is farther than this [m] from the ego's are not in its path
    (``look`` from :func:`_walker_look`)."""
    return look + ego.length_m + WALKER_NEAR_EXTRA_M


class Hazards:
    """Per-route hazard logic over one geometry (stop-sign memory lives here)."""

    def __init__(self, geometry: MapGeometry, index: RouteIndex) -> None:
        self.geometry, self.index = geometry, index
        self._speed = {lane.id: lane.speed_mps for lane in geometry.lanes}
        self._links: dict[str, list[int]] = {}
        for k, link in enumerate(geometry.signal_links):
            self._links.setdefault(link.via_lane, []).append(k)
        self._stops = {zone.lane_id: zone for zone in geometry.stop_zones}
        self._route_lanes = frozenset(index.route.lane_ids)
        self._centres = {j.id: (j.centre, j.polygon) for j in geometry.junctions}
        self.cleared: set[str] = set()
        self._stopping_for: set[float] = set()  # entries (s_m) it brakes for on yellow
        self._minor = self._minor_entries()
        self._line_s = {e.s_m: self._stop_line_s(e) for e in index.entries}
        # for _clear_box: where the ego's front halts before each entry's line, ascending
        # (each line lies on the approach after the previous junction's exit)
        self._halt_s = [self._line_s[e.s_m] - STOP_LINE_MARGIN_M for e in index.entries]
        # junctions where the route may have to yield: minor links, and signalised links
        # whose green may be one without priority ('g') or a light off and blinking
        yield_at = sorted({e.junction_id for e in index.entries
                           if (e.s_m in self._minor or e.via_lane in self._links)
                           and e.junction_id in self._centres})
        self._yield_discs = _NearDiscs(
            np.array([self._centres[j][0] for j in yield_at]).reshape(-1, 2), YIELD_NEAR_M,
            YIELD_RADIUS_M + REGION_SLACK_M)
        self._changes = _lane_changes(index.route)
        self._change_waited = [0.0] * len(self._changes)
        # the target lane behind a lane change ahead
        self._change_discs = _NearDiscs(
            np.array([c.start_xy for c in self._changes]).reshape(-1, 2),
            LANE_CHANGE_LOOK_M + 5.0, LANE_CHANGE_BEHIND_M)

    def actor_region(self, ego: EgoState, decel: float, other_m: float) -> ActorRegion:
        """Every actor these checks may look at when the ego is ``ego``: those within the
        leader and walker radii (or ``other_m``, the caller's own radius) of the ego, the
        vehicles near the junctions where the route yields and those in the target lane
        behind a lane change ahead."""
        v = ego.speed_mps
        radius = max(_leader_radius(_leader_look(v, decel), ego),
                     _walker_radius(_walker_look(v, decel), ego), other_m)
        return (ActorRegion.disc(ego.position, radius + REGION_SLACK_M)
                | self._yield_discs.around(ego.position)
                | self._change_discs.around(ego.position))

    def _stop_line_s(self, entry: JunctionEntry) -> float:
        """Arc length [m] of the painted stop line of an entry (the dense route's first
        junction point can lie up to a point spacing past it)."""
        lines = [self.geometry.signal_links[k].stop_line for k in self._links.get(
            entry.via_lane, [])]
        if entry.from_lane in self._stops:
            lines.append(self._stops[entry.from_lane].stop_line)
        if not lines:
            return entry.s_m - 1.0
        mids = np.array([np.asarray(line).mean(axis=0) for line in lines])
        _, s = self.index.project(mids, entry.s_m - 10.0, entry.s_m + 2.0)
        return float(min(s.min(), entry.s_m))

    def _minor_entries(self) -> frozenset[float]:
        """Stop-line positions of entries through minor links of unsignalised junctions."""
        if not self.geometry.net_path or not os.path.isfile(self.geometry.net_path):
            return frozenset()
        from networks.routing.road_graph import road_graph

        graph = road_graph(self.geometry.net_path)
        out = set()
        for e in self.index.entries:
            if e.via_lane not in self._links and graph.link_state(e.from_lane, e.via_lane) \
                    in MINOR_STATES:
                out.add(e.s_m)
        return frozenset(out)

    def lane_speed(self, s_ego: float) -> float:
        lane = self.index.route.lane_ids[self.index.index_at(s_ego)]
        return self._speed.get(lane, math.inf)

    def stop_limit(self, snap: Snapshot, s_ego: float, decel: float) -> Hazard:
        """The binding hazard: the lowest speed limit [m/s] any hazard sets, with what it is
        (``limit`` inf and kind "" when nothing limits)."""
        assert snap.ego is not None
        front = s_ego + 0.5 * snap.ego.length_m
        best = NO_HAZARD
        for hazard in (self._leader(snap, s_ego, front, decel),
                       self._walker(snap, s_ego, front, decel),
                       self._lane_change(snap, front, decel),
                       *self._junction_limits(snap, s_ego, front, decel)):
            if hazard.limit_mps < best.limit_mps:
                best = hazard
        return best

    def _leader(self, snap: Snapshot, s_ego: float, front: float, decel: float) -> Hazard:
        ego, actors = snap.ego, snap.actors
        assert ego is not None
        v = ego.speed_mps
        look = _leader_look(v, decel)
        cars = actors_near(snap, ~actors.of_kind(ActorKind.PEDESTRIAN), _leader_radius(look, ego))
        if not len(cars):
            return NO_HAZARD
        corridor = 0.5 * ego.width_m + CORRIDOR_MARGIN_M
        # Every point tested below lies within half a diagonal plus a second's travel of
        # the actor's centre: cars whose centre is farther than that beyond the corridor
        # cannot hit it, and are dropped before their 14 points are projected.
        reach = 0.5 * np.hypot(actors.size[cars, 0], actors.size[cars, 1]) \
            + np.abs(actors.speed_mps[cars]) * PREDICT_S
        cars = cars[self._within(actors.position[cars], reach, corridor, s_ego, look)]
        if not len(cars):
            return NO_HAZARD
        heading = np.stack([np.cos(actors.yaw_rad[cars]), np.sin(actors.yaw_rad[cars])], axis=1)
        outline = _outline(actors.position[cars], heading, actors.size[cars])  # (C, P, 2)
        ahead = heading * (actors.speed_mps[cars] * PREDICT_S)[:, None]
        # the outlines now and PREDICT_S ahead, projected in one call: (2, C, P)
        both = np.concatenate([outline, outline + ahead[:, None, :]])
        lat, s = self.index.project(both.reshape(-1, 2), s_ego, s_ego + look)
        hit = ((lat < corridor) & (s > s_ego)).reshape(2, len(cars), -1)
        first_hit = np.where(hit, s.reshape(2, len(cars), -1), np.inf).min(axis=2)
        best, who, at = math.inf, -1, math.inf
        clear = self._clear_box(front, ego.length_m)
        for s_hit, moving_away in ((first_hit[0], True), (first_hit[1], False)):
            for k in np.flatnonzero(np.isfinite(s_hit)):
                gap = s_hit[k] - front - MIN_GAP_M
                if actors.kind[cars[k]] == ActorKind.STATIC:
                    gap -= STATIC_EXTRA_GAP_M
                along = self._along_speed(actors, int(cars[k]), float(s_hit[k])) \
                    if moving_away else 0.0
                if along < 0.0:  # oncoming: it closes the gap while we stop
                    gap += along * (v / decel + ONCOMING_REACTION_S)
                if clear is not None and clear[0] < s_hit[k] < clear[1] and \
                        along < QUEUE_MPS:  # a queue the ego would wait for in the junction
                    gap = min(gap, clear[0] - front - STOP_LINE_MARGIN_M)
                limit = stop_speed(gap, decel, max(along, 0.0)) if gap > 0 else 0.0
                if limit < best:
                    best, who, at = limit, int(cars[k]), float(s_hit[k]) - front
        if who < 0:
            return NO_HAZARD
        kind = "static" if actors.kind[who] == ActorKind.STATIC else "vehicle"
        return Hazard(best, kind, actors.ids[who], at)

    def _lane_change(self, snap: Snapshot, front: float, decel: float) -> Hazard:
        """Wait before a lane change while a car in a lane it enters (the target lane, and
        those between for a change across several) is beside its start or would reach it
        before the ego is across (plus LANE_CHANGE_MARGIN_S): the expert
        looks behind, which CARLA's does not (CARLA Town06 long route 40: the ego changed
        lanes in front of a car at 11 m/s and was hit). A wait longer than
        LANE_CHANGE_WAIT_S for a gap ends it."""
        assert snap.ego is not None
        ego, actors = snap.ego, snap.actors
        for i, change in enumerate(self._changes):
            if front >= change.s_start or change.s_start - front > LANE_CHANGE_LOOK_M:
                continue  # begun (or passed), or not near yet
            if self._change_waited[i] > LANE_CHANGE_WAIT_S:
                return NO_HAZARD
            level = np.flatnonzero(actors.of_kind(ActorKind.VEHICLE) & actors.on_level(ego.z_m))
            # a change across several lanes crosses each: cars in any of them count
            cars = [k for k in level if actors.lane_ids[k] in change.lanes]
            across_s = (change.s_end - front + ego.length_m) / max(ego.speed_mps,
                                                                  LANE_CHANGE_MIN_MPS)
            for k in cars:
                along = float(np.dot(actors.position[k] - change.start_xy, change.direction))
                half = 0.5 * float(actors.size[k, 0])
                if along - half > change.s_end - change.s_start + 2.0:
                    continue  # ahead of the manoeuvre: a leader once the ego is across
                gap = -(along + half)
                if gap > 1.0 and gap / max(float(actors.speed_mps[k]), 0.1) \
                        >= across_s + LANE_CHANGE_MARGIN_S:
                    continue  # behind, and far enough
                if ego.speed_mps < STOP_SPEED_MPS:
                    self._change_waited[i] += SIM_STEP_S  # the expert acts every tick
                d = change.s_start - front
                return Hazard(stop_speed(d - STOP_LINE_MARGIN_M, decel), "lane change",
                              actors.ids[k], d)
            return NO_HAZARD
        return NO_HAZARD

    def _clear_box(self, front: float, ego_length_m: float) -> tuple[float, float] | None:
        """Keep the junction clear: for the next junction whose stop line the ego's front
        has not passed, the stop line's arc length and the point beyond the junction's
        exit up to which a queue would leave the ego standing inside it (its length and
        the gap kept to a leader); None when no such junction lies within the leader
        look-ahead."""
        i = bisect.bisect_right(self._halt_s, front)
        if i == len(self._halt_s):
            return None
        entry = self.index.entries[i]
        line = self._line_s[entry.s_m]
        if line - front > LIGHT_LOOKAHEAD_M:
            return None
        return line, entry.exit_s_m + ego_length_m + MIN_GAP_M

    def _within(self, centre: FloatArray, reach: FloatArray, corridor: float | FloatArray,
                s_ego: float, look: float) -> npt.NDArray[np.bool_]:
        """Which objects (centres (N, 2), reach (N,) [m]) may have a point within
        ``corridor`` of the route ahead: their centre is within corridor + reach of it
        (the triangle inequality; 1 um of slack for rounding)."""
        lat, _ = self.index.project(centre, s_ego, s_ego + look)
        return lat - reach < corridor + 1e-6

    def _along_speed(self, actors: Actors, k: int, s: float) -> float:
        """An actor's speed along the route [m/s] (negative when it comes towards us)."""
        yaw = self.index.route.yaw_rad[self.index.index_at(s)]
        return float(actors.speed_mps[k] * math.cos(actors.yaw_rad[k] - yaw))

    def _walker(self, snap: Snapshot, s_ego: float, front: float, decel: float) -> Hazard:
        ego, actors = snap.ego, snap.actors
        assert ego is not None
        look = _walker_look(ego.speed_mps, decel)
        walkers = actors_near(snap, actors.of_kind(ActorKind.PEDESTRIAN), _walker_radius(look, ego))
        if not len(walkers):
            return NO_HAZARD
        # a walker standing still (waiting at the kerb) only counts where it stands
        speed = actors.speed_mps[walkers]
        reach = np.where(speed > WALKER_STILL_MPS, np.maximum(speed * WALKER_HORIZON_S, 1.5), 0.0)
        corridor = 0.5 * ego.width_m + np.where(speed > WALKER_STILL_MPS, WALKER_CLEAR_M,
                                                WALKER_STILL_CLEAR_M)
        keep = self._within(actors.position[walkers], reach, corridor, s_ego, look)
        walkers, speed, reach = walkers[keep], speed[keep], reach[keep]
        if not len(walkers):
            return NO_HAZARD
        heading = np.stack([np.cos(actors.yaw_rad[walkers]), np.sin(actors.yaw_rad[walkers])], 1)
        frac = np.linspace(0.0, 1.0, 5)
        # (W, 5, 2) samples along each walker's path segment, projected at once
        pos = actors.position[walkers][:, None, :] + heading[:, None, :] * (
            reach[:, None, None] * frac[None, :, None])
        lat, s = self.index.project(pos.reshape(-1, 2), s_ego, s_ego + look)
        clear = np.repeat(np.where(speed > WALKER_STILL_MPS, WALKER_CLEAR_M, WALKER_STILL_CLEAR_M),
                          len(frac))
        hit = (lat < 0.5 * ego.width_m + clear) & (s > s_ego)
        if not hit.any():
            return NO_HAZARD
        first = int(np.flatnonzero(hit)[np.argmin(s[hit])])
        at = float(s[first]) - front
        return Hazard(stop_speed(at - WALKER_GAP_M, decel), "walker",
                      actors.ids[walkers[first // len(frac)]], at)

    def _junction_limits(self, snap: Snapshot, s_ego: float, front: float, decel: float
                         ) -> list[Hazard]:
        assert snap.ego is not None
        v = snap.ego.speed_mps
        out = []
        for entry in self.index.entries:
            line = self._line_s[entry.s_m] - front  # to the stop line [m]
            d = line - STOP_LINE_MARGIN_M
            if entry.s_m <= s_ego or entry.s_m - s_ego > LIGHT_LOOKAHEAD_M:
                continue
            light = self._light(snap, entry)
            if light != LightState.YELLOW:
                self._stopping_for.discard(entry.s_m)
            elif entry.s_m in self._stopping_for or v * v / (2 * max(d, 0.1)) < HARD_DECEL_MPS2:
                # once it brakes for a yellow it stops, even a little past the line: going
                # on from a crawl would take the tail over the line on red (the
                # Leaderboard's test), as at CARLA Town06 long route 45
                self._stopping_for.add(entry.s_m)
            if light == LightState.RED or entry.s_m in self._stopping_for:
                out.append(Hazard(stop_speed(d, decel), "red light" if light == LightState.RED
                                  else "yellow light", entry.junction_id, line))
            zone = self._stops.get(entry.from_lane)
            if zone is not None and entry.from_lane not in self.cleared:
                if v < STOP_SPEED_MPS and d < STOP_CLEAR_M:
                    self.cleared.add(entry.from_lane)
                else:
                    out.append(Hazard(stop_speed(d, decel), "stop sign", entry.junction_id,
                                      line))
            minor = entry.s_m in self._minor or (
                light in (LightState.GREEN, LightState.OFF) and self._must_yield(snap, entry))
            if minor and d < YIELD_LOOKAHEAD_M and self._priority_traffic(snap, entry):
                out.append(Hazard(stop_speed(d, decel), "yield", entry.junction_id, line))
        return out

    def _signal_links(self, snap: Snapshot, entry: JunctionEntry) -> list[int]:
        """The snapshot's signal entries of the links an entry uses ([] unsignalised)."""
        links = self._links.get(entry.via_lane)
        return links if links and len(snap.signal_state) > max(links) else []

    def _light(self, snap: Snapshot, entry: JunctionEntry) -> LightState | None:
        links = self._signal_links(snap, entry)
        return LightState(int(min(snap.signal_state[k] for k in links))) if links else None

    def _must_yield(self, snap: Snapshot, entry: JunctionEntry) -> bool:
        """Whether a signalised entry's link lets the route go only after its foes (SUMO's
        'g', a green without priority, or a light off and blinking)."""
        yields = snap.signal_yield
        return yields is not None and any(yields[k] for k in self._signal_links(snap, entry))

    def _priority_traffic(self, snap: Snapshot, entry: JunctionEntry) -> bool:
        """Vehicles on other approaches that reach the junction within YIELD_TIME_S, and
        vehicles already inside it (on one of its internal lanes off the route) that head
        for its centre, moving however slowly: one creeping through at 0.1-0.9 m/s (our
        Town05's junction g1_2, route 20 of the README's 22 short routes, seed 1) is below
        the moving threshold but has the junction; one standing still may wait for good
        (for the ego itself) and is left to SUMO's turn taking."""
        if entry.junction_id not in self._centres:
            return False
        centre, _ = self._centres[entry.junction_id]
        actors = snap.actors
        assert snap.ego is not None
        level = actors.of_kind(ActorKind.VEHICLE) & actors.on_level(snap.ego.z_m)
        cars = [k for k in np.flatnonzero(level) if actors.lane_ids[k] != entry.from_lane]
        if not cars:
            return False
        cars_arr = np.asarray(cars)
        rel = centre - actors.position[cars_arr]
        dist = np.linalg.norm(rel, axis=1)
        heading = np.stack([np.cos(actors.yaw_rad[cars_arr]), np.sin(actors.yaw_rad[cars_arr])], 1)
        approaching = np.einsum("ij,ij->i", rel, heading) > 0
        speed = actors.speed_mps[cars_arr]
        soon = dist < np.minimum(YIELD_RADIUS_M, speed * YIELD_TIME_S + 5.0)
        inside = np.array([_in_junction(actors.lane_ids[k], entry.junction_id)
                           and actors.lane_ids[k] not in self._route_lanes for k in cars])
        moving = speed > INSIDE_MOVING_MPS  # one standing for good would hold the ego too
        return bool(np.any(approaching & ((soon & (speed > 0.5)) | (inside & moving))))
