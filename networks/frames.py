"""The one coordinate convention of sumodrive, and the conversions at its boundaries.

World frame
    SUMO's network frame: x east, y north, z up, metres, right-handed. Every position
    in a snapshot, a map geometry, a route or a dataset is in this frame.
Yaw
    Radians, counter-clockwise from +x (east), wrapped to [-pi, pi).
Actor positions
    The centre of the actor's footprint (SUMO reports vehicles at the front bumper; the
    bridge converts).
Ego frame
    Origin at the ego's centre, x forward, y left, z up (used for waypoints, target
    points and sensor outputs).

Conversions
    SUMO angle (degrees, clockwise from north) <-> yaw:  yaw = radians(90 - angle).
    CARLA world (left-handed, y south, yaw degrees clockwise from +x) -> world:
        x = x_carla + net_offset_x,  y = -y_carla + net_offset_y,  yaw = -radians(yaw_carla).
    CARLA world -> GPS (latitude, longitude [deg]): the Leaderboard's Mercator formula
        around the map's reference (lat_ref, lon_ref), :func:`carla_to_gps`.
    Yaw -> CARLA compass (radians clockwise from north, [0, 2 pi)): pi/2 - yaw.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
_TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle [rad] to [-pi, pi)."""
    return (angle_rad + math.pi) % _TWO_PI - math.pi


def wrap_angles(angle_rad: FloatArray) -> FloatArray:
    """Vectorised :func:`wrap_angle`."""
    return (np.asarray(angle_rad, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def sumo_angle_to_yaw(angle_deg: float) -> float:
    """SUMO heading (degrees clockwise from north) to yaw (radians CCW from east): the
    reader calls it for every actor it reads, so :func:`wrap_angle` is written out."""
    return (math.radians(90.0 - angle_deg) + math.pi) % _TWO_PI - math.pi


def sumo_angles_to_yaw(angle_deg: FloatArray) -> FloatArray:
    """Vectorised :func:`sumo_angle_to_yaw`."""
    return wrap_angles(np.radians(90.0 - np.asarray(angle_deg, dtype=np.float64)))


def yaw_to_sumo_angle(yaw_rad: float) -> float:
    """Yaw (radians CCW from east) to SUMO heading (degrees clockwise from north, [0, 360))."""
    return (90.0 - math.degrees(yaw_rad)) % 360.0


def carla_to_world(
    x_carla: float, y_carla: float, yaw_carla_deg: float, net_offset: tuple[float, float]
) -> tuple[float, float, float]:
    """CARLA world coordinates and yaw to sumodrive's world frame (see module docstring)."""
    return (
        x_carla + net_offset[0],
        -y_carla + net_offset[1],
        wrap_angle(-math.radians(yaw_carla_deg)),
    )


def world_to_carla(
    x: float, y: float, yaw_rad: float, net_offset: tuple[float, float]
) -> tuple[float, float, float]:
    """Inverse of :func:`carla_to_world`; CARLA yaw in degrees."""
    return x - net_offset[0], -(y - net_offset[1]), -math.degrees(yaw_rad)


EARTH_RADIUS_EQUATOR_M = 6378137.0  # WGS84, as the Leaderboard's _location_to_gps


def carla_to_gps(lat_ref: float, lon_ref: float, x_carla: float, y_carla: float,
                 z: float = 0.0) -> tuple[float, float, float]:
    """Latitude and longitude [deg] and altitude [m] of a CARLA location, as the
    Leaderboard converts the route and CARLA's GNSS reports it: a Mercator projection
    scaled at the reference latitude, x east and CARLA's y south."""
    r = EARTH_RADIUS_EQUATOR_M
    scale = math.cos(math.radians(lat_ref))
    mx = scale * math.radians(lon_ref) * r + x_carla
    my = scale * r * math.log(math.tan(math.radians(90.0 + lat_ref) / 2.0)) - y_carla
    lon = math.degrees(mx / (r * scale))
    lat = 2.0 * math.degrees(math.atan(math.exp(my / (r * scale)))) - 90.0
    return lat, lon, z


def yaw_to_compass(yaw_rad: float) -> float:
    """Yaw (radians CCW from east) to CARLA's IMU compass (radians clockwise from north,
    [0, 2 pi)): north 0, east pi/2."""
    return (math.pi / 2.0 - yaw_rad) % _TWO_PI


def world_to_ego(
    points: FloatArray, ego_xy: FloatArray, ego_yaw_rad: float
) -> FloatArray:
    """World points ``(N, 2)`` to the ego frame (x forward, y left) ``(N, 2)`` [m]."""
    c, s = math.cos(ego_yaw_rad), math.sin(ego_yaw_rad)
    d = np.asarray(points, dtype=np.float64) - np.asarray(ego_xy, dtype=np.float64)
    return np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], axis=-1)


def ego_to_world(
    points: FloatArray, ego_xy: FloatArray, ego_yaw_rad: float
) -> FloatArray:
    """Ego-frame points ``(N, 2)`` back to the world frame ``(N, 2)`` [m]."""
    c, s = math.cos(ego_yaw_rad), math.sin(ego_yaw_rad)
    p = np.asarray(points, dtype=np.float64)
    return np.stack(
        [p[..., 0] * c - p[..., 1] * s + ego_xy[0], p[..., 0] * s + p[..., 1] * c + ego_xy[1]],
        axis=-1,
    )
