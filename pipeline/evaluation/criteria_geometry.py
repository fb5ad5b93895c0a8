"""Vectorised geometry the infraction criteria share: oriented-box overlap, polygon tests,
a grid index of lane centreline segments and stop-line crossing.

Pure numpy over the world frame of :mod:`networks.frames` (metres, yaw radians CCW from
east). Built once per route from a :class:`networks.geometry.MapGeometry`; queried every tick.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from networks.geometry import Lane
from networks.polylines import cut_polyline, polyline_length

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

GRID_CELL_M = 25.0  # lane index cell size; a few lanes per cell in a town
NEAR_LINES_M = 40.0  # stop lines and static objects considered around the ego ...
NEAR_REFRESH_M = 10.0  # ... refreshed after this much movement (steps are < 2 m at 20 Hz)
_EPS = 1e-9


def box_corners(centre: FloatArray, yaw_rad: FloatArray, length_m: FloatArray,
                width_m: FloatArray) -> FloatArray:
    """Corners (N, 4, 2) [m] of N oriented boxes, in order front-left, rear-left, rear-right,
    front-right, so consecutive corners share an edge. Inputs (N, 2) and (N,)."""
    centre = np.atleast_2d(np.asarray(centre, dtype=np.float64))
    half_l = 0.5 * np.atleast_1d(np.asarray(length_m, dtype=np.float64))
    half_w = 0.5 * np.atleast_1d(np.asarray(width_m, dtype=np.float64))
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    local_x = np.stack([half_l, -half_l, -half_l, half_l], axis=-1)  # (N, 4)
    local_y = np.stack([half_w, half_w, -half_w, -half_w], axis=-1)
    cx = np.atleast_1d(c)[:, None]
    sx = np.atleast_1d(s)[:, None]
    x = centre[:, 0:1] + local_x * cx - local_y * sx
    y = centre[:, 1:2] + local_x * sx + local_y * cx
    return np.stack([x, y], axis=-1)


def boxes_overlap(box: FloatArray, others: FloatArray) -> BoolArray:
    """Separating-axis test of one box (4, 2) against N boxes (N, 4, 2) -> (N,) bool.

    Touching boxes (zero-width overlap) count as overlapping."""
    if len(others) == 0:
        return np.zeros(0, dtype=bool)
    own_axes = np.stack([box[1] - box[0], box[3] - box[0]])  # (2, 2)
    other_axes = np.stack([others[:, 1] - others[:, 0], others[:, 3] - others[:, 0]], axis=1)
    axes = np.concatenate([np.broadcast_to(own_axes, other_axes.shape), other_axes], axis=1)
    proj_own = np.einsum("nak,jk->naj", axes, box)  # (N, 4 axes, 4 corners)
    proj_other = np.einsum("nak,njk->naj", axes, others)
    separated = (proj_own.max(-1) < proj_other.min(-1)) | (proj_other.max(-1) < proj_own.min(-1))
    return ~separated.any(axis=1)


def points_in_polygon(points: FloatArray, polygon: FloatArray) -> BoolArray:
    """Even-odd ray casting of points (P, 2) against a polygon (K, 2) -> (P,) bool."""
    x, y = points[:, 0:1], points[:, 1:2]
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    straddles = (a[:, 1] > y) != (b[:, 1] > y)  # (P, K)
    dy = np.where(b[:, 1] == a[:, 1], _EPS, b[:, 1] - a[:, 1])
    x_cross = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy
    return np.count_nonzero(straddles & (x < x_cross), axis=1) % 2 == 1


def _segments_cross(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray) -> BoolArray:
    """Proper or touching intersection of broadcastable segment arrays (..., 2) -> (...) bool."""
    def orient(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (
            b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return (d1 * d2 <= 0) & (d3 * d4 <= 0)


def box_polygon_overlap(box: FloatArray, polygon: FloatArray) -> bool:
    """True when a box (4, 2) and a simple polygon (K, 2), convex or not, share area or touch."""
    if points_in_polygon(box, polygon).any() or points_in_polygon(polygon, box).any():
        return True
    b1, b2 = box[:, None, :], np.roll(box, -1, axis=0)[:, None, :]
    p1, p2 = polygon[None, :, :], np.roll(polygon, -1, axis=0)[None, :, :]
    return bool(_segments_cross(b1, b2, p1, p2).any())


def polygon_bounds(polygons: tuple[FloatArray, ...]) -> FloatArray:
    """Axis-aligned bounds (N, 4) xmin, ymin, xmax, ymax of N polygons."""
    if not polygons:
        return np.zeros((0, 4))
    return np.array([[p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()]
                     for p in polygons])


_Cell = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, BoolArray]


@dataclass(frozen=True, slots=True)
class LaneHit:
    """Where the ego stands relative to the driving lanes.

    excess_m: min over lanes of (distance to centreline - width / 2) [m] (inf if none near);
    on_lane_yaw (K,) [rad] centreline direction of the K lane segments whose half-width
    contains the point; on_internal (K,) whether each is a junction-internal lane."""

    excess_m: float
    on_lane_yaw: FloatArray
    on_internal: BoolArray


class LaneIndex:
    """Uniform-grid index over the centreline segments of all driving lanes (M segments).

    ``query`` costs one vectorised distance over the segments of one grid cell."""

    def __init__(self, lanes: tuple[Lane, ...], reach_m: float) -> None:
        """reach_m: the largest (distance - half width) a query must resolve exactly; beyond
        it the answer is 'farther than reach_m'."""
        starts, ends, widths, internal = [], [], [], []
        for lane in lanes:
            line = np.asarray(lane.centreline, dtype=np.float64)
            if len(line) < 2:
                continue
            starts.append(line[:-1])
            ends.append(line[1:])
            widths.append(np.full(len(line) - 1, lane.width_m))
            internal.append(np.full(len(line) - 1, lane.internal))
        self._a = np.concatenate(starts) if starts else np.zeros((0, 2))
        self._b = np.concatenate(ends) if ends else np.zeros((0, 2))
        self._half_w = 0.5 * np.concatenate(widths) if widths else np.zeros(0)
        self._internal = np.concatenate(internal) if internal else np.zeros(0, bool)
        d = self._b - self._a
        self._yaw = np.arctan2(d[:, 1], d[:, 0])
        self._len2 = np.maximum((d * d).sum(axis=1), _EPS)
        self._cells = self._build_cells(reach_m)
        self._gathered: dict[tuple[int, int], _Cell] = {}

    def _build_cells(self, reach_m: float) -> dict[tuple[int, int], IntArray]:
        pad = reach_m + (self._half_w.max() if len(self._half_w) else 0.0)
        lo = np.floor((np.minimum(self._a, self._b) - pad) / GRID_CELL_M).astype(np.int64)
        hi = np.floor((np.maximum(self._a, self._b) + pad) / GRID_CELL_M).astype(np.int64)
        cells: dict[tuple[int, int], list[int]] = defaultdict(list)
        for seg, (x0, y0, x1, y1) in enumerate(np.concatenate([lo, hi], axis=1).tolist()):
            for cx in range(x0, x1 + 1):
                for cy in range(y0, y1 + 1):
                    cells[(cx, cy)].append(seg)
        return {key: np.asarray(val, dtype=np.int64) for key, val in cells.items()}

    def _cell(self, key: tuple[int, int]) -> _Cell | None:
        """The segment arrays of one grid cell, gathered once and kept: start (K, 2),
        direction b - a (K, 2), 1 / squared length (K,), half width (K,), yaw (K,),
        internal (K,)."""
        cached = self._gathered.get(key)
        if cached is None:
            segs = self._cells.get(key)
            if segs is None:
                return None
            a = self._a[segs]
            cached = (a, self._b[segs] - a, 1.0 / self._len2[segs], self._half_w[segs],
                      self._yaw[segs], self._internal[segs])
            self._gathered[key] = cached
        return cached

    def query(self, point: FloatArray) -> LaneHit:
        """Lane relation of one world point (2,) [m]."""
        cell = self._cell((math.floor(point[0] / GRID_CELL_M),
                           math.floor(point[1] / GRID_CELL_M)))
        if cell is None:
            return LaneHit(math.inf, np.zeros(0), np.zeros(0, bool))
        a, ab, inv_len2, half_w, yaw, internal = cell
        rel = point - a
        t = np.clip((rel[:, 0] * ab[:, 0] + rel[:, 1] * ab[:, 1]) * inv_len2, 0.0, 1.0)
        dx, dy = rel[:, 0] - t * ab[:, 0], rel[:, 1] - t * ab[:, 1]
        excess = np.sqrt(dx * dx + dy * dy) - half_w
        on = excess <= 0.0
        return LaneHit(float(excess.min()), yaw[on], internal[on])


class StopLines:
    """S stop lines across lane ends, each with the direction traffic crosses it.

    ends (S, 2, 2) [m] line endpoints; direction (S, 2) unit vector of travel across it."""

    def __init__(self, ends: FloatArray, direction: FloatArray) -> None:
        self._mid = ends.mean(axis=1) if len(ends) else np.zeros((0, 2))
        along = (ends[:, 1] - ends[:, 0]) if len(ends) else np.zeros((0, 2))
        self._half_len = 0.5 * np.hypot(along[:, 0], along[:, 1])
        self._along = along / np.maximum(2.0 * self._half_len, _EPS)[:, None]
        self._dir = direction
        self._near = np.arange(len(self._mid))
        self._near_at: FloatArray | None = None

    def __len__(self) -> int:
        return len(self._mid)

    def _nearby(self, point: FloatArray) -> IntArray:
        """Lines within NEAR_LINES_M of point, recomputed once the point has moved more
        than NEAR_REFRESH_M (so a step shorter than their difference cannot miss one)."""
        if self._near_at is None or float(np.hypot(*(point - self._near_at))) > NEAR_REFRESH_M:
            d = self._mid - point
            reach = NEAR_LINES_M + self._half_len
            self._near = np.flatnonzero(d[:, 0] ** 2 + d[:, 1] ** 2 <= reach ** 2)
            self._near_at = point.copy()
        return self._near

    def crossed(self, start: FloatArray, end: FloatArray) -> IntArray:
        """Indices of the lines the point moving from start (2,) to end (2,) crossed forwards
        (from the approach side to the far side, within the line's extent)."""
        near = self._nearby(end)
        if len(near) == 0:
            return near
        mid, direction = self._mid[near], self._dir[near]
        side0 = ((start - mid) * direction).sum(axis=1)
        side1 = ((end - mid) * direction).sum(axis=1)
        forward = (side0 < 0.0) & (side1 >= 0.0)
        if not forward.any():
            return near[:0]
        t = np.where(forward, -side0 / np.maximum(side1 - side0, _EPS), 0.0)
        hit = start + t[:, None] * (end - start)
        lateral = np.abs(((hit - mid) * self._along[near]).sum(axis=1))
        return near[forward & (lateral <= self._half_len[near])]


class NearbyBounds:
    """Axis-aligned bounds (N, 4) xmin, ymin, xmax, ymax, queried by box overlap around a
    moving ego: only the subset within NEAR_LINES_M of the last refresh point is tested,
    refreshed after NEAR_REFRESH_M of movement (a footprint stays well inside that)."""

    def __init__(self, bounds: FloatArray) -> None:
        self._bounds = bounds.reshape(-1, 4)
        self._near = np.arange(len(self._bounds))
        self._near_at: FloatArray | None = None

    def overlapping(self, lo: FloatArray, hi: FloatArray) -> IntArray:
        """Indices of the bounds that overlap the box [lo, hi] (2,) [m]."""
        if len(self._bounds) == 0:
            return self._near
        centre = 0.5 * (lo + hi)
        if self._near_at is None or float(np.hypot(*(centre - self._near_at))) > NEAR_REFRESH_M:
            b = self._bounds
            r = NEAR_LINES_M
            self._near = np.flatnonzero((b[:, 0] <= centre[0] + r) & (b[:, 2] >= centre[0] - r)
                                        & (b[:, 1] <= centre[1] + r)
                                        & (b[:, 3] >= centre[1] - r))
            self._near_at = centre.copy()
        b = self._bounds[self._near]
        return self._near[(b[:, 0] <= hi[0]) & (b[:, 2] >= lo[0])
                          & (b[:, 1] <= hi[1]) & (b[:, 3] >= lo[1])]


def lane_end_direction(lane: Lane) -> FloatArray:
    """Unit direction (2,) of a lane's last centreline segment (travel direction at its end)."""
    line = np.asarray(lane.centreline, dtype=np.float64)
    d = line[-1] - line[-2]
    return d / max(float(np.hypot(d[0], d[1])), _EPS)


def point_in_polygon(point: FloatArray, polygon: FloatArray) -> bool:
    """Whether point (2,) lies inside polygon (K, 2) (even-odd rule; a point on an edge may
    fall either way)."""
    x, y = float(point[0]), float(point[1])
    xs, ys = polygon[:, 0], polygon[:, 1]
    xn, yn = np.roll(xs, -1), np.roll(ys, -1)
    spans = (ys > y) != (yn > y)
    at = xs + (y - ys) * (xn - xs) / np.where(yn != ys, yn - ys, 1.0)
    return bool(np.count_nonzero(spans & (x < at)) % 2)


class LaneChain:
    """Which lanes lead into which: a lane leads into another when its centreline ends
    within ``join_m`` of where the other's begins."""

    def __init__(self, lanes: Sequence[Lane], join_m: float) -> None:
        self._lanes = [lane for lane in lanes if len(lane.centreline) >= 2]
        self._ends = np.array([lane.centreline[-1] for lane in self._lanes],
                              np.float64).reshape(-1, 2)
        self._join_m = join_m

    def into(self, lane: Lane) -> list[Lane]:
        """The lanes leading into ``lane``."""
        d = self._ends - np.asarray(lane.centreline[0], np.float64)
        near = np.flatnonzero(d[:, 0] ** 2 + d[:, 1] ** 2 <= self._join_m ** 2)
        return [self._lanes[i] for i in near if self._lanes[i].id != lane.id]

    def pieces_back(self, lane: Lane, reach_m: float,
                    depth: int = 8) -> list[tuple[Lane, FloatArray]]:
        """Centreline pieces (M, 2), with their lanes, covering the last ``reach_m`` [m]
        before the end of ``lane``: its own, and where it is shorter, those of the lanes
        leading into it (``depth`` lanes back at most)."""
        line = np.asarray(lane.centreline, np.float64)
        length = polyline_length(line)
        pieces = [(lane, cut_polyline(line, length - reach_m, length))]
        if reach_m - length > 0.1 and depth > 0:
            for other in self.into(lane):
                pieces += self.pieces_back(other, reach_m - length, depth - 1)
        return pieces
