"""Background vehicles and pedestrians at a constant, seeded count.

Every random choice (start edge, destination, vehicle class) comes from the session's
``np.random.Generator``; SUMO's own randomness (speed factors, insertion) from its
``--seed``. A vehicle or walker that arrives is replaced at once by a new one starting
elsewhere, so the count stays constant and traffic stays spread over the town.
"""

from __future__ import annotations

from dataclasses import dataclass

import libsumo
import numpy as np

from networks.graph import component_labels

MAX_VEHICLES_PER_LANE_KM = 20.0  # cap for tiny nets: one car per 50 m of lane
MAX_WALKERS_PER_SIDEWALK_KM = 20.0
MIN_TRIP_EDGES = 3  # a trip drives at least this many edges (no one-block hops)
ROUTE_TRIES = 20


@dataclass(frozen=True, slots=True)
class ActorType:
    """A SUMO vehicle type of this project: id, box [m], vehicle class, share of spawns."""

    type_id: str
    length_m: float
    width_m: float
    height_m: float
    vclass: str
    share: float


# Sizes of CARLA's common blueprints (Audi A2, Tesla Model 3, VW T2 van).
VEHICLE_TYPES = (
    ActorType("sumodrive_compact", 3.7, 1.8, 1.5, "passenger", 0.3),
    ActorType("sumodrive_car", 4.8, 2.1, 1.5, "passenger", 0.5),
    ActorType("sumodrive_van", 4.5, 2.1, 2.0, "passenger", 0.2),
)
WALKER_TYPE = ActorType("sumodrive_walker", 0.5, 0.5, 1.8, "pedestrian", 1.0)
WIDEST_VEHICLE_M = max(t.width_m for t in VEHICLE_TYPES)  # the ego's shadow allows for it


def define_type(t: ActorType, base: str = "DEFAULT_VEHTYPE") -> None:
    """Create ``t`` in the running simulation as a copy of SUMO's ``base`` type."""
    libsumo.vehicletype.copy(base, t.type_id)
    libsumo.vehicletype.setLength(t.type_id, t.length_m)
    libsumo.vehicletype.setWidth(t.type_id, t.width_m)
    libsumo.vehicletype.setHeight(t.type_id, t.height_m)
    libsumo.vehicletype.setVehicleClass(t.type_id, t.vclass)


def _allows(lane_id: str, vclass: str) -> bool:
    allowed = libsumo.lane.getAllowed(lane_id)
    return not allowed or vclass in allowed


def _lane_graph(vclass: str) -> dict[str, set[str]]:
    """Edge id -> edges its ``vclass`` lanes lead to (SUMO links, internal lanes included:
    for walkers the walking areas and crossings that join sidewalks)."""
    succ: dict[str, set[str]] = {}
    for lane in libsumo.lane.getIDList():
        if not _allows(lane, vclass):
            continue
        edge = libsumo.lane.getEdgeID(lane)
        out = succ.setdefault(edge, set())
        for link in libsumo.lane.getLinks(lane):
            if _allows(link[0], vclass):
                out.add(libsumo.lane.getEdgeID(link[0]))
    return succ


def reachability_groups(vclass: str, directed: bool) -> dict[str, int]:
    """Edge id -> label of its strongly connected component in the ``vclass`` lane graph
    (Kosaraju); undirected (walkers walk sidewalks both ways) gives connected components.
    Two edges with one label reach each other, so a trip between them has a route."""
    succ = _lane_graph(vclass)
    if not directed:
        for a, targets in list(succ.items()):
            for b in targets & succ.keys():
                succ[b].add(a)
    return component_labels(succ)


@dataclass(frozen=True, slots=True)
class EdgeSet:
    """Non-internal edges usable by one mode: ids (E,), weights (E,) for spawning
    (proportional to usable lane length), total usable lane length [m], group (E,) int
    reachability label (:func:`reachability_groups`): trips stay within one group."""

    ids: tuple[str, ...]
    weights: np.ndarray
    lane_length_m: float
    group: np.ndarray

    @staticmethod
    def scan(vclass: str, directed: bool = True) -> EdgeSet:
        ids, lengths = [], []
        for edge in libsumo.edge.getIDList():
            if edge.startswith(":"):
                continue
            n = libsumo.edge.getLaneNumber(edge)
            usable = [i for i in range(n) if _allows(f"{edge}_{i}", vclass)]
            if usable:
                ids.append(edge)
                lengths.append(len(usable) * libsumo.lane.getLength(f"{edge}_{usable[0]}"))
        total = float(sum(lengths))
        weights = np.asarray(lengths, dtype=np.float64) / total if total else np.zeros(0)
        labels = reachability_groups(vclass, directed)
        group = np.array([labels.get(e, -1) for e in ids], dtype=np.int64)
        return EdgeSet(tuple(ids), weights, total, group)

    def pair(self, rng: np.random.Generator) -> tuple[str, str]:
        """A random (start, goal) in one group; start weighted by lane length, goal too
        within the start's group. One group: the same draws as an unconstrained pair."""
        if len(np.unique(self.group)) <= 1:
            a, b = rng.choice(len(self.ids), size=2, p=self.weights)
            return self.ids[int(a)], self.ids[int(b)]
        a = int(rng.choice(len(self.ids), p=self.weights))
        mates = np.flatnonzero(self.group == self.group[a])
        w = self.weights[mates]
        b = int(mates[rng.choice(len(mates), p=w / w.sum())])
        return self.ids[a], self.ids[b]


def density_cap(requested: int, per_km: float, length_m: float) -> int:
    """``requested`` actors, at most ``per_km`` per km of usable lane (tiny nets)."""
    return min(requested, int(per_km * length_m / 1000.0))


class Traffic:
    """Keeps ``n_vehicles`` background vehicles and ``n_walkers`` pedestrians alive."""

    def __init__(self, rng: np.random.Generator, n_vehicles: int, n_walkers: int) -> None:
        self._rng = rng
        self.roads = EdgeSet.scan("passenger")
        self.walkways = EdgeSet.scan("pedestrian", directed=False)
        self.n_vehicles = density_cap(n_vehicles, MAX_VEHICLES_PER_LANE_KM,
                                      self.roads.lane_length_m)
        self.n_walkers = density_cap(n_walkers, MAX_WALKERS_PER_SIDEWALK_KM,
                                     self.walkways.lane_length_m)
        self.sizes: dict[str, tuple[float, float, float]] = {}
        self._own: set[str] = set()
        self._next = 0
        self._shares = np.array([t.share for t in VEHICLE_TYPES])
        self._shares /= self._shares.sum()
        for t in VEHICLE_TYPES:
            define_type(t)
        define_type(WALKER_TYPE, base="DEFAULT_PEDTYPE")
        for _ in range(self.n_vehicles):
            self.add_vehicle()
        for _ in range(self.n_walkers):
            self.add_walker()

    @property
    def own(self) -> set[str]:
        """Ids of the live background actors (SUMO alone moves them; kept up to date)."""
        return self._own

    def _new_id(self, prefix: str) -> str:
        self._next += 1
        return f"{prefix}.{self._next}"

    def add_vehicle(self) -> str | None:
        """Spawn one vehicle on a random edge with a random reachable destination."""
        kind = VEHICLE_TYPES[int(self._rng.choice(len(VEHICLE_TYPES), p=self._shares))]
        for _ in range(ROUTE_TRIES):
            start, goal = self.roads.pair(self._rng)
            route = libsumo.simulation.findRoute(start, goal, vType=kind.type_id).edges
            if len(route) >= MIN_TRIP_EDGES:
                break
        else:
            return None
        vid = self._new_id("bg")
        libsumo.route.add(f"{vid}.route", route)
        libsumo.vehicle.add(vid, f"{vid}.route", typeID=kind.type_id, depart="now",
                            departLane="best", departPos="random_free", departSpeed="0")
        self.sizes[vid] = (kind.length_m, kind.width_m, kind.height_m)
        self._own.add(vid)
        return vid

    def add_walker(self) -> str | None:
        """Spawn one pedestrian on a random sidewalk, walking to a random reachable one."""
        for _ in range(ROUTE_TRIES):
            start, goal = self.walkways.pair(self._rng)
            stages = libsumo.simulation.findIntermodalRoute(start, goal,
                                                            pType=WALKER_TYPE.type_id)
            if start != goal and len(stages) == 1 and stages[0].edges:
                break
        else:
            return None
        pid = self._new_id("walker")
        length = libsumo.lane.getLength(f"{start}_0")
        pos = float(self._rng.uniform(0.0, length))
        libsumo.person.add(pid, start, pos, depart=-3, typeID=WALKER_TYPE.type_id)
        libsumo.person.appendWalkingStage(pid, stages[0].edges, stages[0].arrivalPos)
        self.sizes[pid] = (WALKER_TYPE.length_m, WALKER_TYPE.width_m, WALKER_TYPE.height_m)
        self._own.add(pid)
        return pid

    def move_elsewhere(self, vid: str) -> None:
        """Take background vehicle ``vid`` out and spawn a fresh one in its stead (SUMO then
        reports ``vid`` as arrived; it is no longer ours, so it is not replaced twice)."""
        libsumo.vehicle.remove(vid)
        self._own.discard(vid)
        self.add_vehicle()

    def replace_arrived(self, vehicles: tuple[str, ...], walkers: tuple[str, ...]) -> None:
        """Replace every background actor that arrived this tick by a fresh one."""
        for vid in vehicles:
            if vid in self._own:
                self._own.discard(vid)
                self.add_vehicle()
        for pid in walkers:
            if pid in self._own:
                self._own.discard(pid)
                self.add_walker()
