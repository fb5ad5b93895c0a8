"""Run one agent along one planned route in a fresh SUMO session.

The rollout is the single closed loop that collection and evaluation share: it opens a
:class:`sumo_bridge.session.Session`, places the ego at the route start, gives the agent
each tick what its privileges allow, applies its control, and tells every observer about
the new snapshot. Observers (the recorder, the route monitor) decide when the route ends.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from model.agents import Agent, AgentInput
from networks.geometry import MapGeometry
from networks.routing.plan import DenseRoute
from sensors.frame import SensorFrame
from sumo_bridge.snapshot import (
    SIM_STEP_S,
    ActorRegion,
    Control,
    EgoState,
    Interest,
    Snapshot,
)


@dataclass(frozen=True, slots=True)
class RolloutConfig:
    """How the world around the ego is populated. vehicles None = the town's Leaderboard
    density; scenario_rate_per_km scenario actors per km of route; max_time_s None = the
    Leaderboard timeout (observers may end a route sooner); actor_regions: each tick read
    only the actors that the agent, observers and sensors say they look at (see
    :func:`snapshot_interest`)."""

    vehicles: int | None = None
    pedestrians: int = 40
    scenario_rate_per_km: float = 1.0
    max_time_s: float | None = None
    actor_regions: bool = True  # False: read every actor every tick (what regions must match)

    def __post_init__(self) -> None:
        if self.vehicles is not None and self.vehicles < 0:
            raise ValueError(f"vehicles must be >= 0, got {self.vehicles}")
        if self.pedestrians < 0 or self.scenario_rate_per_km < 0:
            raise ValueError("pedestrians and scenario_rate_per_km must be >= 0")


class TickObserver(Protocol):
    def on_start(self, route: DenseRoute, geometry: MapGeometry, first: Snapshot) -> None: ...

    def on_tick(self, snapshot: Snapshot, control: Control) -> str | None: ...


@dataclass(frozen=True, slots=True)
class RolloutResult:
    route_id: str
    seed: int
    ticks: int
    sim_time_s: float
    end_reason: str
    wall_s: float
    extra: dict[str, float] = field(default_factory=dict)


class SensorSource(Protocol):
    """Turns a snapshot into the SensorFrame a learned agent sees (see sensors/)."""

    def __call__(self, snapshot: Snapshot, tick: int) -> SensorFrame: ...


def run_route(
    route: DenseRoute,
    agent: Agent,
    seed: int,
    config: RolloutConfig,
    observers: Sequence[TickObserver] = (),
    sensor_source_factory: Callable[[DenseRoute, MapGeometry], SensorSource] | None = None,
) -> RolloutResult:
    """Drive ``agent`` along ``route`` in a new session seeded with ``seed``."""
    from sumo_bridge.session import Session, SessionConfig

    session_config = SessionConfig(
        town=route.spec.town, seed=seed, vehicles=config.vehicles, pedestrians=config.pedestrians
    )
    from pipeline.evaluation.criteria import (
        route_time_limit_s,
    )  # the Leaderboard timeout, owned there

    max_time_s = (config.max_time_s if config.max_time_s is not None
                  else route_time_limit_s(route.length_m))
    started = time.perf_counter()
    rng = np.random.default_rng([seed, _stable_hash(route.spec.route_id)])
    with Session(session_config) as session:
        geometry = session.geometry
        snapshot = session.add_ego(route.lane_ids[0], _start_offset(route, geometry), route.edges)
        if config.scenario_rate_per_km > 0:
            session.add_scenarios(
                route.points, route.lane_ids, config.scenario_rate_per_km,
                np.random.default_rng([seed, 1, _stable_hash(route.spec.route_id)]),
            )
        agent.reset(route, rng)
        try:  # from here on the agent hears when the route is over
            for observer in observers:
                observer.on_start(route, geometry, snapshot)
            sensors = (sensor_source_factory(route, geometry)
                       if agent.needs_sensors and sensor_source_factory else None)
            readers: list[object] = [*observers, *([sensors] if sensors else [])]
            if agent.privileged:
                readers.append(agent)
            interest = snapshot_interest(readers) if config.actor_regions else None
            end_reason = "route_timeout"
            while snapshot.time_s < max_time_s:
                observation = AgentInput(
                    tick=snapshot.tick,
                    time_s=snapshot.time_s,
                    sensors=sensors(snapshot, snapshot.tick) if sensors else None,
                    snapshot=snapshot if agent.privileged else None,
                    geometry=geometry if agent.privileged else None,
                    route=route if agent.privileged else None,
                )
                control = agent.act(observation)
                snapshot = session.step(control, interest)
                reasons = [r for r in (o.on_tick(snapshot, control) for o in observers) if r]
                if reasons:
                    end_reason = reasons[0]
                    break
        finally:
            destroy = getattr(agent, "destroy", None)  # optional: the route is over
            if destroy is not None:
                destroy()
    return RolloutResult(
        route_id=route.spec.route_id,
        seed=seed,
        ticks=snapshot.tick,
        sim_time_s=snapshot.time_s,
        end_reason=end_reason,
        wall_s=time.perf_counter() - started,
    )


def snapshot_interest(readers: Sequence[object]) -> Interest | None:
    """What the readers of the next snapshot look at: the union of the regions each gives
    from an ``actor_region(tick, ego) -> ActorRegion | None`` method. One without that
    method (or returning None) needs every actor, and so does the result."""
    regions: list[Callable[[int, EgoState], ActorRegion | None]] = []
    for reader in readers:
        region = getattr(reader, "actor_region", None)
        if region is None:
            return None
        regions.append(region)

    def interest(tick: int, ego: EgoState) -> ActorRegion | None:
        return ActorRegion.union([region(tick, ego) for region in regions])

    return interest


def _start_offset(route: DenseRoute, geometry: MapGeometry) -> float:
    """Arc length of the route's first point along its first lane [m]."""
    lane = next(lane for lane in geometry.lanes if lane.id == route.lane_ids[0])
    line = lane.centreline
    seg = np.diff(line, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    rel = route.points[0] - line[:-1]
    t = np.clip(np.einsum("ij,ij->i", rel, seg) / np.maximum(seg_len**2, 1e-9), 0.0, 1.0)
    dist = np.linalg.norm(line[:-1] + seg * t[:, None] - route.points[0], axis=1)
    i = int(np.argmin(dist))
    return float(np.sum(seg_len[:i]) + t[i] * seg_len[i])


def _stable_hash(text: str) -> int:
    """A process-independent 32-bit hash (Python's hash() is salted per process)."""
    value = 2166136261
    for byte in text.encode():
        value = ((value ^ byte) * 16777619) & 0xFFFFFFFF
    return value


__all__ = ["RolloutConfig", "RolloutResult", "TickObserver", "run_route", "SIM_STEP_S"]
