"""Frozen configurations of the synthetic sensors.

Defaults reproduce TransFuser's sensor rig (cvpr2021 ``transfuser_agent.py`` and the
CARLA Leaderboard 1.0 LiDAR attributes, see ../shared/REFERENCE.md). A smaller model
preset changes ``CameraConfig.output_px`` / ``BevConfig.pixels`` and keeps the geometry:
the camera's field of view and the BEV's metric extent do not change with resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Camera rig, TransFuser cvpr2021 (REFERENCE.md "Sensors").
CAMERA_WIDTH_PX = 400
CAMERA_HEIGHT_PX = 300
CAMERA_HFOV_DEG = 100.0
CAMERA_MOUNT_X_M = 1.3
CAMERA_MOUNT_Z_M = 2.3
CROP_TOP_PX = 22  # centre crop rows 22..277
CROP_LEFT_PX = 72  # centre crop cols 72..327
CROP_PX = 256

# LiDAR, CARLA Leaderboard 1.0 sensor attributes as TransFuser uses them.
LIDAR_CHANNELS = 64
LIDAR_UPPER_FOV_DEG = 10.0
LIDAR_LOWER_FOV_DEG = -30.0
LIDAR_RANGE_M = 85.0
LIDAR_MOUNT_M = (1.3, 0.0, 2.5)
LIDAR_ROTATION_HZ = 10.0
LIDAR_POINTS_PER_S = 600_000  # Leaderboard: 600 000 points/s
LIDAR_DROPOFF_GENERAL = 0.45  # CARLA dropoff_general_rate (Leaderboard value)
LIDAR_DROPOFF_INTENSITY_LIMIT = 0.8  # CARLA dropoff_intensity_limit
LIDAR_DROPOFF_ZERO_INTENSITY = 0.4  # CARLA dropoff_zero_intensity
LIDAR_ATMOSPHERE_ATTENUATION = 0.004  # CARLA atmosphere_attenuation_rate [1/m]
SIM_RATE_HZ = 20.0  # REFERENCE.md: 20 Hz simulation

# LiDAR BEV histogram, TransFuser cvpr2021 ``lidar_to_histogram_features``.
BEV_PIXELS = 256
BEV_AHEAD_M = 32.0
BEV_SIDE_M = 16.0
BEV_HEIGHT_THRESHOLD_M = 0.5  # original: z <= -2.0 m in the 2.5 m high sensor frame
BEV_CLIP_COUNT = 5

MAX_SENSOR_PX = 1024  # a camera crop or BEV side; 4x TransFuser's 256, 3 MB a frame


def check_sensor_sizes(camera_px: int, bev_px: int, minimum_px: int = 8) -> None:
    """ValueError unless both sizes lie in minimum_px..MAX_SENSOR_PX: checked where a size
    is set (a preset, a collection), before any simulation starts."""
    for name, px in (("camera", camera_px), ("BEV", bev_px)):
        if not minimum_px <= px <= MAX_SENSOR_PX:
            raise ValueError(f"{name} size {px} px outside {minimum_px}..{MAX_SENSOR_PX}")


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Pinhole front camera rendering the TransFuser centre crop.

    The full sensor is ``width_px`` x ``height_px`` with horizontal field of view
    ``hfov_deg`` and the principal point at its centre; the output is the
    ``crop_px`` x ``crop_px`` window at (``crop_top_px``, ``crop_left_px``), rendered
    directly at ``output_px`` x ``output_px`` (the crop scaled by output_px / crop_px).
    Mount in the ego frame [m]: ``mount_x_m`` forward of the centre, ``mount_y_m`` to its
    left, ``mount_z_m`` above ground, turned ``yaw_deg`` from the ego's heading
    (counter-clockwise) and tilted ``pitch_deg`` (positive: up). A crop window either lies
    inside the sensor image or holds all of it (negative offsets: a square render that
    covers a wide or tall sensor, which a caller then cuts to the sensor's rectangle).
    ``draw_distance_m`` culls objects.
    """

    width_px: int = CAMERA_WIDTH_PX
    height_px: int = CAMERA_HEIGHT_PX
    hfov_deg: float = CAMERA_HFOV_DEG
    mount_x_m: float = CAMERA_MOUNT_X_M
    mount_z_m: float = CAMERA_MOUNT_Z_M
    crop_top_px: int = CROP_TOP_PX
    crop_left_px: int = CROP_LEFT_PX
    crop_px: int = CROP_PX
    output_px: int = CROP_PX
    draw_distance_m: float = 90.0
    near_m: float = 0.1
    mount_y_m: float = 0.0
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.hfov_deg < 180.0:
            raise ValueError(f"hfov_deg {self.hfov_deg} outside (0, 180)")
        if not 8 <= self.output_px <= MAX_SENSOR_PX or not 8 <= self.crop_px <= MAX_SENSOR_PX:
            raise ValueError(f"camera output_px {self.output_px} and crop_px {self.crop_px} "
                             f"must lie in 8..{MAX_SENSOR_PX}")
        inside = (self.crop_top_px >= 0 and self.crop_left_px >= 0
                  and self.crop_top_px + self.crop_px <= self.height_px
                  and self.crop_left_px + self.crop_px <= self.width_px)
        holds = (self.crop_top_px <= 0 and self.crop_left_px <= 0
                 and self.crop_top_px + self.crop_px >= self.height_px
                 and self.crop_left_px + self.crop_px >= self.width_px)
        if not (inside or holds):
            raise ValueError("the crop window must lie inside the sensor image or hold it")
        if not -80.0 <= self.pitch_deg <= 80.0:
            raise ValueError(f"camera pitch {self.pitch_deg} deg outside [-80, 80]")
        if self.mount_z_m <= 0.0 or self.near_m <= 0.0 or self.draw_distance_m <= self.near_m:
            raise ValueError("mount_z_m, near_m must be positive and draw_distance_m > near_m")

    @property
    def scale(self) -> float:
        """Output pixels per crop pixel."""
        return self.output_px / self.crop_px

    @property
    def focal_px(self) -> float:
        """Focal length in output pixels: width / (2 tan(hfov / 2)) times the scale."""
        return self.width_px / (2.0 * math.tan(math.radians(self.hfov_deg) / 2.0)) * self.scale

    @property
    def principal_px(self) -> tuple[float, float]:
        """Principal point (column, row) in output pixels (pixel centres at integers).

        The sensor's principal point is (width/2, height/2) as in CARLA; a crop pixel
        index i maps to output coordinate (i + 0.5) * scale - 0.5."""
        cu = self.width_px / 2.0 - self.crop_left_px
        cv = self.height_px / 2.0 - self.crop_top_px
        return (cu + 0.5) * self.scale - 0.5, (cv + 0.5) * self.scale - 0.5


@dataclass(frozen=True, slots=True)
class LidarConfig:
    """Rotating 64-beam LiDAR, CARLA ``sensor.lidar.ray_cast`` semantics.

    Channels are spaced uniformly in elevation from ``upper_fov_deg`` to
    ``lower_fov_deg``. One revolution at ``rotation_hz`` in a ``sim_rate_hz`` simulation
    spans sim_rate / rotation ticks (2: half a sweep per tick). Azimuth columns per
    revolution = points_per_s / (rotation_hz * channels). Each point is dropped with
    probability ``dropoff_general`` and, below ``dropoff_intensity_limit``, with the extra
    intensity-based probability of CARLA. ``noise_std_m`` is Gaussian range noise along
    the ray (CARLA's noise_stddev; 0 in the Leaderboard rig).
    """

    channels: int = LIDAR_CHANNELS
    upper_fov_deg: float = LIDAR_UPPER_FOV_DEG
    lower_fov_deg: float = LIDAR_LOWER_FOV_DEG
    range_m: float = LIDAR_RANGE_M
    mount_m: tuple[float, float, float] = LIDAR_MOUNT_M
    rotation_hz: float = LIDAR_ROTATION_HZ
    sim_rate_hz: float = SIM_RATE_HZ
    points_per_s: int = LIDAR_POINTS_PER_S
    dropoff_general: float = LIDAR_DROPOFF_GENERAL
    dropoff_intensity_limit: float = LIDAR_DROPOFF_INTENSITY_LIMIT
    dropoff_zero_intensity: float = LIDAR_DROPOFF_ZERO_INTENSITY
    atmosphere_attenuation: float = LIDAR_ATMOSPHERE_ATTENUATION
    noise_std_m: float = 0.0

    def __post_init__(self) -> None:
        if self.channels < 1 or self.upper_fov_deg <= self.lower_fov_deg:
            raise ValueError("need channels >= 1 and upper_fov_deg > lower_fov_deg")
        if self.range_m <= 0.0 or self.mount_m[2] <= 0.0:
            raise ValueError("range_m and the mount height must be positive")
        if self.rotation_hz <= 0.0 or self.sim_rate_hz < self.rotation_hz:
            raise ValueError("need 0 < rotation_hz <= sim_rate_hz")
        if not (0.0 <= self.dropoff_general < 1.0 and 0.0 <= self.dropoff_zero_intensity <= 1.0):
            raise ValueError("dropoff probabilities must lie in [0, 1)")
        if self.noise_std_m < 0.0 or self.columns_per_revolution < 2:
            raise ValueError("noise_std_m must be >= 0 and points_per_s large enough")

    @property
    def ticks_per_revolution(self) -> int:
        """Simulation ticks per revolution (2 for 10 Hz in a 20 Hz simulation)."""
        return max(1, round(self.sim_rate_hz / self.rotation_hz))

    @property
    def columns_per_revolution(self) -> int:
        """Azimuth steps per revolution (937 for the Leaderboard rig: 0.38 deg)."""
        return int(self.points_per_s / (self.rotation_hz * self.channels))


@dataclass(frozen=True, slots=True)
class BevConfig:
    """LiDAR bird's-eye-view histogram, TransFuser's ``lidar_to_histogram_features``.

    Covers ``ahead_m`` in front of ``origin_x_m`` (the LiDAR mount, as the original
    works in the sensor frame) and ``side_m`` to each side, at ``pixels`` x ``pixels``.
    Row 0 is the far edge (x = origin + ahead), the last row the near edge; column 0 is
    ``side_m`` to the left (y = +side), the last column to the right: the image reads
    like a top-down view with forward up, consistent with the camera's left/right.
    Channel 0 holds points at or below ``height_threshold_m`` above the ground under the
    ego, channel 1 those above; counts are clipped at ``clip_count`` and divided by it.

    The cvpr2021 code bins lateral positions over -32..33 m (transfuser issue #113),
    squeezing 65 m into 256 columns; here the lateral bins span exactly -side..+side.
    """

    pixels: int = BEV_PIXELS
    ahead_m: float = BEV_AHEAD_M
    side_m: float = BEV_SIDE_M
    origin_x_m: float = LIDAR_MOUNT_M[0]
    height_threshold_m: float = BEV_HEIGHT_THRESHOLD_M
    clip_count: int = BEV_CLIP_COUNT

    def __post_init__(self) -> None:
        if not 8 <= self.pixels <= MAX_SENSOR_PX or self.ahead_m <= 0.0 or self.side_m <= 0.0:
            raise ValueError(f"BEV pixels {self.pixels} must lie in 8..{MAX_SENSOR_PX} and "
                             "the extents be positive")
        if not 1 <= self.clip_count <= 255:
            raise ValueError("clip_count must lie in [1, 255] (stored as uint8)")

    @property
    def rows_per_m(self) -> float:
        """Longitudinal resolution [px/m] (8 at the default 256 px over 32 m)."""
        return self.pixels / self.ahead_m

    @property
    def cols_per_m(self) -> float:
        """Lateral resolution [px/m] (8 at the default 256 px over 2 x 16 m)."""
        return self.pixels / (2.0 * self.side_m)


@dataclass(frozen=True, slots=True)
class TopDownConfig:
    """Ego-centred semantic top-down view: ``pixels`` square at ``pixels_per_m``, with the
    ego ``ego_row_frac`` of the way down (0.5 = centre), forward up, left on the left."""

    pixels: int = 256
    pixels_per_m: float = 4.0
    ego_row_frac: float = 0.5

    def __post_init__(self) -> None:
        if self.pixels < 8 or self.pixels_per_m <= 0.0 or not 0.0 <= self.ego_row_frac <= 1.0:
            raise ValueError("pixels >= 8, pixels_per_m > 0 and ego_row_frac in [0, 1]")
