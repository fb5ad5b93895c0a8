"""Small vectorised polyline helpers: map geometry from SUMO lane shapes, route cursors
and scenario paths.

All inputs and outputs are world-frame points ``(N, 2)`` [m], yaw in rad counter-clockwise
from east. "Left" means to the left of the direction of travel along the polyline
(counter-clockwise normal).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def parse_shape(text: str) -> FloatArray:
    """SUMO ``shape`` attribute ("x,y x,y ..." , optional z ignored) -> ``(N, 2)`` [m]."""
    if not text.strip():
        return np.zeros((0, 2), dtype=np.float64)
    pts = [p.split(",") for p in text.split()]
    return np.array([[float(p[0]), float(p[1])] for p in pts], dtype=np.float64)


def vertex_normals(pts: FloatArray) -> FloatArray:
    """Unit left normals at each vertex ``(N, 2)``: averaged over the adjacent segments."""
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1, keepdims=True)
    seg_dir = seg / np.maximum(seg_len, 1e-9)
    seg_n = np.stack([-seg_dir[:, 1], seg_dir[:, 0]], axis=1)
    normals = np.empty_like(pts)
    normals[0] = seg_n[0]
    normals[-1] = seg_n[-1]
    if len(pts) > 2:
        mid = seg_n[:-1] + seg_n[1:]
        normals[1:-1] = mid / np.maximum(np.linalg.norm(mid, axis=1, keepdims=True), 1e-9)
    return normals


def offset_polyline(pts: FloatArray, dist_m: float) -> FloatArray:
    """Parallel polyline ``(N, 2)`` at ``dist_m`` to the left (negative: right)."""
    if len(pts) < 2:
        return pts.copy()
    return pts + vertex_normals(pts) * dist_m


def band_polygon(pts: FloatArray, width_m: float) -> FloatArray:
    """Outline ``(2N, 2)`` of a band of ``width_m`` around a centreline, counter-clockwise."""
    right = offset_polyline(pts, -0.5 * width_m)
    left = offset_polyline(pts, 0.5 * width_m)
    return np.concatenate([right, left[::-1]], axis=0)


def polyline_length(pts: FloatArray) -> float:
    """Length [m] of a polyline."""
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(pts) > 1 else 0.0


def cut_polyline(pts: FloatArray, start_m: float, end_m: float) -> FloatArray:
    """Piece of a polyline between arc lengths ``start_m`` and ``end_m`` (clipped to it)."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    start_m = float(np.clip(start_m, 0.0, cum[-1]))
    end_m = float(np.clip(end_m, start_m, cum[-1]))
    inner = pts[(cum > start_m) & (cum < end_m)]
    ends = [np.interp(s, cum, pts[:, 0]) for s in (start_m, end_m)], [
        np.interp(s, cum, pts[:, 1]) for s in (start_m, end_m)
    ]
    first = np.array([[ends[0][0], ends[1][0]]])
    last = np.array([[ends[0][1], ends[1][1]]])
    return np.concatenate([first, inner, last], axis=0)


def end_direction(pts: FloatArray) -> FloatArray:
    """Unit direction ``(2,)`` of the last segment of a polyline."""
    d = pts[-1] - pts[-2]
    return d / max(float(np.linalg.norm(d)), 1e-9)


def cross_segment(point: FloatArray, direction: FloatArray, width_m: float) -> FloatArray:
    """Segment ``(2, 2)`` of ``width_m`` through ``point`` perpendicular to ``direction``,
    ordered right end first then left end."""
    left = np.array([-direction[1], direction[0]])
    return np.stack([point - left * 0.5 * width_m, point + left * 0.5 * width_m])


def signed_area(outline: FloatArray) -> float:
    """Shoelace area [m^2] of a closed outline; positive when counter-clockwise."""
    x, y = outline[:, 0], outline[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def counter_clockwise(outline: FloatArray) -> FloatArray:
    """The outline with its closing duplicate dropped, ordered counter-clockwise."""
    if len(outline) > 1 and np.allclose(outline[0], outline[-1]):
        outline = outline[:-1]
    return outline if signed_area(outline) >= 0.0 else outline[::-1].copy()

def arc_length(points: FloatArray) -> FloatArray:
    """(N,) cumulative distance [m] along ``points`` (N, 2), starting at 0."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def squared_distances(points: FloatArray, xy: FloatArray) -> FloatArray:
    """(N,) squared distance [m^2] of each point (N, 2) to ``xy`` (2,). Written out, the
    same values as ``np.sum((points - xy) ** 2, axis=1)`` (and ``np.linalg.norm(...,
    axis=1)`` squared before its sqrt), at about half the cost for the few hundred points
    a per-tick route search looks at."""
    dx = points[:, 0] - xy[0]
    dy = points[:, 1] - xy[1]
    return dx * dx + dy * dy


def direction_at(points: FloatArray, i: int) -> FloatArray:
    """Unit direction (2,) of the polyline at vertex ``i`` (the segment leaving it)."""
    j = min(max(i, 0), len(points) - 2)
    d = points[j + 1] - points[j]
    return d / max(float(np.linalg.norm(d)), 1e-9)


def pose_at(points: FloatArray, cum: FloatArray, s_m: float) -> tuple[FloatArray, float]:
    """Point (2,) and heading [rad] at arc length ``s_m`` (clamped to the polyline)."""
    if len(points) == 1:
        return points[0].copy(), 0.0
    s = min(max(s_m, 0.0), float(cum[-1]))
    i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(points) - 2)
    seg = points[i + 1] - points[i]
    length = float(cum[i + 1] - cum[i])
    frac = (s - cum[i]) / length if length > 0 else 0.0
    return points[i] + frac * seg, math.atan2(seg[1], seg[0])


def extend(points: FloatArray, back_m: float, forward_m: float) -> FloatArray:
    """The polyline with straight extensions before its start and after its end."""
    first = direction_at(points, 0)
    last = direction_at(points, len(points) - 2)
    return np.vstack([points[0] - back_m * first, points, points[-1] + forward_m * last])


def first_crossing(a: FloatArray, b: FloatArray) -> tuple[float, float, float] | None:
    """First proper intersection of polylines ``a`` (N, 2) and ``b`` (M, 2).

    Returns (arc length along a [m], arc length along b [m], crossing angle [rad] in
    [0, pi/2]) or None. Vectorised over all segment pairs.
    """
    p, r = a[:-1], np.diff(a, axis=0)  # (N-1, 2)
    q, t = b[:-1], np.diff(b, axis=0)  # (M-1, 2)
    denom = r[:, None, 0] * t[None, :, 1] - r[:, None, 1] * t[None, :, 0]
    qp = q[None, :, :] - p[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (qp[..., 0] * t[None, :, 1] - qp[..., 1] * t[None, :, 0]) / denom
        v = (qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]) / denom
    hit = (np.abs(denom) > 1e-12) & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    if not hit.any():
        return None
    i, j = np.argwhere(hit)[0]
    along_a = arc_length(a)[i] + u[i, j] * np.linalg.norm(r[i])
    along_b = arc_length(b)[j] + v[i, j] * np.linalg.norm(t[j])
    cos = abs(float(np.dot(r[i], t[j]))) / (np.linalg.norm(r[i]) * np.linalg.norm(t[j]))
    return float(along_a), float(along_b), math.acos(min(float(cos), 1.0))
