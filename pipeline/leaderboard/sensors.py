"""The sensors a Leaderboard agent asks for, rendered from snapshots as CARLA delivers them.

Each spec of ``agent.sensors()`` becomes one reader; every tick :meth:`SensorSuite.read`
returns ``{id: (frame, data)}`` as the Leaderboard's ``SensorInterface.get_data`` does:

* ``sensor.camera.rgb`` (x, y, z, roll, pitch, yaw, width, height, fov): (height, width, 4)
  uint8 BGRA, CARLA's raw image layout.
* ``sensor.lidar.ray_cast`` (x, y, z, roll, pitch, yaw): (N, 4) float32 x, y, z,
  intensity in the sensor's frame, CARLA's left-handed one (x forward, y right, z up),
  the half revolution of this tick with the Leaderboard's attributes (64 channels,
  85 m, 10 Hz, 600 000 points/s, its dropoff rates).
* ``sensor.other.gnss`` (x, y, z): float64 [lat, lon, alt] by the Leaderboard's
  conversion of the sensor's CARLA location, with its noise (5e-6 deg, 5e-6 m).
* ``sensor.other.imu`` (x, y, z, roll, pitch, yaw): float64 [accelerometer x, y, z
  (m/s^2, gravity included), gyroscope x, y, z (rad/s), compass (rad, 0 north,
  clockwise)] in CARLA's frame, with the Leaderboard's noise.
* ``sensor.speedometer``: {"speed": forward speed [m/s]}.

Spec angles and offsets are CARLA's (degrees; y right, yaw clockwise): the conversion to
our frame happens in :func:`_mount` and :func:`_to_sensor_frame`, once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from networks.frames import carla_to_gps, world_to_carla, yaw_to_compass
from networks.geometry import MapGeometry
from pipeline.errors import PipelineError
from sensors.camera import render_camera
from sensors.config import MAX_SENSOR_PX, CameraConfig, LidarConfig
from sensors.lidar import lidar_sweep
from sumo_bridge.snapshot import (
    ACTOR_REACH_M,
    EGO_TICK_MOTION_M,
    SIM_STEP_S,
    ActorRegion,
    EgoState,
    Snapshot,
)

CAMERA, LIDAR, GNSS, IMU, SPEEDOMETER = ("sensor.camera.rgb", "sensor.lidar.ray_cast",
                                         "sensor.other.gnss", "sensor.other.imu",
                                         "sensor.speedometer")
UNSUPPORTED = {"sensor.other.radar": "radar", "sensor.opendrive_map": "the OpenDRIVE map"}
GRAVITY_MPS2 = 9.81
# Leaderboard 1.0 agent_wrapper noise settings (standard deviations).
GNSS_NOISE_DEG = 0.000005
GNSS_ALT_NOISE_M = 0.000005
IMU_ACCEL_NOISE = (0.001, 0.001, 0.015)
IMU_GYRO_NOISE = 0.001
REGION_SLACK_M = 1.0

FloatArray = npt.NDArray[np.float64]


class SensorSpecError(PipelineError):
    """A sensor spec the adapter cannot render."""


@dataclass(frozen=True, slots=True)
class Mount:
    """A sensor's place on the ego in our frame: x forward, y left, z up [m]; yaw
    counter-clockwise seen from above, pitch up, roll clockwise looking forward [deg].
    From CARLA's spec y and yaw flip; pitch and roll mean the same turn in both frames."""

    x: float
    y: float
    z: float
    yaw_deg: float
    pitch_deg: float
    roll_deg: float

    def world(self, ego: EgoState) -> tuple[float, float, float]:
        """The sensor's world position (x, y) [m] and its height above the ego's road."""
        c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
        return (float(ego.position[0]) + self.x * c - self.y * s,
                float(ego.position[1]) + self.x * s + self.y * c, ego.z_m + self.z)


def _number(spec: dict[str, Any], key: str, default: float | None = None) -> float:
    value = spec.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SensorSpecError(f"sensor {spec.get('id', '?')!r}: {key} must be a number, "
                              f"got {value!r}")
    return float(value)


def _mount(spec: dict[str, Any]) -> Mount:
    """CARLA's extrinsics (y right, yaw clockwise, degrees) in our frame."""
    return Mount(_number(spec, "x", 0.0), -_number(spec, "y", 0.0), _number(spec, "z", 0.0),
                 -_number(spec, "yaw", 0.0), _number(spec, "pitch", 0.0),
                 _number(spec, "roll", 0.0))


def _to_sensor_frame(points: npt.NDArray[np.float32], mount: Mount) -> npt.NDArray[np.float32]:
    """Ego-frame points (N, 4) (x, y, z above ground, intensity) to CARLA's sensor frame:
    relative to the mount, turned by its yaw, y to the right."""
    yaw = math.radians(mount.yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    x = points[:, 0].astype(np.float64) - mount.x
    y = points[:, 1].astype(np.float64) - mount.y
    out = np.empty_like(points)
    out[:, 0] = x * c + y * s
    out[:, 1] = -(-x * s + y * c)  # CARLA's y points right
    out[:, 2] = points[:, 2] - np.float32(mount.z)
    out[:, 3] = points[:, 3]
    return out


class _Camera:
    """A pinhole camera of any size: rendered as a square that holds the sensor's
    rectangle (or, when rolled, the rectangle turned about the principal point), then cut
    or turned to width x height and handed over as BGRA."""

    def __init__(self, spec: dict[str, Any], mount: Mount) -> None:
        self.width = int(_number(spec, "width", 800))
        self.height = int(_number(spec, "height", 600))
        fov = _number(spec, "fov", 90.0)
        if not (8 <= self.width <= MAX_SENSOR_PX and 8 <= self.height <= MAX_SENSOR_PX):
            raise SensorSpecError(f"camera {spec['id']!r}: {self.width} x {self.height} px "
                                  f"outside 8..{MAX_SENSOR_PX}")
        if mount.z <= 0.0:
            raise SensorSpecError(f"camera {spec['id']!r}: z must be above the ground")
        side = max(self.width, self.height)
        if mount.roll_deg:
            side = math.ceil(math.hypot(self.width, self.height)) + 2
        if side > MAX_SENSOR_PX:
            raise SensorSpecError(f"camera {spec['id']!r}: a {self.width} x {self.height} px "
                                  f"camera rolled needs a {side} px render (at most "
                                  f"{MAX_SENSOR_PX})")
        try:
            self.config = CameraConfig(
                width_px=self.width, height_px=self.height, hfov_deg=fov,
                mount_x_m=mount.x, mount_y_m=mount.y, mount_z_m=mount.z,
                yaw_deg=mount.yaw_deg, pitch_deg=mount.pitch_deg,
                crop_top_px=(self.height - side) // 2, crop_left_px=(self.width - side) // 2,
                crop_px=side, output_px=side)
        except ValueError as exc:
            raise SensorSpecError(f"camera {spec['id']!r}: {exc}") from None
        self.mount = mount
        self.reach_m = self.config.draw_distance_m + math.hypot(mount.x, mount.y)

    def __call__(self, snapshot: Snapshot, geometry: MapGeometry) -> npt.NDArray[np.uint8]:
        square = render_camera(snapshot, geometry, self.config)
        top, left = -self.config.crop_top_px, -self.config.crop_left_px
        if self.mount.roll_deg:
            cu, cv = self.config.principal_px
            # A camera rolled clockwise (its right side down) sees the world turned
            # counter-clockwise, as cv2's positive angle turns an image.
            turn = cv2.getRotationMatrix2D((cu, cv), self.mount.roll_deg, 1.0)
            turn[:, 2] += np.array([cu - left, cv - top]) - np.array([cu, cv])
            rgb = cv2.warpAffine(square, turn, (self.width, self.height),
                                 flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        else:
            rgb = square[top:top + self.height, left:left + self.width]
        bgra = np.empty((self.height, self.width, 4), dtype=np.uint8)
        bgra[..., 0], bgra[..., 1], bgra[..., 2] = rgb[..., 2], rgb[..., 1], rgb[..., 0]
        bgra[..., 3] = 255
        return bgra


class _Lidar:
    """CARLA's ray-cast LiDAR with the Leaderboard's attributes, points in its frame."""

    def __init__(self, spec: dict[str, Any], mount: Mount, rng: np.random.Generator) -> None:
        if mount.pitch_deg or mount.roll_deg:
            raise SensorSpecError(f"lidar {spec['id']!r}: only a level LiDAR (pitch 0, roll 0) "
                                  "is rendered")
        if mount.z <= 0.0:
            raise SensorSpecError(f"lidar {spec['id']!r}: z must be above the ground")
        self.config = LidarConfig(mount_m=(mount.x, mount.y, mount.z))
        self.mount, self.rng = mount, rng
        self.reach_m = self.config.range_m + math.hypot(mount.x, mount.y)

    def __call__(self, snapshot: Snapshot, geometry: MapGeometry) -> npt.NDArray[np.float32]:
        points = lidar_sweep(snapshot, geometry, self.config, self.rng, phase=snapshot.tick)
        return _to_sensor_frame(points, self.mount)


class _Motion:
    """The ego's yaw rate and accelerations from one tick to the next (for the IMU)."""

    def __init__(self) -> None:
        self.yaw: float | None = None
        self.tick = -1
        self.yaw_rate = 0.0

    def update(self, snapshot: Snapshot, ego: EgoState) -> None:
        if snapshot.tick == self.tick:
            return
        if self.yaw is not None:
            turned = (ego.yaw_rad - self.yaw + math.pi) % (2.0 * math.pi) - math.pi
            self.yaw_rate = turned / (SIM_STEP_S * max(1, snapshot.tick - self.tick))
        self.yaw, self.tick = ego.yaw_rad, snapshot.tick


class SensorSuite:
    """Readers for an agent's sensor specs; unknown or unsupported types, duplicate ids and
    bad fields raise :class:`SensorSpecError` naming them."""

    def __init__(self, specs: Sequence[dict[str, Any]], net_offset: tuple[float, float],
                 georeference: tuple[float, float], rng: np.random.Generator) -> None:
        if not isinstance(specs, (list, tuple)) or not all(isinstance(s, dict) for s in specs):
            raise SensorSpecError("sensors() must return a list of dicts")
        known = {CAMERA, LIDAR, GNSS, IMU, SPEEDOMETER}
        unknown = sorted({str(s.get("type")) for s in specs} - known)
        if unknown:
            named = ", ".join(f"{t} ({UNSUPPORTED[t]} is not simulated)" if t in UNSUPPORTED
                              else t for t in unknown)
            raise SensorSpecError(f"unknown sensor type {named}; rendered are "
                                  f"{', '.join(sorted(known))}")
        ids = [s.get("id") for s in specs]
        twice = sorted({str(i) for i in ids if ids.count(i) > 1})
        if twice or not all(isinstance(i, str) and i for i in ids):
            raise SensorSpecError("every sensor needs its own string 'id'" +
                                  (f"; duplicated: {', '.join(twice)}" if twice else ""))
        self.net_offset, self.georeference, self.rng = net_offset, georeference, rng
        self._motion = _Motion()
        self._readers: list[tuple[str, Callable[[Snapshot, MapGeometry, EgoState], Any]]] = []
        self._reach_m = 0.0
        for spec in specs:
            self._readers.append((spec["id"], self._reader(spec)))

    def _reader(self, spec: dict[str, Any]) -> Callable[[Snapshot, MapGeometry, EgoState], Any]:
        kind = spec["type"]
        mount = _mount(spec)
        if kind == CAMERA:
            camera = _Camera(spec, mount)
            self._reach_m = max(self._reach_m, camera.reach_m)
            return lambda snap, geometry, ego: camera(snap, geometry)
        if kind == LIDAR:
            lidar = _Lidar(spec, mount, self.rng.spawn(1)[0])
            self._reach_m = max(self._reach_m, lidar.reach_m)
            return lambda snap, geometry, ego: lidar(snap, geometry)
        if kind == GNSS:
            rng = self.rng.spawn(1)[0]
            return lambda snap, geometry, ego: self._gnss(mount, ego, rng)
        if kind == IMU:
            rng = self.rng.spawn(1)[0]
            return lambda snap, geometry, ego: self._imu(mount, ego, rng)
        return lambda snap, geometry, ego: {"speed": float(ego.speed_mps)}

    def _gnss(self, mount: Mount, ego: EgoState, rng: np.random.Generator) -> FloatArray:
        x, y, z = mount.world(ego)
        xc, yc, _ = world_to_carla(x, y, 0.0, self.net_offset)
        lat, lon, alt = carla_to_gps(*self.georeference, xc, yc, z)
        noise = rng.normal(0.0, 1.0, 3) * (GNSS_NOISE_DEG, GNSS_NOISE_DEG, GNSS_ALT_NOISE_M)
        return np.array([lat, lon, alt], dtype=np.float64) + noise

    def _imu(self, mount: Mount, ego: EgoState, rng: np.random.Generator) -> FloatArray:
        rate = self._motion.yaw_rate  # counter-clockwise positive; CARLA's z is clockwise
        lateral = ego.speed_mps * rate  # towards the left of the ego
        yaw = math.radians(mount.yaw_deg)
        ax = ego.accel_mps2 * math.cos(yaw) + lateral * math.sin(yaw)
        ay_left = -ego.accel_mps2 * math.sin(yaw) + lateral * math.cos(yaw)
        accel = np.array([ax, -ay_left, GRAVITY_MPS2]) + rng.normal(0.0, 1.0, 3) * IMU_ACCEL_NOISE
        gyro = np.array([0.0, 0.0, -rate]) + rng.normal(0.0, IMU_GYRO_NOISE, 3)
        compass = yaw_to_compass(ego.yaw_rad + yaw)
        return np.concatenate([accel, gyro, [compass]]).astype(np.float64)

    def read(self, snapshot: Snapshot, geometry: MapGeometry) -> dict[str, tuple[int, Any]]:
        """``{id: (frame, data)}`` of this tick (frame = the snapshot's tick)."""
        ego = snapshot.ego
        if ego is None:
            raise SensorSpecError("the snapshot has no ego vehicle to mount sensors on")
        self._motion.update(snapshot, ego)
        return {sid: (snapshot.tick, reader(snapshot, geometry, ego))
                for sid, reader in self._readers}

    def actor_region(self, ego: EgoState) -> ActorRegion:
        """Every actor a camera or the LiDAR can see from the ego's next pose."""
        if self._reach_m <= 0.0:
            return ActorRegion()
        return ActorRegion.disc(ego.position, self._reach_m + EGO_TICK_MOTION_M
                                + ACTOR_REACH_M + REGION_SLACK_M)
