"""The Leaderboard 1.0 agent base class, as agent files import it::

    from leaderboard.autoagents import autonomous_agent

    class MyAgent(autonomous_agent.AutonomousAgent):
        def setup(self, path_to_conf_file): ...
        def sensors(self): return [{"type": "sensor.camera.rgb", "id": "rgb", ...}]
        def run_step(self, input_data, timestamp): return carla.VehicleControl(...)

The constructor takes the ``--agent-config`` path and calls ``setup`` with it; the adapter
then hands the route to ``set_global_plan`` (GPS and CARLA-world plans, which this class
keeps downsampled to a point every 50 m and at every command change, as the Leaderboard's
does, in ``_global_plan`` and ``_global_plan_world_coord``), calls ``run_step`` every tick
with ``input_data[sensor id] = (frame, data)`` and ``destroy`` when the route is over.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np

from networks.routing.plan import downsample_plan
from pipeline.leaderboard.carla_api import Transform, VehicleControl


class Track(enum.Enum):
    SENSORS = "SENSORS"
    MAP = "MAP"


class AutonomousAgent:
    """Base class of every Leaderboard agent."""

    def __init__(self, path_to_conf_file: str) -> None:
        self.track = Track.SENSORS
        self._global_plan: list[tuple[dict[str, float], Any]] | None = None
        self._global_plan_world_coord: list[tuple[Transform, Any]] | None = None
        self.wallclock_t0 = None
        self.setup(path_to_conf_file)

    def setup(self, path_to_conf_file: str) -> None:
        """Load what the agent needs (its configuration file, its network)."""

    def sensors(self) -> list[dict[str, Any]]:
        """The sensor suite: a list of specs with 'type', 'id' and the type's fields."""
        return []

    def run_step(self, input_data: dict[str, Any], timestamp: float) -> VehicleControl:
        """One tick's control."""
        return VehicleControl()

    def destroy(self) -> None:
        """Release what the agent holds; the route is over."""

    def set_global_plan(self, global_plan_gps: list[tuple[dict[str, float], Any]],
                        global_plan_world_coord: list[tuple[Transform, Any]]) -> None:
        """Keep the plan downsampled as the Leaderboard's base class does."""
        points = np.array([[t.location.x, t.location.y] for t, _ in global_plan_world_coord],
                          dtype=np.float64).reshape(-1, 2)
        keep = downsample_plan(points, [int(option) for _, option in global_plan_world_coord])
        self._global_plan_world_coord = [global_plan_world_coord[i] for i in keep]
        self._global_plan = [global_plan_gps[i] for i in keep]


__all__ = ["AutonomousAgent", "Track"]
