"""Scenario actors: the situations the Leaderboard's scenarios create, placed along a route.

Planning (:func:`plan_scenarios`) is a pure function of the route, the map geometry, a
rate per km and an ``np.random.Generator``. Each :class:`ScenarioSite` holds a path the
actor follows and the point where it meets the ego's route. The
:class:`ScenarioDirector` triggers a site as the ego approaches, timed so the actor
reaches the conflict point when the ego would, and then drives the actor along its path
with a scripted speed profile, pushing the pose into SUMO every tick (``moveToXY``, free
placement), so background traffic sees it too. Actor ids start with ``"scenario."``.

Kinds (CARLA Leaderboard 1.0 scenario in brackets):
  jaywalker: a pedestrian crossing the road in front of the ego outside a crossing (S3).
  red_light_runner: a vehicle crossing a signalised junction across the ego's path (S7-9).
  hard_braking_leader: a vehicle appearing ahead of the ego and braking hard (S2).
  parked_obstacle: a stopped vehicle partly in the ego's lane (S4-like static obstacle),
  only where a same-direction lane on the left lets the ego pass it by a lane change.
  junction_priority: a vehicle taking the junction across the ego's path at an
  unsignalised junction (S10).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from networks import polylines as pl
from networks.geometry import JunctionKind, MapGeometry

FloatArray = npt.NDArray[np.float64]


class ScenarioKind(enum.Enum):
    JAYWALKER = "jaywalker"
    RED_LIGHT_RUNNER = "red_light_runner"
    HARD_BRAKING_LEADER = "hard_braking_leader"
    PARKED_OBSTACLE = "parked_obstacle"
    JUNCTION_PRIORITY = "junction_priority"


ALL_KINDS = tuple(ScenarioKind)
MIN_SITE_GAP_M = 60.0  # between sites along the route
ROUTE_START_CLEAR_M = 40.0  # no site this close to where the ego starts
ROUTE_END_CLEAR_M = 20.0
JUNCTION_CLEAR_M = 15.0  # mid-block sites keep this far from lane ends
WALK_SPEED_MPS = 1.6  # a brisk walk
KERB_SETBACK_M = 2.5  # the jaywalker starts this far beyond the lane edge
OBSTACLE_SHIFT_M = 0.8  # parked obstacle centre, right of the lane centre
# The ego passes a parked obstacle on the lane to its left (the expert nudges left), so
# that lane must run on past it: OBSTACLE_PASS_M of it beyond the obstacle to merge back,
# which also keeps the obstacle at least OBSTACLE_JUNCTION_CLEAR_M before the junction.
OBSTACLE_PASS_M = 40.0
OBSTACLE_JUNCTION_CLEAR_M = 30.0
LEADER_GAP_M = 25.0  # leader appears this far ahead of the ego
LEADER_LENGTH_M = 120.0  # route ahead the leader may drive
CROSS_APPROACH_M = 40.0  # crossing vehicles start up to this far before the junction
CROSS_EXIT_M = 30.0
RUNNER_SPEED_MPS = 9.0
PRIORITY_SPEED_MPS = 7.0
MIN_CROSS_ANGLE_RAD = math.radians(30.0)
SIGNALISED = frozenset({JunctionKind.TRAFFIC_LIGHT})
UNSIGNALISED = frozenset({JunctionKind.PRIORITY, JunctionKind.ALLWAY_STOP,
                          JunctionKind.PRIORITY_STOP})


@dataclass(frozen=True, slots=True)
class ScenarioSite:
    """One planned scenario.

    kind; route_s_m [m] arc length along the ego's route of the conflict point (or the
    obstacle); path (M, 2) [m] world polyline the actor follows (M = 1: it stands still);
    path_conflict_s_m [m] arc length along path where it meets the ego's route;
    speed_mps the actor's cruising speed.
    """

    kind: ScenarioKind
    route_s_m: float
    path: FloatArray
    path_conflict_s_m: float
    speed_mps: float


def _lane_widths(geometry: MapGeometry) -> dict[str, float]:
    return {lane.id: lane.width_m for lane in geometry.lanes}


def _lane_run_extent(route_s: FloatArray,
                     lane_ids: tuple[str, ...]) -> tuple[FloatArray, FloatArray]:
    """(N,), (N,) [m] route distance from each point back to where its lane run starts and
    on to where it ends (a run = consecutive route points on one lane)."""
    since, until = np.zeros(len(lane_ids)), np.zeros(len(lane_ids))
    start = 0
    for i in range(1, len(lane_ids) + 1):
        if i == len(lane_ids) or lane_ids[i] != lane_ids[start]:
            s = route_s[start:i]
            since[start:i], until[start:i] = s - s[0], s[-1] - s
            start = i
    return since, until


def _mid_block(route_s: FloatArray, lane_ids: tuple[str, ...]) -> npt.NDArray[np.bool_]:
    """(N,) route points on a normal lane at least JUNCTION_CLEAR_M from its ends."""
    since, until = _lane_run_extent(route_s, lane_ids)
    normal = np.array([not lane.startswith(":") for lane in lane_ids], dtype=bool)
    return normal & (since >= JUNCTION_CLEAR_M) & (until >= JUNCTION_CLEAR_M)


def _passable(route_s: FloatArray, lane_ids: tuple[str, ...],
              geometry: MapGeometry) -> npt.NDArray[np.bool_]:
    """(N,) route points where a parked obstacle can be passed on the lane to the left.

    The left lane is the same edge's next lane index (same direction in SUMO) and must be
    a car lane; the route's lane must run on at least OBSTACLE_PASS_M (and
    OBSTACLE_JUNCTION_CLEAR_M) past the point, so the left lane does too.
    """
    car_lanes = {lane.id for lane in geometry.lanes}
    with_left = {lane.id for lane in geometry.lanes if not lane.internal
                 and f"{lane.edge_id}_{lane.index + 1}" in car_lanes}
    _, until = _lane_run_extent(route_s, lane_ids)
    left = np.array([lane in with_left for lane in lane_ids], dtype=bool)
    return left & (until >= max(OBSTACLE_PASS_M, OBSTACLE_JUNCTION_CLEAR_M))


def _mid_block_site(kind: ScenarioKind, i: int, points: FloatArray, s: FloatArray,
                    width_m: float) -> ScenarioSite:
    p, (dx, dy) = points[i], pl.direction_at(points, i)
    right = np.array([dy, -dx])
    if kind is ScenarioKind.JAYWALKER:
        out = 0.5 * width_m + KERB_SETBACK_M
        path = np.stack([p + out * right, p - (out + width_m + 3.0) * right])
        return ScenarioSite(kind, float(s[i]), path, out, WALK_SPEED_MPS)
    if kind is ScenarioKind.PARKED_OBSTACLE:
        return ScenarioSite(kind, float(s[i]), (p + OBSTACLE_SHIFT_M * right)[None], 0.0, 0.0)
    ahead = (s >= s[i]) & (s <= s[i] + LEADER_LENGTH_M)
    return ScenarioSite(kind, float(s[i]), points[ahead], 0.0, 0.0)


def _crossing_sites(points: FloatArray, s: FloatArray, lane_ids: tuple[str, ...],
                    geometry: MapGeometry) -> dict[ScenarioKind, list[ScenarioSite]]:
    """Sites where a foe lane of the same junction crosses the route's junction lane."""
    kinds = {j.id: j.kind for j in geometry.junctions}
    by_junction: dict[str, list[FloatArray]] = {}
    for lane in geometry.lanes:
        if lane.internal:
            by_junction.setdefault(junction_of(lane.edge_id), []).append(lane.centreline)
    out: dict[ScenarioKind, list[ScenarioSite]] = {ScenarioKind.RED_LIGHT_RUNNER: [],
                                                   ScenarioKind.JUNCTION_PRIORITY: []}
    for first, last in _runs(lane_ids, internal=True):
        junction = junction_of(lane_ids[first].rsplit("_", 1)[0])
        kind = kinds.get(junction)
        scenario = (ScenarioKind.RED_LIGHT_RUNNER if kind in SIGNALISED else
                    ScenarioKind.JUNCTION_PRIORITY if kind in UNSIGNALISED else None)
        if scenario is None:
            continue
        ego_path = points[max(first - 1, 0): last + 2]
        for foe in by_junction.get(junction, []):
            site = _crossing_site(scenario, ego_path, s[max(first - 1, 0)], foe)
            if site is not None:
                out[scenario].append(site)
    return out


def _crossing_site(kind: ScenarioKind, ego_path: FloatArray, ego_s0: float,
                   foe: FloatArray) -> ScenarioSite | None:
    hit = pl.first_crossing(ego_path, foe)
    if hit is None or np.linalg.norm(foe[0] - ego_path[0]) < 3.0:
        return None
    ego_along, foe_along, angle = hit
    if angle < MIN_CROSS_ANGLE_RAD:
        return None
    path = pl.extend(foe, CROSS_APPROACH_M, CROSS_EXIT_M)
    speed = RUNNER_SPEED_MPS if kind is ScenarioKind.RED_LIGHT_RUNNER else PRIORITY_SPEED_MPS
    return ScenarioSite(kind, float(ego_s0 + ego_along), path, CROSS_APPROACH_M + foe_along,
                        speed)


def _runs(lane_ids: tuple[str, ...], internal: bool) -> list[tuple[int, int]]:
    """(first, last) index ranges of consecutive route points on internal (or normal) lanes."""
    runs, start = [], None
    for i, lane in enumerate(lane_ids):
        if lane.startswith(":") == internal:
            start = i if start is None else start
        elif start is not None:
            runs.append((start, i - 1))
            start = None
    if start is not None:
        runs.append((start, len(lane_ids) - 1))
    return runs


def junction_of(internal_edge_id: str) -> str:
    """SUMO internal edge ``:J_3`` -> junction ``J``."""
    return internal_edge_id[1:].rsplit("_", 1)[0]


def candidate_sites(points: FloatArray, lane_ids: tuple[str, ...],
                    geometry: MapGeometry) -> dict[ScenarioKind, list[ScenarioSite]]:
    """Every place each kind could happen on this route."""
    s = pl.arc_length(points)
    widths = _lane_widths(geometry)
    mid = np.flatnonzero(_mid_block(s, lane_ids))
    sites = _crossing_sites(points, s, lane_ids, geometry)
    passable = _passable(s, lane_ids, geometry)
    for kind in (ScenarioKind.JAYWALKER, ScenarioKind.PARKED_OBSTACLE,
                 ScenarioKind.HARD_BRAKING_LEADER):
        where = mid[passable[mid]] if kind is ScenarioKind.PARKED_OBSTACLE else mid
        sites[kind] = [_mid_block_site(kind, int(i), points, s, widths.get(lane_ids[i], 3.2))
                       for i in where[::5]]
    return sites


def plan_scenarios(points: FloatArray, lane_ids: tuple[str, ...], geometry: MapGeometry,
                   rate_per_km: float, rng: np.random.Generator,
                   kinds: tuple[ScenarioKind, ...] = ALL_KINDS) -> tuple[ScenarioSite, ...]:
    """Poisson(rate_per_km * route km) sites of random kinds, at least MIN_SITE_GAP_M apart.

    points (N, 2) [m] the dense route, lane_ids (N,) its lanes. Sites sorted by route_s_m.
    """
    if rate_per_km < 0:
        raise ValueError(f"rate_per_km must be >= 0, got {rate_per_km}")
    if len(points) < 2:
        return ()
    s = pl.arc_length(points)
    lo, hi = ROUTE_START_CLEAR_M, s[-1] - ROUTE_END_CLEAR_M
    pool = {k: [c for c in v if lo <= c.route_s_m <= hi]
            for k, v in candidate_sites(points, lane_ids, geometry).items() if k in kinds}
    wanted = int(rng.poisson(rate_per_km * s[-1] / 1000.0))
    chosen: list[ScenarioSite] = []
    for _ in range(4 * wanted):
        if len(chosen) == wanted:
            break
        open_kinds = [k for k in kinds if pool.get(k)]
        if not open_kinds:
            break
        options = pool[open_kinds[int(rng.integers(len(open_kinds)))]]
        site = options.pop(int(rng.integers(len(options))))
        if all(abs(site.route_s_m - c.route_s_m) >= MIN_SITE_GAP_M for c in chosen):
            chosen.append(site)
    return tuple(sorted(chosen, key=lambda c: c.route_s_m))
