"""The learned driving agent: TransFuser on the rendered sensors, PID control every tick.

The network runs every second tick (10 Hz at the 20 Hz simulation, as TransFuser's
agent); the PID controllers of :mod:`model.controller` run every tick on the latest
predicted waypoints. ``sensor_resolution`` tells the rollout at which size to render.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from model.checkpoint import load_model
from model.config import SensorResolution
from model.controller import ControllerConfig, WaypointController
from model.inputs import batch_inputs, camera_to_input
from model.transfuser import TransFuser
from pipeline.agents import AgentInput
from pipeline.plan import DenseRoute
from sumo_bridge.snapshot import Control

NETWORK_EVERY_TICKS = 2  # TransFuser agent: inference every 2nd tick, PID every tick
INFERENCE_THREADS = 1  # evaluation runs one agent per process, one process per core


class TransFuserAgent:
    """Agent protocol (pipeline/agents.py): privileged=False, needs_sensors=True."""

    privileged = False
    needs_sensors = True

    def __init__(self, model: TransFuser, controller: ControllerConfig | None = None) -> None:
        self.model = model.eval()
        self.sensor_resolution: SensorResolution = model.config.sensors
        self.controller = WaypointController(controller)
        self.waypoints: npt.NDArray[np.float64] | None = None  # (4, 2) [m] ego frame
        self._ticks = 0

    def reset(self, route: DenseRoute, rng: np.random.Generator) -> None:
        self.controller.reset()
        self.waypoints = None
        self._ticks = 0

    def act(self, observation: AgentInput) -> Control:
        frame = observation.sensors
        if frame is None:
            raise ValueError("TransFuserAgent needs sensors, the rollout gave none")
        if self.waypoints is None or self._ticks % NETWORK_EVERY_TICKS == 0:
            self.waypoints = self.predict(frame.camera, frame.lidar_bev, frame.target_point,
                                          frame.speed_mps)
        self._ticks += 1
        return self.controller.from_waypoints(self.waypoints, frame.speed_mps)

    @torch.no_grad()
    def predict(
        self,
        camera: npt.NDArray[np.uint8],
        lidar_bev: npt.NDArray[np.float32],
        target_point: npt.NDArray[np.floating],
        speed_mps: float,
    ) -> npt.NDArray[np.float64]:
        """Waypoints (4, 2) [m] ego frame from camera (H, W, 3) uint8, BEV (2, H, W) in
        [0, 1], target point (2,) [m] ego frame and speed [m/s]."""
        res = self.sensor_resolution
        if camera.shape != (res.camera_px, res.camera_px, 3):
            raise ValueError(f"camera is {camera.shape}, the model expects "
                             f"({res.camera_px}, {res.camera_px}, 3)")
        if lidar_bev.shape[-2:] != (res.bev_px, res.bev_px):
            raise ValueError(f"lidar_bev is {lidar_bev.shape}, the model expects "
                             f"(2, {res.bev_px}, {res.bev_px})")
        inputs = batch_inputs(camera_to_input(camera), lidar_bev, target_point, speed_mps)
        out = self.model(inputs["image"], inputs["lidar"], inputs["target_point"],
                         inputs["speed"])
        return out[0].numpy().astype(np.float64)


def load_agent(path: Path | str, *, threads: int | None = INFERENCE_THREADS) -> TransFuserAgent:
    """A TransFuserAgent from a checkpoint file (CheckpointError if it is bad). ``threads``
    sets torch's intra-op threads for this process (None leaves it)."""
    if threads is not None:
        torch.set_num_threads(threads)
    model, _ = load_model(path)
    return TransFuserAgent(model)
