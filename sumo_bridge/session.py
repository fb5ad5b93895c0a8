"""One headless SUMO simulation of a town, with a co-simulated ego, handing out snapshots.

The ego is a SUMO vehicle of type ``sumodrive_ego`` whose motion the kinematic bicycle
model (sumo_bridge/dynamics.py) computes; each tick its new front-bumper position is
pushed into SUMO with ``moveToXY`` before SUMO steps, so background traffic follows,
stops behind and yields to it by SUMO's own rules; where the ego reaches into the
neighbouring lane, its shadow stands there too (sumo_bridge/shadow.py). SUMO is given
the ego's route a window at a time (:meth:`Session._ego_window`): moveToXY maps the ego
onto the nearest lane of its SUMO route, and a route that crosses its own path would
otherwise let SUMO put the ego on the later pass where the two cross. libsumo allows
one simulation per process: open one :class:`Session` at a time (closing and reopening
works).

    with Session(SessionConfig(town="Town05", seed=1)) as sim:
        snap = sim.add_ego(lane_id, 5.0, route_edges)
        while ...:
            snap = sim.step(Control(throttle=0.5))
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import libsumo
import numpy as np

from networks.geometry import MapGeometry
from sumo_bridge.calls import front_bumper, place_on_lane, place_vehicle, raw_libsumo
from sumo_bridge.dynamics import VehicleParams, VehicleState, step
from sumo_bridge.ego_lane import EgoLanes
from sumo_bridge.errors import EgoPlacementError, SessionOpenError, SimulationError
from sumo_bridge.extract import ActorReader, SignalReader
from sumo_bridge.scenario_actors import PREFIX as SCENARIO_PREFIX
from sumo_bridge.scenario_actors import ScenarioDirector
from sumo_bridge.scenarios import ALL_KINDS, ScenarioKind, ScenarioSite, plan_scenarios
from sumo_bridge.shadow import SHADOW_ID, Shadow, line_segments, project_point
from sumo_bridge.snapshot import SIM_STEP_S, Control, EgoState, Interest, Snapshot
from sumo_bridge.traffic import (
    VEHICLE_TYPES,
    WIDEST_VEHICLE_M,
    ActorType,
    Traffic,
    define_type,
)

# Background vehicles per town, CARLA Leaderboard 1.0 (REFERENCE.md).
LEADERBOARD_VEHICLES = {"Town01": 120, "Town02": 100, "Town03": 120, "Town04": 200,
                        "Town05": 120, "Town06": 150, "Town07": 110, "Town10": 120}
DEFAULT_VEHICLES = 120  # other and imported towns, before the tiny-net cap
WALKERS_PER_VEHICLE = 0.5  # default pedestrians = half the vehicle count
EGO_ID = "ego"
EGO_TYPE = "sumodrive_ego"
EGO_SUMO_DECEL_MPS2 = 1000.0  # moveToXY jumps read as decelerations to SUMO
_OPEN: list[Session] = []
_ROUTE_ID = raw_libsumo("vehicle", "getRouteID")
_ROUTE_INDEX = raw_libsumo("vehicle", "getRouteIndex")
_POSITION_3D = raw_libsumo("vehicle", "getPosition3D")
_LANE_POSITION = raw_libsumo("vehicle", "getLanePosition")
_LANE_VEHICLES = raw_libsumo("lane", "getLastStepVehicleIDs")
EGO_WINDOW_EDGES = 8  # ours: the ego's SUMO route holds at most this many edges ahead...
EGO_WINDOW_M = 300.0  # ...and, past the first EGO_WINDOW_MIN, ends after this length [m]
EGO_WINDOW_MIN = 3  # ours: the edge the ego is on, the next one and the one after
NO_CONTROL = Control()  # coast: no steer, throttle or brake
# Gridlock: SUMO drivers that wait for each other at a junction (or for the ego, which waits
# for them) never move again with teleporting off. Like CARLA's traffic manager, which
# keeps traffic flowing, a background vehicle that has stood this long is taken out and a
# fresh one starts elsewhere: longer than any red phase, shorter than the Leaderboard's
# 180 s agent-blocked limit, so a jam the ego queues in dissolves before it counts. A
# vehicle that has stood still that long cannot hide an infraction: any contact with it
# began, and was recorded, while it stood there. A vehicle touching the ego stays: it
# stands where the ego is in its way, and freeing its spot lets the next one drive into
# the ego (CARLA's Town03 roundabout: 11 collisions on one route where one was recorded
# before); one queued ahead of the ego, 3.5 m or more beyond its front, goes.
# A vehicle stands in a jam when it has driven less than JAM_CREEP_M in JAM_WAIT_S: a
# queue leader that creeps forward now and then (SUMO's waiting time starts again at
# every creep above 0.1 m/s) stands in it as much as one that never moves (CARLA's Town03
# long route 13: the ego stood 180 s behind a leader 3.5 m ahead that crept).
JAM_WAIT_S = 90.0
JAM_CREEP_M = 5.0  # less than a car length in JAM_WAIT_S: no way through
JAM_KEEP_M = 8.0  # front bumper this close to the ego's centre (touching it): not moved
JAM_CHECK_TICKS = 20  # checked once a simulated second
# Mutual waits: where SUMO's view of a junction or a merge differs from the map (CARLA's
# internal lanes of unequal lengths, a turn that reaches into a crossing lane), a SUMO
# driver can wait for the ego while the ego waits for it, both for good. When the ego has
# stood MUTUAL_WAIT_S and a background vehicle ahead of it, within MUTUAL_NEAR_M, has
# stood as long waiting for the ego (the ego its leader, a junction foe it yields to, or on
# an internal lane that conflicts with the one the vehicle, still before the junction,
# enters next and that keeps TURN_CLEAR_M from the ego),
# that vehicle takes its turn: it ignores the ego (SUMO's carFollowModel.ignoreIDs and
# junctionModel.ignoreIDs) until it is MUTUAL_DONE_M away. It is ahead of the ego, so it
# drives away from it; the ego, waiting for it, follows once it has gone.
MUTUAL_WAIT_S = 20.0
MUTUAL_NEAR_M = 15.0
MUTUAL_DONE_M = 30.0
STILL_MPS = 0.1  # the Leaderboard's standing speed (agent blocked)
# ours: a driver taking its turn keeps its path this far from the ego's centre: half the
# ego's length, half the widest car's width, 0.5 m
TURN_CLEAR_M = 4.0
IGNORE_EGO_KEYS = ("carFollowModel.ignoreIDs", "junctionModel.ignoreIDs")
SPAWN_CLEAR_M = 8.0  # background vehicles whose front is this close to the ego start move


@dataclass(frozen=True, slots=True)
class SessionConfig:
    """town: registry name (or a label when net_path is given); seed for SUMO and our rng;
    vehicles / pedestrians: background counts (None = the town's Leaderboard density, and
    half as many walkers); step_s [s]; net_path: explicit SUMO net instead of the registry;
    ego: the ego's limits; error_log: file for SUMO's warnings and errors (without one,
    warnings are off and errors go to stderr); fcd_path: a file (.xml or .xml.gz) for
    SUMO's floating-car data of every vehicle and walker every FCD_PERIOD_S, the trace a
    replay moves the actors along (it changes nothing in the simulation)."""

    town: str
    seed: int = 0
    vehicles: int | None = None
    pedestrians: int | None = None
    step_s: float = SIM_STEP_S
    net_path: str | None = None
    ego: VehicleParams = VehicleParams()
    error_log: str | None = None
    fcd_path: str | None = None  # SUMO's FCD trace of every vehicle and walker (replays)

    def __post_init__(self) -> None:
        if self.step_s <= 0.0:
            raise ValueError(f"step_s must be positive, got {self.step_s}")
        for name in ("vehicles", "pedestrians"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")

    @property
    def vehicle_count(self) -> int:
        if self.vehicles is not None:
            return self.vehicles
        return LEADERBOARD_VEHICLES.get(self.town, DEFAULT_VEHICLES)

    @property
    def walker_count(self) -> int:
        if self.pedestrians is not None:
            return self.pedestrians
        return round(WALKERS_PER_VEHICLE * self.vehicle_count)


def resolve_net(config: SessionConfig) -> Path:
    """The SUMO net of the config: the explicit path, else the registry's town net."""
    if config.net_path is not None:
        path = Path(config.net_path)
        if not path.is_file():
            raise FileNotFoundError(f"net file not found: {path}")
        return path
    from networks import registry  # lazy: builds a built-in town on first use

    return registry.town_files(config.town).net_path


FCD_PERIOD_S = 0.1  # the replay trace: every second tick


def sumo_args(net: Path, config: SessionConfig) -> list[str]:
    """Command line of the headless simulation (teleports and SUMO's collision handling off)."""
    args = ["sumo", "-n", str(net), "--step-length", str(config.step_s),
            "--seed", str(config.seed), "--time-to-teleport", "-1",
            "--collision.action", "none", "--no-step-log", "true",
            "--duration-log.disable", "true", "--pedestrian.model", "striping"]
    if config.fcd_path:
        period = str(FCD_PERIOD_S)
        args += ["--fcd-output", config.fcd_path, "--device.fcd.period", period,
                 "--person-device.fcd.period", period]
    if config.error_log:
        args += ["--error-log", config.error_log]
    else:  # SUMO's warnings (emergency braking, walkers jammed) would bury progress bars
        args += ["--no-warnings", "true"]
    return args


class Session:
    """A running simulation. Use as a context manager; one per process at a time."""

    def __init__(self, config: SessionConfig) -> None:
        if _OPEN:
            raise SessionOpenError("a Session is already open in this process; close it first")
        self.config = config
        self._net = resolve_net(config)
        try:
            libsumo.start(sumo_args(self._net, config))
        except libsumo.TraCIException as exc:
            raise SimulationError(f"SUMO could not start on {self._net}: {exc}") from None
        _OPEN.append(self)
        self._geometry: MapGeometry | None = None
        self._ego: VehicleState | None = None
        self._ego_route: tuple[str, ...] = ()
        self._ego_route_id = ""  # SUMO's route of the ego: a window of _ego_route
        self._ego_start = 0  # index in _ego_route of the window's first edge
        self._edge_end: dict[str, tuple[str, float]] = {}  # edge: its to-junction, length
        self._windows: dict[str, tuple[str, ...]] = {}  # windows added to SUMO: their edges
        self._on_window = False  # whether SUMO drives the ego on its window (after a step)
        self._ego_lanes: EgoLanes | None = None
        self._ego_z = 0.0  # height [m] of the road under the ego at the last snapshot
        self._ego_attempts = 0
        self._ego_lane = ""  # the lane SUMO had the ego on after the last step
        self._shadow: Shadow | None = None
        self._control = Control()
        self._tick = 0
        self.jams_cleared = 0  # background vehicles moved out of a jam (JAM_WAIT_S)
        self.lane_order_repairs = 0  # times the ego was put back in order on its lane
        self._spare_lanes: dict[str, str] = {}  # per lane: another of its edge (_spare_lane)
        # per background vehicle: (odometer [m], time [s]) when it last got JAM_CREEP_M on
        self._jam_marks: dict[str, tuple[float, float]] = {}
        self.turns_given: list[str] = []  # vehicles that took their turn in a mutual wait
        self._taking_turn: set[str] = set()  # ... and ignore the ego now
        self._ego_still_s = 0.0  # how long the ego has stood (below STILL_MPS)
        self._snapshot: Snapshot | None = None
        self.scenarios: ScenarioDirector | None = None
        try:
            self._populate()
        except BaseException:
            self.close()  # a failed start must not leave libsumo running
            raise

    def _populate(self) -> None:
        """Types, background traffic and signal reader of the freshly started simulation."""
        config = self.config
        self.rng = np.random.default_rng(config.seed)
        self._reader = ActorReader(EGO_ID, hidden=(SHADOW_ID,))
        p = config.ego
        define_type(ActorType(EGO_TYPE, p.length_m, p.width_m, p.height_m, "passenger", 1.0))
        # The ego's motion is ours: SUMO must not warn that "its" braking is an emergency.
        libsumo.vehicletype.setDecel(EGO_TYPE, EGO_SUMO_DECEL_MPS2)
        libsumo.vehicletype.setEmergencyDecel(EGO_TYPE, EGO_SUMO_DECEL_MPS2)
        self.traffic = Traffic(self.rng, config.vehicle_count, config.walker_count)
        self._reader.sizes = self.traffic.sizes
        self._reader.driven_by_sumo = self.traffic.own
        keys = None
        if config.net_path is None:
            keys = tuple((s.tls_id, s.link_index) for s in self.geometry.signal_links)
        self._signals = SignalReader(keys)

    # -- lifecycle -------------------------------------------------------------------------
    def __enter__(self) -> Session:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """End the simulation; a new Session may be opened afterwards. Idempotent."""
        if self in _OPEN:
            _OPEN.remove(self)
            libsumo.close()

    # -- map -------------------------------------------------------------------------------
    @property
    def geometry(self) -> MapGeometry:
        """The town's static :class:`MapGeometry` (loaded on first use)."""
        if self._geometry is None:
            if self.config.net_path is not None:
                from networks.geometry_build import build_geometry

                self._geometry = build_geometry(self.config.town, self._net, None)
            else:
                from networks import registry

                self._geometry = registry.load_geometry(self.config.town)
        return self._geometry

    @property
    def signal_keys(self) -> tuple[tuple[str, int], ...]:
        """(tls_id, link_index) of each entry of ``Snapshot.signal_state``."""
        return self._signals.keys

    @property
    def teleports(self) -> int:
        """Vehicles SUMO teleported so far (should stay 0: teleporting is off)."""
        return self._reader.teleports

    # -- ego -------------------------------------------------------------------------------
    def add_ego(self, lane_id: str, s_m: float, route_edges: tuple[str, ...],
                speed_mps: float = 0.0) -> Snapshot:
        """Place the ego's centre ``s_m`` [m] along ``lane_id`` (normal or internal), heading
        along the lane, driving SUMO route ``route_edges``. Returns the current snapshot."""
        if self._ego is not None:
            raise EgoPlacementError("the ego is already in the simulation")
        position, yaw = lane_pose(lane_id, s_m)
        self._ego_attempts += 1  # a rejected route keeps its id in SUMO: never reuse it
        self._ego_route, self._ego_start = tuple(route_edges), 0
        try:
            self._ego_route_id = self._add_window_route(0)
            libsumo.vehicle.add(EGO_ID, self._ego_route_id, typeID=EGO_TYPE, depart="now",
                                departSpeed="0")
            libsumo.vehicle.setSpeedMode(EGO_ID, 0)
            self._on_window = True
        except libsumo.TraCIException as exc:
            raise EgoPlacementError(f"SUMO rejects the ego route {route_edges}: {exc}") from None
        self._ego = VehicleState(position=position, yaw_rad=yaw, speed_mps=float(speed_mps))
        self._shadow = Shadow(self.geometry, self.config.ego, WIDEST_VEHICLE_M, EGO_TYPE)
        self._ego_lanes = EgoLanes(self.geometry)
        self._clear_spawn(position, libsumo.vehicle.getIDList())
        self._push_ego()
        self._snapshot = None
        return self.snapshot()

    def _ego_window(self, start: int) -> list[str]:
        """The edges of the ego's route that SUMO is given from edge ``start`` on: at most
        EGO_WINDOW_EDGES of them, at least EGO_WINDOW_MIN and then about EGO_WINDOW_M
        long, always ending before the first edge that leads into a junction the window
        already passes (so no two parts of the window cross each other there)."""
        edges, out, seen, length = self._ego_route, list[str](), set[str](), 0.0
        for edge in edges[start:start + EGO_WINDOW_EDGES]:
            if edge not in self._edge_end:
                self._edge_end[edge] = (libsumo.edge.getToJunction(edge),
                                        libsumo.lane.getLength(f"{edge}_0"))
            junction, edge_m = self._edge_end[edge]
            long_enough = len(out) >= EGO_WINDOW_MIN and length >= EGO_WINDOW_M
            if out and (junction in seen or long_enough):
                break
            out.append(edge)
            seen.add(junction)
            length += edge_m
        return out

    def _add_window_route(self, start: int) -> str:
        """Add the window of the ego's route from edge ``start`` to SUMO; its route id."""
        route_id = f"ego.route.{self._ego_attempts}.{start}"
        if route_id not in self._windows:  # SUMO keeps a route id for good
            window = self._ego_window(start)
            libsumo.route.add(route_id, window)
            self._windows[route_id] = tuple(window)
        return route_id

    def _follow_ego_route(self) -> None:
        """After a step: once SUMO has the ego past the first edge of its window, the
        window starts at the ego's edge. If SUMO gave the ego a route of its own (a free
        placement off its route, or a lane SUMO preferred to the one named), it gets its
        window back when SUMO has it on an edge of that window again."""
        if self._ego is None or EGO_ID in self._reader.arrived_vehicles:
            return
        self._on_window = _ROUTE_ID(EGO_ID) == self._ego_route_id
        if self._on_window:
            k = _ROUTE_INDEX(EGO_ID)
            if k <= 0:
                return
            start = self._ego_start + k
        else:
            index = _ROUTE_INDEX(EGO_ID)
            edges = libsumo.vehicle.getRoute(EGO_ID)
            # back on an edge of the current window (never further along the route: the
            # route may pass the same edges again later)
            ahead = self._windows[self._ego_route_id]
            if not 0 <= index < len(edges) or edges[index] not in ahead:
                return
            start = self._ego_start + ahead.index(edges[index])
        route_id = self._add_window_route(start)
        try:
            libsumo.vehicle.setRouteID(EGO_ID, route_id)
        except libsumo.TraCIException:
            return  # SUMO has the ego elsewhere than its route says: try again next tick
        self._ego_route_id, self._ego_start, self._on_window = route_id, start, True

    def _clear_spawn(self, position: np.ndarray, ids: Sequence[str]) -> None:
        """Move the background vehicles among ``ids`` whose front is within SPAWN_CLEAR_M
        of the ego elsewhere (same count), so no route has a collision nobody drove into.
        Checked for those standing where the ego appears and, every tick, for those SUMO
        just inserted: before the ego's first move reaches SUMO it thinks the ego's spot
        is free and may insert a waiting vehicle on top of it."""
        for vid in ids:
            if vid == EGO_ID or not vid.startswith("bg."):
                continue
            x, y = libsumo.vehicle.getPosition(vid)  # front bumper
            if math.hypot(x - float(position[0]), y - float(position[1])) < SPAWN_CLEAR_M:
                self.traffic.move_elsewhere(vid)
                self._reader.forget_ids()

    def _jammed(self, vid: str, now: float) -> bool:
        """Whether ``vid`` has driven less than JAM_CREEP_M in the last JAM_WAIT_S (its
        odometer since the time it last got that far)."""
        odometer = libsumo.vehicle.getDistance(vid)
        mark = self._jam_marks.get(vid)
        if mark is None or odometer - mark[0] >= JAM_CREEP_M:
            self._jam_marks[vid] = (odometer, now)
            return False
        return now - mark[1] >= JAM_WAIT_S

    def _clear_jams(self) -> None:
        """Move every background vehicle in a jam (see JAM_CREEP_M) that is not near the
        ego elsewhere (in id order, so the draws of the new ones are the same on every
        run)."""
        ego = None if self._ego is None else self._ego.position.tolist()
        now = self._tick * self.config.step_s
        live = self.traffic.own.intersection(libsumo.vehicle.getIDList())
        self._jam_marks = {vid: mark for vid, mark in self._jam_marks.items() if vid in live}
        stuck = [vid for vid in sorted(live) if vid.startswith("bg.")
                 and self._jammed(vid, now)
                 and (ego is None or math.dist(libsumo.vehicle.getPosition(vid), ego)
                      >= JAM_KEEP_M)]
        for vid in stuck:
            self.traffic.move_elsewhere(vid)
        if stuck:
            self.jams_cleared += len(stuck)
            self._reader.forget_ids()

    def _take_turns(self) -> None:
        """Let the background vehicles in a mutual wait with the ego go first (see
        MUTUAL_WAIT_S), in id order; those far enough away heed the ego again."""
        if not self._taking_turn and self._ego_still_s < MUTUAL_WAIT_S:
            return  # nothing to undo, nobody to let go (most seconds)
        live = set(libsumo.vehicle.getIDList())
        ego = None if self._ego is None else self._ego.position.tolist()
        for vid in sorted(self._taking_turn):
            if vid not in live or ego is None or math.dist(
                    libsumo.vehicle.getPosition(vid), ego) > MUTUAL_DONE_M:
                if vid in live:
                    for key in IGNORE_EGO_KEYS:
                        libsumo.vehicle.setParameter(vid, key, "")
                self._taking_turn.discard(vid)
        if ego is None or self._ego is None or self._ego_still_s < MUTUAL_WAIT_S:
            return
        heading = (math.cos(self._ego.yaw_rad), math.sin(self._ego.yaw_rad))
        for vid in sorted(self.traffic.own.intersection(live) - self._taking_turn):
            x, y = libsumo.vehicle.getPosition(vid)
            dx, dy = x - ego[0], y - ego[1]
            if (dx * dx + dy * dy > MUTUAL_NEAR_M ** 2 or dx * heading[0] + dy * heading[1] <= 0
                    or libsumo.vehicle.getWaitingTime(vid) < MUTUAL_WAIT_S
                    or not _waits_for_ego(vid, self._ego_lane, ego)):
                continue
            for key in IGNORE_EGO_KEYS:
                libsumo.vehicle.setParameter(vid, key, EGO_ID)
            self._taking_turn.add(vid)
            self.turns_given.append(vid)

    def _push_ego(self) -> None:
        """Hand the ego's pose to SUMO (front bumper); takes effect in the next step."""
        assert self._ego is not None
        x, y = self._ego.position.tolist()
        yaw, length = self._ego.yaw_rad, self.config.ego.length_m
        lane = None
        if self._ego_lanes is not None and self._on_window:
            window = self._windows[self._ego_route_id]
            lane = self._ego_lanes.pick(window[:2], *front_bumper(x, y, yaw, length), yaw)
        if lane is not None:
            place_on_lane(EGO_ID, x, y, yaw, length, lane)
        else:  # off its route (or on a route SUMO gave it): SUMO's own matching
            place_vehicle(EGO_ID, x, y, yaw, length)
        if self._shadow is not None:  # drivers in a lane the ego reaches into see it there
            self._shadow.update(self._ego, self._ego_lane, self._ego_route_id)

    def add_scenarios(self, route_points: np.ndarray, route_lane_ids: tuple[str, ...],
                      rate_per_km: float, rng: np.random.Generator,
                      kinds: tuple[ScenarioKind, ...] = ALL_KINDS) -> tuple[ScenarioSite, ...]:
        """Plan scenario actors along the ego's route (points (N, 2) [m], lane ids (N,)) at
        ``rate_per_km`` and run them from the next tick on; returns the planned sites. A
        town with no lane walkers may use (as CARLA's towns import) gets no jaywalkers:
        SUMO would have nowhere to put one."""
        if self._ego is None:
            raise EgoPlacementError("add the ego before its scenarios")
        if not self.traffic.walkways.ids:
            kinds = tuple(k for k in kinds if k is not ScenarioKind.JAYWALKER)
        sites = plan_scenarios(np.asarray(route_points, dtype=np.float64),
                               tuple(route_lane_ids), self.geometry, rate_per_km, rng, kinds)
        return self.add_scenario_sites(route_points, sites)

    def add_scenario_sites(self, route_points: np.ndarray, sites: tuple[ScenarioSite, ...]
                           ) -> tuple[ScenarioSite, ...]:
        """Run the given scenario sites (a scenario file's triggers) from the next tick on;
        returns those placed: all but jaywalkers in a town without walkways."""
        if self._ego is None:
            raise EgoPlacementError("add the ego before its scenarios")
        walk = self.traffic.walkways.ids
        if not walk:
            sites = tuple(site for site in sites if site.kind is not ScenarioKind.JAYWALKER)
        self.scenarios = ScenarioDirector(sites, route_points, self._reader, self._ego_route[0],
                                          walk[0] if walk else self._ego_route[0],
                                          self.config.step_s)
        return sites

    def spawn_vehicle(self, actor_id: str, route_edges: tuple[str, ...], lane_index: int,
                      pos_m: float, speed_mps: float = 0.0,
                      actor_type: ActorType = VEHICLE_TYPES[1]) -> None:
        """Insert a SUMO-driven vehicle ``pos_m`` [m] along lane ``lane_index`` of the first
        route edge at the next step (e.g. a test's follower, a scenario actor)."""
        try:
            libsumo.route.add(f"{actor_id}.route", list(route_edges))
            libsumo.vehicle.add(actor_id, f"{actor_id}.route", typeID=actor_type.type_id,
                                depart="now", departLane=str(lane_index),
                                departPos=str(pos_m), departSpeed=str(speed_mps))
        except libsumo.TraCIException as exc:
            raise EgoPlacementError(f"SUMO rejects vehicle {actor_id!r}: {exc}") from None
        self._reader.sizes[actor_id] = (actor_type.length_m, actor_type.width_m,
                                        actor_type.height_m)

    # -- stepping --------------------------------------------------------------------------
    def step(self, control: Control = NO_CONTROL, interest: Interest | None = None) -> Snapshot:
        """Advance one tick: ego dynamics, then SUMO, then replace arrived actors. With
        ``interest`` the new snapshot holds only the actors in the region it returns for
        the new tick and ego state (None from it: every actor)."""
        if self._ego is not None:
            self._ego = step(self._ego, control, self.config.ego, self.config.step_s)
            self._control = control
        try:
            if self._ego is not None:
                self._push_ego()
            if self.scenarios is not None:
                self.scenarios.update(self._ego)
            libsumo.simulationStep()
            self._tick += 1
            self._reader.after_step()
            self._follow_ego_route()
            if self._ego is not None:
                self._clear_spawn(self._ego.position, self._reader.departed_vehicles)
            self.traffic.replace_arrived(self._reader.arrived_vehicles,
                                         self._reader.arrived_persons)
            if self._ego is not None:
                still = self._ego.speed_mps < STILL_MPS
                self._ego_still_s = self._ego_still_s + self.config.step_s if still else 0.0
            if self._tick % JAM_CHECK_TICKS == 0:
                self._clear_jams()
                self._take_turns()
            if self._shadow is not None and SHADOW_ID in self._reader.arrived_vehicles:
                self._shadow.arrived()
            if self._ego is not None and EGO_ID in self._reader.arrived_vehicles:
                self._readd_ego()
            self._snapshot = None
            snapshot = self.snapshot(interest)
            if self._ego is not None:
                self._keep_lane_order()  # on the lane the snapshot found the ego on
            return snapshot
        except (libsumo.TraCIException, libsumo.FatalTraCIError) as exc:
            # ours to raise: libsumo's own errors do not pickle out of a worker process
            raise SimulationError(f"SUMO failed at tick {self._tick}: {exc}") from None

    def _keep_lane_order(self) -> None:
        """Put the ego back in its place in SUMO's order of its lane when a car drove
        through it. SUMO keeps each lane's vehicles in order of their fronts and sorts a
        vehicle in only when it enters the lane; with collisions left to the criteria, a
        car that passes through the ego stays behind it in that order, with the ego as its
        leader at a negative gap: it halts just ahead of the ego for good, and the drivers
        behind the ego follow that car, not the ego, and drive into it (CARLA's Town06,
        short routes 2 and 15: three collisions after the first, and the ego blocked).
        When a neighbour of the ego in the lane's order that SUMO drives (not a scripted
        scenario actor such as the parked obstacle the ego passes) has its front on the other
        side of the ego's, the ego is moved onto another lane of its edge and straight back
        (``moveTo``; entering a lane sorts a vehicle in, moving along the same one does
        not). An edge with no other lane for the ego keeps its order."""
        lane = self._ego_lane
        if not lane:
            return
        order = _LANE_VEHICLES(lane)  # from the back of the lane to its front
        if len(order) < 2 or EGO_ID not in order:
            return
        i = order.index(EGO_ID)
        front = _LANE_POSITION(EGO_ID)
        behind = order[i - 1] if i > 0 else ""
        ahead = order[i + 1] if i + 1 < len(order) else ""
        if not ((_sumo_driven(behind) and _LANE_POSITION(behind) > front)
                or (_sumo_driven(ahead) and _LANE_POSITION(ahead) < front)):
            return  # in order, or out of order with what SUMO does not drive
        spare = self._spare_lanes.get(lane)
        if spare is None:
            spare = self._spare_lanes[lane] = _spare_lane(lane)
        if not spare:
            return
        try:
            libsumo.vehicle.moveTo(EGO_ID, spare, min(front, libsumo.lane.getLength(spare)))
        except libsumo.TraCIException:  # SUMO will not put the ego there: not this way
            self._spare_lanes[lane] = ""
            return
        with contextlib.suppress(libsumo.TraCIException):  # else the next push places it
            libsumo.vehicle.moveTo(EGO_ID, lane, front)
        self.lane_order_repairs += 1

    def _readd_ego(self) -> None:
        """SUMO lets the ego arrive at its route's end; keep it in the network."""
        libsumo.vehicle.add(EGO_ID, self._ego_route_id, typeID=EGO_TYPE, depart="now")
        libsumo.vehicle.setSpeedMode(EGO_ID, 0)
        self._on_window = True
        self._push_ego()

    def snapshot(self, interest: Interest | None = None) -> Snapshot:
        """The frozen world now (built once per tick; ``interest`` as in :meth:`step`)."""
        if self._snapshot is None:
            vehicles, persons, self._ego_lane = self._reader.ids()
            ego = self._ego_snapshot(self._ego_lane)
            region = interest(self._tick, ego) if interest is not None and ego else None
            try:
                actors = self._reader.read(vehicles, persons, self._tick, region)
            except libsumo.TraCIException:  # an actor left SUMO between steps, unannounced
                self._reader.forget_ids()
                vehicles, persons, self._ego_lane = self._reader.ids()
                actors = self._reader.read(vehicles, persons, self._tick, region)
            state, yields = self._signals.read()
            self._snapshot = Snapshot(
                tick=self._tick, time_s=self._tick * self.config.step_s, ego=ego,
                actors=actors, signal_state=state, region=region, signal_yield=yields)
        return self._snapshot

    def _ego_snapshot(self, lane_id: str) -> EgoState | None:
        if self._ego is None:
            return None
        p = self.config.ego
        if lane_id:  # the height of the road SUMO has the ego on (kept while it has none)
            self._ego_z = float(_POSITION_3D(EGO_ID)[2])
        return EgoState(position=self._ego.position.copy(), yaw_rad=self._ego.yaw_rad,
                        speed_mps=self._ego.speed_mps, accel_mps2=self._ego.accel_mps2,
                        steer_angle_rad=self._ego.steer_angle_rad, length_m=p.length_m,
                        width_m=p.width_m, height_m=p.height_m,
                        lane_id=lane_id, control=self._control, z_m=self._ego_z)


def _sumo_driven(vehicle_id: str) -> bool:
    """Whether SUMO's car following drives ``vehicle_id`` (not the ego, its shadow or a
    scripted scenario actor)."""
    return bool(vehicle_id) and vehicle_id not in (EGO_ID, SHADOW_ID) \
        and not vehicle_id.startswith(SCENARIO_PREFIX)


def _spare_lane(lane_id: str) -> str:
    """Another lane of ``lane_id``'s edge that the ego may drive on ("" if none)."""
    edge, _, text = lane_id.rpartition("_")
    index = int(text)
    others = sorted(set(range(libsumo.edge.getLaneNumber(edge))) - {index},
                    key=lambda k: abs(k - index))  # the nearest first
    for other in (f"{edge}_{k}" for k in others):
        allowed = libsumo.lane.getAllowed(other)  # empty: every class
        if "passenger" not in libsumo.lane.getDisallowed(other) and (
                not allowed or "passenger" in allowed):
            return other
    return ""


def _waits_for_ego(vehicle_id: str, ego_lane: str, ego_xy: Sequence[float]) -> bool:
    """Whether SUMO has a vehicle wait for the ego: the ego is its leader within
    MUTUAL_NEAR_M, a foe at the junction ahead that it must let pass, or stands on
    ``ego_lane``, an internal lane that conflicts with the internal lane the vehicle,
    still before the junction, enters next, whose centreline passes the ego's centre
    ``ego_xy`` no nearer than TURN_CLEAR_M (going first, it does not touch the ego). SUMO
    lists no junction foe for the last: CARLA's Town03 junction 1469 has a 0.2 m edge
    inside it (-12), and a driver standing on it before :1469_6_0 waited for the ego on
    :1469_1_0, which waited for it (long route 13, blocked). Drivers already inside a
    junction are left out: their way on may cross the ego's body (CARLA's Town01, junction
    332: counted, they drove into the ego)."""
    leader = libsumo.vehicle.getLeader(vehicle_id, MUTUAL_NEAR_M)
    if leader and leader[0] == EGO_ID:
        return True
    if any(foe[0] == EGO_ID for foe in libsumo.vehicle.getJunctionFoes(
            vehicle_id, MUTUAL_NEAR_M)):
        return True
    lane = libsumo.vehicle.getLaneID(vehicle_id)
    if not ego_lane.startswith(":") or lane.startswith(":"):
        return False
    route, index = libsumo.vehicle.getRoute(vehicle_id), libsumo.vehicle.getRouteIndex(vehicle_id)
    following = route[index + 1] if 0 <= index < len(route) - 1 else None
    for link in libsumo.lane.getLinks(lane):
        to_lane, via = str(link[0]), str(link[4])
        if via and to_lane.rsplit("_", 1)[0] == following \
                and ego_lane in libsumo.lane.getInternalFoes(via):
            shape = line_segments(np.asarray(libsumo.lane.getShape(via), dtype=np.float64))
            return abs(project_point(shape, float(ego_xy[0]), float(ego_xy[1]))[3]) \
                >= TURN_CLEAR_M
    return False


def lane_pose(lane_id: str, s_m: float) -> tuple[np.ndarray, float]:
    """Point (2,) [m] and heading [rad] ``s_m`` along a lane's centreline in SUMO."""
    try:
        shape = np.asarray(libsumo.lane.getShape(lane_id), dtype=np.float64)
    except libsumo.TraCIException:
        raise EgoPlacementError(f"unknown lane {lane_id!r}") from None
    seg = np.diff(shape, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    if not 0.0 <= s_m <= cum[-1]:
        raise EgoPlacementError(f"s = {s_m} m outside lane {lane_id!r} (0..{cum[-1]:.1f} m)")
    i = min(int(np.searchsorted(cum, s_m, side="right")) - 1, len(seg) - 1)
    frac = (s_m - cum[i]) / seg_len[i] if seg_len[i] > 0 else 0.0
    return shape[i] + frac * seg[i], math.atan2(seg[i, 1], seg[i, 0])
