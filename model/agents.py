"""The one agent interface the expert and learned agents share.

Each tick the rollout gives an agent an :class:`AgentInput` holding only what that agent
may see: privileged agents (the expert) get the snapshot, the map geometry and the dense
route; learned agents get sensor outputs, speed, compass, target point and command.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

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
