"""Adapters between the sensors and the pipeline: the collector's rig and the rollout's
sensor source for learned agents.

* :class:`SensorRig` renders what a dataset stores at a recorded frame: the camera crop
  and the LiDAR BEV counts of the last revolution (previous tick's half + this tick's).
* :func:`sensor_source_factory` gives ``pipeline.rollout.run_route`` a factory
  ``(route, geometry) -> SensorSource``; the source is called every tick, sweeps the
  LiDAR every tick (half a revolution each) and returns a full
  :class:`sensors.frame.SensorFrame`, with the target point and command from the
  route as TransFuser's agent computes them (RoutePlanner(4 m, 50 m) over the plan
  downsampled to a point every 50 m and at every command or lane change).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from networks.frames import world_to_ego
from networks.geometry import MapGeometry
from networks.routing.plan import DenseRoute, RoadOption, downsample_indices
from sensors.bev import (
    bev_far_m,
    bev_from_counts,
    bev_window_rad,
    moving_reach_m,
    revolution_casts,
)
from sensors.camera import render_camera
from sensors.config import BevConfig, CameraConfig, LidarConfig
from sensors.errors import NoEgoError
from sensors.frame import SensorFrame, make_sensor_frame
from sensors.lidar import Lidar, LidarSweep, combine_sweeps, lidar_sweep, sweeps_bev_counts
from sumo_bridge.snapshot import (
    ACTOR_REACH_M,
    EGO_TICK_MOTION_M,
    ActorRegion,
    EgoState,
    Snapshot,
)

AGENT_PLANNER_MIN_M = 4.0  # TransFuser cvpr2021 transfuser_agent: RoutePlanner(4.0, 50.0)
AGENT_PLANNER_MAX_M = 50.0
REGION_SLACK_M = 1.0  # ours: actor regions reach this much beyond what a sensor uses


class SensorRig:
    """Camera and LiDAR at a model preset's resolution (defaults: TransFuser's 256/256)."""

    def __init__(self, image_px: int = 256, bev_px: int = 256, *,
                 lidar: LidarConfig | None = None) -> None:
        self.camera_config = CameraConfig(output_px=image_px)
        self.bev_config = BevConfig(pixels=bev_px)
        self.lidar_config = lidar or LidarConfig()

    def camera(self, snapshot: Snapshot, geometry: MapGeometry) -> npt.NDArray[np.uint8]:
        """(image_px, image_px, 3) uint8 RGB."""
        return render_camera(snapshot, geometry, self.camera_config)

    def camera_region(self, ego: EgoState, moved_m: float = 0.0) -> ActorRegion:
        """Every actor the camera draws when mounted on ``ego`` or on a pose up to
        ``moved_m`` [m] from it: boxes with their centre within the draw distance of the
        camera, brake lamps with any of their footprint within it."""
        cfg = self.camera_config
        return ActorRegion.disc(ego.position, cfg.draw_distance_m + abs(cfg.mount_x_m)
                                + moved_m + ACTOR_REACH_M + REGION_SLACK_M)

    def lidar_region(self, ego: EgoState, moved_m: float = 0.0) -> ActorRegion:
        """Every actor that can put a point into the BEV (or hide one) when the LiDAR is on
        ``ego`` or a pose up to ``moved_m`` [m] from it: the BEV rectangle and the sensor
        lie in a disc around the ego, so the ray from the sensor to any BEV point does too,
        and what it hits or passes touches that disc."""
        mount = self.lidar_config.mount_m
        far = max(bev_far_m(self.bev_config, (0.0, 0.0)), math.hypot(mount[0], mount[1]))
        return ActorRegion.disc(ego.position, far + moved_m + ACTOR_REACH_M + REGION_SLACK_M)

    @property
    def bev_window_rad(self) -> float | None:
        """The azimuth window that holds every point the BEV can use whatever the ego did
        in the last tick (sensors.bev), for sweeps made before the next pose is known."""
        return bev_window_rad(self.bev_config, self.lidar_config)

    @property
    def bev_reach_m(self) -> float:
        """The reach (sensors.bev) that keeps every point the BEV can use, at this tick's
        pose or at those of the later ticks of the revolution that reuse the sweep (each up
        to EGO_TICK_MOTION_M on, turned any way), for sweeps made before those are known."""
        later = self.lidar_config.ticks_per_revolution - 1
        return moving_reach_m(self.bev_config, self.lidar_config, later * EGO_TICK_MOTION_M)

    def _revolution(self, previous: Snapshot, snapshot: Snapshot, geometry: MapGeometry,
                    rng: np.random.Generator, windows: tuple[float | None, float | None],
                    reaches: tuple[float | None, float | None]) -> list[LidarSweep]:
        """The previous tick's half sweep and this tick's (see :meth:`lidar_points`)."""
        sweeps = []
        for snap, window, reach in zip((previous, snapshot), windows, reaches, strict=True):
            if snap.ego is None:
                raise NoEgoError("the snapshot has no ego vehicle to mount the LiDAR on")
            pts = lidar_sweep(snap, geometry, self.lidar_config, rng, phase=snap.tick,
                              window_rad=window, reach_m=reach)
            sweeps.append(LidarSweep(pts, np.asarray(snap.ego.position, float),
                                     float(snap.ego.yaw_rad), snap.tick))
        return sweeps

    def lidar_points(self, previous: Snapshot, snapshot: Snapshot, geometry: MapGeometry,
                     rng: np.random.Generator,
                     windows: tuple[float | None, float | None] = (None, None),
                     reaches: tuple[float | None, float | None] = (None, None)
                     ) -> npt.NDArray[np.float32]:
        """The revolution ending at ``snapshot`` (N, 4): the previous tick's half, moved into
        this tick's ego frame, and this tick's half; ``windows`` (previous, this) cast only
        the rays that far either side of ahead and ``reaches`` keep only the points that
        near the sensor (see ``lidar_sweep``; None: all)."""
        return combine_sweeps(self._revolution(previous, snapshot, geometry, rng, windows,
                                               reaches))

    def lidar_counts(self, previous: Snapshot, snapshot: Snapshot, geometry: MapGeometry,
                     rng: np.random.Generator) -> npt.NDArray[np.uint8]:
        """BEV counts (2, bev_px, bev_px) uint8 clipped at 5 (the dataset's ``lidar_bev``)."""
        if previous.ego is None or snapshot.ego is None:
            raise NoEgoError("the snapshot has no ego vehicle to mount the LiDAR on")
        windows, reaches = revolution_casts(self.bev_config, self.lidar_config, previous.ego,
                                            snapshot.ego)
        return sweeps_bev_counts(self._revolution(previous, snapshot, geometry, rng, windows,
                                                  reaches), self.bev_config)


def _always(tick: int) -> bool:
    return True


class RouteTarget:
    """The target point and command TransFuser's agent takes from its route:
    RoutePlanner(AGENT_PLANNER_MIN_M, AGENT_PLANNER_MAX_M) over the global plan (the
    Leaderboard's downsampled route). :meth:`update` steps it to the ego's position; until
    the first update they are the plan's second point's."""

    def __init__(self, route: DenseRoute) -> None:
        from networks.routing.plan import RoutePlanner

        self.route = route
        self._plan = downsample_indices(route)
        self._planner = RoutePlanner(route.points[self._plan], AGENT_PLANNER_MIN_M,
                                     AGENT_PLANNER_MAX_M)
        self._set(int(self._plan[min(1, len(self._plan) - 1)]))

    def _set(self, k: int) -> None:
        self.target_point_world = self.route.points[k]
        self.command = RoadOption(int(self.route.commands[k]))

    def update(self, position: npt.ArrayLike) -> None:
        self._set(int(self._plan[self._planner.step(np.asarray(position, dtype=np.float64))]))


class RouteSensorSource:
    """Per-route SensorSource: call it every tick with the new snapshot."""

    def __init__(self, route: DenseRoute, geometry: MapGeometry, rig: SensorRig,
                 rng: np.random.Generator,
                 reads_camera: Callable[[int], bool] | None = None,
                 reads_lidar: Callable[[int], bool] | None = None) -> None:
        self.route, self.geometry, self.rig = route, geometry, rig
        self._target = RouteTarget(route)
        self._lidar = Lidar(rig.lidar_config, rng, rig.bev_window_rad,
                            rig.bev_reach_m)  # feeds the BEV only
        # An agent that looks at the camera only at some calls (TransFuser runs its network
        # every 2nd tick) gets the last image in between instead of a new render.
        self._reads_camera, self._calls = reads_camera or _always, 0
        self._camera: npt.NDArray[np.uint8] | None = None
        # Likewise the LiDAR BEV: the sweep runs every tick (each is half a revolution the
        # next BEV uses), the histogram only where the agent reads it.
        self._reads_lidar = reads_lidar or _always
        self._bev: npt.NDArray[np.float32] | None = None

    def actor_region(self, tick: int, ego: EgoState) -> ActorRegion:
        """The actors the next call looks at: the LiDAR's (its half sweep is used again at
        the next tick's pose) and, when it renders the camera, the camera's."""
        lidar = self.rig.lidar_region(ego, EGO_TICK_MOTION_M)
        if self._camera is not None and not self._reads_camera(self._calls):
            return lidar
        return lidar | self.rig.camera_region(ego)

    def __call__(self, snapshot: Snapshot, tick: int) -> SensorFrame:
        ego = snapshot.ego
        if ego is None:
            raise NoEgoError("the snapshot has no ego vehicle")
        self._lidar.step(snapshot, self.geometry)
        self._target.update(ego.position)
        target = world_to_ego(self._target.target_point_world[None], ego.position,
                              ego.yaw_rad)[0]
        if self._camera is None or self._reads_camera(self._calls):
            self._camera = self.rig.camera(snapshot, self.geometry)
        if self._bev is None or self._reads_lidar(self._calls):
            self._bev = bev_from_counts(self._lidar.bev_counts(self.rig.bev_config),
                                        self.rig.bev_config)
        self._calls += 1
        return make_sensor_frame(snapshot, self.geometry, camera=self.rig.camera_config,
                                 bev=self.rig.bev_config, target_point=target,
                                 command=self._target.command,
                                 camera_image=self._camera, bev_image=self._bev)


def sensor_source_factory(agent: Any) -> Callable[[DenseRoute, MapGeometry], RouteSensorSource]:
    """Factory for ``run_route``: sources at the agent's ``sensor_resolution`` (camera_px,
    bev_px) when it has one, else 256/256. LiDAR noise is seeded per route id."""
    res = getattr(agent, "sensor_resolution", None)
    rig = SensorRig(getattr(res, "camera_px", 256), getattr(res, "bev_px", 256))
    reads_camera = getattr(agent, "reads_camera", None)  # tick -> bool; else every tick
    reads_lidar = getattr(agent, "reads_lidar", None)

    def factory(route: DenseRoute, geometry: MapGeometry) -> RouteSensorSource:
        seed = zlib.crc32(route.spec.route_id.encode())
        return RouteSensorSource(route, geometry, rig, np.random.default_rng([seed, 3]),
                                 reads_camera, reads_lidar)

    return factory
