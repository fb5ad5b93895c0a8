"""Leaderboard 1.0 infraction criteria over frozen snapshots.

One small class per criterion with one contract: ``update(tick) -> tuple[InfractionEvent, ...]``
(and ``finish(tick)`` for what is only known at the end of a route). Every criterion is built
from ``(geometry, route)`` and reads an :class:`EgoTick`, the per-tick view of the ego that the
:class:`pipeline.evaluation.monitor.RouteMonitor` computes once for all of them. No libsumo here.

Thresholds are the CARLA Leaderboard 1.0 / scenario_runner ones (../shared/REFERENCE.md).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry
from networks.polylines import band_polygon
from networks.routing.plan import DenseRoute
from pipeline.evaluation.criteria_geometry import (
    LaneChain,
    LaneIndex,
    NearbyBounds,
    StopLines,
    box_corners,
    box_polygon_overlap,
    boxes_overlap,
    lane_end_direction,
    point_in_polygon,
    polygon_bounds,
)
from sumo_bridge.snapshot import (
    ACTOR_REACH_M,
    ActorKind,
    ActorRegion,
    EgoState,
    LightState,
    Snapshot,
)

FloatArray = npt.NDArray[np.float64]

COLLISION_REPEAT_S = 5.0  # scenario_runner CollisionTest MAX_ID_TIME: the last actor hit
COLLISION_NEAR_M = 3.0  # CollisionTest MIN_AREA_OF_COLLISION: no new one this near a spot
COLLISION_FORGET_M = 5.0  # CollisionTest MAX_AREA_OF_COLLISION: spots farther are forgotten
STOP_SPEED_MPS = 0.1  # scenario_runner RunningStopTest SPEED_THRESHOLD
OUTSIDE_LANE_MARGIN_M = 1.3  # Leaderboard 1.0 OutsideRouteLanesTest ALLOWED_OUT_DISTANCE
WRONG_WAY_MIN_DEG = 150.0  # Leaderboard 1.0: against the lane = yaw difference 150..210 deg
ROUTE_DEVIATION_MAX_M = 30.0  # Leaderboard 1.0 InRouteTest offroad_max
ROUTE_DEVIATION_MIN_M = 15.0  # Leaderboard 1.0 InRouteTest offroad_min
ROUTE_DEVIATION_MAX_SHARE = 0.30  # Leaderboard 1.0 InRouteTest MAX_ROUTE_PERCENTAGE (30 %)
AGENT_BLOCKED_S = 180.0  # Leaderboard 1.0 ActorSpeedAboveThresholdTest below_threshold_max_time
BLOCKED_SPEED_MPS = 0.1  # Leaderboard 1.0 ActorSpeedAboveThresholdTest speed_threshold
TIMEOUT_S_PER_M = 0.8  # Leaderboard 1.0 SECONDS_GIVEN_PER_METERS
TIMEOUT_EXTRA_S = 5.0  # Leaderboard 1.0 INITIAL_SECONDS_DELAY
COMPLETION_RADIUS_M = 10.0  # Leaderboard 1.0 RouteCompletionTest DISTANCE_THRESHOLD
COMPLETION_PCT = 99.0  # Leaderboard 1.0 RouteCompletionTest: completed above 99 %
PROGRESS_WINDOW_M = 10.0  # how far ahead along the route one tick may advance progress
ROUTE_SEARCH_BACK_M, ROUTE_SEARCH_AHEAD_M = 10.0, 50.0  # route window for deviation distance
STOP_LOOKAHEAD_M = 20.0  # RunningStopTest: the 20 waypoints 1 m apart ahead of the ego
LANE_JOIN_M = 0.5  # a lane ending this near another's start leads into it


class InfractionKind(enum.StrEnum):
    """What an event records; the string is the JSON and CSV name."""

    COLLISION_PEDESTRIAN = "collision_pedestrian"
    COLLISION_VEHICLE = "collision_vehicle"
    COLLISION_STATIC = "collision_static"
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_sign"
    OUTSIDE_LANES = "outside_lanes"  # off-road or wrong-way driving; lowers IS
    ROUTE_DEVIATION = "route_deviation"  # ends the route
    AGENT_BLOCKED = "agent_blocked"  # ends the route
    ROUTE_TIMEOUT = "route_timeout"  # ends the route


TERMINAL_KINDS = (InfractionKind.ROUTE_DEVIATION, InfractionKind.AGENT_BLOCKED,
                  InfractionKind.ROUTE_TIMEOUT)


@dataclass(frozen=True, slots=True)
class InfractionEvent:
    """One infraction.

    position (x, y) [m] ego centre at the event; other_id the actor or static element hit
    ("" if none); distance_m: kind-specific (distance from the route for ROUTE_DEVIATION,
    distance driven outside lanes for OUTSIDE_LANES, 0 otherwise); share: OUTSIDE_LANES' share
    of the completed route distance driven outside lanes [0, 1]; speed_mps ego speed at the
    event.
    message is for display only; never parse it.
    """

    kind: InfractionKind
    tick: int
    time_s: float
    position: tuple[float, float]
    other_id: str = ""
    distance_m: float = 0.0
    share: float = 0.0
    speed_mps: float = 0.0
    message: str = ""

    def to_dict(self) -> dict[str, object]:
        return {"kind": self.kind.value, "tick": self.tick, "time_s": self.time_s,
                "position": list(self.position), "other_id": self.other_id,
                "distance_m": self.distance_m, "share": self.share,
                "speed_mps": self.speed_mps, "message": self.message}

    @staticmethod
    def from_dict(data: Mapping[str, Any]) -> InfractionEvent:
        x, y = data["position"]
        return InfractionEvent(
            kind=InfractionKind(data["kind"]), tick=int(data["tick"]),
            time_s=float(data["time_s"]), position=(float(x), float(y)),
            other_id=str(data["other_id"]), distance_m=float(data["distance_m"]),
            share=float(data["share"]), speed_mps=float(data["speed_mps"]),
            message=str(data["message"]))


@dataclass(frozen=True, slots=True)
class EgoTick:
    """The ego at one tick as every criterion sees it.

    position (2,) [m] footprint centre; step_m distance it moved since the tick before;
    elapsed_s since the route started; route_index the progress index into route.points;
    route_distance_m distance from the route near that index [m]; footprint (4, 2) [m] the
    ego's corners; touching (K,) indices into snapshot.actors of the actors whose boxes
    overlap the footprint (computed once per tick for all collision criteria; empty when
    the monitor runs none)."""

    snapshot: Snapshot
    ego: EgoState
    position: FloatArray
    step_m: float
    elapsed_s: float
    route_index: int
    route_distance_m: float
    footprint: FloatArray
    touching: npt.NDArray[np.int64]

    def event(self, kind: InfractionKind, message: str, **fields: object) -> InfractionEvent:
        """An event of this tick at the ego's position."""
        return InfractionEvent(
            kind=kind, tick=self.snapshot.tick, time_s=self.snapshot.time_s,
            position=(float(self.position[0]), float(self.position[1])),
            speed_mps=self.ego.speed_mps, message=message, **fields)  # type: ignore[arg-type]


def ego_footprint(ego: EgoState) -> FloatArray:
    """Corners (4, 2) [m] of the ego's footprint (front-left, rear-left, rear-right,
    front-right)."""
    c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
    hl, hw = 0.5 * ego.length_m, 0.5 * ego.width_m
    x, y = float(ego.position[0]), float(ego.position[1])
    return np.array([[x + hl * c - hw * s, y + hl * s + hw * c],
                     [x - hl * c - hw * s, y - hl * s + hw * c],
                     [x - hl * c + hw * s, y - hl * s - hw * c],
                     [x + hl * c + hw * s, y + hl * s - hw * c]])


def contact_region(ego: EgoState) -> ActorRegion:
    """Every actor :func:`touching_actors` may find for the ego's footprint: centres within
    its half diagonal plus ACTOR_REACH_M of the ego's."""
    return ActorRegion.disc(ego.position,
                            0.5 * math.hypot(ego.length_m, ego.width_m) + ACTOR_REACH_M)


def touching_actors(snapshot: Snapshot, footprint: FloatArray) -> npt.NDArray[np.int64]:
    """Indices (K,) of the snapshot actors whose boxes overlap the ego footprint (4, 2):
    centre distance below the sum of half diagonals first, then the separating-axis test.
    Actors on another level (a bridge above the ego, the road below it) touch nothing."""
    actors = snapshot.actors
    if len(actors) == 0:
        return np.zeros(0, np.int64)
    centre = 0.5 * (footprint[0] + footprint[2])
    diag = footprint[0] - footprint[2]
    reach = 0.5 * math.hypot(diag[0], diag[1])
    d = actors.position - centre
    half_diag = 0.5 * np.hypot(actors.size[:, 0], actors.size[:, 1])
    near = d[:, 0] ** 2 + d[:, 1] ** 2 <= (half_diag + reach) ** 2
    if snapshot.ego is not None:
        near &= actors.on_level(snapshot.ego.z_m)
    idx = np.flatnonzero(near)
    if len(idx) == 0:
        return idx
    boxes = box_corners(actors.position[idx], actors.yaw_rad[idx], actors.size[idx, 0],
                        actors.size[idx, 1])
    return idx[boxes_overlap(footprint, boxes)]


def touching_of_kind(tick: EgoTick, kinds: tuple[ActorKind, ...]) -> list[str]:
    """Ids of the touching actors whose kind is one of kinds."""
    actors = tick.snapshot.actors
    return [actors.ids[i] for i in tick.touching if int(actors.kind[i]) in kinds]


class Criterion:
    """Base: one infraction test. Subclasses override ``update`` and optionally ``finish``;
    those that read ``EgoTick.touching`` say so with ``needs_contacts``."""

    needs_contacts = False

    def __init__(self, geometry: MapGeometry, route: DenseRoute) -> None:
        self.geometry = geometry
        self.route = route

    def update(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        raise NotImplementedError

    def finish(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        """Events only known once the route is over (default: none)."""
        return ()


class Collisions(Criterion):
    """scenario_runner's CollisionTest, one for every kind of element the ego touches (the
    Leaderboard runs one for all of them): each tick's contacts count in the order
    pedestrians, vehicles (and bicycles, which CARLA counts as vehicles), static elements,
    except

    - a contact with the element last counted, until COLLISION_REPEAT_S after it was
      counted (a lasting contact does not renew that time);
    - any contact while the ego is within COLLISION_NEAR_M of the spot of a counted one;
      spots are forgotten once the ego is farther than COLLISION_FORGET_M from them.

    So pushing against a car for 10 s is one collision, and so are two cars hit at one
    spot; scraping along a wall counts again every 3 m. The map's own static elements
    (buildings and props, CARLA's actor id 0) are never the "element last counted"; a
    scenario's static actor is."""

    needs_contacts = True

    def __init__(self, geometry: MapGeometry, route: DenseRoute) -> None:
        super().__init__(geometry, route)
        self._spots: list[FloatArray] = []  # ego centres where collisions were counted
        self._last_id: str | None = None
        self._last_s = 0.0
        props = geometry.props
        self._prop_ids = [f"prop:{i}:{p.kind.name.lower()}" for i, p in enumerate(props)]
        self._prop_boxes = box_corners(
            np.array([p.position for p in props]), np.array([p.yaw_rad for p in props]),
            np.array([p.size[0] for p in props]), np.array([p.size[1] for p in props]),
        ) if props else np.zeros((0, 4, 2))
        self._props = NearbyBounds(np.concatenate([self._prop_boxes.min(axis=1),
                                                   self._prop_boxes.max(axis=1)], axis=1))
        self._buildings = tuple(np.asarray(b.outline, np.float64) for b in geometry.buildings)
        self._building_bounds = NearbyBounds(polygon_bounds(self._buildings))

    def contacts(self, tick: EgoTick) -> list[tuple[InfractionKind, str, bool]]:
        """(kind, id, whether it is the map's own) of everything touching the ego."""
        found = [(InfractionKind.COLLISION_PEDESTRIAN, other, False)
                 for other in touching_of_kind(tick, (ActorKind.PEDESTRIAN,))]
        found += [(InfractionKind.COLLISION_VEHICLE, other, False)
                  for other in touching_of_kind(tick, (ActorKind.VEHICLE, ActorKind.BICYCLE))]
        found += [(InfractionKind.COLLISION_STATIC, other, False)
                  for other in touching_of_kind(tick, (ActorKind.STATIC,))]
        footprint = tick.footprint
        lo, hi = footprint.min(axis=0), footprint.max(axis=0)
        for bounds, test in ((self._props, self._touches_prop),
                             (self._building_bounds, self._touches_building)):
            found += [(InfractionKind.COLLISION_STATIC, name, True) for name in
                      (test(int(i), footprint) for i in bounds.overlapping(lo, hi)) if name]
        return found

    def _touches_prop(self, i: int, footprint: FloatArray) -> str:
        return self._prop_ids[i] if boxes_overlap(footprint, self._prop_boxes[i:i + 1])[0] else ""

    def _touches_building(self, i: int, footprint: FloatArray) -> str:
        return f"building:{i}" if box_polygon_overlap(footprint, self._buildings[i]) else ""

    def _spot_distances(self, position: FloatArray) -> list[float]:
        return [float(np.hypot(*(position - spot))) for spot in self._spots]

    def update(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        now, position = tick.snapshot.time_s, tick.position
        events = []
        # a counted contact leaves its spot here, under the ego: the tick's others are near it
        near = any(d <= COLLISION_NEAR_M for d in self._spot_distances(position))
        for kind, other, of_map in self.contacts(tick):
            if other == self._last_id or near:
                continue
            events.append(tick.event(kind, f"{kind.value} with {other}", other_id=other))
            self._spots.append(position.copy())
            near, self._last_s = True, now
            if not of_map:
                self._last_id = other
        # as CollisionTest.update, after the tick's contacts: forget far spots, the old id
        self._spots = [spot for spot, d in zip(self._spots, self._spot_distances(position),
                                               strict=True) if d <= COLLISION_FORGET_M]
        if self._last_id is not None and now - self._last_s > COLLISION_REPEAT_S:
            self._last_id = None
        return tuple(events)


class RedLight(Criterion):
    """Leaderboard 1.0's RunningRedLightTest: on a tick its light is red, the ego's tail
    segment, from 0.8 half-lengths behind its centre back to 1 m behind its rear bumper,
    lies across the stop line of the lane (heading its way). So a car whose back is still
    over the line when the light turns red has run it, and one whose tail is past the
    line has not. The line spans 0.4 lane widths either side of the lane's centre, so the
    tail lies in that lane. A light is an approach: the signalised lanes of one incoming
    edge into one traffic light. It counts once however many of its lanes the tail
    crosses, and, as the Leaderboard's ``_last_red_light_id``, not again until another
    light has been run.

    Of the links leaving the crossed lane, the one the route takes decides (else the one
    whose internal lane the ego is on; else red only if all of them are red)."""

    TAIL_FRACTION = 0.8  # of the half length behind the centre (tail_close_pt)
    TAIL_BEYOND_M = 1.0  # behind the rear bumper (tail_far_pt)
    LINE_HALF_WIDTH = 0.4  # of the lane width either side of its centre

    def __init__(self, geometry: MapGeometry, route: DenseRoute) -> None:
        super().__init__(geometry, route)
        lanes = {lane.id: lane for lane in geometry.lanes}
        by_lane: dict[str, list[int]] = {}
        for i, link in enumerate(geometry.signal_links):
            if link.from_lane in lanes and len(lanes[link.from_lane].centreline) >= 2:
                by_lane.setdefault(link.from_lane, []).append(i)
        self._lane_ids = list(by_lane)
        self._links = [np.asarray(v, np.int64) for v in by_lane.values()]
        self._light = [(geometry.signal_links[v[0]].tls_id, lanes[k].edge_id)
                       for k, v in by_lane.items()]
        lines = []
        for k, v in by_lane.items():
            ends = np.asarray(geometry.signal_links[v[0]].stop_line, np.float64)
            mid, half = ends.mean(axis=0), 0.5 * (ends[1] - ends[0])
            half *= self.LINE_HALF_WIDTH * lanes[k].width_m / max(
                float(np.hypot(half[0], half[1])), 1e-9)
            lines.append((mid - half, mid + half))
        dirs = np.array([lane_end_direction(lanes[k]) for k in by_lane])
        self._lines = StopLines(np.array(lines).reshape(-1, 2, 2), dirs.reshape(-1, 2))
        self._route_lanes = frozenset(route.lane_ids)
        self._last_light: tuple[str, str] | None = None

    def _is_red(self, links: npt.NDArray[np.int64], tick: EgoTick) -> bool:
        state = tick.snapshot.signal_state[links]
        vias = [self.geometry.signal_links[i].via_lane for i in links]
        for chooser in (self._route_lanes, frozenset((tick.ego.lane_id,))):
            chosen = [s for s, via in zip(state, vias, strict=True) if via in chooser]
            if chosen:
                return bool(chosen[0] == LightState.RED)
        return bool(np.all(state == LightState.RED))

    def _tail(self, ego: EgoState) -> tuple[FloatArray, FloatArray]:
        """The tail segment's far (behind) and near ends (2,) [m]."""
        half = 0.5 * ego.length_m
        heading = np.array([math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)])
        centre = np.asarray(ego.position[:2], np.float64)
        return (centre - (half + self.TAIL_BEYOND_M) * heading,
                centre - self.TAIL_FRACTION * half * heading)

    def update(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        if len(self._lines) == 0:
            return ()
        far, near = self._tail(tick.ego)
        for i in self._lines.crossed(far, near):  # the segment lies across the line
            light = self._light[i]
            if light != self._last_light and self._is_red(self._links[i], tick):
                self._last_light = light
                return (tick.event(InfractionKind.RED_LIGHT,
                                   f"ran a red light from {self._lane_ids[i]}",
                                   other_id=light[0]),)
        return ()


class StopSign(Criterion):
    """scenario_runner's RunningStopTest, with a stop zone (the last STOP_ZONE_LENGTH_M of
    its lane) as the stop's trigger volume. A stop becomes the ego's target once the ego,
    heading its lane's way, is in the zone or has it within STOP_LOOKAHEAD_M ahead along
    its lane (the lanes leading into it included); from then on any tick slower than
    STOP_SPEED_MPS is the stop, wherever the ego is (in a queue 15 m back too). When the
    zone is neither under the ego nor ahead within that reach any more (it drove past the
    line, or changed lanes), the stop is an infraction if the ego's centre was in the zone
    and it did not stop."""

    def __init__(self, geometry: MapGeometry, route: DenseRoute) -> None:
        super().__init__(geometry, route)
        lanes = {lane.id: lane for lane in geometry.lanes}
        self._zones = [z for z in geometry.stop_zones
                       if z.lane_id in lanes and len(lanes[z.lane_id].centreline) >= 2]
        chain = lane_chain(geometry)
        self._zone_polygons = [np.asarray(z.polygon, np.float64) for z in self._zones]
        # per zone: (centreline piece, its band polygon) of the ground it is ahead of: the
        # zone's length (back from its stop line) and STOP_LOOKAHEAD_M before it
        self._approach = []
        for zone, polygon in zip(self._zones, self._zone_polygons, strict=True):
            lane = lanes[zone.lane_id]
            line_mid = np.asarray(zone.stop_line, np.float64).mean(axis=0)
            length = float(np.max((line_mid - polygon) @ lane_end_direction(lane)))
            self._approach.append([(line, band_polygon(line, piece_lane.width_m))
                                   for piece_lane, line in chain.pieces_back(
                                       lane, max(length, 0.0) + STOP_LOOKAHEAD_M)])
        self._bounds = polygon_bounds(tuple(
            np.concatenate([band for _, band in pieces]) for pieces in self._approach))
        self._target: int | None = None
        self._stopped = False
        self._entered = False

    def _ahead(self, i: int, tick: EgoTick, heading: bool) -> bool:
        """Whether zone i is under the ego or ahead of it along its lane (with ``heading``:
        only while the ego heads the lane's way, as the scan for a target asks)."""
        position = tick.position
        for line, band in self._approach[i]:
            if point_in_polygon(position, band):
                if not heading:
                    return True
                seg = np.diff(line, axis=0)
                near = int(np.argmin(np.hypot(*(0.5 * (line[:-1] + line[1:]) - position).T)))
                yaw = tick.ego.yaw_rad
                if seg[near, 0] * math.cos(yaw) + seg[near, 1] * math.sin(yaw) > 0.0:
                    return True
        return False

    def update(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        if not self._zones:
            return ()
        i = self._target
        if i is None:
            x, y = float(tick.position[0]), float(tick.position[1])
            b = self._bounds
            for k in np.flatnonzero((b[:, 0] <= x) & (b[:, 2] >= x)
                                    & (b[:, 1] <= y) & (b[:, 3] >= y)):
                if self._ahead(int(k), tick, heading=True):
                    self._target, self._stopped, self._entered = int(k), False, False
                    break
            return ()
        if tick.ego.speed_mps < STOP_SPEED_MPS:
            self._stopped = True
        if not self._entered and point_in_polygon(tick.position, self._zone_polygons[i]):
            self._entered = True
        if self._ahead(i, tick, heading=False):
            return ()
        self._target = None
        if not self._entered or self._stopped:
            return ()
        zone = self._zones[i]
        return (tick.event(InfractionKind.STOP_SIGN, f"ran the stop sign on {zone.lane_id}",
                           other_id=zone.junction_id),)


class OutsideLanes(Criterion):
    """Off-road (centre farther than width / 2 + 1.3 m from every driving lane centreline) or
    wrong-way (every lane under the ego points 150..210 deg away from its heading, outside
    junctions). Accumulates the route progress made so (scenario_runner's
    OutsideRouteLanesTest); one event at the end of the route with its share of the completed
    route distance, the p of Leaderboard 1.0's IS factor 1 - p / 100, placed where the ego
    first left the lanes."""

    def __init__(self, geometry: MapGeometry, route: DenseRoute) -> None:
        super().__init__(geometry, route)
        self._index = lane_index(geometry)
        self.outside_m = 0.0  # route progress [m] made while outside lanes
        self.completed_m = 0.0  # route progress [m] made in all, inside lanes or not
        self._progress_s: float | None = None  # route progress at the last tick
        self.outside_now = False
        self._first: EgoTick | None = None  # where the ego first left the lanes
        self._first_tick = True

    def _is_outside(self, tick: EgoTick) -> bool:
        hit = self._index.query(tick.position)
        if hit.excess_m > OUTSIDE_LANE_MARGIN_M:
            return True
        if len(hit.on_lane_yaw) == 0 or hit.on_internal.any():
            return False
        diff = np.abs((hit.on_lane_yaw - tick.ego.yaw_rad + math.pi) % (2 * math.pi) - math.pi)
        return bool(np.all(diff >= math.radians(WRONG_WAY_MIN_DEG)))

    def update(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        if tick.step_m > 0.0 or self._first_tick:  # standing still cannot change the answer
            self.outside_now = self._is_outside(tick)
            self._first_tick = False
        progress_s = float(self.route.s_m[tick.route_index])
        # the first tick sets the baseline: progress starts where the ego is first seen
        gained_m = 0.0 if self._progress_s is None else progress_s - self._progress_s
        self._progress_s = progress_s
        self.completed_m += gained_m
        if self.outside_now:
            self.outside_m += gained_m
            if self._first is None:
                self._first = tick
        return ()

    @property
    def share(self) -> float:
        """Share [0, 1] of the completed route distance made outside lanes."""
        return min(1.0, self.outside_m / self.completed_m) if self.completed_m > 0.0 else 0.0

    def finish(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        if self.outside_m <= 0.0:
            return ()
        first = self._first or tick
        return (first.event(InfractionKind.OUTSIDE_LANES,
                            f"{self.outside_m:.1f} m outside lanes ({100 * self.share:.1f} % of "
                            f"the completed route)",
                            distance_m=self.outside_m, share=self.share),)


_PER_NET: dict[tuple[str, str], Any] = {}  # (what, net) -> built once per process


def _per_net(what: str, geometry: MapGeometry, build: Callable[[], Any]) -> Any:
    key = (what, f"{geometry.name}|{geometry.net_path}|{len(geometry.lanes)}")
    if key not in _PER_NET:
        _PER_NET[key] = build()
    return _PER_NET[key]


def lane_index(geometry: MapGeometry) -> LaneIndex:
    """The town's driving-lane index, built once per process per net."""
    return cast(LaneIndex, _per_net("lanes", geometry, lambda: LaneIndex(
        geometry.lanes, reach_m=OUTSIDE_LANE_MARGIN_M + 1.0)))


def lane_chain(geometry: MapGeometry) -> LaneChain:
    """Which of the town's lanes lead into which, built once per process per net."""
    return cast(LaneChain, _per_net("chain", geometry,
                                    lambda: LaneChain(geometry.lanes, LANE_JOIN_M)))


class RouteDeviation(Criterion):
    """Ends the route at >= 30 m from it, or once the route progress made more than 15 m away
    from it exceeds 30 % of the route length (Leaderboard 1.0's InRouteTest adds the route
    distance its index advances while the ego is that far away)."""

    def __init__(self, geometry: MapGeometry, route: DenseRoute) -> None:
        super().__init__(geometry, route)
        self.away_m = 0.0
        self._index = 0

    def update(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        d = tick.route_distance_m
        s_m = self.route.s_m
        if d > ROUTE_DEVIATION_MIN_M:
            self.away_m += float(s_m[tick.route_index] - s_m[self._index])
        self._index = tick.route_index
        too_long = self.away_m > ROUTE_DEVIATION_MAX_SHARE * self.route.length_m
        if d >= ROUTE_DEVIATION_MAX_M or too_long:
            return (tick.event(InfractionKind.ROUTE_DEVIATION,
                               f"{d:.1f} m from the route", distance_m=d),)
        return ()


class AgentBlocked(Criterion):
    """Ends the route once the ego has been slower than 0.1 m/s for more than 180 s."""

    def __init__(self, geometry: MapGeometry, route: DenseRoute) -> None:
        super().__init__(geometry, route)
        self._slow_since: float | None = None

    def update(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        now = tick.snapshot.time_s
        if tick.ego.speed_mps >= BLOCKED_SPEED_MPS:
            self._slow_since = None
            return ()
        if self._slow_since is None:
            self._slow_since = now
        slow_s = now - self._slow_since
        if slow_s > AGENT_BLOCKED_S:
            return (tick.event(InfractionKind.AGENT_BLOCKED,
                               f"below {BLOCKED_SPEED_MPS} m/s for {slow_s:.0f} s"),)
        return ()


def route_time_limit_s(length_m: float) -> float:
    """Leaderboard 1.0 time budget of a route [s]: 0.8 s per metre plus 5 s."""
    return TIMEOUT_S_PER_M * length_m + TIMEOUT_EXTRA_S


class RouteTimeout(Criterion):
    """Ends the route when the simulated time exceeds route_time_limit_s(length)."""

    def __init__(self, geometry: MapGeometry, route: DenseRoute) -> None:
        super().__init__(geometry, route)
        self.limit_s = route_time_limit_s(route.length_m)

    def update(self, tick: EgoTick) -> tuple[InfractionEvent, ...]:
        if tick.elapsed_s > self.limit_s:
            return (tick.event(InfractionKind.ROUTE_TIMEOUT,
                               f"{tick.elapsed_s:.0f} s > limit {self.limit_s:.0f} s"),)
        return ()


ALL_CRITERIA: tuple[type[Criterion], ...] = (
    Collisions, RedLight, StopSign, OutsideLanes,
    RouteDeviation, AgentBlocked, RouteTimeout,
)
# The criteria whose events end a route (TERMINAL_KINDS): a monitor with only these ends
# every route on the tick the full one does, for runs that keep no infractions.
TERMINAL_CRITERIA: tuple[type[Criterion], ...] = (RouteDeviation, AgentBlocked, RouteTimeout)
