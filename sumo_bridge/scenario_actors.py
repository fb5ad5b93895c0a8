"""Running planned scenarios in SUMO: trigger as the ego approaches, script, remove.

Every active actor follows its site's path with a scripted speed profile; its pose is
pushed with ``moveToXY`` (free placement) before each SUMO step and its scripted speed
replaces the one SUMO infers from the jump. See :mod:`sumo_bridge.scenarios`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import libsumo
import numpy as np

from networks import polylines as pl
from networks.frames import yaw_to_sumo_angle
from sumo_bridge.calls import FREE_PLACEMENT, place_vehicle
from sumo_bridge.dynamics import VehicleState
from sumo_bridge.extract import ActorReader
from sumo_bridge.scenarios import ScenarioKind, ScenarioSite
from sumo_bridge.snapshot import ActorKind
from sumo_bridge.traffic import VEHICLE_TYPES, WALKER_TYPE, ActorType

PREFIX = "scenario."
MIN_EGO_SPEED_MPS = 3.0  # trigger timing assumes the ego moves at least this fast
OBSTACLE_TRIGGER_M = 80.0  # the parked obstacle appears this far ahead (out of sensor view)
PASSED_M = 30.0  # remove static / finished actors once the ego is this far past them
LEADER_GAP_M = 25.0
LEADER_MIN_SPEED_MPS = 4.0
LEADER_CRUISE_S = 2.0  # then brakes
LEADER_BRAKE_MPS2 = 7.0  # hard braking, near the ego's 8 m/s^2 limit
LEADER_HOLD_S = 4.0
LEADER_RESUME_MPS2 = 2.0
LEADER_RESUME_MPS = 8.0
ROUTE_WINDOW = (10, 120)  # route points searched behind / ahead of the last progress
CAR = VEHICLE_TYPES[1]


@dataclass(slots=True)
class _Active:
    """A triggered scenario actor: its site, id, type, path arc lengths, progress."""

    site: ScenarioSite
    actor_id: str
    actor_type: ActorType
    cum: np.ndarray
    s_m: float
    speed_mps: float
    v0_mps: float
    t_s: float = 0.0
    done: bool = field(default=False)

    @property
    def is_person(self) -> bool:
        return self.actor_type is WALKER_TYPE


class ScenarioDirector:
    """Triggers and drives the scenario actors of one route; call :meth:`update` each tick
    before SUMO steps."""

    def __init__(self, sites: tuple[ScenarioSite, ...], route_points: np.ndarray,
                 reader: ActorReader, vehicle_edge: str, walker_edge: str,
                 step_s: float) -> None:
        self.sites = sites
        self.triggered: list[tuple[str, ScenarioSite]] = []
        self._pending = list(sites)
        self._active: list[_Active] = []
        self._route = np.asarray(route_points, dtype=np.float64)
        self._route_s = pl.arc_length(self._route)
        self._idx = 0
        self._reader = reader
        self._edges = (vehicle_edge, walker_edge)
        self._dt = step_s

    def progress(self, ego: VehicleState) -> float:
        """Arc length [m] of the route point nearest the ego (searched near the last one)."""
        lo = max(self._idx - ROUTE_WINDOW[0], 0)
        window = self._route[lo: self._idx + ROUTE_WINDOW[1]]
        self._idx = lo + int(np.argmin(pl.squared_distances(window, ego.position)))
        return float(self._route_s[self._idx])

    def update(self, ego: VehicleState | None) -> None:
        """Trigger due sites, advance and push active actors, remove finished ones."""
        if ego is None:
            return
        s_ego = self.progress(ego)
        for site in list(self._pending):
            start = _trigger(site, s_ego, ego.speed_mps)
            if start is not None:
                self._pending.remove(site)
                self._spawn(site, start, ego.speed_mps)
            elif s_ego > site.route_s_m:
                self._pending.remove(site)  # passed before it could trigger
        for actor in self._active:
            self._advance(actor, s_ego)
        for actor in [a for a in self._active if a.done]:
            self._remove(actor)

    def _spawn(self, site: ScenarioSite, start_s: float, ego_speed: float) -> None:
        actor_id = f"{PREFIX}{site.kind.value}.{len(self.triggered)}"
        person = site.kind is ScenarioKind.JAYWALKER
        actor_type = WALKER_TYPE if person else CAR
        speed = site.speed_mps
        if site.kind is ScenarioKind.HARD_BRAKING_LEADER:
            speed = max(ego_speed, LEADER_MIN_SPEED_MPS)
        actor = _Active(site, actor_id, actor_type, pl.arc_length(site.path), start_s, speed, speed)
        if person:
            libsumo.person.add(actor_id, self._edges[1], 0.0, depart=-3,
                               typeID=WALKER_TYPE.type_id)
            libsumo.person.appendWaitingStage(actor_id, 1e5)
        else:
            libsumo.route.add(f"{actor_id}.route", [self._edges[0]])
            libsumo.vehicle.add(actor_id, f"{actor_id}.route", typeID=CAR.type_id,
                                depart="now")
            libsumo.vehicle.setSpeedMode(actor_id, 0)
            libsumo.vehicle.setLaneChangeMode(actor_id, 0)
        self._reader.sizes[actor_id] = (actor_type.length_m, actor_type.width_m,
                                        actor_type.height_m)
        if site.kind is ScenarioKind.PARKED_OBSTACLE:
            self._reader.kinds[actor_id] = ActorKind.STATIC
        self._active.append(actor)
        self.triggered.append((actor_id, site))
        # the reader's id lists are read again after a step that announces a departure;
        # a person whose plan starts with a waiting stage is never announced, so a
        # jaywalker stayed out of every snapshot (and the expert's view) until something
        # else departed or arrived
        self._reader.forget_ids()
        self._push(actor)

    def _advance(self, actor: _Active, s_ego: float) -> None:
        actor.t_s += self._dt
        actor.speed_mps = _profile(actor)
        actor.s_m += actor.speed_mps * self._dt
        beyond_path = len(actor.cum) > 1 and actor.s_m >= actor.cum[-1]
        passed = actor.site.kind is ScenarioKind.PARKED_OBSTACLE and \
            s_ego > actor.site.route_s_m + PASSED_M
        if beyond_path or passed:
            actor.done = True
            return
        self._push(actor)

    def _push(self, actor: _Active) -> None:
        xy, yaw = pl.pose_at(actor.site.path, actor.cum, actor.s_m)
        if len(actor.site.path) == 1:  # a standing obstacle faces along the route
            yaw = _route_heading(self._route, actor.site.route_s_m, self._route_s)
        angle = yaw_to_sumo_angle(yaw)
        self._reader.speed_override[actor.actor_id] = actor.speed_mps
        try:
            if actor.is_person:
                libsumo.person.moveToXY(actor.actor_id, "", float(xy[0]), float(xy[1]), angle,
                                        keepRoute=FREE_PLACEMENT)
            else:
                place_vehicle(actor.actor_id, float(xy[0]), float(xy[1]), yaw,
                              actor.actor_type.length_m, keep_route=False)
        except libsumo.TraCIException:
            actor.done = True  # SUMO removed it (e.g. it arrived); forget it

    def _remove(self, actor: _Active) -> None:
        self._active.remove(actor)
        self._reader.speed_override.pop(actor.actor_id, None)
        self._reader.forget_ids()
        try:
            if actor.is_person:
                libsumo.person.remove(actor.actor_id)
            else:
                libsumo.vehicle.remove(actor.actor_id)
        except libsumo.TraCIException:
            pass  # already gone


def _trigger(site: ScenarioSite, s_ego: float, v_ego: float) -> float | None:
    """Start arc length along the site's path if the site triggers now, else None."""
    ahead = site.route_s_m - s_ego
    if ahead <= 0.0:
        return None
    if site.kind is ScenarioKind.PARKED_OBSTACLE:
        return 0.0 if ahead <= OBSTACLE_TRIGGER_M else None
    if site.kind is ScenarioKind.HARD_BRAKING_LEADER:
        return 0.0 if ahead <= LEADER_GAP_M else None
    # Timed: the actor reaches the conflict point when the ego would.
    t_ego = ahead / max(v_ego, MIN_EGO_SPEED_MPS)
    start = site.path_conflict_s_m - site.speed_mps * t_ego
    return start if start >= 0.0 else None


def _profile(actor: _Active) -> float:
    """Scripted speed [m/s] at the actor's current time."""
    kind = actor.site.kind
    if kind is ScenarioKind.PARKED_OBSTACLE:
        return 0.0
    if kind is not ScenarioKind.HARD_BRAKING_LEADER:
        return actor.site.speed_mps
    return leader_speed(actor.t_s, actor.v0_mps)


def leader_speed(t_s: float, v0_mps: float) -> float:
    """Hard-braking leader: cruise at v0, brake at LEADER_BRAKE_MPS2 to a halt, hold, then
    pull away to LEADER_RESUME_MPS."""
    t_brake = LEADER_CRUISE_S
    t_stop = t_brake + v0_mps / LEADER_BRAKE_MPS2
    t_go = t_stop + LEADER_HOLD_S
    if t_s < t_brake:
        return v0_mps
    if t_s < t_stop:
        return v0_mps - LEADER_BRAKE_MPS2 * (t_s - t_brake)
    if t_s < t_go:
        return 0.0
    return min(LEADER_RESUME_MPS2 * (t_s - t_go), LEADER_RESUME_MPS)


def _route_heading(route: np.ndarray, s_m: float, cum: np.ndarray) -> float:
    return pl.pose_at(route, cum, s_m)[1]
