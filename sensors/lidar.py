"""Synthetic rotating LiDAR: nearest hits of a 64-beam ray fan on the snapshot's world.

Ray casting works in a range image (columns = azimuth steps of this tick's part of the
revolution, rows = channels). Everything solid is a vertical prism, so each object
touches only a band of columns (its azimuth extent) and a band of channels (its
elevation extent); only those (ray, object) entries are tested and the nearest hit per
ray wins (the loops of :mod:`sensors.lidar_kernels`):

* ground: a plane at z = 0, raised sidewalks and kerbs at KERB_HEIGHT_M (class raster);
* building walls: the horizontal distance along the ray's azimuth fixes the hit; the
  channel band is exactly the channels whose height at that distance lies on the wall;
* boxes (vehicles, pedestrians, props, signal heads): a 3D slab test per entry, which
  also finds roofs.

Point frame: the ego frame (x forward, y left from the ego centre), z above the ground
under the ego; the fourth column is CARLA's intensity exp(-attenuation * range).
Azimuth of column k is 2 pi k / columns_per_revolution, counter-clockwise from forward;
tick phase p covers columns [p, p + 1) * columns / ticks_per_revolution.

Each ray draws its own dropout numbers, so a sweep may cast only a window of azimuths
(``window_rad``) and still give exactly the points the whole sweep gives there: the
collector and the evaluation cast only the rays whose points can land in the BEV
(``sensors.bev.bev_window_rad`` / ``revolution_casts``), about half of them. Likewise a
sweep may keep only the points within a horizontal ``reach_m`` of the sensor: objects
wholly farther are not tested at all, as the nearest hit of a ray that stays within the
reach cannot lie on them (``sensors.bev.bev_reach_m``: the BEV needs ~36 m of the 85).
"""

from __future__ import annotations

import collections
import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry
from sensors import lidar_kernels
from sensors.config import BevConfig, LidarConfig
from sensors.errors import NoEgoError
from sensors.lidar_kernels import EPS
from sensors.raster import GroundClass
from sensors.scene import KERB_HEIGHT_M, Boxes, actor_boxes, head_boxes, static_scene
from sumo_bridge.snapshot import Snapshot

FloatArray = npt.NDArray[np.float64]

PRUNE_SLACK_M = 0.01  # ours: objects this close beyond the reach are tested too (rounding)
_NONE = np.zeros(0)  # no dropout numbers (cast every ray) / no range noise
_RAISED_LUT = np.zeros(256, dtype=bool)
_RAISED_LUT[[GroundClass.SIDEWALK, GroundClass.KERB]] = True  # raised by KERB_HEIGHT_M


@dataclass(frozen=True, slots=True)
class LidarSweep:
    """One tick's part of a revolution: points (N, 4) float32 in the ego frame at capture
    (x, y, z [m], intensity); the ego pose then: ego_xy (2,) [m], ego_yaw_rad; tick."""

    points: npt.NDArray[np.float32]
    ego_xy: FloatArray
    ego_yaw_rad: float
    tick: int


@dataclass(frozen=True, slots=True)
class _Rays:
    """The rays cast this tick: sensor origin (3,) world; world azimuths (C,) of the
    columns [k0, k1) of the revolution; elevations (E,); unit directions (C * E,) x, y, z
    in the ego frame (row-major over column, channel); ``skip`` how many of the phase's
    rays come before these (a window casts part of the phase); ``reach_m`` the horizontal
    distance from the origin beyond which no hit is kept (inf: the LiDAR's range);
    ``cos_az``, ``sin_az`` (C,) of the world azimuths, computed once for every loop."""

    origin: FloatArray
    yaw: float
    az_world: FloatArray
    cos_az: FloatArray
    sin_az: FloatArray
    channels: _Channels
    k0: int
    k1: int
    cols: int
    config: LidarConfig
    directions: tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]
    skip: int
    reach_m: float

    @property
    def far_m(self) -> float:
        """Objects whose nearest point is farther than this [m] (horizontally) hold no hit
        that is kept."""
        return min(self.config.range_m, self.reach_m + PRUNE_SLACK_M)

    @property
    def step(self) -> float:
        """Azimuth between neighbouring columns [rad]."""
        return 2.0 * math.pi / self.cols


@dataclass(frozen=True, slots=True)
class _Channels:
    """Per config constants of the channels: elevations (E,) [rad] top first, their cos,
    1 / cos and -tan (E,) (tan_down: > 0 for channels that point down); ``d0`` the first
    channel that points down (E if none); ``top`` the top channel's elevation and
    ``delta`` the step between channels [rad]."""

    elev: FloatArray
    cos: FloatArray
    inv_cos: FloatArray
    tan_down: FloatArray
    d0: int
    top: float
    delta: float


@dataclass(frozen=True, slots=True)
class _Fan:
    """Per (config, phase) constants: ego-frame azimuths (C,), the channels, unit ray
    directions (C * E, 3) in the ego frame (row-major over column, channel), the sensor's
    mount (3,) float32 [m] in the ego frame."""

    az: FloatArray
    channels: _Channels
    k0: int
    k1: int
    directions: tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]
    mount: npt.NDArray[np.float32]


@functools.lru_cache(maxsize=16)
def _fan(config: LidarConfig, phase: int) -> _Fan:
    cols, ticks = config.columns_per_revolution, config.ticks_per_revolution
    k0, k1 = phase * cols // ticks, (phase + 1) * cols // ticks
    az = 2.0 * math.pi * np.arange(k0, k1) / cols
    elev = np.radians(np.linspace(config.upper_fov_deg, config.lower_fov_deg, config.channels))
    cos_e, tan_down = np.cos(elev), -np.tan(elev)
    down = tan_down > EPS
    channels = _Channels(
        elev, cos_e, 1.0 / cos_e, tan_down, int(np.argmax(down)) if np.any(down) else len(elev),
        math.radians(config.upper_fov_deg),
        math.radians(config.upper_fov_deg - config.lower_fov_deg) / max(len(elev) - 1, 1))
    dx = (np.cos(az)[:, None] * cos_e[None, :]).astype(np.float32).reshape(-1)
    dy = (np.sin(az)[:, None] * cos_e[None, :]).astype(np.float32).reshape(-1)
    dz = np.broadcast_to(np.sin(elev)[None, :], (len(az), len(elev))).astype(np.float32)
    return _Fan(az, channels, k0, k1, (dx, dy, dz.reshape(-1)),
                np.array(config.mount_m, np.float32))


def _rays(snapshot: Snapshot, config: LidarConfig, phase: int,
          window_rad: float | None = None, reach_m: float | None = None) -> _Rays:
    """The phase's rays; with ``window_rad`` only its columns within that azimuth of
    straight ahead (the hull of them, a contiguous run), which gives those rays exactly
    the ranges the whole phase gives them; ``reach_m`` as in :func:`lidar_sweep`."""
    ego = snapshot.ego
    if ego is None:
        raise NoEgoError("the snapshot has no ego vehicle to mount the LiDAR on")
    c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
    mx, my, mz = config.mount_m
    origin = np.array([ego.position[0] + mx * c - my * s, ego.position[1] + mx * s + my * c, mz])
    fan = _fan(config, phase % config.ticks_per_revolution)
    first, last = 0, len(fan.az)
    if window_rad is not None:
        inside = np.flatnonzero(np.abs((fan.az + math.pi) % (2.0 * math.pi) - math.pi)
                                <= window_rad)
        first, last = (int(inside[0]), int(inside[-1]) + 1) if len(inside) else (0, 0)
    n = len(fan.channels.elev)
    dx, dy, dz = (d[first * n:last * n] for d in fan.directions)
    az_world = fan.az[first:last] + ego.yaw_rad
    return _Rays(origin, float(ego.yaw_rad), az_world, np.cos(az_world), np.sin(az_world),
                 fan.channels, fan.k0 + first, fan.k0 + last, config.columns_per_revolution, config,
                 (dx, dy, dz), first * n, math.inf if reach_m is None else float(reach_m))


def _ground(rays: _Rays, geometry: MapGeometry, general: FloatArray = _NONE,
            dropoff: float = 0.0) -> FloatArray:
    """Range image (C, E) [m] of ground hits (inf for rays at or above the horizon, and for
    the rays whose dropout number ``general`` (C * E,) is below ``dropoff``)."""
    ground = static_scene(geometry).ground
    ch = rays.channels
    image = np.full((len(rays.az_world), len(ch.elev)), np.inf)
    if ch.d0 == len(ch.elev):
        return image
    ppm = ground.pixels_per_m
    u0 = np.float32((rays.origin[0] - ground.origin[0]) * ppm)
    v0 = np.float32((ground.origin[1] - rays.origin[1]) * ppm)
    lidar_kernels.ground_hits(image, rays.cos_az, rays.sin_az, ch.d0, ch.tan_down, ch.cos,
                              float(rays.origin[2]), KERB_HEIGHT_M, u0, v0, float(ppm),
                              ground.classes, _RAISED_LUT, general, dropoff)
    return image


def _walls(rays: _Rays, geometry: MapGeometry, image: FloatArray) -> FloatArray:
    """Min building-wall hits into the range image (C, E) in place. Returns per column the
    horizontal distance (C,) [m] beyond which a wall blocks every channel (inf: none)."""
    walls = static_scene(geometry).walls_near(rays.origin[:2], rays.far_m)
    ch, (ox, oy, oz) = rays.channels, rays.origin.tolist()
    return lidar_kernels.wall_hits(
        image, rays.cos_az, rays.sin_az, rays.k0, rays.k1, rays.cols, rays.yaw, rays.step,
        ch.top, ch.delta, ch.inv_cos, ox, oy, oz, rays.far_m, math.tan(ch.elev[0]), walls.p0,
        walls.p1, walls.height, walls.mid, walls.normal, walls.half_len)


def _boxes(rays: _Rays, boxes: Boxes, image: FloatArray, blocked: FloatArray,
           centre_m: float = math.inf) -> None:
    """Min box hits (3D slab test) into the range image (C, E) in place, of the boxes with
    their centre nearer than ``centre_m`` [m] to the sensor; boxes behind a column's
    blocking wall (``blocked`` (C,) [m]) are skipped."""
    ox, oy, oz = rays.origin.tolist()
    dx, dy, dz = rays.directions
    lidar_kernels.box_hits(image, blocked, rays.k0, rays.k1, rays.cols, rays.yaw, rays.step,
                           rays.channels.top, rays.channels.delta, dx, dy, dz, ox, oy, oz,
                           rays.far_m, centre_m, boxes.centre, boxes.yaw, boxes.size, boxes.z0)


def _range_image(rays: _Rays, snapshot: Snapshot, geometry: MapGeometry,
                 general: FloatArray = _NONE, dropoff: float = 0.0) -> FloatArray:
    """The range image (C, E) [m]; with ``general`` (the rays' dropout numbers), the rays
    below ``dropoff`` are not cast on the ground (their points are dropped: the image may
    then hold anything for them). Hits beyond the rays' reach stay in it: the sweep's
    selection (:func:`lidar_kernels.sweep_points`) leaves them out."""
    image = _ground(rays, geometry, general, dropoff)
    blocked = _walls(rays, geometry, image)
    scene = static_scene(geometry)
    reach = rays.far_m + 10.0  # actors and props: centres this near (heads: all)
    for boxes, centre_m in ((actor_boxes(snapshot.actors, False, rays.origin[:2], reach), reach),
                            (scene.props_near(rays.origin[:2], reach), reach),
                            (head_boxes(scene.heads), math.inf)):
        if len(boxes):
            _boxes(rays, boxes, image, blocked, centre_m)
    return image


def range_image(snapshot: Snapshot, geometry: MapGeometry, config: LidarConfig,
                phase: int) -> FloatArray:
    """Nearest-hit range (C, E) [m] of this tick's rays (inf: no hit within the world)."""
    return _range_image(_rays(snapshot, config, phase), snapshot, geometry)


def _draws(rng: np.random.Generator, total: int, part: slice) -> FloatArray:
    """``rng.random(total)[part]``, leaving ``rng`` where ``rng.random(total)`` leaves it.
    A PCG64 stream (``np.random.default_rng``) skips the draws outside the part instead of
    making them: each double is one 64-bit step, and ``advance`` jumps steps."""
    bits = rng.bit_generator
    if type(bits) is not np.random.PCG64 or bits.state["has_uint32"]:
        return rng.random(total)[part]  # other streams, or a buffered half draw to keep
    start, stop, _ = part.indices(total)
    bits.advance(start)
    drawn = rng.random(stop - start)
    bits.advance(total - stop)
    return drawn


def lidar_sweep(snapshot: Snapshot, geometry: MapGeometry, config: LidarConfig,
                rng: np.random.Generator, *, phase: int, window_rad: float | None = None,
                reach_m: float | None = None) -> npt.NDArray[np.float32]:
    """Points (N, 4) float32 (x, y, z [m] ego frame, z above ground; intensity) of the part
    ``phase`` (0 .. ticks_per_revolution - 1) of a revolution, with CARLA's dropout and
    optional Gaussian range noise drawn from ``rng``.

    Every ray of the phase draws its own dropout (and noise) numbers, in ray order, cast
    or not: so ``window_rad`` (cast only the columns within that azimuth of straight
    ahead) gives exactly the points the whole phase gives there, and leaves ``rng`` where
    the whole phase leaves it. Consumers that keep only what lies ahead use it. With
    ``reach_m``, the points farther than that [m] from the sensor horizontally are left
    out and those within it are exactly the whole sweep's (the BEV's consumers use it)."""
    rays = _rays(snapshot, config, phase, window_rad, reach_m)
    fan = _fan(config, phase % config.ticks_per_revolution)
    total = len(fan.directions[0])
    cast = slice(rays.skip, rays.skip + len(rays.directions[0]))
    noise = None
    if config.noise_std_m > 0.0:
        general, intensity_draw = rng.random(total)[cast], rng.random(total)[cast]
        noise = rng.normal(0.0, config.noise_std_m, total)[cast]
    else:
        general, intensity_draw = _draws(rng, total, cast), _draws(rng, total, cast)
    image = _range_image(rays, snapshot, geometry, general, config.dropoff_general)
    return lidar_kernels.sweep_points(
        image, general, intensity_draw, _NONE if noise is None else noise, *rays.directions,
        fan.mount, rays.channels.cos, rays.reach_m, config.range_m,
        config.dropoff_general, config.atmosphere_attenuation, config.dropoff_zero_intensity,
        config.dropoff_intensity_limit)


def combine_sweeps(sweeps: list[LidarSweep]) -> npt.NDArray[np.float32]:
    """Points (N, 4) of several sweeps in the ego frame of the last one.

    The original concatenates the two halves without motion compensation; here earlier
    halves are moved into the latest ego frame (a 2D rigid transform), so a static wall
    stays in one place at speed."""
    if not sweeps:
        return np.zeros((0, 4), np.float32)
    last = sweeps[-1]
    out = []
    for sw in sweeps:
        if sw is last:  # already in its own frame
            out.append(sw.points)
            continue
        dyaw = sw.ego_yaw_rad - last.ego_yaw_rad
        cl, sl = math.cos(last.ego_yaw_rad), math.sin(last.ego_yaw_rad)
        dx, dy = sw.ego_xy[0] - last.ego_xy[0], sw.ego_xy[1] - last.ego_xy[1]
        off = np.array([dx * cl + dy * sl, -dx * sl + dy * cl])
        c, s = math.cos(dyaw), math.sin(dyaw)
        x, y = sw.points[:, 0].astype(np.float64), sw.points[:, 1].astype(np.float64)
        moved = sw.points.copy()  # z and intensity stay; x, y rotate and shift (in float64)
        moved[:, 0] = x * c - y * s + off[0]
        moved[:, 1] = x * s + y * c + off[1]
        out.append(moved)
    return np.concatenate(out)


def sweeps_bev_counts(sweeps: list[LidarSweep], config: BevConfig) -> npt.NDArray[np.uint8]:
    """BEV counts (2, H, W) uint8 of the sweeps' points in the ego frame of the last one:
    ``lidar_bev_counts(combine_sweeps(sweeps), config)`` to the bit, without building the
    combined cloud."""
    counts = np.zeros((2, config.pixels, config.pixels), np.int64)
    if sweeps:
        last = sweeps[-1]
        cl, sl = math.cos(last.ego_yaw_rad), math.sin(last.ego_yaw_rad)
        for sw in sweeps:
            dyaw = sw.ego_yaw_rad - last.ego_yaw_rad
            dx, dy = sw.ego_xy[0] - last.ego_xy[0], sw.ego_xy[1] - last.ego_xy[1]
            lidar_kernels.bev_count(
                counts, sw.points, math.cos(dyaw), math.sin(dyaw), dx * cl + dy * sl,
                -dx * sl + dy * cl, sw is not last,
                np.float32(config.origin_x_m + config.ahead_m), np.float32(config.rows_per_m),
                np.float32(config.side_m), np.float32(config.cols_per_m),
                np.float32(config.height_threshold_m))
    np.minimum(counts, config.clip_count, out=counts)
    return counts.astype(np.uint8)


class Lidar:
    """Stateful helper for a rollout: one :func:`lidar_sweep` per tick (phase = tick mod
    ticks_per_revolution) and :meth:`points` = the last full revolution, combined."""

    def __init__(self, config: LidarConfig, rng: np.random.Generator,
                 window_rad: float | None = None, reach_m: float | None = None) -> None:
        self.config = config
        self._rng = rng
        self._window_rad = window_rad  # cast only this far either side of ahead
        self._reach_m = reach_m  # ... and keep only the points this near the sensor
        self._sweeps: collections.deque[LidarSweep] = collections.deque(
            maxlen=config.ticks_per_revolution)

    def step(self, snapshot: Snapshot, geometry: MapGeometry) -> LidarSweep:
        ego = snapshot.ego
        if ego is None:
            raise NoEgoError("the snapshot has no ego vehicle to mount the LiDAR on")
        phase = snapshot.tick % self.config.ticks_per_revolution
        pts = lidar_sweep(snapshot, geometry, self.config, self._rng, phase=phase,
                          window_rad=self._window_rad, reach_m=self._reach_m)
        sweep = LidarSweep(pts, np.asarray(ego.position, float).copy(), float(ego.yaw_rad),
                           snapshot.tick)
        self._sweeps.append(sweep)
        return sweep

    def points(self) -> npt.NDArray[np.float32]:
        """The last ticks_per_revolution sweeps in the latest ego frame (N, 4)."""
        return combine_sweeps(list(self._sweeps))

    def bev_counts(self, config: BevConfig) -> npt.NDArray[np.uint8]:
        """BEV counts (2, H, W) uint8 of :meth:`points`, without building them."""
        return sweeps_bev_counts(list(self._sweeps), config)
