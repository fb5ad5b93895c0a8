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

Only lanes of the ego's own edge count, also of a junction's internal edge (the lanes
of a multi-lane road going straight or turning side by side through it): the same
direction, side by side. Oncoming lanes and paths that cross or merge in a junction
stay SUMO's ordinary business.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import libsumo
import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry
from sumo_bridge.calls import place_vehicle
from sumo_bridge.dynamics import VehicleParams, VehicleState

SHADOW_ID = "ego.shadow"
CLEARANCE_M = 0.25  # ours: the side gap below which a driver brakes rather than passes
PARALLEL_TOL_M = 0.3  # ours: lanes count as side by side within this of their offset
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
        segments = tuple((float(a[0]), float(a[1]), float(b[0] - a[0]), float(b[1] - a[1]),
                          float((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2))
                         for a, b in zip(line[:-1], line[1:], strict=True))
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


_TABLES: dict[int, tuple[MapGeometry, float, dict[str, _Lane]]] = {}
_TABLES_KEPT = 8  # geometries whose tables stay cached (a worker's towns)


def cached_lane_table(geometry: MapGeometry, widest_m: float) -> dict[str, _Lane]:
    """:func:`lane_table`, built once per geometry object (the registry hands a process
    the same one for every route in a town)."""
    hit = _TABLES.get(id(geometry))
    if hit is None or hit[0] is not geometry or hit[1] != widest_m:
        if len(_TABLES) >= _TABLES_KEPT:
            del _TABLES[next(iter(_TABLES))]
        hit = _TABLES[id(geometry)] = (geometry, widest_m, lane_table(geometry, widest_m))
    return hit[2]


def _beside(segments: Segments, other: FloatArray, offset_m: float) -> int:
    """+1 (left) or -1 (right) when the polyline ``other`` runs beside a lane (its
    centreline ``segments``) at ``offset_m`` [m] from that centreline, within
    PARALLEL_TOL_M at each of its vertices and segment midpoints; else 0 (lanes of a
    junction's edge may fan out)."""
    points = np.concatenate([other, 0.5 * (other[:-1] + other[1:])])
    offsets = [_project(segments, float(x), float(y))[3] for x, y in points]
    for side in (1, -1):
        if all(abs(side * off - offset_m) <= PARALLEL_TOL_M for off in offsets):
            return side
    return 0


def _project(segments: Segments, x: float, y: float) -> tuple[float, float, float, float]:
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
        self._params = params
        self._type = ego_type
        self._present = False
        self.lane_id = ""  # the lane the shadow is on ("" when it is not in SUMO)

    def target(self, ego: VehicleState, ego_lane: str) -> tuple[_Side, float, float, float] | None:
        """The neighbouring lane the ego reaches into farthest beyond what its drivers
        pass by, with the shadow's centre x, y [m] and heading there [rad]; None if none."""
        lane = self._table.get(ego_lane)
        if lane is None:
            return None
        x, y = ego.position.tolist()
        fx, fy, heading, offset = _project(lane.segments, x, y)
        turn = ego.yaw_rad - heading
        p = self._params
        half_extent = 0.5 * (p.width_m * abs(math.cos(turn)) + p.length_m * abs(math.sin(turn)))
        best: _Side | None = None
        deepest = 0.0
        for side in lane.sides:
            into = side.side * offset + half_extent - lane.half_width_m  # beyond the line
            if into > side.reach_m and into - side.reach_m > deepest:
                best, deepest = side, into - side.reach_m
        if best is None:
            return None
        # the ego's place on the neighbour: the foot point moved across to its centreline
        shift = best.side * best.offset_m
        return best, fx - shift * math.sin(heading), fy + shift * math.cos(heading), heading

    def update(self, ego: VehicleState, ego_lane: str, route_id: str) -> None:
        """Place, move or remove the shadow for the ego's new pose (SUMO takes it at the
        next step); ``route_id`` is the ego's SUMO route."""
        found = self.target(ego, ego_lane)
        if found is None:
            self.remove()
            return
        side, x, y, heading = found
        if not self._present:
            libsumo.vehicle.add(SHADOW_ID, route_id, typeID=self._type, depart="now",
                                departSpeed="0")
            libsumo.vehicle.setSpeedMode(SHADOW_ID, 0)
            self._present = True
        place_vehicle(SHADOW_ID, x, y, heading, self._params.length_m, side.edge_id, side.index)
        self.lane_id = side.lane_id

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
