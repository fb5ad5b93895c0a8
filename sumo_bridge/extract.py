"""Reading the world out of SUMO cheaply: direct libsumo getters in, numpy arrays out.

Measured on Town05 (120 vehicles, 60 walkers): a libsumo subscription costs ~3 us per
object per step inside ``simulationStep`` plus ~1.7 us per object to convert its results,
while a direct getter costs ~0.5 us (no TraCI serialisation in libsumo). So the reader
calls getters per variable with ``map``. Positions are turned from SUMO's front bumper
into the footprint centre here (networks/frames.py).

Re-measured (Town05, 181 actors, shared 2-core box): the read costs ~0.2-0.3 ms per tick
right after ``simulationStep`` (about twice the warm-cache cost of the same getters);
per-object subscriptions (+~0.3 ms per step) and one context subscription on the ego
covering the net (+~1.4 ms) are slower; reading row-wise (all variables per actor) saves
~10 % of the getter time but the transposition back into columns eats it. Actors whose
speed is 0 (~20 %) could skip position/angle, but SUMO may change a standing vehicle's
lane, so that is not exact. The full read is what bounds the bridge's overhead.

So the readers of a snapshot say which actors they look at (an ActorRegion) and the read
skips the rest: a far background actor's position is read again only once its speed
bound lets it reach the region (about 11 of 180 actors a tick in bench sim's drive, 3 of
them inside).

Right after ``simulationStep`` everything runs 3-4 times slower than warm: SUMO's step
(whose data about fills a 2 MB L2 by itself) has pushed out the interpreter's, numpy's and the
reader's code and data, and the bridge's Python in turn slows SUMO's next step by pushing
out SUMO's. Callgrind's cache model counts it: with the ego and a region read, SUMO's step
missed L2 ~5000 times a tick against ~1000 bare. What costs is the number of distinct code
paths a tick, more than the work: so the region read handles its few candidates in plain
floats (no numpy but the prefilter over every actor and one array per output field),
reads an angle only for candidates that may be inside, avoids numpy's fancy and scalar
indexing, and asks SUMO nothing it already said (the id lists stay until something
departs or arrives). That took SUMO's misses to ~3500 and the Python side from ~580k to
~400k instructions a tick.
"""

from __future__ import annotations

import bisect
import math
import re
from collections.abc import Collection, Iterable
from itertools import chain, repeat

import libsumo
import numpy as np
import numpy.typing as npt

from networks.frames import sumo_angle_to_yaw, sumo_angles_to_yaw
from sumo_bridge.calls import raw_libsumo
from sumo_bridge.snapshot import ActorKind, ActorRegion, Actors, LightState

DEFAULT_SIZE = (4.5, 1.8, 1.5)  # SUMO's default passenger car, for actors we did not spawn
_STATIC_PROGRAM = 0  # libsumo TraCILogic.type of a fixed-time traffic-light program
JUMP_SLACK_M = 2.0  # ours: room for a position jump where one lane's shape ends off the next's
_WALKINGAREA = re.compile(r"^:.+_w\d+_\d+$")  # netconvert's walkingarea lane ids
ROUNDING_M = 1e-6  # ours: covers float rounding in the region prefilter (ActorReader._maybe_in)
_LUT = np.full(256, LightState.OFF, dtype=np.int64)
for _char in "rsyugGoO":
    _LUT[ord(_char)] = LightState.from_sumo(_char)
_YIELDS = np.zeros(256, dtype=bool)  # SUMO's states that let traffic go but must yield
_YIELDS[[ord("g"), ord("o")]] = True


class _Getters:
    """The per-actor getters of one libsumo domain (:func:`raw_libsumo`)."""

    def __init__(self, domain: str) -> None:
        self.getIDList = raw_libsumo(domain, "getIDList")
        self.getPosition = raw_libsumo(domain, "getPosition")
        self.getPosition3D = raw_libsumo(domain, "getPosition3D")
        self.getAngle = raw_libsumo(domain, "getAngle")
        self.getSpeed = raw_libsumo(domain, "getSpeed")
        self.getLaneID = raw_libsumo(domain, "getLaneID")
        self.getSignals = raw_libsumo(domain, "getSignals") if domain == "vehicle" else _no_signals


def _no_signals(person_id: str) -> int:
    """A person's signal bits: none."""
    return 0


_V, _P = _Getters("vehicle"), _Getters("person")
_ARRIVED = raw_libsumo("simulation", "getArrivedIDList")
_ARRIVED_PERSONS = raw_libsumo("simulation", "getArrivedPersonIDList")
_DEPARTED = raw_libsumo("simulation", "getDepartedIDList")
_DEPARTED_PERSONS = raw_libsumo("simulation", "getDepartedPersonIDList")
_TELEPORTS = raw_libsumo("simulation", "getStartingTeleportNumber")
_TIME = raw_libsumo("simulation", "getTime")
_NONE = np.zeros(0, dtype=np.int64)  # no index (never written)


def _column(values: Iterable[float], n: int) -> npt.NDArray[np.float64]:
    """(n,) float64 of n values (SUMO getter results, e.g. ``map(getSpeed, ids)``)."""
    return np.fromiter(values, dtype=np.float64, count=n) if n else np.zeros(0)


def _xyz(points: Iterable[tuple[float, float, float]], n: int) -> npt.NDArray[np.float64]:
    """(n, 3) float64 of n (x, y, z) triples (SUMO getter results)."""
    if not n:
        return np.zeros((0, 3))
    return np.fromiter(chain.from_iterable(points), dtype=np.float64,
                       count=3 * n).reshape(n, 3)


class ActorReader:
    """Builds :class:`Actors` each tick and tracks arrivals and teleports.

    ``sizes`` maps actor id -> (length, width, height) [m] and ``kinds`` id -> ActorKind
    for actors whose kind is not the default of their domain (vehicle / pedestrian).
    ``driven_by_sumo`` holds the ids whose motion only SUMO makes (the background
    traffic): read for a region, such an actor's position is read again only once it may
    have come within reach of the region since it was last read (:meth:`read`).
    """

    def __init__(self, ego_id: str, driven_by_sumo: Collection[str] = frozenset(),
                 hidden: Collection[str] = ()) -> None:
        self.ego_id = ego_id
        self._not_actors = frozenset({ego_id, *hidden})  # the ego, and its shadow
        self.driven_by_sumo = driven_by_sumo
        self.sizes: dict[str, tuple[float, float, float]] = {}
        self.kinds: dict[str, ActorKind] = {}
        self.speed_override: dict[str, float] = {}  # scripted actors: their true speed
        self.teleports = 0
        self.positions_read = 0  # actors whose position a read asked SUMO for, in all
        self.arrived_vehicles: tuple[str, ...] = ()
        self.arrived_persons: tuple[str, ...] = ()
        self.departed_vehicles: tuple[str, ...] = ()
        self._ids: tuple[list[str], list[str], bool] | None = None  # see ids()
        self._static_for: tuple[str, ...] = ()  # ids the cached per-actor arrays belong to
        self._static_lists: tuple[list[str], list[str]] = ([], [])  # ... as ids() gave them
        self._half_length: list[float] = []  # _front_slack as floats
        self._kind_list: list[int] = []  # _kind as ints
        self._size_list: list[list[float]] = []  # _size as floats
        self._size = np.zeros((0, 3))
        self._kind = np.zeros(0, np.int64)
        self._front_slack = np.zeros(0)  # footprint centre to SUMO's position [m]
        self._index: dict[str, int] = {}
        self._seen_z = np.zeros(0, dtype=np.complex128)  # SUMO position when last read
        self._seen_xy = self._seen_z.view(np.float64).reshape(0, 2)  # ... as (N, 2) x, y
        # ... and the slack it allows, less the reach of every tick up to the read (+inf:
        # never read, or not SUMO's alone): see _maybe_in
        self._slack_base = np.zeros(0)
        self._pinned = np.zeros(0, dtype=bool)  # not driven by SUMO alone
        self._any_pinned = False
        self._tick_reach_m: float | None = None
        self._walk_jump_m: float | None = None
        self._allow = np.zeros(0)  # how far the centre may lie from a read position [m]
        self._allow_list: list[float] = []  # ... as floats

    def after_step(self) -> None:
        """Remember what arrived and departed this step, count teleports."""
        self.arrived_vehicles = tuple(_ARRIVED())
        self.arrived_persons = tuple(_ARRIVED_PERSONS())
        self.departed_vehicles = tuple(_DEPARTED())
        teleports = _TELEPORTS()
        if (self.arrived_vehicles or self.arrived_persons or self.departed_vehicles
                or teleports or _DEPARTED_PERSONS()):
            self._ids = None
        if teleports:  # a jump no speed bounds: forget where everybody was
            self.teleports += teleports
            self._slack_base[:] = np.inf
        for aid in self.arrived_vehicles + self.arrived_persons:
            self.sizes.pop(aid, None)
            self.kinds.pop(aid, None)

    def tick_reach_m(self) -> float:
        """How far [m] a SUMO-driven actor's position can move in one step: the fastest
        type's top speed for a step, plus the widest lane vehicles may use (a lane change
        is one sideways jump per step; sidewalks and crossings, often wider, see none),
        plus JUMP_SLACK_M (where consecutive lane shapes do not meet)."""
        if self._tick_reach_m is None:
            top = max(map(libsumo.vehicletype.getMaxSpeed, libsumo.vehicletype.getIDList()))
            wide = max((libsumo.lane.getWidth(lane) for lane in libsumo.lane.getIDList()
                        if libsumo.lane.getAllowed(lane) != ("pedestrian",)), default=0.0)
            self._tick_reach_m = top * libsumo.simulation.getDeltaT() + wide + JUMP_SLACK_M
        return self._tick_reach_m

    def walk_jump_m(self) -> float:
        """How far [m] a walker may jump in one step beyond its walking: SUMO's striping
        model can move a walker from a walkingarea onto the start of a crossing at the far
        side of it (27 m in Town05, where the speed allows 0.5 m). The widest walkingarea's
        extent (its bounding box diagonal) plus JUMP_SLACK_M bounds it. A walker walks a
        whole crossing between two such jumps (it lands at the crossing's start), a few
        seconds at walking speed, against the metres of tick_reach_m each tick: so one
        jump's allowance, on top of the tick reach, covers all of them."""
        if self._walk_jump_m is None:
            widest = 0.0
            for lane in libsumo.lane.getIDList():
                if _WALKINGAREA.match(lane):
                    xs, ys = zip(*libsumo.lane.getShape(lane), strict=True)
                    widest = max(widest, math.hypot(max(xs) - min(xs), max(ys) - min(ys)))
            self._walk_jump_m = widest + JUMP_SLACK_M
        return self._walk_jump_m

    def _static(self, vehicles: list[str], persons: list[str]) -> None:
        """Rebuild the per-actor arrays (size, kind, half length, pinned, and the last
        read positions) when the id lists are other lists than last time (:meth:`ids`
        hands out the same lists while nothing changed). An actor's static values are
        fixed once it is in the lists (the bridge sets its size and kind before it
        departs), so the actors still there keep their rows' values and only the new ones
        are looked up: a step changes one or two of ~180 (a full rebuild took ~85 us)."""
        if vehicles is self._static_lists[0] and persons is self._static_lists[1]:
            return
        ids = tuple(vehicles + persons)
        n, n_veh = len(ids), len(vehicles)
        old = np.fromiter(map(self._index.get, ids, repeat(-1, n)), np.int64, count=n)
        kept = old >= 0
        size, kind, front = np.empty((n, 3)), np.empty(n, np.int64), np.zeros(n)
        pinned, seen_z = np.zeros(n, dtype=bool), np.zeros(n, np.complex128)
        slack_base = np.full(n, np.inf)
        if kept.any():
            rows, was = kept.nonzero()[0], old[kept]
            size[rows], kind[rows], front[rows] = self._size[was], self._kind[was], \
                self._front_slack[was]
            pinned[rows], seen_z[rows] = self._pinned[was], self._seen_z[was]
            slack_base[rows] = self._slack_base[was]
        for i in (~kept).nonzero()[0].tolist():
            aid = ids[i]
            size[i] = self.sizes.get(aid, DEFAULT_SIZE)
            default = ActorKind.VEHICLE if i < n_veh else ActorKind.PEDESTRIAN
            kind[i] = self.kinds.get(aid, default)
            front[i] = 0.5 * size[i, 0] if i < n_veh else 0.0
            pinned[i] = aid not in self.driven_by_sumo
        self._static_lists, self._static_for = (vehicles, persons), ids
        self._size, self._kind, self._front_slack, self._pinned = size, kind, front, pinned
        self._half_length = front.tolist()
        self._allow = front.copy()
        self._allow[n_veh:] = self.walk_jump_m()
        self._allow_list = self._allow.tolist()
        self._kind_list, self._size_list = kind.tolist(), size.tolist()
        self._any_pinned = bool(pinned.any())
        self._seen_z, self._slack_base = seen_z, slack_base
        self._seen_xy = seen_z.view(np.float64).reshape(n, 2)
        self._index = dict(zip(ids, range(n), strict=True))

    def ids(self) -> tuple[list[str], list[str], str]:
        """Vehicle ids but the ego's and the hidden ones, person ids (do not change these
        lists), and the lane SUMO mapped the ego onto at the last step ("" before it
        departed).

        The id lists are read again only when they may have changed: after a step in which
        something departed, arrived or teleported, or after :meth:`forget_ids` (the bridge
        calls it when it adds or removes an actor between steps that SUMO will not announce:
        a removal, or a person whose plan starts with a waiting stage). SUMO keeps its
        actors in a map, so the same set comes back in the same order. Asking SUMO each
        tick whether its counts moved costs more than it saves: ``vehicle.getIDCount``
        walks every vehicle, and the running-vehicle statistic takes ~13 us right after a
        step."""
        cached = self._ids
        if cached is None:
            every = _V.getIDList()
            vehicles = [v for v in every if v not in self._not_actors]
            cached = self._ids = (vehicles, list(_P.getIDList()), self.ego_id in every)
        return cached[0], cached[1], _V.getLaneID(self.ego_id) if cached[2] else ""

    def forget_ids(self) -> None:
        """Read the id lists again at the next :meth:`ids`: an actor left SUMO between
        steps."""
        self._ids = None

    def read(self, vehicles: list[str], persons: list[str], tick: int,
             region: ActorRegion | None = None) -> Actors:
        """The actors among ``vehicles`` and ``persons`` (from :meth:`ids`) at ``tick`` as
        arrays with centre positions: all of them, or those whose centre lies in ``region``.

        For a region, only the positions of actors that may be in it are read: those not
        driven by SUMO, those never read, and those whose last read position lies within
        reach of the region (half a vehicle's length or a walker's :meth:`walk_jump_m`,
        plus :meth:`tick_reach_m` per tick since).
        Those get their angle read too, and only those inside the region the rest.

        Both ways compute an actor's centre and yaw with the same float operations
        (``math.cos``/``math.sin``, which numpy's SIMD loops need not match), so a region
        holds the very numbers a read of every actor gives."""
        if not vehicles and not persons:
            return Actors.empty()
        self._static(vehicles, persons)
        if region is None:
            actors = self._read_all(vehicles, persons, tick)
        else:
            actors = self._read_region(vehicles, persons, tick, region)
        if self._any_pinned:  # actors not driven by SUMO alone: always read again
            self._slack_base[self._pinned] = np.inf
        return actors

    def _read_all(self, vehicles: list[str], persons: list[str], tick: int) -> Actors:
        n_veh, n = len(vehicles), len(vehicles) + len(persons)
        xyz = _xyz(chain(map(_V.getPosition3D, vehicles), map(_P.getPosition3D, persons)), n)
        pos, z = xyz[:, :2].copy(), xyz[:, 2].copy()
        self.positions_read += n
        self._seen_xy[:] = pos
        self._slack_base = self._allow - tick * self.tick_reach_m()
        yaw = sumo_angles_to_yaw(_column(chain(map(_V.getAngle, vehicles),
                                               map(_P.getAngle, persons)), n))
        half = self._front_slack[:n_veh]
        heading = yaw[:n_veh].tolist()
        pos[:n_veh, 0] -= half * _column(map(math.cos, heading), n_veh)  # front -> centre
        pos[:n_veh, 1] -= half * _column(map(math.sin, heading), n_veh)
        signals = np.fromiter(chain(map(_V.getSignals, vehicles), repeat(0, len(persons))),
                              np.int64, count=n)
        speed = _column(chain(map(_V.getSpeed, vehicles), map(_P.getSpeed, persons)), n)
        lanes = tuple(map(_V.getLaneID, vehicles)) + tuple(map(_P.getLaneID, persons))
        for aid, v in self.speed_override.items():
            if aid in self._index:
                speed[self._index[aid]] = v
        return Actors(ids=self._static_for, kind=self._kind.copy(), position=pos,
                      yaw_rad=yaw, speed_mps=speed, size=self._size.copy(), lane_ids=lanes,
                      signals=signals, z_m=z)

    def _read_region(self, vehicles: list[str], persons: list[str], tick: int,
                     region: ActorRegion) -> Actors:
        """:meth:`read` for a region: a handful of candidates a tick (about 11 of 180 in
        bench sim's drive), so plain floats per candidate rather than numpy calls, whose
        fixed cost (and code, which SUMO's step has just pushed out of the cache) would
        outweigh the work. A walker's centre is its position, so its first test is the
        region's own but for ROUNDING_M."""
        n_veh = len(vehicles)
        seen_z, slack_base, half = self._seen_z, self._slack_base, self._half_length
        allow = self._allow_list
        spent = tick * self.tick_reach_m()
        discs, override = region.discs, self.speed_override
        rows = self._maybe_in(region, tick).tolist()
        self.positions_read += len(rows)
        ids: list[str] = []
        lanes: list[str] = []
        kinds: list[int] = []
        sizes: list[float] = []
        xy: list[float] = []
        zs: list[float] = []
        yaws: list[float] = []
        speeds: list[float] = []
        signals: list[int] = []
        split = bisect.bisect_left(rows, n_veh)
        for group, names, offset, get in ((rows[:split], vehicles, 0, _V),
                                          (rows[split:], persons, n_veh, _P)):
            position, angle, speed_of, lane_of = get.getPosition3D, get.getAngle, \
                get.getSpeed, get.getLaneID
            signals_of = get.getSignals
            for row in group:
                aid = names[row - offset]
                x, y, z = position(aid)
                seen_z[row] = complex(x, y)
                h = half[row]
                slack_base[row] = allow[row] - spent
                if not _near_discs(x, y, h + ROUNDING_M, discs):
                    continue  # the centre lies within h of the front: outside
                yaw = sumo_angle_to_yaw(angle(aid))
                if h:  # a vehicle: front bumper -> centre
                    x -= h * math.cos(yaw)
                    y -= h * math.sin(yaw)
                if not _near_discs(x, y, 0.0, discs):
                    continue
                ids.append(aid)
                kinds.append(self._kind_list[row])
                sizes += self._size_list[row]
                xy += (x, y)
                zs.append(z)
                yaws.append(yaw)
                speed = override.get(aid)
                speeds.append(speed_of(aid) if speed is None else speed)
                signals.append(signals_of(aid))
                lanes.append(lane_of(aid))
        n = len(ids)
        return Actors(ids=tuple(ids), kind=np.array(kinds, dtype=np.int64),
                      position=np.array(xy, dtype=np.float64).reshape(n, 2),
                      yaw_rad=np.array(yaws, dtype=np.float64),
                      speed_mps=np.array(speeds, dtype=np.float64),
                      size=np.array(sizes, dtype=np.float64).reshape(n, 3),
                      lane_ids=tuple(lanes), signals=np.array(signals, dtype=np.int64),
                      z_m=np.array(zs, dtype=np.float64))

    def _maybe_in(self, region: ActorRegion, tick: int) -> npt.NDArray[np.int64]:
        """Indices of the actors that may be in ``region`` at ``tick``: those whose last
        read position is within their slack (half a vehicle's length or a walker's
        walk_jump_m, plus tick_reach_m per tick since the read; infinite for actors never
        read or not driven by SUMO alone) of a disc. A prefilter (the triangle inequality:
        a vehicle's centre lies within half a length of SUMO's front position): its
        distance is a hypot rather than the region's own sum of squares, and the slack is
        kept as ``_slack_base`` (that allowance minus the reach of every tick up to the
        read) plus the reach up to ``tick``; ROUNDING_M covers the last bits either differs
        by."""
        grown = tick * self.tick_reach_m() + ROUNDING_M
        near: npt.NDArray[np.bool_] | None = None
        for cx, cy, radius in region.discs:
            hit = np.abs(self._seen_z - complex(cx, cy)) < self._slack_base + (grown + radius)
            near = hit if near is None else np.logical_or(near, hit, out=near)
        return _NONE if near is None else near.nonzero()[0]


def _near_discs(x: float, y: float, slack_m: float,
                discs: tuple[tuple[float, float, float], ...]) -> bool:
    """Whether (x, y) is closer than radius + slack to some disc's centre (the sum of
    squares of :meth:`ActorRegion.contains`, in plain floats)."""
    for cx, cy, radius in discs:
        dx, dy, reach = x - cx, y - cy, radius + slack_m
        if dx * dx + dy * dy < reach * reach:
            return True
    return False


class SignalReader:
    """Signal state per controlled link, in a fixed order of (tls_id, link_index) keys.

    When every traffic light runs a static program (netconvert's default; this project
    never sets a light), the state cannot change before the earliest next switch SUMO
    reports, and until then the last state is handed out again (read-only)."""

    def __init__(self, keys: tuple[tuple[str, int], ...] | None) -> None:
        tls_ids = tuple(sorted(libsumo.trafficlight.getIDList()))
        offsets, total = {}, 0
        for tls in tls_ids:
            offsets[tls] = total
            total += len(libsumo.trafficlight.getRedYellowGreenState(tls))
        if keys is None:
            keys = tuple((tls, i) for tls in tls_ids
                         for i in range(len(libsumo.trafficlight.getRedYellowGreenState(tls))))
        self.keys = keys
        self._tls_ids = tls_ids
        self._index = np.array([offsets[t] + i for t, i in keys], dtype=np.int64)
        self._static = all(logic.type == _STATIC_PROGRAM for tls in tls_ids
                           for logic in libsumo.trafficlight.getAllProgramLogics(tls))
        self._last: tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]] | None = None
        self._valid_until = -math.inf  # simulation time [s] of the earliest next switch

    def read(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
        """(L,) LightState values and (L,) whether each link must yield (SUMO's 'g' and
        'o'), in ``keys`` order (do not write to them)."""
        if self._last is not None and _TIME() < self._valid_until:
            return self._last
        joined = "".join(map(libsumo.trafficlight.getRedYellowGreenState, self._tls_ids))
        codes = np.frombuffer(joined.encode("ascii"), dtype=np.uint8)[self._index] \
            if len(self._index) else np.zeros(0, np.uint8)
        state, yields = _LUT[codes], _YIELDS[codes]
        if self._static:
            state.flags.writeable = yields.flags.writeable = False
            self._last = state, yields
            self._valid_until = min(map(libsumo.trafficlight.getNextSwitch, self._tls_ids),
                                    default=math.inf)
        return state, yields
