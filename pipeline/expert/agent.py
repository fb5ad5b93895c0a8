"""The privileged expert (TransFuser's ``auto_pilot.py``, rebuilt on the snapshot).

Each tick: a near node on the dense route (RoutePlanner, min 4 m / max 50 m) is the
steering aim; a far node on a downsampled plan (7.5 m / 25 m) is the target point and
gives the command. Target speed 7 m/s, 4 m/s in turns, capped by the lane limit and the
route curvature, and by a stopping profile v = sqrt(2 a d) in front of every hazard:
leaders in the route corridor (within max(10, 3 v) m), walkers crossing the path, red
and yellow lights on the links the route uses, stop signs (until halted below 0.1 m/s)
and, where the route's link must yield (a minor link of an unsignalised junction, a green
without priority, SUMO's 'g', or a light off and blinking), vehicles that have
priority. A parked obstacle partly in the lane is passed by nudging the path sideways
(pipeline/expert/nudge.py). Drives through :class:`model.controller.WaypointController`;
steering noise N(0, 0.01) from the rng given in ``reset``. Pure function of its inputs and that rng.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from model.agents import AgentInput
from model.controller import WaypointController, clamp
from networks.geometry import MapGeometry
from networks.routing.plan import (
    PLAN_SAMPLE_M,
    DenseRoute,
    RoadOption,
    RoutePlanner,
    downsample_indices,
)
from pipeline.expert.hazards import Hazard, Hazards, RouteIndex
from pipeline.expert.nudge import Nudger
from pipeline.expert.nudge import actor_radius_m as nudge_radius_m
from sumo_bridge.snapshot import ActorRegion, Control, EgoState, Snapshot

FloatArray = npt.NDArray[np.float64]
MANEUVERS = (RoadOption.LEFT, RoadOption.RIGHT, RoadOption.STRAIGHT)


@dataclass(frozen=True, slots=True)
class ExpertConfig:
    """Constants of TransFuser's auto_pilot.py unless marked ours."""

    near_min_m: float = 4.0
    near_max_m: float = 50.0
    far_min_m: float = 7.5
    far_max_m: float = 25.0
    far_spacing_m: float = PLAN_SAMPLE_M  # the Leaderboard's downsampled global plan
    cruise_mps: float = 7.0
    turn_mps: float = 4.0
    turn_far_deg: float = 45.0
    turn_near_deg: float = 5.0
    steer_noise: float = 0.01
    lateral_accel_mps2: float = 2.5  # ours: curvature speed cap v <= sqrt(a_lat / kappa)
    curvature_window_m: float = 15.0  # ours: route stretch the curvature cap looks at
    decel_mps2: float = 3.0  # ours: comfortable stopping profile before hazards

    def __post_init__(self) -> None:
        if not 0 < self.near_min_m < self.near_max_m or not 0 < self.far_min_m < self.far_max_m:
            raise ValueError("route planner distances must satisfy 0 < min < max")
        if self.cruise_mps <= 0 or self.turn_mps <= 0 or self.decel_mps2 <= 0:
            raise ValueError("speeds and deceleration must be positive")


class ExpertAgent:
    """Privileged rule-based driver; see the module docstring."""

    privileged = True
    needs_sensors = False

    def __init__(self, config: ExpertConfig | None = None) -> None:
        self.config = config or ExpertConfig()
        self.controller = WaypointController()
        self._route: DenseRoute | None = None
        self._rng = np.random.default_rng(0)
        self._hazards: Hazards | None = None
        self.target_point_world: FloatArray = np.zeros(2)
        self.command: RoadOption = RoadOption.LANEFOLLOW
        self.last_reason = ""  # what limited the speed on the last tick ("" = nothing)
        self.last_hazard: Hazard | None = None  # and which actor or junction, how far
        self.last_desired_mps = 0.0

    def reset(self, route: DenseRoute, rng: np.random.Generator) -> None:
        cfg = self.config
        self._route, self._rng = route, rng
        self.last_reason, self.last_hazard = "", None
        self.controller.reset()
        self._index = RouteIndex(route)
        self._nudger = Nudger(self._index)
        # the near planner shares the index's path array, so a nudge moves the aim too
        self._near = RoutePlanner(self._index.points, cfg.near_min_m, cfg.near_max_m)
        self._far_idx = downsample_indices(route, cfg.far_spacing_m)
        self._far = RoutePlanner(route.points[self._far_idx], cfg.far_min_m, cfg.far_max_m)
        self._hazards = None
        self.target_point_world = route.points[self._far_idx[min(1, len(self._far_idx) - 1)]]
        self.command = RoadOption(int(route.commands[0]))

    def act(self, observation: AgentInput) -> Control:
        snapshot, geometry = observation.snapshot, observation.geometry
        if self._route is None or snapshot is None or geometry is None or snapshot.ego is None:
            raise ValueError("ExpertAgent needs reset() and a privileged observation with an ego")
        ego = snapshot.ego
        self._nudger.update(snapshot, self._index.progress(ego.position))
        near = self._index.points[self._near.step(ego.position)]
        far_k = self._far.step(ego.position)
        far_i = int(self._far_idx[far_k])
        self.target_point_world = self._route.points[far_i]
        self.command = self._command(ego.position, far_i)
        desired = self.desired_speed(snapshot, geometry, near)
        control = self.controller.from_target(np.array(_to_ego(near, ego)), desired,
                                              ego.speed_mps)
        steer = control.steer + float(self._rng.normal(0.0, self.config.steer_noise))
        return Control(clamp(steer, -1.0, 1.0), control.throttle, control.brake)

    def actor_region(self, tick: int, ego: EgoState) -> ActorRegion | None:
        """The actors the next :meth:`act` may look at with the ego at ``ego``: the hazard
        checks' and the nudger's radii around it and the route's yield junctions (None,
        every actor, before the first act)."""
        if self._hazards is None:
            return None
        return self._hazards.actor_region(ego, self.config.decel_mps2,
                                          nudge_radius_m(ego.length_m))

    def _command(self, ego_xy: FloatArray, far_i: int) -> RoadOption:
        """The far node's command (TransFuser), except inside a junction manoeuvre (its
        lead-in and the junction itself), which keeps its manoeuvre until the exit.
        TransFuser's far node already points at the junction exit (LANEFOLLOW) from ~7.5 m
        before the junction, so its junction frames are labelled follow-lane; we keep them
        labelled with the manoeuvre they perform."""
        assert self._route is not None
        here = self._index.index_at(self._index.progress(ego_xy))
        current = RoadOption(int(self._route.commands[here]))
        if current in MANEUVERS:
            return current
        return RoadOption(int(self._route.commands[far_i]))

    def desired_speed(self, snapshot: Snapshot, geometry: MapGeometry, near: FloatArray
                      ) -> float:
        """Target speed [m/s] this tick (0 = brake); sets ``last_reason``."""
        assert self._route is not None and snapshot.ego is not None
        ego = snapshot.ego
        if self._hazards is None or self._hazards.geometry is not geometry:
            self._hazards = Hazards(geometry, self._index)
        s_ego = self._index.progress(ego.position)
        speed = min(self._route_speed(ego, near, s_ego), self._hazards.lane_speed(s_ego))
        hazard = self._hazards.stop_limit(snapshot, s_ego, self.config.decel_mps2)
        self.last_hazard = hazard if hazard.limit_mps < speed else None
        self.last_reason = self.last_hazard.kind if self.last_hazard else ""
        self.last_desired_mps = max(0.0, min(speed, hazard.limit_mps))
        return self.last_desired_mps

    def _route_speed(self, ego: EgoState, near: FloatArray, s_ego: float) -> float:
        cfg = self.config
        far = self.target_point_world
        angle_near = _bearing_deg(ego, near)
        angle_far = _bearing_deg(ego, far)
        turning = abs(angle_far) > cfg.turn_far_deg or abs(angle_near) > cfg.turn_near_deg
        speed = cfg.turn_mps if turning else cfg.cruise_mps
        kappa = self._index.max_curvature(s_ego, s_ego + cfg.curvature_window_m)
        if kappa > 1e-6:
            speed = min(speed, math.sqrt(cfg.lateral_accel_mps2 / kappa))
        return speed


def _to_ego(point: FloatArray, ego: EgoState) -> tuple[float, float]:
    """One world point (2,) in the ego frame: ``world_to_ego``'s arithmetic on floats,
    without its array overhead (the expert converts two or three points a tick)."""
    c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
    dx, dy = float(point[0]) - float(ego.position[0]), float(point[1]) - float(ego.position[1])
    return dx * c + dy * s, -dx * s + dy * c


def _bearing_deg(ego: EgoState, point: FloatArray) -> float:
    x, y = _to_ego(point, ego)
    if math.hypot(x, y) < 1e-6:
        return 0.0
    return math.degrees(math.atan2(y, x))
