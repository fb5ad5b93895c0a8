"""Small vectorised polyline helpers used to derive map geometry from SUMO lane shapes.

All inputs and outputs are world-frame points ``(N, 2)`` [m]. "Left" means to the left of
the direction of travel along the polyline (counter-clockwise normal).
"""

from __future__ import annotations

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
