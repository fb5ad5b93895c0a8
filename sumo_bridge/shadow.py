"""The ego's shadow: SUMO's drivers see the ego in the lane next to it that it reaches into.

SUMO holds the ego on one lane (``moveToXY`` maps it onto the nearest lane of its route),
so drivers in the neighbouring lane of the same road drive on as if it were not there,
even with half the ego standing in their lane: during a lane change, or when a learned
agent drifts. CARLA's traffic manager would brake for it (it checks its path against
the other vehicles' boxes). So when the ego's footprint reaches into a neighbouring lane
of its edge far enough that the widest background vehicle, centred in that lane, would
pass it closer than CLEARANCE_M, a second SUMO vehicle of the ego's type, the shadow,
stands each tick where the ego is, on that lane. SUMO's own car following and lane
changing then keep its drivers off the ego there. Snapshots leave the shadow out (the
ego is already in them), and it leaves SUMO as soon as the ego is back in its lane.

Two kinds of lane count. First the lanes of the ego's own edge, also of a junction's
internal edge (the lanes of a multi-lane road going straight or turning side by side
through it): the same direction, side by side. Second, in a junction, the internal lanes
that come near the ego's internal lane where SUMO's junction logic does not know it: no
foe relation, or a second meeting of two foes (:func:`partner_table`). A net built by
netconvert from its own connection shapes has few (of the built-in towns only Town07, two
pairs of U-turns), but imported maps that keep their own junction shapes have more: in
CARLA's Town10 a left turn from one lane splits into two internal lanes, to lanes 0 and 1
of the road ahead, whose shapes cross (junction 189); in Town03 :1469_3_0 crosses
:1469_1_0, runs beside it and crosses it again (junction 1469). There a driver on the other
lane, seeing neither a leader nor a foe, drove into the ego (Town10 short routes 5 and 8,
Town03 long routes 13 and 21). Oncoming lanes and the crossings SUMO knows stay its
ordinary business.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any, cast

import libsumo
import numpy as np
import numpy.typing as npt

from networks.geometry import Lane, MapGeometry
from networks.polylines import arc_length
from sumo_bridge.calls import place_on_lane, place_vehicle
from sumo_bridge.dynamics import VehicleParams, VehicleState
from sumo_bridge.scenarios import junction_of

SHADOW_ID = "ego.shadow"
CLEARANCE_M = 0.25  # ours: the side gap below which a driver brakes rather than passes
PARALLEL_TOL_M = 0.3  # ours: lanes count as side by side within this of their offset
# ours: internal lanes of one junction are partners (see partner_table) where their
# centrelines come this near away from their ends; cars on both would touch. Of the built-in
# towns only Town07 has such pairs (two of U-turns that cross); of CARLA's, Town03 and Town10.
PARTNER_GAP_M = 1.5
PARTNER_END_M = 2.0  # ours: ... away from their ends by this: where two lanes begin or end
# together (a lane that splits into a turn and a straight on, two that merge) SUMO's logic
# knows they share the lane
PARTNER_STEP_M = 0.5  # ours: centreline sampling for the partner search
FloatArray = npt.NDArray[np.float64]
Segments = tuple[tuple[float, float, float, float, float], ...]  # x0, y0, dx, dy, length^2


@dataclass(frozen=True, slots=True)
class _Side:
    """A neighbouring lane: its id, edge and index, and which side of the lane it lies on
    (+1 left, -1 right of the driving direction); reach_m: how far [m] the ego's
    footprint may cross into it before a vehicle there would pass closer than
    CLEARANCE_M; offset_m: centre-to-centre distance of the two lanes."""

    lane_id: str
    edge_id: str
    index: int
    side: int
    reach_m: float
    offset_m: float


@dataclass(frozen=True, slots=True)
class _Lane:
    """A lane's centreline as segments (x0, y0, dx, dy, length^2), its half width
    and its neighbours on the same edge."""

    segments: Segments
    half_width_m: float
    sides: tuple[_Side, ...]


def lane_table(geometry: MapGeometry, widest_m: float) -> dict[str, _Lane]:
    """The lanes of ``geometry`` that have a neighbour on their edge running beside them,
    by lane id; ``widest_m`` is the width of the widest background vehicle [m]."""
    by_slot = {(ln.edge_id, ln.index): ln for ln in geometry.lanes}
    table = {}
    for (edge, index), lane in by_slot.items():
        line = lane.centreline
        if len(line) < 2:
            continue
        segments = line_segments(line)
        half = 0.5 * lane.width_m
        sides = []
        for other in (index - 1, index + 1):
            nb = by_slot.get((edge, other))
            if nb is None:
                continue
            offset = half + 0.5 * nb.width_m
            side = _beside(segments, nb.centreline, offset)
            if side:
                sides.append(_Side(nb.id, edge, other, side,
                                   max(0.0, 0.5 * (nb.width_m - widest_m) - CLEARANCE_M),
                                   offset))
        if sides:
            table[lane.id] = _Lane(segments, half, tuple(sides))
    return table


@dataclass(frozen=True, slots=True)
class _Partner:
    """An internal lane of the same junction as the ego's that comes near it where SUMO's
    junction logic does not know (see :func:`partner_table`): its id, edge and index, and
    its centreline's segments."""

    lane_id: str
    edge_id: str
    index: int
    segments: Segments


def partner_table(geometry: MapGeometry, foes: Callable[[str], Collection[str]]
                  ) -> dict[str, tuple[_Partner, ...]]:
    """Per internal lane of ``geometry``, the internal lanes of its junction whose
    centrelines cross or come within PARTNER_GAP_M of it, more than PARTNER_END_M from
    either's ends, where SUMO's junction logic does not know it: the two are no foes
    (``foes(lane_id)``: the internal lanes SUMO says it conflicts with; libsumo's
    ``lane.getInternalFoes``), or they meet twice and SUMO keeps one conflict point per
    pair (CARLA's Town03 junction 1469: :1469_3_0 crosses :1469_1_0, runs beside it 2.1-2.5
    m apart and crosses it again; a driver on it hit the ego standing past the first
    crossing). Lanes of the same edge (the sides of :func:`lane_table`) and lanes one
    leads into the other are left out: SUMO's car following sees a vehicle there."""
    by_junction: dict[str, list[Lane]] = {}
    for lane in geometry.lanes:
        if lane.internal and len(lane.centreline) >= 2:
            by_junction.setdefault(junction_of(lane.edge_id), []).append(lane)
    table: dict[str, list[_Partner]] = {}
    foe_sets: dict[str, frozenset[str]] = {}

    def foe(x: str, y: str) -> bool:
        if x not in foe_sets:
            foe_sets[x] = frozenset(foes(x))
        return y in foe_sets[x]

    for lanes in by_junction.values():
        points = [_inner(ln.centreline) for ln in lanes]
        lanes = [ln for ln, p in zip(lanes, points, strict=True) if len(p)]
        points = [p for p in points if len(p)]
        if len(lanes) < 2:
            continue
        # the pairs worth measuring, all at once: boxes within the gap, other edges, and
        # neither begins where the other ends (SUMO splits a turn into two such lanes)
        low = np.array([p.min(axis=0) for p in points])
        high = np.array([p.max(axis=0) for p in points])
        near = np.all((low[:, None] - PARTNER_GAP_M <= high[None])
                      & (low[None] - PARTNER_GAP_M <= high[:, None]), axis=2)
        edges = np.array([ln.edge_id for ln in lanes])
        near &= edges[:, None] != edges[None]
        first = np.array([ln.centreline[0] for ln in lanes])
        last = np.array([ln.centreline[-1] for ln in lanes])
        chained = np.hypot(*(last[:, None] - first[None]).T).T < 0.1
        near &= ~(chained | chained.T)
        for a_i, b_i in zip(*np.nonzero(near), strict=True):
            a, b = lanes[a_i], lanes[b_i]
            close = np.hypot(*(points[a_i][:, None, :] - points[b_i][None, :, :]).T
                             ).T.min(axis=1) < PARTNER_GAP_M  # along a
            if not close.any():
                continue
            meetings = int(close[0]) + int(np.count_nonzero(close[1:] & ~close[:-1]))
            if meetings < 2 and (foe(a.id, b.id) or foe(b.id, a.id)):
                continue  # one crossing, and SUMO knows it
            table.setdefault(a.id, []).append(
                _Partner(b.id, b.edge_id, b.index, line_segments(b.centreline)))
    return {lane_id: tuple(partners) for lane_id, partners in table.items()}


def _inner(line: FloatArray) -> FloatArray:
    """Points (K, 2) of a centreline every PARTNER_STEP_M, more than PARTNER_END_M from its
    ends (none on a lane shorter than twice that)."""
    cum = arc_length(line)
    s = np.arange(PARTNER_END_M, cum[-1] - PARTNER_END_M, PARTNER_STEP_M)
    return np.stack([np.interp(s, cum, line[:, 0]), np.interp(s, cum, line[:, 1])], axis=1)


def line_segments(line: FloatArray) -> Segments:
    """A polyline (N, 2) as the segments :func:`project_point` takes."""
    return tuple((float(a[0]), float(a[1]), float(b[0] - a[0]), float(b[1] - a[1]),
                  float((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2))
                 for a, b in zip(line[:-1], line[1:], strict=True))


_TABLES: dict[tuple[str, int], tuple[MapGeometry, Any]] = {}
_TABLES_KEPT = 16  # tables that stay cached (a worker's towns, both kinds)


def _per_geometry(kind: str, geometry: MapGeometry, build: Callable[[], Any]) -> Any:
    """``build()``, once per geometry object and ``kind`` (the registry hands a process the
    same geometry for every route in a town)."""
    key = (kind, id(geometry))
    hit = _TABLES.get(key)
    if hit is None or hit[0] is not geometry:
        if len(_TABLES) >= _TABLES_KEPT:
            del _TABLES[next(iter(_TABLES))]
        hit = _TABLES[key] = (geometry, build())
    return hit[1]


def cached_lane_table(geometry: MapGeometry, widest_m: float) -> dict[str, _Lane]:
    """:func:`lane_table`, built once per geometry object and width."""
    return cast(dict[str, _Lane], _per_geometry(
        f"lanes {widest_m}", geometry, lambda: lane_table(geometry, widest_m)))


def cached_partner_table(geometry: MapGeometry) -> dict[str, tuple[_Partner, ...]]:
    """:func:`partner_table` of the running simulation's net, once per geometry object."""
    return cast(dict[str, tuple[_Partner, ...]], _per_geometry(
        "partners", geometry,
        lambda: partner_table(geometry, lambda lane_id: libsumo.lane.getInternalFoes(lane_id))))


def _beside(segments: Segments, other: FloatArray, offset_m: float) -> int:
    """+1 (left) or -1 (right) when the polyline ``other`` runs beside a lane (its
    centreline ``segments``) at ``offset_m`` [m] from that centreline, within
    PARALLEL_TOL_M at each of its vertices and segment midpoints; else 0 (lanes of a
    junction's edge may fan out)."""
    points = np.concatenate([other, 0.5 * (other[:-1] + other[1:])])
    offsets = [project_point(segments, float(x), float(y))[3] for x, y in points]
    for side in (1, -1):
        if all(abs(side * off - offset_m) <= PARALLEL_TOL_M for off in offsets):
            return side
    return 0


def project_point(segments: Segments, x: float, y: float) -> tuple[float, float, float, float]:
    """The point of a centreline (its ``segments``) nearest to (x, y): its x, y, the
    heading there [rad] and the signed distance of (x, y) from it [m] (left positive).
    Plain floats: one point against a lane's few segments, each tick."""
    best_d2, best = math.inf, segments[0]
    best_fx = best_fy = 0.0
    for segment in segments:
        x0, y0, dx, dy, len2 = segment
        t = ((x - x0) * dx + (y - y0) * dy) / len2 if len2 > 0.0 else 0.0
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        fx, fy = x0 + t * dx, y0 + t * dy
        d2 = (x - fx) ** 2 + (y - fy) ** 2
        if d2 < best_d2:
            best_d2, best, best_fx, best_fy = d2, segment, fx, fy
    x0, y0, dx, dy, _ = best
    cross = dx * (y - y0) - dy * (x - x0)
    return best_fx, best_fy, math.atan2(dy, dx), math.copysign(math.sqrt(best_d2), cross)


class Shadow:
    """Keeps the shadow vehicle in SUMO while the ego reaches into a neighbouring lane.

    Call :meth:`update` with each new ego pose before SUMO steps, with the lane SUMO had
    the ego on after the last step."""

    def __init__(self, geometry: MapGeometry, params: VehicleParams, widest_m: float,
                 ego_type: str) -> None:
        self._table = cached_lane_table(geometry, widest_m)
        self._partners = cached_partner_table(geometry)
        self._widest_m = widest_m
        self._params = params
        self._type = ego_type
        self._present = False
        self.lane_id = ""  # the lane the shadow is on ("" when it is not in SUMO)

    def target(self, ego: VehicleState, ego_lane: str
               ) -> tuple[str, str, int, float, float, float, bool] | None:
        """The lane the ego reaches into farthest beyond what its drivers pass by (a side
        lane or a partner, see the module): its lane id, edge id and index, the shadow's
        centre x, y [m] and heading there [rad], and whether it is a partner; None if
        none. Both kinds are measured alike: how much nearer the ego's footprint comes to
        the lane's centreline than half the widest background vehicle plus CLEARANCE_M."""
        lane = self._table.get(ego_lane)
        partners = self._partners.get(ego_lane, ())
        if lane is None and not partners:
            return None
        x, y = ego.position.tolist()
        p = self._params
        best: tuple[str, str, int, float, float, float, bool] | None = None
        deepest = 0.0
        if lane is not None:
            fx, fy, heading, offset = project_point(lane.segments, x, y)
            extent = _half_extent(p, ego.yaw_rad - heading)
            for side in lane.sides:
                into = side.side * offset + extent - lane.half_width_m  # beyond the line
                if into > side.reach_m and into - side.reach_m > deepest:
                    deepest = into - side.reach_m
                    # the ego's place there: the foot point moved across to its centreline
                    shift = side.side * side.offset_m
                    best = (side.lane_id, side.edge_id, side.index,
                            fx - shift * math.sin(heading), fy + shift * math.cos(heading),
                            heading, False)
        for partner in partners:
            fx, fy, heading, offset = project_point(partner.segments, x, y)
            depth = _half_extent(p, ego.yaw_rad - heading) + 0.5 * self._widest_m \
                + CLEARANCE_M - abs(offset)
            if depth > deepest:
                deepest = depth
                best = (partner.lane_id, partner.edge_id, partner.index, fx, fy, heading, True)
        return best

    def update(self, ego: VehicleState, ego_lane: str, route_id: str) -> None:
        """Place, move or remove the shadow for the ego's new pose (SUMO takes it at the
        next step); ``route_id`` is the ego's SUMO route."""
        found = self.target(ego, ego_lane)
        if found is None:
            self.remove()
            return
        lane_id, edge_id, index, x, y, heading, partner = found
        if not self._present:
            libsumo.vehicle.add(SHADOW_ID, route_id, typeID=self._type, depart="now",
                                departSpeed="0")
            libsumo.vehicle.setSpeedMode(SHADOW_ID, 0)
            self._present = True
        if partner:  # a lane of another route through the junction: SUMO must take it there
            place_on_lane(SHADOW_ID, x, y, heading, self._params.length_m, lane_id)
        else:
            place_vehicle(SHADOW_ID, x, y, heading, self._params.length_m, edge_id, index)
        self.lane_id = lane_id

    def remove(self) -> None:
        """Take the shadow out of SUMO (if it is there)."""
        if self._present:
            libsumo.vehicle.remove(SHADOW_ID)
            self._present = False
            self.lane_id = ""

    def arrived(self) -> None:
        """SUMO let the shadow arrive at its route's end: it is gone."""
        self._present = False
        self.lane_id = ""


def _half_extent(params: VehicleParams, turn_rad: float) -> float:
    """Half the ego footprint's extent [m] across a lane it is turned ``turn_rad`` to."""
    return 0.5 * (params.width_m * abs(math.cos(turn_rad))
                  + params.length_m * abs(math.sin(turn_rad)))
