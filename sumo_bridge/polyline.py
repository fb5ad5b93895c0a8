"""Small polyline helpers for scenario paths (world frame, metres, yaw rad CCW from east)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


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
