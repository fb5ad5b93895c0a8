"""Actor regions: a snapshot read for what its readers look at gives them the same results
as a snapshot of every actor, while the bridge skips the getters of the others."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from networks.routing.planner import plan_route
from pipeline.data.collect import CollectConfig, collect
from pipeline.evaluation.monitor import RouteMonitor, RouteOutcome
from pipeline.expert.agent import ExpertAgent
from pipeline.rollout import RolloutConfig, run_route
from pipeline.routes.generate import generate_routes
from sumo_bridge.extract import DEFAULT_SIZE, ActorReader
from sumo_bridge.session import EGO_ID, Session, SessionConfig
from sumo_bridge.snapshot import ACTOR_REACH_M, NOTHING, ActorKind, ActorRegion, Actors, Control
from sumo_bridge.traffic import VEHICLE_TYPES, WALKER_TYPE
from tests.conftest import shard_arrays

T = TypeVar("T")


def test_region_contains_and_unions() -> None:
    a = ActorRegion.disc(np.array([0.0, 0.0]), 10.0)
    b = ActorRegion.disc(np.array([100.0, 0.0]), 5.0)
    pts = np.array([[9.9, 0.0], [10.0, 0.0], [103.0, 0.0], [50.0, 0.0]])
    assert (a | b).contains(pts).tolist() == [True, False, True, False]
    assert a.contains(pts, slack_m=np.array([0.0, 0.5, 0.0, 41.0])).tolist() == \
        [True, True, False, True]
    assert (a | ActorRegion.disc(np.zeros(2), 20.0)).discs == ((0.0, 0.0, 20.0),)
    assert ActorRegion.union([a, NOTHING, b]) == a | b
    assert ActorRegion.union([a, None]) is None
    assert not NOTHING.contains(pts).any()


def test_actor_reach_covers_every_actor_type() -> None:
    sizes = [(t.length_m, t.width_m) for t in (*VEHICLE_TYPES, WALKER_TYPE)]
    sizes.append(DEFAULT_SIZE[:2])
    assert max(0.5 * math.hypot(*s) for s in sizes) < ACTOR_REACH_M


def _same_actors(got: Actors, want: Actors) -> None:
    assert got.ids == want.ids
    for field in ("kind", "position", "yaw_rad", "speed_mps", "size", "signals", "z_m"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
    assert got.lane_ids == want.lane_ids


def _off_and_on(monkeypatch: pytest.MonkeyPatch, run: Callable[[bool], T]) -> tuple[T, T]:
    """``run(actor_regions)`` with regions off, then on. Checks that the second run really
    read for regions (nearly every snapshot, under half the actors), so that equal
    results mean something."""
    full_read = ActorReader.read
    results, stats = [], []
    for regions in (False, True):
        seen = {"reads": 0, "regional": 0, "actors": 0}

        def read(self: ActorReader, vehicles: list[str], persons: list[str], tick: int,
                 region: ActorRegion | None = None, seen: dict[str, int] = seen) -> Actors:
            actors = full_read(self, vehicles, persons, tick, region)
            seen["reads"] += 1
            seen["regional"] += region is not None
            seen["actors"] += len(actors)
            return actors

        monkeypatch.setattr(ActorReader, "read", read)
        results.append(run(regions))
        stats.append(seen)
    off, on = stats
    assert off["regional"] == 0 and on["regional"] > 0.9 * on["reads"]
    assert on["actors"] < 0.5 * off["actors"]
    return results[0], results[1]


@pytest.mark.sumo
@pytest.mark.parametrize("discs", [1, 2])
def test_region_read_matches_the_full_read_filtered(discs: int) -> None:
    """Over 30 s of busy Town05 traffic, a reader that only ever reads for a region (and so
    re-reads far actors' positions only now and then) returns exactly the actors of a full
    read whose centre lies in the region, with the same values: for a disc around the ego
    that grows and shrinks, and for it with a junction's disc besides."""
    with Session(SessionConfig(town="Town05", seed=2, vehicles=120, pedestrians=60)) as sim:
        lane = max((ln for ln in sim.geometry.lanes if not ln.internal),
                   key=lambda ln: ln.length_m)
        sim.add_ego(lane.id, 1.0, (lane.edge_id,))
        regional, full = ActorReader(EGO_ID, sim.traffic.own), ActorReader(EGO_ID)
        regional.sizes = full.sizes = sim._reader.sizes
        regional.kinds = full.kinds = sim._reader.kinds
        fixed = ActorRegion.disc(sim.geometry.junctions[0].centre, 30.0)
        skipped = 0
        for tick in range(1, 601):
            snap = sim.step(Control(throttle=0.3) if tick % 80 < 60 else Control(brake=0.5))
            assert snap.ego is not None
            region = ActorRegion.disc(snap.ego.position, 20.0 + tick % 50)
            if discs == 2:
                region = region | fixed
            vehicles, persons, _ = sim._reader.ids()  # the reader that sees every step
            before = regional.positions_read
            got = regional.read(vehicles, persons, tick, region)
            skipped += len(vehicles) + len(persons) - (regional.positions_read - before)
            every = full.read(vehicles, persons, tick)
            inside = np.flatnonzero(region.contains(every.position))
            want = Actors(tuple(every.ids[i] for i in inside), every.kind[inside],
                          every.position[inside], every.yaw_rad[inside],
                          every.speed_mps[inside], every.size[inside],
                          tuple(every.lane_ids[i] for i in inside), every.signals[inside],
                          every.z_m[inside])
            _same_actors(got, want)
        assert skipped > 600 * 50, "far actors' positions should mostly go unread"


@pytest.mark.sumo
def test_region_read_sees_a_walker_that_jumps_off_a_walkingarea() -> None:
    """SUMO's striping model can move a walker from a walkingarea onto the start of a
    crossing tens of metres away in one step, far beyond its walking speed. A reader that
    reads only for small discs where such walkers land sees them there the tick they land,
    as a full read does."""
    config = SessionConfig(town="Town05", seed=1, vehicles=150, pedestrians=100)
    ticks = 1300
    landings: list[tuple[int, np.ndarray]] = []
    with Session(config) as sim:
        reach = sim._reader.tick_reach_m()
        last: dict[str, np.ndarray] = {}
        for tick in range(1, ticks + 1):
            actors = sim.step(Control()).actors
            for aid, kind, xy in zip(actors.ids, actors.kind, actors.position, strict=True):
                if kind == ActorKind.PEDESTRIAN and aid in last and \
                        float(np.hypot(*(xy - last[aid]))) > reach + 3.0:
                    landings.append((tick, xy.copy()))
                last[aid] = xy
    assert landings, "no walker jumped farther than the tick reach: nothing to check"
    region = ActorRegion(tuple((float(xy[0]), float(xy[1]), 3.0) for _, xy in landings))
    with Session(config) as sim:
        regional = ActorReader(EGO_ID, sim.traffic.own)
        regional.sizes, regional.kinds = sim._reader.sizes, sim._reader.kinds
        for tick in range(1, ticks + 1):
            every = sim.step(Control()).actors
            vehicles, persons, _ = sim._reader.ids()
            got = regional.read(vehicles, persons, tick, region)
            inside = np.flatnonzero(region.contains(every.position))
            assert got.ids == tuple(every.ids[i] for i in inside), f"tick {tick}"


@pytest.mark.sumo
def test_collection_is_the_same_with_and_without_regions(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def run(regions: bool) -> dict[str, dict[str, np.ndarray]]:
        rollout = RolloutConfig(vehicles=60, pedestrians=30, scenario_rate_per_km=6.0,
                                actor_regions=regions)
        config = CollectConfig(towns=("Town05",), kinds=("tiny",), count=3, seed=5,
                               rollout=rollout, shift_views=0.5)
        out = tmp_path / f"regions_{regions}"
        collect(config, out)
        return shard_arrays(out)

    reference, regional = _off_and_on(monkeypatch, run)
    assert reference.keys() == regional.keys() and reference
    for name, arrays in reference.items():
        for key, value in arrays.items():
            np.testing.assert_array_equal(regional[name][key], value, err_msg=f"{name}:{key}")


@pytest.mark.sumo
def test_expert_evaluation_is_the_same_with_and_without_regions(
        monkeypatch: pytest.MonkeyPatch) -> None:
    route = plan_route(generate_routes("Town05", "short", 1, seed=3)[0])

    def run(regions: bool) -> RouteOutcome:
        monitor = RouteMonitor()
        config = RolloutConfig(vehicles=120, pedestrians=60, scenario_rate_per_km=4.0,
                               max_time_s=60.0, actor_regions=regions)
        run_route(route, ExpertAgent(), 11, config, [monitor])
        return monitor.outcome()

    reference, regional = _off_and_on(monkeypatch, run)
    assert regional.events == reference.events
    np.testing.assert_array_equal(regional.path, reference.path)
    assert regional.path.shape[0] > 500


class _Blind:
    """A sensor-driven agent that drives a fixed pattern and keeps what it was shown."""

    privileged, needs_sensors = False, True

    @staticmethod
    def reads_camera(tick: int) -> bool:
        return tick % 2 == 0

    def __init__(self) -> None:
        self.seen: list[tuple[np.ndarray, np.ndarray]] = []

    def reset(self, route: object, rng: np.random.Generator) -> None:
        self.seen.clear()

    def act(self, observation: object) -> Control:
        frame = observation.sensors  # type: ignore[attr-defined]
        self.seen.append((frame.camera, frame.lidar_bev))
        tick = len(self.seen)
        return Control(steer=0.05 * math.sin(tick / 15.0), throttle=0.35 if tick % 90 < 70
                       else 0.0, brake=0.0 if tick % 90 < 70 else 0.6)


@pytest.mark.sumo
def test_sensor_frames_are_the_same_with_and_without_regions(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from sensors.rig import sensor_source_factory

    route = plan_route(generate_routes("Town05", "short", 1, seed=1)[0])

    def run(regions: bool) -> list[tuple[np.ndarray, np.ndarray]]:
        agent = _Blind()
        config = RolloutConfig(vehicles=120, pedestrians=60, scenario_rate_per_km=4.0,
                               max_time_s=12.0, actor_regions=regions)
        run_route(route, agent, 4, config, [RouteMonitor()], sensor_source_factory(agent))
        return agent.seen

    reference, regional = _off_and_on(monkeypatch, run)
    assert len(reference) == len(regional) > 200
    for k, ((cam, bev), (cam_r, bev_r)) in enumerate(zip(reference, regional, strict=True)):
        np.testing.assert_array_equal(cam_r, cam, err_msg=f"camera, tick {k}")
        np.testing.assert_array_equal(bev_r, bev, err_msg=f"lidar, tick {k}")
