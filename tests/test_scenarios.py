"""Scenario actors: planning on real nets (pure) and their behaviour in a live session."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from networks.geometry import MapGeometry
from networks.geometry_build import build_geometry
from networks.polylines import first_crossing
from sumo_bridge.scenario_actors import leader_speed
from sumo_bridge.scenarios import MIN_SITE_GAP_M, ScenarioKind, plan_scenarios
from sumo_bridge.session import Session, SessionConfig
from sumo_bridge.snapshot import ActorKind, Control, Snapshot
from tests.conftest import netgenerate_grid

K = ScenarioKind
# A straight route north through junctions B1 and B2 of a netgenerate 4 x 4 grid (150 m
# blocks) on the rightmost car lane; junction B1 spans y = 139.6 .. 160.4.
ROUTE_LANES = ("B0B1_1", "B1B2_1", "B2B3_1")
ROUTE_EDGES = ("B0B1", "B1B2", "B2B3")


@pytest.fixture(scope="module")
def signalised(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 lanes per direction: netconvert guesses traffic lights at the inner junctions."""
    return netgenerate_grid(tmp_path_factory.mktemp("tls") / "grid2.net.xml", 2)


@pytest.fixture(scope="module")
def unsignalised(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """1 lane per direction: every junction is a priority junction."""
    return netgenerate_grid(tmp_path_factory.mktemp("prio") / "grid1.net.xml", 1)


def dense_route(geometry: MapGeometry) -> tuple[np.ndarray, tuple[str, ...]]:
    """1 m points and lane ids along ROUTE_LANES and the junction lanes joining them."""
    lanes = {lane.id: lane for lane in geometry.lanes}

    def joining(a: str, b: str) -> str:
        end, start = lanes[a].centreline[-1], lanes[b].centreline[0]
        return min((ln for ln in geometry.lanes if ln.internal),
                   key=lambda ln: np.linalg.norm(ln.centreline[0] - end)
                   + np.linalg.norm(ln.centreline[-1] - start)).id

    sequence = [ROUTE_LANES[0]]
    for nxt in ROUTE_LANES[1:]:
        sequence += [joining(sequence[-1], nxt), nxt]
    points, ids = [], []
    for lane_id in sequence:
        line = lanes[lane_id].centreline
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
        s = np.arange(0.0, cum[-1], 1.0)
        points.append(np.stack([np.interp(s, cum, line[:, 0]), np.interp(s, cum, line[:, 1])], 1))
        ids += [lane_id] * len(s)
    return np.concatenate(points), tuple(ids)


def plan(net: Path, rate: float, seed: int, kinds: tuple[ScenarioKind, ...] = tuple(K)):
    geometry = build_geometry("grid", net, None)
    points, ids = dense_route(geometry)
    return plan_scenarios(points, ids, geometry, rate, np.random.default_rng(seed), kinds), points


def test_first_crossing_of_perpendicular_segments() -> None:
    a = np.array([[0.0, 0.0], [4.0, 0.0], [10.0, 0.0]])
    b = np.array([[5.0, -5.0], [5.0, 5.0]])
    along_a, along_b, angle = first_crossing(a, b)  # type: ignore[misc]
    assert (along_a, along_b, angle) == pytest.approx((5.0, 5.0, math.pi / 2))
    assert first_crossing(a, b + [20.0, 0.0]) is None


def test_leader_speed_profile() -> None:
    # v0 = 10 m/s: cruise 2 s, brake at 7 m/s^2 (stops at 2 + 10/7 = 3.43 s), hold 4 s,
    # then 2 m/s^2 up to 8 m/s.
    assert leader_speed(1.0, 10.0) == 10.0
    assert leader_speed(2.5, 10.0) == pytest.approx(6.5)
    assert leader_speed(4.0, 10.0) == 0.0
    assert leader_speed(2 + 10 / 7 + 4 + 1, 10.0) == pytest.approx(2.0)
    assert leader_speed(30.0, 10.0) == 8.0


def test_planning_is_seeded_and_respects_rate_and_spacing(signalised: Path) -> None:
    first, points = plan(signalised, 20.0, seed=3)
    again, _ = plan(signalised, 20.0, seed=3)
    other, _ = plan(signalised, 20.0, seed=4)
    assert [(c.kind, c.route_s_m) for c in first] == [(c.kind, c.route_s_m) for c in again]
    assert [(c.kind, c.route_s_m) for c in first] != [(c.kind, c.route_s_m) for c in other]
    assert plan(signalised, 0.0, seed=3)[0] == ()
    s = [c.route_s_m for c in first]
    route_m = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    assert len(first) >= 3 and s == sorted(s)
    assert all(b - a >= MIN_SITE_GAP_M for a, b in zip(s, s[1:], strict=False))
    assert 40.0 <= s[0] and s[-1] <= route_m - 20.0
    with pytest.raises(ValueError):
        plan(signalised, -1.0, seed=3)


def test_crossing_kinds_go_where_the_junction_type_says(signalised: Path,
                                                        unsignalised: Path) -> None:
    crossing = (K.RED_LIGHT_RUNNER, K.JUNCTION_PRIORITY)
    at_lights, _ = plan(signalised, 50.0, seed=0, kinds=crossing)
    at_priority, _ = plan(unsignalised, 50.0, seed=0, kinds=crossing)
    assert at_lights and {c.kind for c in at_lights} == {K.RED_LIGHT_RUNNER}
    assert at_priority and {c.kind for c in at_priority} == {K.JUNCTION_PRIORITY}
    for site in at_lights:  # the conflict lies inside junction B1 or B2
        assert 125.0 < site.route_s_m < 155.0 or 275.0 < site.route_s_m < 305.0


def test_jaywalker_and_obstacle_geometry(signalised: Path) -> None:
    sites, points = plan(signalised, 50.0, seed=0, kinds=(K.JAYWALKER, K.PARKED_OBSTACLE))
    assert {c.kind for c in sites} == {K.JAYWALKER, K.PARKED_OBSTACLE}
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    for site in sites:
        centre = points[int(np.argmin(np.abs(cum - site.route_s_m)))]  # the route runs north
        if site.kind is K.JAYWALKER:
            # from the right kerb side (east, +x): lane half width 1.6 + setback 2.5 = 4.1 m
            np.testing.assert_allclose(site.path[0], centre + [4.1, 0.0], atol=1e-6)
            assert site.path[-1][0] < centre[0] - 4.1  # walks across to the far side
            assert site.path_conflict_s_m == pytest.approx(4.1)
        else:
            np.testing.assert_allclose(site.path[0], centre + [0.8, 0.0], atol=1e-6)


def test_parked_obstacles_only_where_the_left_lane_lets_the_ego_pass(
        signalised: Path, unsignalised: Path) -> None:
    only = (K.PARKED_OBSTACLE,)
    sites, points = plan(signalised, 50.0, seed=2, kinds=only)
    geometry = build_geometry("grid", signalised, None)
    _, ids = dense_route(geometry)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    junction_s = cum[[i for i, lane in enumerate(ids) if lane.startswith(":")]]
    assert sites
    for site in sites:
        # 2 car lanes per direction: the route's rightmost lane _1 has lane _2 to its left
        lane = ids[int(np.argmin(np.abs(cum - site.route_s_m)))]
        assert lane.endswith("_1") and f"{lane[:-2]}_2" in {ln.id for ln in geometry.lanes}
        ahead = junction_s[junction_s > site.route_s_m]
        assert ahead.size == 0 or ahead[0] - site.route_s_m >= 40.0 - 1.0  # 1 m route points
    # blocks are 150 m with ~20 m junctions: lane B1B2_1 runs y = 160.4 .. 289.6 (route s
    # ~160 .. ~290), so no obstacle in its last 40 m (s > ~250)
    assert not any(251.0 < c.route_s_m < 290.0 for c in sites)
    # one lane per direction: never an obstacle, other kinds take its place
    assert plan(unsignalised, 50.0, seed=2, kinds=only)[0] == ()
    mixed, _ = plan(unsignalised, 50.0, seed=2)
    assert mixed and K.PARKED_OBSTACLE not in {c.kind for c in mixed}


# -- live ----------------------------------------------------------------------------------
def drive(net: Path, kind: ScenarioKind, ticks: int = 700) -> tuple[list[Snapshot], tuple]:
    """The ego drives the route blind at ~7 m/s; scenarios of one kind at a high rate."""
    with Session(SessionConfig(town="grid", net_path=str(net), vehicles=0,
                               pedestrians=0)) as sim:
        points, ids = dense_route(sim.geometry)
        snap = sim.add_ego(ROUTE_LANES[0], 5.0, ROUTE_EDGES)
        sites = sim.add_scenarios(points, ids, 20.0, np.random.default_rng(1), kinds=(kind,))
        snaps = []
        for _ in range(ticks):
            assert snap.ego is not None
            snap = sim.step(Control(throttle=0.5) if snap.ego.speed_mps < 7.0 else Control())
            snaps.append(snap)
    return snaps, sites


def track(snaps: list[Snapshot], actor: str) -> list[tuple[Snapshot, int]]:
    return [(s, s.actors.ids.index(actor)) for s in snaps if actor in s.actors.ids]


def first_actor(snaps: list[Snapshot], prefix: str) -> str:
    return next(a for s in snaps for a in s.actors.ids if a.startswith(prefix))


def gap_to_ego(snap: Snapshot, i: int) -> float:
    assert snap.ego is not None
    return float(np.linalg.norm(snap.actors.position[i] - snap.ego.position))


@pytest.mark.sumo
@pytest.mark.parametrize("kind, net", [(K.JAYWALKER, "signalised"),
                                       (K.RED_LIGHT_RUNNER, "signalised"),
                                       (K.JUNCTION_PRIORITY, "unsignalised")])
def test_crossing_actors_meet_the_ego(kind: ScenarioKind, net: str,
                                      request: pytest.FixtureRequest) -> None:
    snaps, sites = drive(request.getfixturevalue(net), kind)
    assert sites
    seen = track(snaps, first_actor(snaps, f"scenario.{kind.value}."))
    expected = ActorKind.PEDESTRIAN if kind is K.JAYWALKER else ActorKind.VEHICLE
    assert all(s.actors.kind[i] == expected for s, i in seen)
    assert gap_to_ego(*seen[0]) > 10.0  # appears at a distance ...
    assert min(gap_to_ego(s, i) for s, i in seen) < 3.0  # ... and is in the ego's way


@pytest.mark.sumo
def test_a_jaywalker_is_in_every_snapshot_from_the_tick_it_appears(signalised: Path) -> None:
    """A jaywalker's plan starts with a waiting stage, which SUMO never announces as a
    departure: it stayed out of the snapshots (so out of the expert's view and the
    sensors) until some other actor departed or arrived. Here nothing else does."""
    import libsumo

    with Session(SessionConfig(town="grid", net_path=str(signalised), vehicles=0,
                               pedestrians=0)) as sim:
        points, ids = dense_route(sim.geometry)
        snap = sim.add_ego(ROUTE_LANES[0], 5.0, ROUTE_EDGES)
        assert sim.add_scenarios(points, ids, 20.0, np.random.default_rng(1),
                                 kinds=(K.JAYWALKER,))
        in_sumo = in_snapshot = 0
        for _ in range(700):
            assert snap.ego is not None
            snap = sim.step(Control(throttle=0.5) if snap.ego.speed_mps < 7.0 else Control())
            walkers = {p for p in libsumo.person.getIDList() if p.startswith("scenario.")}
            in_sumo += len(walkers)
            in_snapshot += len(walkers & set(snap.actors.ids))
    assert in_sumo > 20 and in_snapshot == in_sumo


@pytest.mark.sumo
def test_no_jaywalkers_where_walkers_have_no_lane(tmp_path: Path) -> None:
    """In a town without sidewalks whose roads walkers may not use (as CARLA's Town01
    imports), SUMO has nowhere to put a jaywalker: none is planned, and a drive that asks
    for jaywalkers only runs through (it stopped with SUMO's FatalTraCIError, which also
    took down a whole evaluation: the error does not pickle)."""
    snaps, sites = drive(netgenerate_grid(tmp_path / "nowalk.net.xml", 2, walkers=False),
                         K.JAYWALKER, ticks=400)
    assert sites == () and len(snaps) == 400
    assert not any(a.startswith("scenario.") for s in snaps for a in s.actors.ids)


@pytest.mark.sumo
def test_leader_appears_ahead_and_brakes_hard(signalised: Path) -> None:
    snaps, _ = drive(signalised, K.HARD_BRAKING_LEADER, ticks=300)
    seen = track(snaps, first_actor(snaps, "scenario.hard_braking_leader."))
    first, i = seen[0]
    assert first.ego is not None
    ahead = first.actors.position[i] - first.ego.position
    assert ahead[1] == pytest.approx(25.0, abs=1.5) and abs(ahead[0]) < 0.5
    speeds = [s.actors.speed_mps[j] for s, j in seen]
    v0 = speeds[0]
    stop_tick = next(k for k, v in enumerate(speeds) if v == 0.0)
    assert stop_tick * 0.05 == pytest.approx(2.0 + v0 / 7.0, abs=0.11)


@pytest.mark.sumo
def test_parked_obstacle_is_static_in_the_lane_and_goes_once_passed(signalised: Path) -> None:
    snaps, sites = drive(signalised, K.PARKED_OBSTACLE, ticks=800)
    # the first obstacle (~56 m) is already within the 80 m trigger at the start; the
    # second (~211 m) shows when and how it appears
    assert [round(c.route_s_m) for c in sites[:2]] == [56, 211]
    seen = track(snaps, "scenario.parked_obstacle.1")
    assert gap_to_ego(*seen[0]) > 60.0
    positions = np.array([s.actors.position[i] for s, i in seen])
    np.testing.assert_allclose(positions - positions[0], 0.0, atol=1e-6)
    assert all(s.actors.kind[i] == ActorKind.STATIC and s.actors.speed_mps[i] == 0.0
               for s, i in seen)
    assert seen[0][0].actors.lane_ids[seen[0][1]] in ROUTE_LANES
    last = seen[-1][0]
    assert last.ego is not None and last.ego.position[1] > positions[0][1] + 25.0
    assert snaps[-1].tick > last.tick  # removed while the run went on


@pytest.mark.sumo
def test_scenario_runs_repeat_exactly(signalised: Path) -> None:
    first, _ = drive(signalised, K.RED_LIGHT_RUNNER, ticks=400)
    again, _ = drive(signalised, K.RED_LIGHT_RUNNER, ticks=400)
    assert any(a.startswith("scenario.") for s in first for a in s.actors.ids)
    for a, b in zip(first, again, strict=True):
        assert a.actors.ids == b.actors.ids
        np.testing.assert_array_equal(a.actors.position, b.actors.position)
