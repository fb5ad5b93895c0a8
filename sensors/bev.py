"""LiDAR bird's-eye-view histogram, TransFuser's model input for the LiDAR branch.

Cell convention (see :class:`sensors.config.BevConfig`): for an ego-frame point (x, y),
row = floor((origin_x + ahead - x) * rows_per_m), column = floor((side - y) * cols_per_m);
row 0 is the far edge, column 0 the left edge; points outside are dropped.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from networks.frames import ego_to_world, world_to_ego, wrap_angle
from sensors.config import BevConfig, LidarConfig
from sumo_bridge.snapshot import EgoState

# The ego turns less than this between two ticks: at most 28 deg with the default limits
# (40 m/s, 35 deg wheel lock, 2.87 m wheelbase, 0.05 s), a few degrees in practice.
TICK_TURN_MAX_RAD = math.radians(30.0)


def lidar_bev_counts(points: npt.NDArray, config: BevConfig) -> npt.NDArray[np.uint8]:
    """Per-cell point counts (2, H, W) uint8 clipped at ``clip_count`` (what datasets store).

    points (N, >= 3) in the ego frame [m], z above the ground under the ego. Channel 0:
    z <= height_threshold_m; channel 1: above."""
    p = np.asarray(points, dtype=np.float32)
    n = config.pixels
    row = (np.float32(config.origin_x_m + config.ahead_m) - p[:, 0]) * np.float32(config.rows_per_m)
    col = (np.float32(config.side_m) - p[:, 1]) * np.float32(config.cols_per_m)
    inside = np.flatnonzero((row >= 0) & (row < n) & (col >= 0) & (col < n))  # exact floor
    above = p[:, 2].take(inside) > np.float32(config.height_threshold_m)
    flat = (above * n + row.take(inside).astype(np.int64)) * n + \
        col.take(inside).astype(np.int64)
    counts = np.bincount(flat, minlength=2 * n * n)
    np.minimum(counts, config.clip_count, out=counts)
    return counts.astype(np.uint8).reshape(2, n, n)


WINDOW_SLACK_RAD = 0.01  # rays within this of a window's edge are cast too (rounding)
REACH_SLACK_M = 0.1  # points this far beyond a reach are kept too (float32 rounding)


def bev_far_m(config: BevConfig, xy: npt.ArrayLike) -> float:
    """Distance [m] from a point ``xy`` of the ego frame to the BEV's farthest point: one
    of its corners (the BEV is a rectangle)."""
    x, y = (float(v) for v in np.asarray(xy, dtype=np.float64)[:2])
    return max(math.hypot(cx - x, cy - y)
               for cx in (config.origin_x_m, config.origin_x_m + config.ahead_m)
               for cy in (-config.side_m, config.side_m))


def bev_reach_m(config: BevConfig, sensor_xy: npt.ArrayLike) -> float:
    """Horizontal distance [m] from a sensor at ``sensor_xy`` (ego frame) within which lies
    every point the BEV can count: :func:`bev_far_m` plus REACH_SLACK_M. A sweep cast with
    this reach (``lidar_sweep(reach_m=...)``) gives the BEV exactly the counts of the
    whole sweep."""
    return bev_far_m(config, sensor_xy) + REACH_SLACK_M


def bev_window_rad(config: BevConfig, lidar: LidarConfig,
                   turn_rad: float = TICK_TURN_MAX_RAD) -> float | None:
    """Half-width [rad] of the azimuth window around straight ahead whose LiDAR rays hold
    every point that can land in the BEV, also those of the previous tick's half once
    moved into this tick's frame (``lidar_sweep(window_rad=...)``), for a tick in which
    the ego turned at most ``turn_rad``; None when the BEV starts behind the sensor or
    the sensor sits off the centreline.

    The BEV lies ahead of the sensor (x >= its mount). The ego never reverses, so the
    sensor a tick ago was not ahead of where it is now: seen from there, the BEV lies
    within 90 deg of this tick's heading, so within 90 deg plus the turn of that tick's
    heading (:func:`revolution_casts` checks both for a given pair of poses)."""
    mount_x, mount_y, _ = lidar.mount_m
    if config.origin_x_m < mount_x or mount_y != 0.0:
        return None
    return math.pi / 2.0 + abs(turn_rad) + WINDOW_SLACK_RAD


def moving_reach_m(config: BevConfig, lidar: LidarConfig, moved_m: float) -> float:
    """A reach (:func:`bev_reach_m`) that serves the BEV at the sweep's own pose and at
    any later pose whose centre is up to ``moved_m`` [m] away, turned any way (which
    moves the sensor by at most twice its offset from the centre): for sweeps made before
    the pose they are seen from is known."""
    mount = lidar.mount_m
    return bev_reach_m(config, mount[:2]) + moved_m + 2.0 * math.hypot(mount[0], mount[1])


Window = float | None


def revolution_casts(config: BevConfig, lidar: LidarConfig, previous: EgoState,
                     current: EgoState) -> tuple[tuple[Window, Window], tuple[float, float]]:
    """How to cast the previous and the current tick's half of a revolution for the BEV,
    from the two ego poses and where the sensor was at each (in the current ego frame):

    * windows (:func:`bev_window_rad`): the current half needs 90 deg, the previous 90 deg
      plus the turn between them, as long as the sensor then was not ahead of the sensor
      now (else it casts everything, None);
    * reaches (:func:`bev_reach_m`) from each of the two sensor positions."""
    mount = lidar.mount_m
    before = world_to_ego(ego_to_world(np.array([mount[:2]]), previous.position,
                                       previous.yaw_rad), current.position, current.yaw_rad)[0]
    reaches = bev_reach_m(config, before), bev_reach_m(config, mount[:2])
    here = bev_window_rad(config, lidar, 0.0)
    if here is None:
        return (None, None), reaches
    if before[0] > mount[0]:
        return (None, here), reaches
    turn = wrap_angle(current.yaw_rad - previous.yaw_rad)
    return (bev_window_rad(config, lidar, turn), here), reaches


def lidar_bev(points: npt.NDArray, config: BevConfig) -> npt.NDArray[np.float32]:
    """The model input (2, H, W) float32 in [0, 1]: clipped counts / clip_count."""
    return bev_from_counts(lidar_bev_counts(points, config), config)


def bev_from_counts(counts: npt.NDArray[np.uint8], config: BevConfig) -> npt.NDArray[np.float32]:
    """Stored uint8 counts (2, H, W) back to the model input (2, H, W) float32."""
    return counts.astype(np.float32) / np.float32(config.clip_count)


def bev_to_rgb(bev: npt.NDArray) -> npt.NDArray[np.uint8]:
    """A picture (H, W, 3) uint8 of a BEV (2, H, W) in [0, 1]: ground points blue,
    points above the threshold yellow-white, empty black."""
    b = np.clip(np.asarray(bev, dtype=np.float32), 0.0, 1.0)
    ground, high = b[0], b[1]
    rgb = np.stack([high, high * 0.9 + ground * 0.2, ground * 0.9 + high * 0.3], axis=-1)
    return (np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
