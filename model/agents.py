"""The one agent interface the expert and learned agents share.

Each tick the rollout gives an agent an :class:`AgentInput` holding only what that agent
may see: privileged agents (the expert) get the snapshot, the map geometry and the dense
route; learned agents get sensor outputs, speed, compass, target point and command.
:class:`NetInput` is what a learned agent hands its network for one tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from model.config import ModelConfig
from networks.geometry import MapGeometry
from networks.routing.plan import DenseRoute
from sensors.frame import SensorFrame
from sumo_bridge.snapshot import Control, Snapshot

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class AgentInput:
    tick: int
    time_s: float
    sensors: SensorFrame | None  # None for privileged agents that do not ask for sensors
    snapshot: Snapshot | None  # None for non-privileged agents
    geometry: MapGeometry | None  # None for non-privileged agents
    route: DenseRoute | None  # None for non-privileged agents


class Agent(Protocol):
    """``privileged`` agents get the snapshot; ``needs_sensors`` agents get rendered sensors.
    ``reset`` starts each route, ``act`` runs every tick, and an agent may also have a
    ``destroy()`` that the rollout calls when the route is over, however it ended (as the
    Leaderboard calls its agents' ``destroy``)."""

    privileged: bool
    needs_sensors: bool

    def reset(self, route: DenseRoute, rng: np.random.Generator) -> None: ...

    def act(self, observation: AgentInput) -> Control: ...


@dataclass(frozen=True, slots=True)
class NetInput:
    """One sample as the agent has it: camera (H, W, 3) uint8 RGB, LiDAR BEV (C, H, W)
    float32 in [0, 1], target point (2,) [m] ego frame, speed [m/s]."""

    camera: npt.NDArray[np.uint8]
    lidar_bev: npt.NDArray[np.float32]
    target_point: npt.NDArray[np.floating]
    speed_mps: float


def check_input(sample: NetInput, config: ModelConfig) -> None:
    """ValueError naming the sensor whose size is not the model's."""
    res = config.sensors
    if sample.camera.shape != (res.camera_px, res.camera_px, 3):
        raise ValueError(f"camera is {sample.camera.shape}, the model expects "
                         f"({res.camera_px}, {res.camera_px}, 3)")
    if sample.lidar_bev.shape != (config.lidar_channels, res.bev_px, res.bev_px):
        raise ValueError(f"lidar_bev is {sample.lidar_bev.shape}, the model expects "
                         f"({config.lidar_channels}, {res.bev_px}, {res.bev_px})")
