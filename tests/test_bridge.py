"""The libsumo bridge on real nets: traffic, the co-simulated ego, determinism."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from networks import registry
from networks.errors import UnknownTownError
from sumo_bridge.dynamics import VehicleParams
from sumo_bridge.errors import EgoPlacementError, SessionOpenError, SimulationError
from sumo_bridge.session import NO_CONTROL, Session, SessionConfig
from sumo_bridge.shadow import cached_partner_table, lane_table
from sumo_bridge.snapshot import ActorKind, Control, LightState, Snapshot
from sumo_bridge.traffic import WIDEST_VEHICLE_M
from tests.conftest import CARLA_MAPS, needs_shared, netgenerate_grid

pytestmark = pytest.mark.sumo

EGO_HALF_M = 4.9 / 2  # VehicleParams default length / 2
CAR_HALF_M = 4.8 / 2  # sumodrive_car length / 2
# netgenerate grid, 1 lane + sidewalk per direction: lane A0A1_1 runs north along x = 1.6
# from y = 5.2 to y = 142.8 (137.6 m), sidewalk A0A1_0 to its right.
LANE, LANE_X, LANE_Y0 = "A0A1_1", 1.6, 5.2


@pytest.fixture(scope="module")
def grid_net(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return netgenerate_grid(tmp_path_factory.mktemp("grid") / "grid.net.xml", 1)


def grid(net: Path, **kw: object) -> SessionConfig:
    return SessionConfig(town="grid", net_path=str(net), **kw)  # type: ignore[arg-type]


def run_ticks(sim: Session, ticks: int, control: Control = NO_CONTROL) -> list[Snapshot]:
    return [sim.step(control) for _ in range(ticks)]


def test_no_background_vehicle_is_inserted_on_top_of_the_ego(grid_net: Path) -> None:
    import libsumo

    with Session(grid(grid_net, vehicles=3, pedestrians=0, seed=4)) as sim:
        sim.add_ego(LANE, 20.0, ("A0A1", "A1A2"))
        # a vehicle SUMO inserts right where the ego stands, before the ego's move lands
        libsumo.route.add("r.onto_ego", ["A0A1", "A1A2"])
        libsumo.vehicle.add("bg.onto_ego", "r.onto_ego", typeID="sumodrive_car",
                            depart="now", departPos="22", departSpeed="0")
        sim.traffic._own.add("bg.onto_ego")
        for snap in run_ticks(sim, 40):
            assert snap.ego is not None
            gap = np.linalg.norm(snap.actors.position - snap.ego.position, axis=1)
            assert "bg.onto_ego" not in snap.actors.ids
            assert not np.any(gap < 4.0), "a background vehicle overlaps the ego"
        vehicles = [a for a in snap.actors.ids if a.startswith("bg.")]
    assert len(vehicles) == 4  # moved elsewhere, not lost and not duplicated


def test_constant_throttle_moves_the_ego_as_the_model_predicts(grid_net: Path) -> None:
    # throttle 0.5 from rest: A = 1.75 - 0.12, c = 2.6e-4; after 4 s
    # d = ln(cosh(sqrt(A c) 4)) / c = 13.025 m (drag-free it would be A t^2 / 2 = 13.04 m).
    with Session(grid(grid_net, vehicles=0, pedestrians=0)) as sim:
        start = sim.add_ego(LANE, 20.0, ("A0A1", "A1A2"))
        assert start.ego is not None
        np.testing.assert_allclose(start.ego.position, [LANE_X, LANE_Y0 + 20.0], atol=1e-9)
        assert start.ego.yaw_rad == pytest.approx(math.pi / 2)
        end = run_ticks(sim, 80, Control(throttle=0.5))[-1]
    assert end.ego is not None
    k = math.sqrt(1.63 * 2.6e-4)
    expected = math.log(math.cosh(k * 4.0)) / 2.6e-4
    assert expected == pytest.approx(13.025, abs=1e-3)
    np.testing.assert_allclose(end.ego.position, [LANE_X, LANE_Y0 + 20.0 + expected], atol=1e-6)
    assert end.ego.lane_id == LANE
    assert end.time_s == pytest.approx(4.0)


def test_full_brake_stops_within_the_expected_distance(grid_net: Path) -> None:
    with Session(grid(grid_net, vehicles=0, pedestrians=0)) as sim:
        sim.add_ego(LANE, 10.0, ("A0A1", "A1A2"), speed_mps=12.0)
        snaps = run_ticks(sim, 60, Control(brake=1.0))
    ego = snaps[-1].ego
    assert ego is not None and ego.speed_mps == 0.0
    travelled = ego.position[1] - (LANE_Y0 + 10.0)
    assert 0.9 * 12.0**2 / 16.0 < travelled <= 12.0**2 / 16.0 + 12.0 * 0.05


def test_vehicle_behind_a_stopped_ego_stops_behind_it(grid_net: Path) -> None:
    with Session(grid(grid_net, vehicles=0, pedestrians=0)) as sim:
        sim.add_ego(LANE, 100.0, ("A0A1", "A1A2"))
        sim.spawn_vehicle("follower", ("A0A1", "A1A2"), 1, 20.0, speed_mps=10.0)
        snaps = run_ticks(sim, 400, Control(brake=1.0))
    gaps = []
    for snap in snaps[1:]:
        i = snap.actors.ids.index("follower")
        assert snap.actors.position[i, 0] == pytest.approx(LANE_X, abs=0.1)
        gaps.append((LANE_Y0 + 100.0 - EGO_HALF_M) - (snap.actors.position[i, 1] + CAR_HALF_M))
    last = snaps[-1]
    i = last.actors.ids.index("follower")
    assert last.actors.speed_mps[i] < 0.01  # SUMO creeps up at ~1e-5 m/s
    assert min(gaps) > 0.0  # never overlaps the ego
    assert gaps[-1] < 5.0  # and it is held up by the ego, not elsewhere


@pytest.fixture(scope="module")
def two_lane_net(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """netgenerate grid with 2 lanes per direction: on A0A1 (north) lane A0A1_1 runs along
    x = 4.8 and A0A1_2, to its left, along x = 1.6 (3.2 m wide each)."""
    return netgenerate_grid(tmp_path_factory.mktemp("grid2") / "grid2.net.xml", 2)


def drive(sim: Session, plan: list[tuple[int, Control]]) -> list[Snapshot]:
    return [snap for ticks, control in plan for snap in run_ticks(sim, ticks, control)]


DRIFT_WHEEL_RAD = math.radians(17.5)  # front-wheel angle of the drift into the next lane


def test_vehicle_in_the_lane_the_ego_reaches_into_stops_behind_it(two_lane_net: Path) -> None:
    # SUMO holds the ego on one lane; half of it over the line into the next lane, the
    # drivers there must still see it (CARLA's traffic manager brakes for it).
    drift = DRIFT_WHEEL_RAD / VehicleParams().max_steer_rad  # the steer that turns it so
    with Session(grid(two_lane_net, vehicles=0, pedestrians=0)) as sim:
        sim.add_ego("A0A1_1", 40.0, ("A0A1", "A1A2"))
        drifted = drive(sim, [(40, Control(throttle=0.3)), (36, Control(throttle=0.1, steer=drift)),
                              (36, Control(throttle=0.1, steer=-drift)), (40, Control(brake=1.0))])
        ego = drifted[-1].ego
        assert ego is not None and ego.lane_id == "A0A1_1"
        assert 3.3 < ego.position[0] < 3.7  # 1.1-1.5 m left of its lane's centre, x = 4.8
        sim.spawn_vehicle("follower", ("A0A1", "A1A2"), 2, 5.0, speed_mps=10.0)
        held = run_ticks(sim, 300, Control(brake=1.0))
        back = drive(sim, [(40, Control(throttle=0.3)), (30, Control(throttle=0.1, steer=-drift)),
                           (30, Control(throttle=0.1, steer=drift)), (200, Control(brake=1.0))])
    assert all(s.actors.ids == ("follower",) for s in held)  # the shadow is no actor
    i = 0
    rear = ego.position[1] - EGO_HALF_M
    fronts = [s.actors.position[i, 1] + CAR_HALF_M for s in held]
    assert all(s.actors.position[i, 0] == pytest.approx(1.6, abs=0.1) for s in held)
    assert max(fronts) < rear  # it never reached the ego
    assert rear - fronts[-1] < 5.0 and held[-1].actors.speed_mps[i] < 0.01  # held up by it
    assert all(s.actors.ids == ("follower",) for s in back)
    last = back[-1]
    assert last.ego is not None and abs(last.ego.position[0] - 4.8) < 0.5  # back in its lane
    assert last.actors.position[i, 1] > last.ego.position[1] + 20.0  # and now passed


def test_vehicle_in_the_next_lane_passes_an_ego_inside_its_own_lane(two_lane_net: Path) -> None:
    with Session(grid(two_lane_net, vehicles=0, pedestrians=0)) as sim:
        sim.add_ego("A0A1_1", 60.0, ("A0A1", "A1A2"))
        sim.spawn_vehicle("follower", ("A0A1", "A1A2"), 2, 5.0, speed_mps=10.0)
        snaps = run_ticks(sim, 200, Control(brake=1.0))
    assert snaps[-1].actors.position[0, 1] > 140.0  # drove past the standing ego


def _orders_as_a_car_drives_through_the_ego(net: Path) -> tuple[list[bool], int]:
    """SUMO's order of the ego's lane against the vehicles' positions, every tick while a
    car (told to ignore the ego, as a car the ego cut in front of never saw it) drives
    through the standing ego; and the times the session put the ego back in order."""
    import libsumo

    from sumo_bridge.session import IGNORE_EGO_KEYS

    with Session(grid(net, vehicles=0, pedestrians=0)) as sim:
        sim.add_ego("A0A1_1", 60.0, ("A0A1", "A1A2"))
        sim.spawn_vehicle("through", ("A0A1", "A1A2"), 1, 5.0, speed_mps=10.0)
        run_ticks(sim, 1, Control(brake=1.0))
        for key in IGNORE_EGO_KEYS:
            libsumo.vehicle.setParameter("through", key, "ego")
        in_order = []
        for _ in range(100):
            sim.step(Control(brake=1.0))
            order = libsumo.lane.getLastStepVehicleIDs("A0A1_1")  # back to front
            fronts = [libsumo.vehicle.getLanePosition(v) for v in order]
            in_order.append(fronts == sorted(fronts))
        return in_order, sim.lane_order_repairs


def test_the_ego_keeps_its_place_in_sumos_lane_order(two_lane_net: Path) -> None:
    """SUMO sorts a vehicle into its lane's order only as it enters the lane. A car that
    drove through the ego stayed behind it in that order, its leader the ego at a negative
    gap: it halted just ahead of the ego for good, and the drivers behind followed it, not
    the ego, into the ego (CARLA's Town06, short routes 2 and 15: two more collisions and
    the ego blocked). The session puts the ego back in order the tick it is passed."""
    in_order, repairs = _orders_as_a_car_drives_through_the_ego(two_lane_net)
    assert all(in_order) and repairs == 1


def test_shadow_lanes_are_the_lanes_beside_on_the_same_edge() -> None:
    geometry = registry.load_geometry("Town05")
    table = lane_table(geometry, WIDEST_VEHICLE_M)
    lanes = {ln.id: ln for ln in geometry.lanes}
    slots = {(ln.edge_id, ln.index) for ln in geometry.lanes}
    multi = {ln.id for ln in geometry.lanes if not ln.internal
             and ({(ln.edge_id, ln.index - 1), (ln.edge_id, ln.index + 1)} & slots)}
    assert len(multi) > 100 and multi <= set(table)  # every multi-lane road of the town
    for lane_id, entry in table.items():
        for side in entry.sides:
            nb = lanes[side.lane_id]
            assert nb.edge_id == lanes[lane_id].edge_id
            # right-hand traffic: SUMO numbers lanes from the right
            assert side.side == (1 if side.index > lanes[lane_id].index else -1)
            assert side.offset_m == pytest.approx((nb.width_m + lanes[lane_id].width_m) / 2)
    # lanes of a junction's edge that fan out are no neighbours (their ends lie more than
    # 1 m nearer or farther apart than side by side)
    fanned = []
    for ln in geometry.lanes:
        upper = lanes.get(f"{ln.edge_id}_{ln.index + 1}")
        if ln.internal and upper is not None:
            apart = (ln.width_m + upper.width_m) / 2
            ends = [np.linalg.norm(ln.centreline[k] - upper.centreline[k]) for k in (0, -1)]
            if max(abs(d - apart) for d in ends) > 1.0:
                fanned.append((ln.id, upper.id))
    assert fanned
    for lane_id, upper_id in fanned:
        assert lane_id not in table or upper_id not in {s.lane_id for s in table[lane_id].sides}


@needs_shared
def test_a_driver_on_a_lane_the_map_lets_cross_the_egos_sees_it_there() -> None:
    # CARLA's Town10, junction 189: from lane 15_1 a left turn splits into :189_16_0 ->
    # :189_22_0 (to lane -20_0) and :189_16_1 -> :189_23_0 (to -20_1), whose shapes cross
    # although SUMO's logic knows no conflict. With the ego standing on :189_22_0 across
    # the other, a driver bound for -20_1 drove through it (our Town10 short route 5).
    import libsumo

    registry.import_town("CarlaTown10", sumo_net=CARLA_MAPS / "Town10HD.net.xml")
    with Session(SessionConfig(town="CarlaTown10", vehicles=0, pedestrians=0)) as sim:
        partners = cached_partner_table(sim.geometry)
        assert ":189_23_0" in {p.lane_id for p in partners[":189_22_0"]}
        start = sim.add_ego(":189_22_0", 4.0, ("15", "-20"))
        lanes = {ln.id: ln for ln in sim.geometry.lanes}
        libsumo.route.add("r.other_turn", ["15", "-20"])
        libsumo.vehicle.add("other", "r.other_turn", typeID="sumodrive_car", depart="now",
                            departLane="1", departPos=str(lanes["15_1"].length_m - 40.0),
                            departSpeed="0", arrivalLane="1")
        snaps = run_ticks(sim, 300, Control(brake=1.0))
    assert start.ego is not None
    seen = [(s, s.actors.ids.index("other")) for s in snaps if "other" in s.actors.ids]
    assert {s.actors.lane_ids[i] for s, i in seen} >= {"15_1", ":189_16_1"}  # its own turn
    gaps = [float(np.linalg.norm(s.actors.position[i] - start.ego.position)) for s, i in seen]
    assert min(gaps) > 5.0  # never reached the ego (without the shadow: 0.8 m)
    assert seen[-1][0].actors.speed_mps[seen[-1][1]] < 0.01  # held up by it


@needs_shared
def test_lanes_that_meet_twice_are_partners_though_sumo_knows_one_crossing() -> None:
    # CARLA's Town03 junction 1469: :1469_3_0 crosses :1469_1_0, runs beside it 2.1-2.5 m
    # apart and crosses it again; SUMO keeps one conflict point per pair, and a driver on
    # it hit the ego standing past the first (long route 21).
    import libsumo

    registry.import_town("CarlaTown03", sumo_net=CARLA_MAPS / "Town03.net.xml")
    with Session(SessionConfig(town="CarlaTown03", vehicles=0, pedestrians=0)) as sim:
        partners = {lane: {p.lane_id for p in found}
                    for lane, found in cached_partner_table(sim.geometry).items()}
        foes = set(libsumo.lane.getInternalFoes(":1469_1_0"))
    assert ":1469_3_0" in foes and ":1469_3_0" in partners[":1469_1_0"]
    assert not partners[":1469_1_0"] & (foes - {":1469_3_0"})  # foes met once are SUMO's


@needs_shared
def test_a_driver_before_a_lane_that_crosses_the_egos_counts_as_waiting_for_it() -> None:
    # CARLA's Town03 junction 1469 holds a 0.2 m edge (-12); a driver standing on it before
    # :1469_6_0 waits for the ego on :1469_1_0 (a foe of that lane), while SUMO lists no
    # junction foe for it. Counted as waiting, it takes its turn in a mutual wait (long
    # route 13 was blocked 180 s without).
    import libsumo

    from sumo_bridge.session import _waits_for_ego

    registry.import_town("CarlaTown03", sumo_net=CARLA_MAPS / "Town03.net.xml")
    with Session(SessionConfig(town="CarlaTown03", vehicles=0, pedestrians=0)) as sim:
        start = sim.add_ego(":1469_1_0", 26.0, ("-25", "-38"))
        libsumo.route.add("r.after", ["-12", "-13", "16"])
        libsumo.vehicle.add("other", "r.after", typeID="sumodrive_car", depart="now",
                            departPos="0.1", departSpeed="0")
        sim.step(Control(brake=1.0))
        assert libsumo.vehicle.getLaneID("other") == "-12_0"
        assert not libsumo.vehicle.getJunctionFoes("other", 15.0)
        assert start.ego is not None
        ego = start.ego.position.tolist()
        assert _waits_for_ego("other", ":1469_1_0", ego)
        assert not _waits_for_ego("other", "-25_0", ego)  # the ego before the junction
        # nor with the ego standing on the driver's way on (TURN_CLEAR_M)
        assert not _waits_for_ego("other", ":1469_1_0", libsumo.lane.getShape(":1469_6_0")[1])


def test_builtin_towns_have_no_lanes_that_cross_unknown_to_sumo() -> None:
    with Session(SessionConfig(town="Town05", vehicles=0, pedestrians=0)) as sim:
        assert cached_partner_table(sim.geometry) == {}


def test_crossing_traffic_yields_to_the_ego(grid_net: Path) -> None:
    # The ego (north on B0B1) and a car from the west (A1B1) both 60 m before junction B1
    # at 8 m/s: without the ego in SUMO they would collide in the junction.
    with Session(grid(grid_net, vehicles=0, pedestrians=0)) as sim:
        lanes = {ln.id: ln for ln in sim.geometry.lanes}
        sim.add_ego("B0B1_1", lanes["B0B1_1"].length_m - 60.0, ("B0B1", "B1B2"), 8.0)
        sim.spawn_vehicle("foe", ("A1B1", "B1C1"), 1, lanes["A1B1_1"].length_m - 62.0, 8.0)
        snaps = run_ticks(sim, 300, Control(throttle=0.1))
    seen = [(s, s.actors.ids.index("foe")) for s in snaps if "foe" in s.actors.ids]
    gaps = [np.linalg.norm(s.actors.position[i] - s.ego.position) for s, i in seen if s.ego]
    assert min(gaps) > 5.0
    assert min(s.actors.speed_mps[i] for s, i in seen) < 1.0  # it stopped to let the ego by
    assert max(s.actors.speed_mps[i] for s, i in seen[-20:]) > 3.0  # and went on after


def snapshots(net: Path, seed: int, ticks: int = 300) -> list[Snapshot]:
    with Session(grid(net, seed=seed, vehicles=40, pedestrians=20)) as sim:
        sim.add_ego(LANE, 30.0, ("A0A1", "A1A2"))
        return run_ticks(sim, ticks, Control(throttle=0.3))


def same(a: Snapshot, b: Snapshot) -> bool:
    return (a.actors.ids == b.actors.ids and a.actors.lane_ids == b.actors.lane_ids
            and np.array_equal(a.actors.position, b.actors.position)
            and np.array_equal(a.actors.speed_mps, b.actors.speed_mps)
            and np.array_equal(a.signal_state, b.signal_state)
            and a.ego is not None and b.ego is not None
            and np.array_equal(a.ego.position, b.ego.position))


def test_same_seed_same_snapshots_other_seed_differs(grid_net: Path) -> None:
    first, again, other = (snapshots(grid_net, s) for s in (7, 7, 8))
    assert all(same(a, b) for a, b in zip(first, again, strict=True))
    assert not same(first[-1], other[-1])


def test_only_one_session_at_a_time_and_reopen_works(grid_net: Path) -> None:
    config = grid(grid_net, vehicles=5, pedestrians=0)
    with Session(config) as sim:
        with pytest.raises(SessionOpenError):
            Session(config)
        sim.step()
    with Session(config) as sim:
        assert sim.step().tick == 1


def test_unknown_town_raises() -> None:
    with pytest.raises(UnknownTownError):
        Session(SessionConfig(town="NoSuchTown"))


def test_missing_or_corrupt_net_raises_and_a_later_session_works(grid_net: Path,
                                                                 tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        Session(SessionConfig(town="x", net_path=str(tmp_path / "absent.net.xml")))
    corrupt = tmp_path / "corrupt.net.xml"
    corrupt.write_bytes(grid_net.read_bytes()[:3000])
    with pytest.raises(SimulationError):
        Session(SessionConfig(town="x", net_path=str(corrupt)))
    with Session(grid(grid_net, vehicles=2, pedestrians=0)) as sim:
        assert sim.step().tick == 1


def test_bad_ego_placement_raises(grid_net: Path) -> None:
    with Session(grid(grid_net, vehicles=0, pedestrians=0)) as sim:
        with pytest.raises(EgoPlacementError):
            sim.add_ego("no_such_lane", 0.0, ("A0A1",))
        with pytest.raises(EgoPlacementError):
            sim.add_ego(LANE, 500.0, ("A0A1",))  # the lane is 137.6 m long
        with pytest.raises(EgoPlacementError):
            sim.add_ego(LANE, 10.0, ("A0A1", "no_such_edge"))
        assert sim.add_ego(LANE, 10.0, ("A0A1",)).ego is not None  # a good try still works


def test_ego_can_start_inside_a_junction(grid_net: Path) -> None:
    # The junction lane from A0A1 straight on to A1A2 starts at A0A1_1's end (1.6, 142.8).
    with Session(grid(grid_net, vehicles=0, pedestrians=0)) as sim:
        junction_lane = next(
            ln for ln in sim.geometry.lanes if ln.internal
            and np.allclose(ln.centreline[0], [LANE_X, 142.8])
            and np.allclose(ln.centreline[-1, 0], LANE_X))
        start = sim.add_ego(junction_lane.id, 2.0, ("A0A1", "A1A2"), speed_mps=5.0)
        assert start.ego is not None
        np.testing.assert_allclose(start.ego.position, [LANE_X, 144.8], atol=1e-6)
        end = run_ticks(sim, 20, Control())[-1]
    assert end.ego is not None and end.ego.lane_id in (junction_lane.id, "A1A2_1")
    assert end.ego.position[1] == pytest.approx(144.8 + 5.0, abs=0.2)  # ~5 m/s for 1 s


def simulate_120_s(config: SessionConfig, log: Path) -> None:
    """120 s of traffic and walkers: no SUMO errors or teleports, counts kept, walkers cross."""
    with Session(config) as sim:
        target_vehicles, target_walkers = sim.traffic.n_vehicles, sim.traffic.n_walkers
        assert target_vehicles > 0 and target_walkers > 0
        crossed = False
        seen = np.zeros((len(sim.signal_keys), 4), dtype=bool)  # link x LightState
        for tick in range(2400):
            snap = sim.step()
            seen[np.arange(len(snap.signal_state)), snap.signal_state] = True
            crossed = crossed or any("_c" in lane for lane in snap.actors.lane_ids
                                     if lane.startswith(":"))
            if tick % 600 == 599:
                kinds = snap.actors.kind
                assert (kinds == ActorKind.VEHICLE).sum() >= 0.9 * target_vehicles
                assert (kinds == ActorKind.PEDESTRIAN).sum() >= 0.9 * target_walkers
        assert sim.teleports == 0
        if config.net_path is None:  # signal_state follows MapGeometry.signal_links
            assert len(snap.signal_state) == len(sim.geometry.signal_links)
        cycling = seen[:, LightState.RED] & seen[:, LightState.GREEN]
        if len(cycling):  # the 1-lane grid has no traffic lights
            assert cycling.mean() >= 0.9, "traffic lights do not cycle through red and green"
    text = log.read_text() if log.exists() else ""
    assert "Error" not in text and "teleport" not in text.lower(), text[:500]
    assert "No connection" not in text, text[:500]  # every sampled trip had a route
    assert crossed, "no pedestrian used a crossing in 120 s"


def test_grid_simulates_120_s_cleanly(grid_net: Path, tmp_path: Path) -> None:
    log = tmp_path / "sumo.log"
    simulate_120_s(grid(grid_net, seed=3, error_log=str(log)), log)


@pytest.mark.parametrize("town", registry.builtin_towns())
def test_builtin_town_simulates_120_s_cleanly(town: str, tmp_path: Path) -> None:
    log = tmp_path / "sumo.log"
    simulate_120_s(SessionConfig(town=town, seed=1, error_log=str(log)), log)


def test_trips_are_sampled_within_reachable_parts_of_the_town() -> None:
    with Session(SessionConfig(town="Town07", seed=1, vehicles=0, pedestrians=0)) as sim:
        roads, walks = sim.traffic.roads, sim.traffic.walkways
    assert len(set(roads.group.tolist())) == 1  # cars: strongly connected (town_stats)
    group = dict(zip(walks.ids, walks.group.tolist(), strict=True))
    # corner a0 of the ring road has no crossing: SUMO finds no walk from one side of the
    # road a6 -> a0 to the other, so the two sides are apart; consecutive sidewalks along
    # one side are joined by the corner's walking area
    assert group["a6-a0"] != group["a0-a6"]
    assert group["a6-a0"] == group["a0-a1"] and group["a0-a6"] == group["a1-a0"]
    rng = np.random.default_rng(0)
    for _ in range(200):
        start, goal = walks.pair(rng)
        assert group[start] == group[goal]


@needs_shared
def test_imported_carla_town01_simulates_120_s_cleanly(tmp_path: Path) -> None:
    registry.import_town("CarlaTown01", sumo_net=CARLA_MAPS / "Town01.net.xml",
                         guess_sidewalks=True)
    log = tmp_path / "sumo.log"
    simulate_120_s(SessionConfig(town="CarlaTown01", seed=1, error_log=str(log)), log)


def test_bench_sim_measures_bridge_and_bare(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from sumo_bridge import bench

    result = bench.measure(SessionConfig(town="Town05", vehicles=20), 1.5)
    assert result.bridge_sps > 0 and result.bare_sps > 0 and result.actors > 0
    assert result.overhead == pytest.approx(result.bare_sps / result.bridge_sps)
    bench.run(argparse.Namespace(town="Town05", seconds=1.0, vehicles=10, seed=0))
    out = capsys.readouterr().out
    assert "bridge (ego" in out and "bare libsumo" in out and "overhead:" in out


def test_signal_states_between_switches_match_fresh_reads() -> None:
    """The reader hands out its last state until the next switch SUMO announces: over two
    minutes of Town05's programs every tick's state equals a fresh read, and it changes."""
    import libsumo

    from sumo_bridge.extract import _LUT

    with Session(SessionConfig(town="Town05", vehicles=0, pedestrians=0)) as sim:
        reader, changes, last = sim._signals, 0, None
        tls = reader._tls_ids
        for _ in range(2400):
            snap = sim.step()
            joined = "".join(libsumo.trafficlight.getRedYellowGreenState(t) for t in tls)
            fresh = _LUT[np.frombuffer(joined.encode(), np.uint8)[reader._index]]
            np.testing.assert_array_equal(snap.signal_state, fresh)
            changes += last is not None and not np.array_equal(last, fresh)
            last = fresh
        assert reader._static and changes > 20


def test_actor_ids_between_departures_and_arrivals_match_fresh_lists() -> None:
    """The reader keeps its id lists while nothing departs, arrives or is removed: with
    busy traffic and actors removed outside a step (straight through libsumo, which the
    bridge is not told of), every tick's snapshot holds exactly SUMO's actors, also on the
    ticks where one actor arrived and another departed (the counts stay)."""
    import libsumo

    with Session(SessionConfig(town="Town05", seed=3, vehicles=120, pedestrians=60)) as sim:
        lane = max((ln for ln in sim.geometry.lanes if not ln.internal),
                   key=lambda ln: ln.length_m)
        sim.add_ego(lane.id, 1.0, (lane.edge_id,))
        kept = swapped = removed = 0
        before: tuple[str, ...] | None = None
        lists = sim._reader.ids()[0]
        for tick in range(2400):
            if tick % 97 == 5:  # removed between steps, unannounced
                libsumo.vehicle.remove(next(v for v in libsumo.vehicle.getIDList()
                                            if v in sim.traffic.own))
                removed += 1
            snap = sim.step(Control(throttle=0.3))
            fresh = tuple(v for v in libsumo.vehicle.getIDList() if v != "ego") + \
                libsumo.person.getIDList()
            assert snap.actors.ids == fresh
            kept += sim._reader.ids()[0] is lists
            lists = sim._reader.ids()[0]
            if before is not None and fresh != before and len(fresh) == len(before):
                swapped += 1
            before = fresh
        assert kept > 100 and swapped > 0 and removed > 20


def test_a_jam_dissolves_and_the_count_stays(grid_net: Path) -> None:
    """A background vehicle that stands for JAM_WAIT_S (here held at speed 0, as a
    gridlocked driver that never gets its gap) is moved elsewhere; the one queued behind
    it drives on, and the number of background vehicles stays the same."""
    import libsumo

    from sumo_bridge.session import JAM_WAIT_S

    with Session(grid(grid_net, vehicles=2, pedestrians=0, seed=4)) as sim:
        for vid, pos in (("bg.head", "60"), ("bg.queue", "40")):
            libsumo.route.add(f"r.{vid}", ["A0A1", "A1A2"])
            libsumo.vehicle.add(vid, f"r.{vid}", typeID="sumodrive_car", depart="now",
                                departLane="1", departPos=pos, departSpeed="0")
            sim.traffic._own.add(vid)
        sim.step()
        libsumo.vehicle.setSpeed("bg.head", 0.0)  # it never moves again
        ticks = int((JAM_WAIT_S + 30.0) / sim.config.step_s)
        seen_head, queue_speed = [], []
        for _ in range(ticks):
            snap = sim.step()
            seen_head.append("bg.head" in snap.actors.ids)
            ids = list(snap.actors.ids)
            queue_speed.append(snap.actors.speed_mps[ids.index("bg.queue")]
                               if "bg.queue" in ids else None)
        half = int(JAM_WAIT_S / 2 / sim.config.step_s)
        assert seen_head[half] and queue_speed[half] < 0.1  # both stand at 45 s
        assert not seen_head[-1] and sim.jams_cleared == 1  # the head went after 90 s
        after = [v for v in queue_speed[int(JAM_WAIT_S / sim.config.step_s):] if v is not None]
        assert max(after) > 5.0  # and the queue drove on
        assert len([a for a in snap.actors.ids if a.startswith("bg.")]) == 4


def test_a_creeping_queue_head_counts_as_jammed(grid_net: Path) -> None:
    """A head that creeps 0.3 m/s for a second every 10 s (SUMO's waiting time starts again
    at each creep, so it never stands 90 s at a stretch) has driven under JAM_CREEP_M in
    JAM_WAIT_S and is moved elsewhere all the same (CARLA's Town03 long route 13: the
    expert stood 180 s behind such a leader)."""
    import libsumo

    from sumo_bridge.session import JAM_WAIT_S

    with Session(grid(grid_net, vehicles=2, pedestrians=0, seed=4)) as sim:
        libsumo.route.add("r.bg.head", ["A0A1", "A1A2"])
        libsumo.vehicle.add("bg.head", "r.bg.head", typeID="sumodrive_car", depart="now",
                            departLane="1", departPos="60", departSpeed="0")
        sim.traffic._own.add("bg.head")
        sim.step()
        gone_at, longest_wait = None, 0.0
        for tick in range(int((JAM_WAIT_S + 20.0) / sim.config.step_s)):
            t = tick * sim.config.step_s
            if "bg.head" in libsumo.vehicle.getIDList():
                libsumo.vehicle.setSpeed("bg.head", 0.3 if t % 10.0 < 1.0 else 0.0)
                longest_wait = max(longest_wait, libsumo.vehicle.getWaitingTime("bg.head"))
            elif gone_at is None:
                gone_at = t
            sim.step()
        assert longest_wait < 10.0  # SUMO never saw it stand long
        assert gone_at is not None and JAM_WAIT_S <= gone_at <= JAM_WAIT_S + 2.0
        assert sim.jams_cleared == 1
