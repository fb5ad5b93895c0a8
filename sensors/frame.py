"""What a learned agent sees in one tick, made from a snapshot: :class:`SensorFrame`.

The sensor half of the agent interface (:mod:`model.agents`), owned here, below every agent."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry
from networks.routing.plan import RoadOption
from sensors.bev import lidar_bev
from sensors.camera import render_camera
from sensors.config import BevConfig, CameraConfig
from sensors.measurements import measure
from sumo_bridge.snapshot import Snapshot


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """What a learned agent sees. camera (H, W, 3) uint8 RGB centre crop; lidar_bev
    (2, H, W) float32 in [0, 1]; speed [m/s]; compass [rad] (world yaw); target_point (2,)
    [m] in the ego frame; command the high-level RoadOption."""

    camera: npt.NDArray[np.uint8]
    lidar_bev: npt.NDArray[np.float32]
    speed_mps: float
    compass_rad: float
    target_point: npt.NDArray[np.float64]
    command: RoadOption


def make_sensor_frame(snapshot: Snapshot, geometry: MapGeometry, *, camera: CameraConfig,
                      bev: BevConfig, target_point: npt.NDArray, command: RoadOption,
                      lidar_points: npt.NDArray | None = None,
                      camera_image: npt.NDArray[np.uint8] | None = None,
                      bev_image: npt.NDArray[np.float32] | None = None) -> SensorFrame:
    """Camera crop, LiDAR BEV, speed, compass, target point (2,) [m] ego frame, command.

    ``lidar_points`` (N, 4) ego frame: the combined last revolution, e.g.
    :meth:`sensors.lidar.Lidar.points` after :meth:`sensors.lidar.Lidar.step` this tick.
    ``camera_image`` and ``bev_image`` reuse a camera image or BEV made earlier instead of
    making them (then ``lidar_points`` may be None)."""
    m = measure(snapshot)
    image = camera_image if camera_image is not None else render_camera(snapshot, geometry,
                                                                        camera)
    if bev_image is None:
        if lidar_points is None:
            raise ValueError("make_sensor_frame needs lidar_points or a bev_image")
        bev_image = lidar_bev(lidar_points, bev)
    return SensorFrame(camera=image,
                       lidar_bev=bev_image, speed_mps=m.speed_mps,
                       compass_rad=m.compass_rad,
                       target_point=np.asarray(target_point, dtype=np.float64).reshape(2),
                       command=RoadOption(command))
