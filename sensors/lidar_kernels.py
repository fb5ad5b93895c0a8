"""The LiDAR's inner loops, compiled by numba: nearest hits of ground, walls and boxes,
and the BEV histogram of a revolution's sweeps.

:mod:`sensors.lidar` finds the objects near the sensor; these loops cull them, compute
what is constant per object, then visit each object's band of columns and channels and
keep the nearest hit per ray in the range image ``image`` (C, E) [m] (columns = azimuth
steps, rows of a column = channels, top channel first). They do the same floating-point
operations in the same order and precision as the numpy expressions they replaced, so
a sweep's points are the same to the bit. The nearest hit of a ray does not depend on
the order in which objects are visited, so boxes of several kinds go through
:func:`box_hits` one kind at a time.

Conventions shared by the loops:

* ``yaw`` [rad] the ego's yaw; column k of the revolution has world azimuth
  yaw + k * ``step``; this sweep casts the revolution's columns [k0, k1) of ``cols``;
* channel c has elevation ``top`` - c * ``delta`` [rad], ``n_ch`` channels;
* an object spans world azimuths [a_lo, a_hi] (shorter than pi) and elevations
  [e_lo, e_hi]; its columns and channels are the ones whose rays lie in those arcs.

Compiled once per machine (``cache=True`` keeps the machine code beside the source);
no threads, so the numbers do not depend on scheduling.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

EPS = 1e-9
EPS32 = np.float32(EPS)  # numpy compares float32 directions with a float32 EPS
ONE32 = np.float32(1.0)
WALL_MIN_M = 0.05  # wall hits nearer than this are the sensor's own housing
WALL_U_SLACK = 1e-6  # a ray this far past a wall piece's end still hits it (rounding)
BAND_SLACK = 1e-9  # channel band edges: rounding of elevations exactly on a channel

_jit = njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _column_bounds(a_lo: float, a_hi: float, yaw: float, step: float) -> tuple[int, int]:
    """First and last column (of the revolution, not wrapped) inside [a_lo, a_hi]."""
    return int(math.ceil((a_lo - yaw) / step)), int(math.floor((a_hi - yaw) / step))


@_jit
def _channel_bounds(e_lo: float, e_hi: float, top: float, delta: float,
                    n_ch: int) -> tuple[int, int]:
    """First and last channel with elevation in [e_lo, e_hi] (last < first: none)."""
    c_lo = min(max(math.ceil((top - e_hi) / delta - BAND_SLACK), 0), n_ch)
    c_hi = min(max(math.floor((top - e_lo) / delta + BAND_SLACK), -1), n_ch - 1)
    return int(c_lo), int(c_hi)


@_jit
def ground_hits(image, cos_az, sin_az, d0, tan_down, cos_e, z, kerb_m, u0, v0, ppm, classes,
                raised_lut, general, dropoff) -> None:
    """Ground hits of channels d0.. (those pointing down) into ``image``: the plane z = 0,
    or KERB_HEIGHT_M where the class raster (cell (v, u), ``ppm`` px/m, the sensor at
    float32 pixel (u0, v0)) is raised. Rays above the horizon are left as they are, and so
    are the rays whose dropout number ``general`` (C * E,) lies below ``dropoff`` (their
    points are dropped whatever they hit; an empty ``general``: none)."""
    n_col, n_ch = image.shape
    skip = len(general) > 0
    h, w = classes.shape
    rp = np.empty(n_ch, np.float32)
    flat = np.empty(n_ch)
    raised = np.empty(n_ch)
    for j in range(d0, n_ch):
        r = z / tan_down[j]  # horizontal distance to z = 0
        rp[j] = np.float32(r * ppm)
        flat[j] = r / cos_e[j]
        raised[j] = (z - kerb_m) / tan_down[j] / cos_e[j]
    for i in range(n_col):
        ca, sa = np.float32(cos_az[i]), np.float32(sin_az[i])
        for j in range(d0, n_ch):
            if skip and general[i * n_ch + j] < dropoff:
                continue
            # the raster cell: round(world_to_pixel) = trunc(offset), offsets > 0; the
            # raster's margin is terrain, so clipping to it is exact
            u = min(max(np.int32(u0 + ca * rp[j]), 0), w - 1)
            v = min(max(np.int32(v0 - sa * rp[j]), 0), h - 1)
            image[i, j] = raised[j] if raised_lut[classes[v, u]] else flat[j]


@_jit
def sweep_points(image, general, intensity_draw, noise, dx, dy, dz, mount, cos_e, reach_m,
                 range_m, dropoff_general, attenuation, zero_intensity, limit):
    """Points (N, 4) float32 of a range image (C, E) [m]: the rays whose dropout number
    ``general`` is at least ``dropoff_general``, that hit within ``range_m`` and no
    farther than ``reach_m`` horizontally (channel cosines ``cos_e``), and that survive
    CARLA's intensity-based dropout (intensity exp(-attenuation * range), dropped below
    ``limit`` with probability zero_intensity * (1 - intensity / limit), against
    ``intensity_draw``); the range plus ``noise`` (C * E,) when it is not empty, along the
    ray's float32 direction (dx, dy, dz) from ``mount`` (3,) float32; intensity last. In
    ray order (column, then channel), as the numpy selection it replaced."""
    n_col, n_ch = image.shape
    out = np.empty((n_col * n_ch, 4), np.float32)
    noisy = len(noise) > 0
    n = 0
    for i in range(n_col):
        for j in range(n_ch):
            k = i * n_ch + j
            t = image[i, j]
            if general[k] < dropoff_general or not t <= range_m or t * cos_e[j] > reach_m:
                continue
            intensity = math.exp(-attenuation * t)
            if not intensity_draw[k] >= max(zero_intensity * (1.0 - intensity / limit), 0.0):
                continue
            if noisy:
                t = t + noise[k]
            t32 = np.float32(t)
            out[n, 0] = dx[k] * t32 + mount[0]
            out[n, 1] = dy[k] * t32 + mount[1]
            out[n, 2] = dz[k] * t32 + mount[2]
            out[n, 3] = np.float32(intensity)
            n += 1
    return out[:n].copy()


@_jit
def _neg_part(x: float) -> float:
    """min(x, 0) as numpy's ``minimum`` gives it (0.0 for -0.0)."""
    return x if x < 0.0 else 0.0


@_jit
def _pos_part(x: float) -> float:
    """max(x, 0) as numpy's ``maximum`` gives it (0.0 for -0.0)."""
    return x if x > 0.0 else 0.0


@_jit
def wall_hits(image, cos_az, sin_az, k0, k1, cols, yaw, step, top, delta, inv_cos, ox, oy,
              oz, far_m, tan_top, p0, p1, height, mid, normal, half_len):
    """Nearest hits on vertical wall pieces (p0 (M, 2) to p1, ``height`` (M,) [m] tall; their
    midpoints, outward normals and half lengths) into ``image``, for the sensor at (ox, oy,
    oz). Only the pieces facing the sensor with a point nearer than ``far_m`` count.
    Returns per column the horizontal distance (C,) [m] beyond which a wall blocks every
    channel (inf: none).

    Two passes: first the walls that cover the highest beam at their distance, which
    give a column's blocking distance; then every wall hit no farther than it, over its
    band of channels."""
    n_col, n_ch = image.shape
    blocked = np.full(n_col, np.inf)
    kept = np.empty(len(height), np.int64)
    a_lo, a_hi = np.empty(len(height)), np.empty(len(height))
    edge = np.empty((len(height), 2))  # p1 - p0 of the kept pieces
    n_kept = 0
    for m in range(len(height)):
        to_x, to_y = ox - mid[m, 0], oy - mid[m, 1]
        if not (math.hypot(to_x, to_y) < far_m + half_len[m]
                and to_x * normal[m, 0] + to_y * normal[m, 1] > EPS):
            continue
        ex, ey = p1[m, 0] - p0[m, 0], p1[m, 1] - p0[m, 1]
        a0 = math.atan2(p0[m, 1] - oy, p0[m, 0] - ox)
        # the far end as p0 + (p1 - p0), which can differ from p1 in the last bit: the
        # column bands are those the numpy culling gave
        end_x, end_y = p0[m, 0] + ex, p0[m, 1] + ey
        span = (math.atan2(end_y - oy, end_x - ox) - a0 + np.pi) % (2 * np.pi) - np.pi
        kept[n_kept] = m
        a_lo[n_kept], a_hi[n_kept] = a0 + _neg_part(span), a0 + _pos_part(span)
        edge[n_kept, 0], edge[n_kept, 1] = ex, ey
        n_kept += 1
    for second in (False, True):
        for i in range(n_kept):
            m = kept[i]
            first, last = _column_bounds(a_lo[i], a_hi[i], yaw, step)
            w0x, w0y = p0[m, 0] - ox, p0[m, 1] - oy
            wex, wey = edge[i, 0], edge[i, 1]
            for k in range(first, last + 1):
                col = k % cols - k0
                if col < 0 or col >= k1 - k0:
                    continue
                ca, sa = cos_az[col], sin_az[col]
                denom = ca * wey - sa * wex
                if not abs(denom) > EPS:
                    continue
                r = (w0x * wey - w0y * wex) / denom
                u = (w0x * sa - w0y * ca) / denom
                if not (WALL_MIN_M < r < far_m and -WALL_U_SLACK <= u <= 1.0 + WALL_U_SLACK):
                    continue
                if not second:
                    if height[m] - oz >= r * tan_top and r < blocked[col]:
                        blocked[col] = r
                    continue
                if r > blocked[col]:
                    continue
                c_lo, c_hi = _channel_bounds(math.atan2(-oz, r), math.atan2(height[m] - oz, r),
                                             top, delta, n_ch)
                for ch in range(c_lo, c_hi + 1):
                    t = r * inv_cos[ch]
                    if t < image[col, ch]:
                        image[col, ch] = t
    return blocked


@_jit
def box_hits(image, blocked, k0, k1, cols, yaw, step, top, delta, dx, dy, dz, ox, oy, oz,
             far_m, centre_m, centre, box_yaw, size, z0) -> None:
    """Nearest hits on oriented boxes (centre (N, 2), yaw (N,) [rad], size (N, 3) length,
    width, height and base height z0 (N,) [m]) into ``image`` by a slab test per (ray,
    box) entry, for the sensor at (ox, oy, oz). Only boxes with their centre nearer than
    ``centre_m``, a point nearer than ``far_m`` and the sensor outside them count; a box
    behind a column's blocking wall is not tested there. Ray directions (dx, dy, dz)
    (C * E,) are in the ego frame."""
    n_col, n_ch = image.shape
    for b in range(len(box_yaw)):
        rel_x, rel_y = centre[b, 0] - ox, centre[b, 1] - oy
        dist = math.hypot(rel_x, rel_y)
        radius = math.hypot(size[b, 0], size[b, 1]) / 2.0
        if not (dist < centre_m and dist - radius < far_m and dist > radius):
            continue
        centre_az = math.atan2(rel_y, rel_x)
        half = math.asin(min(radius / dist, 1.0))
        near, far = dist - radius, dist + radius
        z_lo, z_hi = z0[b] - oz, (z0[b] + size[b, 2]) - oz
        e_hi = math.atan2(z_hi, near if z_hi >= 0.0 else far)
        e_lo = math.atan2(z_lo, far if z_lo >= 0.0 else near)
        # the sensor in the box's frame, and the box's yaw relative to the ego
        rel_yaw = box_yaw[b] - yaw
        cb, sb = math.cos(rel_yaw), math.sin(rel_yaw)
        cw, sw = math.cos(box_yaw[b]), math.sin(box_yaw[b])
        px, py = ox - centre[b, 0], oy - centre[b, 1]
        bx, by, bz = cw * px + sw * py, -sw * px + cw * py, oz - z0[b]
        hl, hw, hz = size[b, 0] / 2.0, size[b, 1] / 2.0, size[b, 2]
        first, last = _column_bounds(centre_az - half, centre_az + half, yaw, step)
        c_lo, c_hi = _channel_bounds(e_lo, e_hi, top, delta, n_ch)
        for k in range(first, last + 1):
            col = k % cols - k0
            if col < 0 or col >= k1 - k0 or not near < blocked[col]:
                continue
            for ch in range(c_lo, c_hi + 1):
                ray = col * n_ch + ch
                ex, ey = dx[ray], dy[ray]
                t_in, t_out = _slab_axis(bx, cb * ex + sb * ey, -hl, hl)
                y_in, y_out = _slab_axis(by, -sb * ex + cb * ey, -hw, hw)
                ez = dz[ray]
                inv_z = ONE32 / (ez if abs(ez) > EPS32 else EPS32)  # float32, as numpy
                z1, z2 = (0.0 - bz) * inv_z, (hz - bz) * inv_z
                t_in = max(max(t_in, y_in), min(z1, z2))
                t_out = min(min(t_out, y_out), max(z1, z2))
                if t_out >= t_in and t_in > 0.0 and t_in < image[col, ch]:
                    image[col, ch] = t_in


@_jit
def _slab_axis(o: float, d: float, lo: float, hi: float) -> tuple[float, float]:
    """Entry and exit parameters along one box axis (origin o, direction d, slab lo..hi)."""
    inv = 1.0 / (d if abs(d) > EPS else EPS)
    t1, t2 = (lo - o) * inv, (hi - o) * inv
    return min(t1, t2), max(t1, t2)


@_jit
def bev_count(counts, points, c, s, off_x, off_y, moved, far_edge, rows_per_m, side_m,
              cols_per_m, threshold) -> None:
    """Add one sweep's points (N, >= 3) float32 to the BEV counts (2, H, W): cell row
    (far_edge - x) * rows_per_m, column (side_m - y) * cols_per_m in float32, channel 1
    above ``threshold``. ``moved``: the points first go into the last sweep's ego frame
    (rotation (c, s), then offset (off_x, off_y)) in float64 and back to float32, as
    :func:`sensors.lidar.combine_sweeps` moves them."""
    rows, cols = counts.shape[1], counts.shape[2]
    for i in range(len(points)):
        x, y = points[i, 0], points[i, 1]
        if moved:
            x64, y64 = np.float64(x), np.float64(y)
            x = np.float32(x64 * c - y64 * s + off_x)
            y = np.float32(x64 * s + y64 * c + off_y)
        row = (far_edge - x) * rows_per_m
        col = (side_m - y) * cols_per_m
        if row >= 0 and row < rows and col >= 0 and col < cols:
            counts[1 if points[i, 2] > threshold else 0, np.int64(row), np.int64(col)] += 1


def warm_up() -> None:
    """Compile (or load from the cache) every loop for the argument types the LiDAR passes,
    on a one-ray scene: a process that forks workers calls it once, so that none of them
    pays numba's start (about half a second) or a compile of its own."""
    f64, f32, xy = np.ones(1), np.ones(1, np.float32), np.ones((1, 2))
    image = np.full((1, 1), np.inf)
    ground_hits(image, f64, f64, 0, f64, f64, 2.5, 0.15, np.float32(0.0), np.float32(0.0), 1.0,
                np.zeros((1, 1), np.uint8), np.zeros(256, np.bool_), f64, 0.45)
    sweep_points(image, f64, f64, f64[:0], f32, f32, f32, f32.repeat(3), f64, np.inf, 85.0,
                 0.45, 0.004, 0.4, 0.8)
    blocked = wall_hits(image, f64, f64, 0, 1, 2, 0.0, 1.0, 0.0, 1.0, f64, 0.0, 0.0, 2.5, 1.0,
                        0.1, xy, xy, f64, xy, xy, f64)
    boxes = xy, f64, np.ones((1, 3)), f64
    frozen = tuple(a.copy() for a in boxes)  # the town's signal heads: read-only arrays
    for a in frozen:
        a.flags.writeable = False
    f32s = tuple(np.float32(v) for v in (1.0, 1.0, 1.0, 1.0, 0.5))
    bev_count(np.zeros((2, 1, 1), np.int64), np.zeros((1, 4), np.float32), 1.0, 0.0, 0.0,
              0.0, True, *f32s)
    for kind in (boxes, frozen):  # actors and props, signal heads
        box_hits(image, blocked, 0, 1, 2, 0.0, 1.0, 0.0, 1.0, f32, f32, f32, 0.0, 0.0, 2.5, 1.0,
                 np.inf, *kind)
