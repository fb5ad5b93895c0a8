"""Reading the world out of SUMO cheaply: subscriptions in, numpy arrays out.

Every vehicle and person is subscribed once, when it departs; each tick one
``getAllSubscriptionResults`` call per domain returns everything. Positions are turned
from SUMO's front bumper into the footprint centre here (sumo_bridge/frames.py).
"""

from __future__ import annotations

import libsumo
import numpy as np
import numpy.typing as npt

from sumo_bridge.frames import sumo_angles_to_yaw
from sumo_bridge.snapshot import ActorKind, Actors, LightState

_C = libsumo.constants
MOVER_VARS = (_C.VAR_POSITION, _C.VAR_ANGLE, _C.VAR_SPEED, _C.VAR_LANE_ID, _C.VAR_SIGNALS)
PERSON_VARS = (_C.VAR_POSITION, _C.VAR_ANGLE, _C.VAR_SPEED, _C.VAR_LANE_ID)
SIM_VARS = (_C.VAR_DEPARTED_VEHICLES_IDS, _C.VAR_ARRIVED_VEHICLES_IDS,
            _C.VAR_DEPARTED_PERSONS_IDS, _C.VAR_ARRIVED_PERSONS_IDS,
            _C.VAR_TELEPORT_STARTING_VEHICLES_NUMBER)
DEFAULT_SIZE = (4.5, 1.8, 1.5)  # SUMO's default passenger car, for actors we did not spawn
_LUT = np.full(256, LightState.OFF, dtype=np.int64)
for _char in "rsyugGoO":
    _LUT[ord(_char)] = LightState.from_sumo(_char)


class ActorReader:
    """Keeps the subscriptions and builds :class:`Actors` each tick.

    ``sizes`` maps actor id -> (length, width, height) [m] and ``kinds`` id -> ActorKind
    for actors whose kind is not the default of their domain (vehicle / pedestrian).
    """

    def __init__(self, ego_id: str) -> None:
        self.ego_id = ego_id
        self.sizes: dict[str, tuple[float, float, float]] = {}
        self.kinds: dict[str, ActorKind] = {}
        self.teleports = 0
        self.arrived_vehicles: tuple[str, ...] = ()
        self.arrived_persons: tuple[str, ...] = ()
        libsumo.simulation.subscribe(SIM_VARS)

    def after_step(self) -> None:
        """Subscribe what departed, remember what arrived, count teleports."""
        sim = libsumo.simulation.getSubscriptionResults()
        for vid in sim[_C.VAR_DEPARTED_VEHICLES_IDS]:
            libsumo.vehicle.subscribe(vid, MOVER_VARS)
        for pid in sim[_C.VAR_DEPARTED_PERSONS_IDS]:
            libsumo.person.subscribe(pid, PERSON_VARS)
        self.arrived_vehicles = tuple(sim[_C.VAR_ARRIVED_VEHICLES_IDS])
        self.arrived_persons = tuple(sim[_C.VAR_ARRIVED_PERSONS_IDS])
        self.teleports += int(sim[_C.VAR_TELEPORT_STARTING_VEHICLES_NUMBER])
        for aid in self.arrived_vehicles + self.arrived_persons:
            self.sizes.pop(aid, None)
            self.kinds.pop(aid, None)

    def read(self) -> tuple[Actors, str]:
        """All vehicles but the ego and all persons as arrays (centre positions), and the
        lane SUMO mapped the ego onto at the last step ("" before it departed)."""
        vehicles = libsumo.vehicle.getAllSubscriptionResults()
        persons = libsumo.person.getAllSubscriptionResults()
        ego = vehicles.get(self.ego_id)
        ego_lane = str(ego[_C.VAR_LANE_ID]) if ego else ""
        ids = [v for v in vehicles if v != self.ego_id] + list(persons)
        if not ids:
            return Actors.empty(), ego_lane
        rows = [vehicles[v] for v in ids[: len(ids) - len(persons)]] + list(persons.values())
        n_veh = len(ids) - len(persons)
        pos = np.array([r[_C.VAR_POSITION] for r in rows], dtype=np.float64)
        yaw = sumo_angles_to_yaw(np.array([r[_C.VAR_ANGLE] for r in rows], dtype=np.float64))
        size = np.array([self.sizes.get(a, DEFAULT_SIZE) for a in ids], dtype=np.float64)
        half = 0.5 * size[:n_veh, 0]
        pos[:n_veh, 0] -= half * np.cos(yaw[:n_veh])  # front bumper -> centre
        pos[:n_veh, 1] -= half * np.sin(yaw[:n_veh])
        kind = np.full(len(ids), ActorKind.VEHICLE, dtype=np.int64)
        kind[n_veh:] = ActorKind.PEDESTRIAN
        for i, a in enumerate(ids):
            if a in self.kinds:
                kind[i] = self.kinds[a]
        signals = np.zeros(len(ids), dtype=np.int64)
        signals[:n_veh] = [r[_C.VAR_SIGNALS] for r in rows[:n_veh]]
        return Actors(
            ids=tuple(ids), kind=kind, position=pos, yaw_rad=yaw,
            speed_mps=np.array([r[_C.VAR_SPEED] for r in rows], dtype=np.float64),
            size=size, lane_ids=tuple(r[_C.VAR_LANE_ID] for r in rows), signals=signals,
        ), ego_lane


class SignalReader:
    """Signal state per controlled link, in a fixed order of (tls_id, link_index) keys."""

    def __init__(self, keys: tuple[tuple[str, int], ...] | None) -> None:
        tls_ids = tuple(sorted(libsumo.trafficlight.getIDList()))
        offsets, total = {}, 0
        for tls in tls_ids:
            libsumo.trafficlight.subscribe(tls, (_C.TL_RED_YELLOW_GREEN_STATE,))
            offsets[tls] = total
            total += len(libsumo.trafficlight.getRedYellowGreenState(tls))
        if keys is None:
            keys = tuple((tls, i) for tls in tls_ids
                         for i in range(len(libsumo.trafficlight.getRedYellowGreenState(tls))))
        self.keys = keys
        self._tls_ids = tls_ids
        self._index = np.array([offsets[t] + i for t, i in keys], dtype=np.int64)

    def state(self) -> npt.NDArray[np.int64]:
        """(L,) LightState values in ``keys`` order."""
        results = libsumo.trafficlight.getAllSubscriptionResults()
        joined = "".join(results[t][_C.TL_RED_YELLOW_GREEN_STATE] for t in self._tls_ids)
        codes = np.frombuffer(joined.encode("ascii"), dtype=np.uint8)
        return _LUT[codes[self._index]] if len(self._index) else np.zeros(0, np.int64)
