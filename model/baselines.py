"""Trivial agents to put the learned agent's scores in context."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.agents import AgentInput
from networks.routing.plan import DenseRoute
from sumo_bridge.snapshot import Control

CONSTANT_THROTTLE = 0.3  # ~1 m/s^2 with the bridge's 3.5 m/s^2 full throttle: keeps accelerating


@dataclass(slots=True)
class ConstantThrottleAgent:
    """Drives straight ahead (steer 0) at a fixed throttle, never brakes. Sees nothing."""

    throttle: float = CONSTANT_THROTTLE
    privileged: bool = False
    needs_sensors: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.throttle <= 1.0:
            raise ValueError(f"throttle {self.throttle} outside [0, 1]")

    def reset(self, route: DenseRoute, rng: np.random.Generator) -> None:
        return None

    def act(self, observation: AgentInput) -> Control:
        return Control(steer=0.0, throttle=self.throttle, brake=0.0)


BASELINES = {"constant-throttle": ConstantThrottleAgent}


def make_baseline(name: str) -> ConstantThrottleAgent:
    """A baseline agent by name (``constant-throttle``); ValueError lists the names."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline agent {name!r} (have {sorted(BASELINES)})")
    return BASELINES[name]()
