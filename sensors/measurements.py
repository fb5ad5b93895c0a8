"""The learned agent's measurement vector: speed, compass heading, GNSS-like position.

compass_rad follows ``sensors.frame.SensorFrame``: the world yaw (radians CCW from
east). CARLA's IMU compass (0 = north, clockwise) is :func:`carla_compass`. The GNSS
position is the world position plus optional seeded Gaussian noise; latitude and
longitude use TransFuser's metres-per-degree factors around a (0, 0) geo-reference,
CARLA's default, so x = lon * METRES_PER_DEG_LON and y = lat * METRES_PER_DEG_LAT.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sensors.errors import NoEgoError
from sumo_bridge.snapshot import Snapshot

FloatArray = npt.NDArray[np.float64]

METRES_PER_DEG_LAT = 111324.60662786  # TransFuser cvpr2021 _get_position scale (gps[0])
METRES_PER_DEG_LON = 111319.490945  # TransFuser cvpr2021 _get_position scale (gps[1])


@dataclass(frozen=True, slots=True)
class Measurements:
    """speed_mps [m/s]; compass_rad world yaw [rad]; gnss_xy (2,) [m] world frame (noisy
    when asked); latitude_deg, longitude_deg of gnss_xy."""

    speed_mps: float
    compass_rad: float
    gnss_xy: FloatArray
    latitude_deg: float
    longitude_deg: float


def carla_compass(yaw_rad: float) -> float:
    """CARLA IMU compass [rad] in [0, 2 pi): 0 facing north, increasing clockwise."""
    return (math.pi / 2.0 - yaw_rad) % (2.0 * math.pi)


def measure(snapshot: Snapshot, rng: np.random.Generator | None = None,
            gnss_noise_std_m: float = 0.0) -> Measurements:
    """Measurements of the snapshot's ego; GNSS noise is drawn from ``rng`` when both are
    given (no draw otherwise, so a noiseless run consumes no randomness)."""
    ego = snapshot.ego
    if ego is None:
        raise NoEgoError("the snapshot has no ego vehicle to measure")
    if gnss_noise_std_m < 0.0:
        raise ValueError(f"gnss_noise_std_m must be >= 0, got {gnss_noise_std_m}")
    xy = np.asarray(ego.position, dtype=np.float64).copy()
    if rng is not None and gnss_noise_std_m > 0.0:
        xy = xy + rng.normal(0.0, gnss_noise_std_m, 2)
    return Measurements(speed_mps=float(ego.speed_mps), compass_rad=float(ego.yaw_rad),
                        gnss_xy=xy, latitude_deg=float(xy[1] / METRES_PER_DEG_LAT),
                        longitude_deg=float(xy[0] / METRES_PER_DEG_LON))
