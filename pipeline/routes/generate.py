"""Route authoring, the paper's method (Sec. 4.2; TransFuser ``tools/``).

Around every signalised junction (one per traffic-light group) the corners of a square
(x +- d, y) and (x, y +- d), d = 50 m, are snapped to the nearest drivable lanes; routes
between them are planned and classified:

* tiny:  one junction manoeuvre, shorter than 100 m; also cut from longer routes at each
  manoeuvre, starting TINY_BEFORE_M before the junction and ending TINY_AFTER_M after it;
* short: two or more junctions, 300-500 m (corners of two different junctions);
* long:  more than 1000 m (a chain of corner-to-corner hops across several junctions).

Duplicates are removed (TransFuser's files keep them). Deterministic for a seed.
"""

from __future__ import annotations

import enum
import os
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from networks.errors import RouteError
from networks.routing.plan import DenseRoute, RoadOption, RouteSpec
from networks.routing.planner import plan_route
from networks.routing.road_graph import LanePosition, RoadGraph, road_graph

FloatArray = npt.NDArray[np.float64]

SQUARE_HALF_M = 50.0  # d: paper Sec. 4.2 (100 m x 100 m square); TransFuser 50 m, Town01/02 100
CORNER_SNAP_M = 30.0  # a corner farther than this from any lane gives no start/end point
TINY_MAX_M = 100.0  # REFERENCE.md Routes / paper Sec. 4.2
SHORT_RANGE_M = (300.0, 500.0)
LONG_MIN_M = 1000.0
LONG_MAX_HOPS = 12
TINY_BEFORE_M = 18.0  # tiny routes start ~18 m before the manoeuvre (TransFuser tools)
TINY_AFTER_M = 12.0  # and end this far after the junction exit
ATTEMPTS_PER_ROUTE = 40  # sampling budget per requested route
# ours: this many candidates in a row that are all repeats or of another kind mean the
# town has no more distinct routes of the kind (a count above what it holds then ends in
# seconds instead of spending the whole budget)
STALE_CANDIDATES = 2000
MANEUVERS = (RoadOption.LEFT, RoadOption.RIGHT, RoadOption.STRAIGHT)


class RouteKind(enum.StrEnum):
    TINY = "tiny"
    SHORT = "short"
    LONG = "long"


@dataclass(frozen=True, slots=True)
class Anchor:
    """A snapped square corner: lane position, heading (rad) and the junction it belongs to."""

    position: LanePosition
    yaw_rad: float
    junction: int


def maneuver_spans(route: DenseRoute) -> list[tuple[int, int, RoadOption]]:
    """[start, end) point index ranges of each junction manoeuvre (LEFT/RIGHT/STRAIGHT)."""
    cmds = route.commands
    change = np.flatnonzero(np.diff(cmds) != 0) + 1
    starts, ends = np.r_[0, change], np.r_[change, len(cmds)]
    return [(int(a), int(b), RoadOption(int(cmds[a]))) for a, b in zip(starts, ends, strict=True)
            if cmds[a] in MANEUVERS]


def classify(route: DenseRoute) -> RouteKind | None:
    """The kind a planned route qualifies as, or None."""
    n, length = len(maneuver_spans(route)), route.length_m
    if n == 1 and length < TINY_MAX_M:
        return RouteKind.TINY
    if n >= 2 and SHORT_RANGE_M[0] <= length <= SHORT_RANGE_M[1]:
        return RouteKind.SHORT
    if length > LONG_MIN_M:
        return RouteKind.LONG
    return None


def corner_anchors(graph: RoadGraph) -> list[Anchor]:
    """Snapped corners of the square around every traffic-light group."""
    anchors = []
    offsets = np.array([[SQUARE_HALF_M, 0.0], [-SQUARE_HALF_M, 0.0],
                        [0.0, SQUARE_HALF_M], [0.0, -SQUARE_HALF_M]])
    for j, (_, centre) in enumerate(graph.signal_junctions()):
        for off in offsets:
            pos = graph.snap(centre + off, None, CORNER_SNAP_M)
            if pos is not None:
                anchors.append(Anchor(pos, graph.heading_at(pos.lane_id, pos.s_m), j))
    return anchors


def generate_routes(town: str, kind: str, count: int, seed: int,
                    net: str | os.PathLike[str] | None = None) -> list[RouteSpec]:
    """Up to ``count`` distinct routes of ``kind`` in ``town`` (net resolved through the
    town registry unless given). Same arguments, same routes."""
    kind = RouteKind(kind)
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    if net is None:
        from networks.registry import town_net_path

        net = town_net_path(town)
    graph = road_graph(net)
    anchors = corner_anchors(graph)
    if not anchors:
        raise RouteError(f"{town}: no traffic-light junction with a lane near its square")
    rng = np.random.default_rng([seed, zlib.crc32(town.encode())])
    out: list[RouteSpec] = []
    seen: set[tuple] = set()
    stale = 0
    for route in _candidates(graph, town, kind, anchors, rng, count * ATTEMPTS_PER_ROUTE):
        key = _dedupe_key(route)
        if key in seen or classify(route) is not kind:
            stale += 1
            if stale >= STALE_CANDIDATES:
                break
            continue
        seen.add(key)
        stale = 0
        spec = route.spec
        out.append(RouteSpec(f"{kind.value}_{town}_{len(out):04d}", town, spec.keypoints,
                             spec.keypoint_yaw))
        if len(out) >= count:
            break
    return out


def _dedupe_key(route: DenseRoute) -> tuple:
    ends = np.round(route.points[[0, -1]]).astype(int).ravel().tolist()
    return (route.edges, *ends)


def _candidates(graph: RoadGraph, town: str, kind: RouteKind, anchors: list[Anchor],
                rng: np.random.Generator, budget: int) -> Iterator[DenseRoute]:
    for _ in range(budget):
        if kind is RouteKind.LONG:
            route = _long_route(graph, town, anchors, rng)
            if route is not None:
                yield route
            continue
        a, b = rng.choice(len(anchors), size=2, replace=False)
        if kind is RouteKind.SHORT and anchors[a].junction == anchors[b].junction:
            continue
        route = _try_plan(graph, town, [anchors[a], anchors[b]])
        if route is None:
            continue
        if kind is RouteKind.TINY:
            yield from _tiny_cuts(graph, town, route, rng)
        else:
            yield route


def _try_plan(graph: RoadGraph, town: str, anchors: list[Anchor]) -> DenseRoute | None:
    spec = RouteSpec("candidate", town,
                     np.array([a.position.xy for a in anchors], dtype=np.float64),
                     np.array([a.yaw_rad for a in anchors], dtype=np.float64))
    try:
        return plan_route(spec, graph)
    except RouteError:
        return None


def _long_route(graph: RoadGraph, town: str, anchors: list[Anchor],
                rng: np.random.Generator) -> DenseRoute | None:
    chain = [anchors[int(rng.integers(len(anchors)))]]
    route = None
    for _ in range(LONG_MAX_HOPS):
        nxt = anchors[int(rng.integers(len(anchors)))]
        if nxt.junction == chain[-1].junction:
            continue
        trial = _try_plan(graph, town, [*chain, nxt])
        if trial is None:
            continue
        chain, route = [*chain, nxt], trial
        if route.length_m > LONG_MIN_M:
            return route
    return None


def _tiny_cuts(graph: RoadGraph, town: str, route: DenseRoute,
               rng: np.random.Generator) -> Iterator[DenseRoute]:
    """The route itself if tiny, else one cut per manoeuvre (random order)."""
    if classify(route) is RouteKind.TINY:
        yield route
        return
    spans = maneuver_spans(route)
    for i in rng.permutation(len(spans)):
        lo, hi, _ = spans[int(i)]
        junction = [k for k in range(lo, hi) if route.lane_ids[k].startswith(":")]
        if not junction:
            continue
        a = int(np.searchsorted(route.s_m, route.s_m[junction[0]] - TINY_BEFORE_M))
        b = int(np.searchsorted(route.s_m, route.s_m[junction[-1]] + TINY_AFTER_M))
        b = min(b, len(route.points) - 1)
        if route.lane_ids[a].startswith(":") or route.lane_ids[b].startswith(":"):
            continue
        spec = RouteSpec("candidate", town, route.points[[a, b]], route.yaw_rad[[a, b]])
        try:
            yield plan_route(spec, graph)
        except RouteError:
            continue
