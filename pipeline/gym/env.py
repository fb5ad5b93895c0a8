"""A Gymnasium environment: one route per episode, the same closed loop as ``evaluate``.

Install the extra (``pip install -e '.[gym]'``), then::

    import gymnasium
    import pipeline.gym  # registers sumodrive/Route-v0

    env = gymnasium.make("sumodrive/Route-v0")  # Town05, one generated short route
    obs, info = env.reset(seed=0)

or ``gymnasium.make("pipeline.gym:sumodrive/Route-v0")`` without the import (also what
``gymnasium.make_vec(..., vectorization_mode="async")`` needs in its worker processes).

Observation (a ``Dict``): ``camera`` (px, px, 3) uint8 RGB and ``lidar_bev`` (2, px, px)
float32 in [0, 1] (the learned agent's sensors, each only if named in ``agent_sensors``),
``speed`` (1,) [m/s], ``target_point`` (2,) [m] in the ego frame (x forward, y left) and
``command`` (RoadOption value - 1: 0 left, 1 right, 2 straight, 3 follow lane, 4/5 lane
change left/right), as TransFuser's agent has them; with ``privileged=True`` also ``ego``
(4,) world x, y [m], yaw [rad], speed [m/s] and ``actors`` (16, 7): the nearest actors
within 50 m in the ego frame, rows of x, y [m], yaw [rad], speed [m/s], length, width [m]
and 1 (0 rows pad).

Action: ``"control"`` a ``Box`` [steer, throttle, brake] (steer in [-1, 1], positive left;
throttle, brake in [0, 1]) or ``"waypoints"`` (4, 2) ego-frame points 0.5 s apart, turned
into controls by TransFuser's PID controllers (``model.controller``).

Reward per tick: the route progress made [m] (none for progress made outside the route's
lanes) minus ``penalties[kind]`` for each infraction event of the tick. The defaults are
100 m x (1 - the Leaderboard's infraction coefficient): pedestrian 50, vehicle 40, static
35, red light 30, stop sign 20. An episode terminates when the route is completed or the
Leaderboard ends it (route deviation, agent blocked) and is truncated at its timeout.
``info`` holds the tick's ``infractions`` (kind names), the running ``route_completion``,
``infraction_score`` and ``driving_score`` [%] and, at the end, ``end_reason``.

``reset(seed=...)`` is deterministic: the route (when there are several) and the simulation
seed come from the episode's generator. SUMO runs one simulation per process, so one
environment per process drives at a time: resetting another one ends this one's episode
(its next ``step`` raises). Run several side by side with ``AsyncVectorEnv``.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from networks.routing.plan import DenseRoute, RouteSpec
from pipeline.evaluation.criteria import TERMINAL_KINDS, InfractionKind
from pipeline.evaluation.scoring import PENALTIES, infraction_score, off_lane_factor
from sumo_bridge.snapshot import ActorRegion, Control, EgoState

ENV_ID = "sumodrive/Route-v0"
SENSORS = ("camera", "lidar_bev")
MAX_ACTORS = 16
ACTOR_RADIUS_M = 50.0
MAX_SPEED_MPS = 60.0  # the observation spaces' bounds
MAX_REACH_M = 1000.0  # target points lie within the planner's 50 m in practice
MAX_COORDINATE_M = 1.0e5  # as route files (pipeline.routes.leaderboard)
MAX_ACTOR_M = 30.0  # a vehicle's length or width
_LIVE: weakref.ref[RouteEnv] | None = None  # the environment whose episode holds SUMO
DEFAULT_PENALTIES = MappingProxyType({kind.value: round(100.0 * (1.0 - factor), 6)
                                      for kind, factor in PENALTIES.items()})


@dataclass(frozen=True, slots=True)
class _Resolution:
    camera_px: int
    bev_px: int


class _EnvAgent:
    """What the rollout asks an agent about (flags, resolution, actor region); the actions
    come from the caller of :meth:`RouteEnv.step`."""

    def __init__(self, privileged: bool, sensors: bool, resolution: _Resolution) -> None:
        self.privileged, self.needs_sensors = privileged, sensors
        self.sensor_resolution = resolution

    def reset(self, route: DenseRoute, rng: np.random.Generator) -> None:
        """Nothing to prepare: the environment's caller acts."""

    def act(self, observation: Any) -> Control:
        raise RuntimeError("the environment's caller gives the actions (RouteEnv.step)")

    def actor_region(self, tick: int, ego: EgoState) -> ActorRegion:
        return ActorRegion.disc(ego.position, ACTOR_RADIUS_M)


def _specs(town: str, routes: Any, route_kind: str) -> list[RouteSpec]:
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import load_specs

    if routes is None:
        specs = generate_routes(town, route_kind, 1, 0)
    elif isinstance(routes, (str, Path)):
        specs = load_specs(Path(routes), town)
    else:
        specs = list(routes)
    if not specs or not all(isinstance(s, RouteSpec) for s in specs):
        raise ValueError("routes must be a route file, RouteSpecs, or None (one generated "
                         f"{route_kind} route)")
    return specs


class RouteEnv(gymnasium.Env[dict[str, Any], np.ndarray]):
    """sumodrive/Route-v0: drive one route of ``routes`` per episode (see the module)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, town: str = "Town05", routes: Any = None, route_kind: str = "short",
                 agent_sensors: tuple[str, ...] | list[str] = SENSORS,
                 privileged: bool = False, action_type: str = "control",
                 camera_px: int = 128, bev_px: int = 128, vehicles: int | None = None,
                 pedestrians: int = 40, scenario_rate: float = 1.0,
                 max_time_s: float | None = None,
                 penalties: dict[str, float] | None = None,
                 render_mode: str | None = None) -> None:
        from pipeline.rollout import RolloutConfig
        from sensors.config import check_sensor_sizes

        unknown = sorted(set(agent_sensors) - set(SENSORS))
        if unknown:
            raise ValueError(f"agent_sensors: unknown {', '.join(unknown)} (have "
                             f"{', '.join(SENSORS)})")
        if action_type not in ("control", "waypoints"):
            raise ValueError(f"action_type must be 'control' or 'waypoints', not {action_type!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        check_sensor_sizes(camera_px, bev_px)
        self.penalties = dict(DEFAULT_PENALTIES)
        for kind, value in (penalties or {}).items():
            if kind not in {k.value for k in InfractionKind}:
                raise ValueError(f"penalties: unknown infraction kind {kind!r}")
            self.penalties[kind] = float(value)
        self.specs = _specs(town, routes, route_kind)
        self.agent_sensors = tuple(agent_sensors)
        self.privileged, self.action_type, self.render_mode = privileged, action_type, render_mode
        self.config = RolloutConfig(vehicles=vehicles, pedestrians=pedestrians,
                                    scenario_rate_per_km=scenario_rate, max_time_s=max_time_s)
        self._agent = _EnvAgent(privileged, bool(self.agent_sensors),
                                _Resolution(camera_px, bev_px))
        self.observation_space = spaces.Dict(self._observation_spaces(camera_px, bev_px))
        if action_type == "control":
            self.action_space = spaces.Box(np.array([-1.0, 0.0, 0.0], np.float32),
                                           np.array([1.0, 1.0, 1.0], np.float32), dtype=np.float32)
        else:
            self.action_space = spaces.Box(-50.0, 50.0, (4, 2), np.float32)
        self._rollout: Any = None
        self._routes: dict[int, DenseRoute] = {}

    def _observation_spaces(self, camera_px: int, bev_px: int) -> dict[str, spaces.Space]:
        out: dict[str, spaces.Space] = {}
        if "camera" in self.agent_sensors:
            out["camera"] = spaces.Box(0, 255, (camera_px, camera_px, 3), np.uint8)
        if "lidar_bev" in self.agent_sensors:
            out["lidar_bev"] = spaces.Box(0.0, 1.0, (2, bev_px, bev_px), np.float32)
        out["speed"] = spaces.Box(0.0, MAX_SPEED_MPS, (1,), np.float32)
        out["target_point"] = spaces.Box(-MAX_REACH_M, MAX_REACH_M, (2,), np.float32)
        out["command"] = spaces.Discrete(6)
        if self.privileged:
            low = np.array([-MAX_COORDINATE_M, -MAX_COORDINATE_M, -math.pi, 0.0], np.float32)
            out["ego"] = spaces.Box(low, -low + np.array([0, 0, 0, MAX_SPEED_MPS], np.float32),
                                    dtype=np.float32)
            row = np.array([ACTOR_RADIUS_M, ACTOR_RADIUS_M, math.pi, MAX_SPEED_MPS,
                            MAX_ACTOR_M, MAX_ACTOR_M, 1.0], np.float32)
            lo = np.array([-ACTOR_RADIUS_M, -ACTOR_RADIUS_M, -math.pi, 0, 0, 0, 0], np.float32)
            out["actors"] = spaces.Box(np.tile(lo, (MAX_ACTORS, 1)), np.tile(row, (MAX_ACTORS, 1)),
                                       dtype=np.float32)
        return out

    # ---------------------------------------------------------------- episode
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, Any], dict[str, Any]]:
        from model.controller import WaypointController
        from networks.routing.planner import plan_route
        from pipeline.evaluation.batch import KEYPOINT_SNAP_M
        from pipeline.evaluation.monitor import RouteMonitor
        from pipeline.rollout import Rollout
        from sensors.rig import RouteTarget, sensor_source_factory

        global _LIVE
        super().reset(seed=seed)
        self.close()
        live = _LIVE() if _LIVE is not None else None
        if live is not None:
            live.close()  # SUMO runs one simulation per process
        index = int(self.np_random.integers(len(self.specs)))
        if index not in self._routes:
            self._routes[index] = plan_route(self.specs[index], max_snap_m=KEYPOINT_SNAP_M)
        route = self._routes[index]
        sim_seed = int(self.np_random.integers(2**31 - 1))
        self._monitor = RouteMonitor()
        factory = sensor_source_factory(self._agent) if self.agent_sensors else None
        self._rollout = Rollout(route, sim_seed, self.config, [self._monitor], agent=self._agent,
                                sensor_source_factory=factory)
        self._rollout.__enter__()
        _LIVE = weakref.ref(self)
        self._controller = WaypointController()
        self._target = RouteTarget(route)  # target point and command without sensors
        self._progress_m, self._outside_m, self._events = 0.0, 0.0, 0
        info = {"route_id": route.spec.route_id, "sim_seed": sim_seed} | self._scores()
        return self._observe(), info

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool,
                                               dict[str, Any]]:
        rollout = self._rollout
        if rollout is None or rollout.done:
            raise RuntimeError("call reset() before step() and after an episode ends (another "
                               "environment's reset in this process ends this one's episode)")
        rollout.step(self._control(np.asarray(action, dtype=np.float64)))
        route = rollout.route
        progress_m = self._monitor.progress_pct / 100.0 * route.length_m
        outside_m = self._monitor.outside_m
        events = self._monitor.events[self._events:]
        self._events += len(events)
        reward = (progress_m - self._progress_m) - (outside_m - self._outside_m)
        reward -= sum(self.penalties.get(e.kind.value, 0.0) for e in events)
        self._progress_m, self._outside_m = progress_m, outside_m
        info: dict[str, Any] = {"infractions": [e.kind.value for e in events]} | self._scores()
        terminated = truncated = False
        if rollout.done:
            reason = rollout.end_reason
            info["end_reason"] = reason
            truncated = reason in (InfractionKind.ROUTE_TIMEOUT.value, "route_timeout")
            terminated = not truncated
        observation = self._observe()
        return observation, float(reward), terminated, truncated, info

    def _control(self, action: np.ndarray) -> Control:
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action holds a non-finite value: {action.tolist()}")
        if self.action_type == "waypoints":
            speed = self._rollout.snapshot.ego.speed_mps
            return self._controller.from_waypoints(action.reshape(4, 2), speed)
        steer, throttle, brake = (float(v) for v in action.reshape(3))
        return Control(steer=min(1.0, max(-1.0, steer)), throttle=min(1.0, max(0.0, throttle)),
                       brake=min(1.0, max(0.0, brake)))

    def _scores(self) -> dict[str, float]:
        counts: dict[InfractionKind, int] = {}
        for event in self._monitor.events:
            if event.kind not in TERMINAL_KINDS:
                counts[event.kind] = counts.get(event.kind, 0) + 1
        rc = self._monitor.progress_pct
        length = self._rollout.route.length_m
        score = infraction_score(counts) * off_lane_factor(self._monitor.outside_m,
                                                           rc / 100.0 * length)
        return {"route_completion": rc, "infraction_score": 100.0 * score,
                "driving_score": rc * score}

    def _observe(self) -> dict[str, Any]:
        from networks.frames import world_to_ego
        from networks.routing.plan import RoadOption

        rollout = self._rollout
        snapshot = rollout.snapshot
        ego = snapshot.ego
        frame = rollout.observation.sensors
        obs: dict[str, Any] = {}
        if frame is not None:
            if "camera" in self.agent_sensors:
                obs["camera"] = np.ascontiguousarray(frame.camera, dtype=np.uint8)
            if "lidar_bev" in self.agent_sensors:
                obs["lidar_bev"] = np.ascontiguousarray(frame.lidar_bev, dtype=np.float32)
            target, command = frame.target_point, frame.command
        else:
            self._target.update(ego.position)  # without sensors: the same planner, here
            target = world_to_ego(self._target.target_point_world[None], ego.position,
                                  ego.yaw_rad)[0]
            command = self._target.command
        obs["speed"] = np.array([ego.speed_mps], np.float32)
        obs["target_point"] = np.asarray(target, np.float32).reshape(2)
        value = int(command) if int(command) >= 1 else int(RoadOption.LANEFOLLOW)
        obs["command"] = np.int64(value - 1)
        if self.privileged:
            obs["ego"] = np.array([ego.position[0], ego.position[1], ego.yaw_rad,
                                   ego.speed_mps], np.float32)
            actors = snapshot.actors
            table = np.zeros((MAX_ACTORS, 7), np.float32)
            if len(actors):
                rel = world_to_ego(actors.position, ego.position, ego.yaw_rad)
                dist = np.hypot(rel[:, 0], rel[:, 1])
                near = [i for i in np.argsort(dist, kind="stable")
                        if dist[i] < ACTOR_RADIUS_M][:MAX_ACTORS]
                for row, i in enumerate(near):
                    dyaw = (actors.yaw_rad[i] - ego.yaw_rad + math.pi) % (2 * math.pi) - math.pi
                    table[row] = (rel[i, 0], rel[i, 1], dyaw, actors.speed_mps[i],
                                  actors.size[i, 0], actors.size[i, 1], 1.0)
            obs["actors"] = table
        return obs

    def render(self) -> np.ndarray | None:
        """rgb_array: the ego-centred top-down view (256 px, 4 px/m) with the route."""
        if self.render_mode != "rgb_array" or self._rollout is None:
            return None
        from sensors.config import TopDownConfig
        from sensors.topdown import render_topdown

        rollout = self._rollout
        return render_topdown(rollout.snapshot, rollout.geometry, TopDownConfig(),
                              rollout.route)

    def close(self) -> None:
        if self._rollout is not None:
            rollout, self._rollout = self._rollout, None
            rollout.__exit__(None, None, None)


def register() -> None:
    """Register sumodrive/Route-v0 with Gymnasium (done on importing pipeline.gym)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="pipeline.gym.env:RouteEnv")
