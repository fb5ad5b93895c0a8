"""Run one agent along one planned route in a fresh SUMO session.

The rollout is the single closed loop that collection and evaluation share: it opens a
:class:`sumo_bridge.session.Session`, places the ego at the route start, gives the agent
each tick what its privileges allow, applies its control, and tells every observer about
the new snapshot. Observers (the recorder, the route monitor) decide when the route ends.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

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

MAX_SCENARIO_RATE_PER_KM = 100.0  # ours: a scenario actor every 10 m is the densest asked


@dataclass(frozen=True, slots=True)
class RolloutConfig:
    """How the world around the ego is populated. vehicles None = the town's Leaderboard
    density; scenario_rate_per_km scenario actors per km of route; max_time_s None = the
    Leaderboard timeout (observers may end a route sooner); actor_regions: each tick read
    only the actors that the agent, observers and sensors say they look at (see
    :func:`snapshot_interest`). scenario_file: a Leaderboard 1.0 scenario JSON whose
    triggers on the route place the scenario actors instead of the rate; scenario_town the
    town it is read for (None: the route's own; an imported CARLA town reads CARLA's name)."""

    vehicles: int | None = None
    pedestrians: int = 40
    scenario_rate_per_km: float = 1.0
    max_time_s: float | None = None
    actor_regions: bool = True  # False: read every actor every tick (what regions must match)
    scenario_file: str | None = None
    scenario_town: str | None = None

    def __post_init__(self) -> None:
        if self.vehicles is not None and self.vehicles < 0:
            raise ValueError(f"vehicles must be >= 0, got {self.vehicles}")
        if self.pedestrians < 0 or self.scenario_rate_per_km < 0:
            raise ValueError("pedestrians and scenario_rate_per_km must be >= 0")
        if not self.scenario_rate_per_km <= MAX_SCENARIO_RATE_PER_KM:  # nan too
            raise ValueError(f"scenario rate {self.scenario_rate_per_km} per km outside 0.."
                             f"{MAX_SCENARIO_RATE_PER_KM:g} (one scenario every 10 m)")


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
    scenarios: tuple[dict[str, Any], ...] = ()  # a scenario file's triggers on the route
    crash: BaseException | None = None  # what the agent raised mid-drive (run_route's stop_on)
    end_crash: BaseException | None = None  # what its destroy raised once the route was over


class SensorSource(Protocol):
    """Turns a snapshot into the SensorFrame a learned agent sees (see sensors/)."""

    def __call__(self, snapshot: Snapshot, tick: int) -> SensorFrame: ...


class Rollout:
    """One route driven tick by tick: the closed loop of :func:`run_route`, opened so that a
    caller can step it with controls of its own (a Python agent, an RL loop).

    ``agent`` (optional) is told about the route (``reset``, ``destroy``) and decides what
    the observations hold (its ``privileged`` and ``needs_sensors`` flags, its sensor
    resolution); without one the observations are privileged (snapshot, map, route) and
    ``sensors`` asks for rendered sensors as well. Use it as a context manager::

        with Rollout(route, seed=0) as rollout:
            while not rollout.done:
                rollout.step(my_control(rollout.observation))
        rollout.result().end_reason

    ``observation`` is the :class:`AgentInput` of the current tick (computed once, when
    first read; a sensor source must see every tick, so it is computed at every step when
    sensors are on). Observers (e.g. the route monitor) decide when the route ends; at
    ``config.max_time_s`` (None: the Leaderboard timeout) it ends "route_timeout".
    """

    def __init__(self, route: DenseRoute, seed: int, config: RolloutConfig | None = None,
                 observers: Sequence[TickObserver] = (), *, agent: Agent | None = None,
                 sensors: bool = False,
                 sensor_source_factory: Callable[[DenseRoute, MapGeometry], SensorSource]
                 | None = None, fcd_path: str | None = None) -> None:
        self.route, self.seed = route, seed
        self.fcd_path = fcd_path  # SUMO's trace of every actor (a replay), None: none
        self.config = config or RolloutConfig()
        self.observers = list(observers)
        self.agent = agent
        self.privileged = agent.privileged if agent is not None else True
        self.needs_sensors = agent.needs_sensors if agent is not None else sensors
        if self.needs_sensors and sensor_source_factory is None:
            from sensors.rig import sensor_source_factory as default_factory

            sensor_source_factory = default_factory(agent)
        self._factory = sensor_source_factory
        self.end_reason: str | None = None
        self._session: Any = None
        self._observation: AgentInput | None = None
        self._agent_reset = False
        self._traffic: dict[str, float] = {}
        self.scenarios: list[dict[str, Any]] = []  # a scenario file's triggers on the route

    def __enter__(self) -> Rollout:
        try:
            self.open()
        except BaseException:
            with contextlib.suppress(Exception):  # the setup's failure is the one to report
                self.close()  # the agent hears the route is over; the session ends
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Start the session, place the ego and the scenario actors, reset the agent."""
        from pipeline.evaluation.criteria import route_time_limit_s  # the LB timeout
        from sumo_bridge.session import Session, SessionConfig

        route, seed, config = self.route, self.seed, self.config
        self.max_time_s = (config.max_time_s if config.max_time_s is not None
                           else route_time_limit_s(route.length_m))
        self._started = time.perf_counter()
        self._session = Session(SessionConfig(town=route.spec.town, seed=seed,
                                              vehicles=config.vehicles,
                                              pedestrians=config.pedestrians,
                                              fcd_path=self.fcd_path))
        self._session.__enter__()
        self.geometry = self._session.geometry
        self.snapshot = self._session.add_ego(
            route.lane_ids[0], _start_offset(route, self.geometry), route.edges)
        if config.scenario_file is not None:
            self.scenarios = self._file_scenarios(config.scenario_file,
                                                  config.scenario_town or route.spec.town)
        elif config.scenario_rate_per_km > 0:
            self._session.add_scenarios(
                route.points, route.lane_ids, config.scenario_rate_per_km,
                np.random.default_rng([seed, 1, _stable_hash(route.spec.route_id)]))
        if self.agent is not None:
            self._agent_reset = True  # from here on the agent hears when the route is over
            rng = np.random.default_rng([seed, _stable_hash(route.spec.route_id)])
            self.agent.reset(route, rng)
        for observer in self.observers:
            observer.on_start(route, self.geometry, self.snapshot)
        self._sensors = (self._factory(route, self.geometry)
                         if self.needs_sensors and self._factory else None)
        readers: list[object] = [*self.observers, *([self._sensors] if self._sensors else [])]
        if self.privileged:
            readers.append(self.agent if self.agent is not None else _EveryActor())
        self._interest = snapshot_interest(readers) if config.actor_regions else None
        if self.snapshot.time_s >= self.max_time_s:
            self.end_reason = "route_timeout"

    def _file_scenarios(self, path: str, town: str) -> list[dict[str, Any]]:
        """Place the scenario file's actors for this route; the report of its triggers."""
        from networks.registry import town_files
        from pipeline.leaderboard.scenarios import load_scenarios, scenario_sites
        from pipeline.routes.leaderboard import net_offset_of

        offset = net_offset_of(str(town_files(self.route.spec.town).net_path))
        placements = scenario_sites(load_scenarios(path).get(town, ()), self.route,
                                    self.geometry, offset)
        sites = tuple(sorted((site for _, site in placements if site is not None),
                             key=lambda site: site.route_s_m))
        placed = {id(site) for site in self._session.add_scenario_sites(self.route.points,
                                                                        sites)}
        for entry, site in placements:
            if site is not None and id(site) not in placed:
                entry["skipped"] = "the town has no walkways for a jaywalker"
                del entry["kind"], entry["site_s_m"]
        return [entry for entry, _ in placements]

    @property
    def done(self) -> bool:
        return self.end_reason is not None

    @property
    def observation(self) -> AgentInput:
        if self._observation is None:
            snap, privileged = self.snapshot, self.privileged
            self._observation = AgentInput(
                tick=snap.tick, time_s=snap.time_s,
                sensors=self._sensors(snap, snap.tick) if self._sensors else None,
                snapshot=snap if privileged else None,
                geometry=self.geometry if privileged else None,
                route=self.route if privileged else None)
        return self._observation

    def step(self, control: Control) -> None:
        """Apply ``control`` for one tick (0.05 s); afterwards ``observation`` is the next
        tick's and ``done`` says whether the route is over."""
        if self.done:
            raise RuntimeError(f"the rollout is over ({self.end_reason})")
        if self._sensors is not None:
            self.observation  # noqa: B018  (the sensor source must see every tick)
        self.snapshot = self._session.step(control, self._interest)
        self._observation = None
        reasons = [r for r in (o.on_tick(self.snapshot, control) for o in self.observers) if r]
        if reasons:
            self.end_reason = reasons[0]
        elif self.snapshot.time_s >= self.max_time_s:
            self.end_reason = "route_timeout"

    def result(self) -> RolloutResult:
        """The route's outcome; ``extra`` counts what the traffic did for it: background
        vehicles moved out of a jam, those that took their turn in a mutual wait with
        the ego and the times the ego was put back in its lane's order
        (sumo_bridge/session.py)."""
        return RolloutResult(route_id=self.route.spec.route_id, seed=self.seed,
                             ticks=self.snapshot.tick, sim_time_s=self.snapshot.time_s,
                             end_reason=self.end_reason or "route_timeout",
                             wall_s=time.perf_counter() - self._started,
                             extra=dict(self._traffic), scenarios=tuple(self.scenarios))

    def end_agent(self) -> None:
        """Tell the agent the route is over (its optional ``destroy``), once."""
        if self.agent is not None and self._agent_reset:
            self._agent_reset = False
            destroy = getattr(self.agent, "destroy", None)
            if destroy is not None:
                destroy()

    def close(self) -> None:
        """Tell the agent the route is over (if not told yet) and end the session."""
        try:
            self.end_agent()
        finally:
            if self._session is not None:
                session, self._session = self._session, None
                self._traffic = {"jams_cleared": float(session.jams_cleared),
                                 "turns_given": float(len(session.turns_given)),
                                 "lane_order_repairs": float(session.lane_order_repairs)}
                session.__exit__(None, None, None)


class _EveryActor:
    """A reader without an actor region: the caller stepping a rollout may look at any
    actor of the snapshot."""


def run_route(
    route: DenseRoute,
    agent: Agent,
    seed: int,
    config: RolloutConfig,
    observers: Sequence[TickObserver] = (),
    sensor_source_factory: Callable[[DenseRoute, MapGeometry], SensorSource] | None = None,
    fcd_path: str | None = None,
    stop_on: tuple[type[BaseException], ...] = (),
) -> RolloutResult:
    """Drive ``agent`` along ``route`` in a new session seeded with ``seed`` (``fcd_path``:
    also write SUMO's trace of every actor there). An exception of a ``stop_on`` type that
    the agent raises while driving ends the drive there: the result carries it as
    ``crash``, and the observers have seen every tick before it; one that the agent's
    ``destroy`` raises is the result's ``end_crash`` (the drive is whole)."""
    rollout = Rollout(route, seed, config, observers, agent=agent,
                      sensor_source_factory=sensor_source_factory, fcd_path=fcd_path)
    crash = end_crash = None
    with rollout:
        try:
            while not rollout.done:
                rollout.step(agent.act(rollout.observation))
        except stop_on as exc:
            crash = exc
        try:
            rollout.end_agent()
        except stop_on as exc:
            end_crash = exc
    return replace(rollout.result(), crash=crash, end_crash=end_crash)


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


__all__ = ["Rollout", "RolloutConfig", "RolloutResult", "TickObserver", "run_route",
           "SIM_STEP_S"]
