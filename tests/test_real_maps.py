"""The ego on real CARLA maps (imported from ../shared/carla): SUMO holds it on the lane it
drives, also where its route later crosses the same junction and where a junction has
one internal edge per lane (CARLA's maps import so), and cars on a bridge above it are
neither hazards nor collisions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from networks import registry
from networks.routing.plan import DenseRoute
from networks.routing.planner import plan_route
from pipeline.evaluation.batch import KEYPOINT_SNAP_M
from pipeline.evaluation.criteria import touching_actors
from pipeline.evaluation.criteria_geometry import box_corners
from pipeline.evaluation.monitor import RouteMonitor
from pipeline.expert.agent import ExpertAgent
from pipeline.rollout import Rollout
from pipeline.routes.leaderboard import load_specs
from sumo_bridge.session import Session, SessionConfig
from sumo_bridge.snapshot import LEVEL_CLEAR_M, Control, Snapshot
from tests.conftest import CARLA_MAPS, CARLA_ROUTES, needs_shared

pytestmark = [pytest.mark.sumo, needs_shared]


@pytest.fixture(scope="module")
def towns() -> dict[str, str]:
    out = {}
    for number in ("03", "04"):
        name = f"RealMap{number}"
        registry.import_town(name, sumo_net=CARLA_MAPS / f"Town{number}.net.xml")
        out[number] = name
    return out


def _carla_route(file: str, town: str, route_id: str) -> DenseRoute:
    spec = next(s for s in load_specs(Path(CARLA_ROUTES / file), town) if s.route_id == route_id)
    return plan_route(spec, max_snap_m=KEYPOINT_SNAP_M)


class _Progress:
    """The index of the route point nearest the ego, searched a little ahead each tick (a
    search of the whole route could land on a later pass over the same place)."""

    def __init__(self, route: DenseRoute) -> None:
        self.route, self.i = route, 0

    def lanes_near(self, xy: np.ndarray, around: int = 12) -> set[str]:
        pts = self.route.points[self.i:self.i + 40]
        self.i += int(np.argmin(np.hypot(*(pts - xy).T)))
        return set(self.route.lane_ids[max(self.i - around, 0):self.i + around])


def test_sumo_holds_the_ego_on_the_lane_it_drives_where_its_route_crosses_itself(towns):
    """Town03 long route 22 passes junction 238 twice, first north (-69 -> 4, at 54 s),
    later west (24 -> 23), whose lanes cross the first pass; SUMO's own matching put the
    ego onto the later pass at 54 s (and it stood there later, facing a car that SUMO
    thought was behind it)."""
    route = _carla_route("routes_town03_long.xml", towns["03"], "22")
    expert, progress, wrong = ExpertAgent(), _Progress(route), []
    with Rollout(route, seed=0, agent=expert) as rollout:
        while not rollout.done and rollout.snapshot.time_s < 70.0:
            rollout.step(expert.act(rollout.observation))
            ego = rollout.snapshot.ego
            assert ego is not None
            planned = progress.lanes_near(ego.position)
            if ego.lane_id and ego.lane_id not in planned:
                wrong.append((round(rollout.snapshot.time_s, 2), ego.lane_id))
    assert rollout.snapshot.time_s >= 70.0 and not wrong, wrong[:5]


def test_sumo_holds_the_ego_on_the_internal_lane_of_its_own_lane(towns):
    """Junction 238 of CARLA's Town03 has one internal edge per lane: 24 -> 23 runs over
    :238_0 from lane 0 and over :238_2 from lane 1. An ego going straight from lane 1 is
    on :238_2_0 (SUMO's route matching knows only the first, :238_0_0, 3.5 m off)."""
    with Session(SessionConfig(town=towns["03"], seed=0, vehicles=0, pedestrians=0)) as sim:
        import libsumo

        length = libsumo.lane.getLength("24_1")
        snap: Snapshot = sim.add_ego("24_1", length - 12.0, ("24", "23"))
        lanes = []
        for _ in range(200):
            snap = sim.step(Control(throttle=0.4))
            assert snap.ego is not None
            lanes.append(snap.ego.lane_id)
    assert ":238_2_0" in lanes and "23_1" in lanes
    assert set(lanes) <= {"24_1", ":238_2_0", "23_1"}, sorted(set(lanes))


def test_cars_on_a_bridge_above_are_no_hazard_and_no_collision(towns):
    """Town04 long route 9, seed 3, drives under the highway (39, 10 m up) at 55 s while
    cars pass above (with seed 0 none is up there as it passes): cars up there
    overlap the ego's footprint on the map but on another level; the expert drives on
    and the route has no collision (it had dozens: the ego braked for each car above and
    SUMO's drivers behind it ran into it)."""
    route = _carla_route("routes_town04_long.xml", towns["04"], "9")
    expert, monitor = ExpertAgent(), RouteMonitor()
    under = 0
    with Rollout(route, seed=3, agent=expert, observers=[monitor]) as rollout:
        while not rollout.done and rollout.snapshot.time_s < 80.0:
            rollout.step(expert.act(rollout.observation))
            snap = rollout.snapshot
            assert snap.ego is not None and snap.actors.z_m is not None
            ego = snap.ego
            footprint = box_corners(ego.position[None], np.array([ego.yaw_rad]),
                                    np.array([ego.length_m]), np.array([ego.width_m]))[0]
            flat = touching_actors(_flat(snap), footprint)
            under += int(np.any(np.abs(snap.actors.z_m[flat] - ego.z_m) > LEVEL_CLEAR_M))
    assert under > 0, "the route should pass under cars on the bridge"
    assert [e.kind.value for e in monitor.outcome().events] == []


def test_a_mutual_wait_with_a_sumo_driver_ends_with_the_driver_going_first(monkeypatch):
    """CARLA's Town01 with guessed sidewalks, short route 4: turning left at junction 110
    the ego merges beside a car from the other approach. Mapped by distance alone (no
    heading preference: SUMO's own matching), the ego sat on the merging lane that put it
    0.1 m ahead of the car in SUMO's merge, so the car waited for the ego while the ego
    waited for the car's body across its path; both stood until agent_blocked. Since the
    ego steers as CARLA's car (70 deg) it reaches the merge at other times and seed 0 no
    longer meets the car there; with seed 4 a car waits for the ego 20 s and is given the
    turn, and the route drives to its end."""
    import sumo_bridge.ego_lane

    monkeypatch.setattr(sumo_bridge.ego_lane, "HEADING_WEIGHT_M", 0.0)
    name = "RealMap01Walks"
    registry.import_town(name, sumo_net=CARLA_MAPS / "Town01.net.xml", guess_sidewalks=True)
    route = _carla_route("routes_town01_short.xml", name, "4")
    expert, monitor = ExpertAgent(), RouteMonitor()
    with Rollout(route, seed=4, agent=expert, observers=[monitor]) as rollout:
        while not rollout.done:
            rollout.step(expert.act(rollout.observation))
    assert rollout.end_reason == "completed", monitor.outcome().events
    assert rollout.result().extra["turns_given"] >= 1
    assert [e.kind.value for e in monitor.outcome().events] == []


def _flat(snap: Snapshot) -> Snapshot:
    """The snapshot as if every actor were at the ego's height."""
    import dataclasses

    assert snap.ego is not None
    actors = dataclasses.replace(snap.actors, z_m=np.full(len(snap.actors), snap.ego.z_m))
    return dataclasses.replace(snap, actors=actors)


TARGET_FILES = [("01", "long"), ("02", "long"), ("03", "long"), ("04", "long"),
                ("06", "long"), ("06", "short"), ("07", "short"), ("10", "short")]


@pytest.mark.slow  # 3-30 min each on 2 cores
@pytest.mark.parametrize(("number", "kind"), TARGET_FILES)
def test_the_expert_is_never_blocked_on_transfuser_route_files(number, kind, tmp_path):
    """Issue 29's target set: every route of the file drives to its end without
    agent_blocked (keypoints off the road, the raw corners of TransFuser's short routes,
    are snapped up to 150 m as CARLA snaps them)."""
    from pipeline.evaluation.batch import evaluate_routes

    name = f"RealMapE2E{number}"
    net = CARLA_MAPS / ("Town10HD.net.xml" if number == "10" else f"Town{number}.net.xml")
    registry.import_town(name, sumo_net=net)
    out = tmp_path / "eval"
    summary = evaluate_routes("expert", CARLA_ROUTES / f"routes_town{number}_{kind}.xml",
                              out=out, town=name, seeds=(0,), workers=2, progress=False)
    records = [json.loads(p.read_text()) for p in sorted((out / "records").glob("*.json"))]
    driven = [r for r in records if r["status"] == "ok"]
    assert driven, summary
    assert [r["route_id"] for r in driven if r["end_reason"] == "agent_blocked"] == []
    assert all(r["status"] in ("ok", "failed_planning") for r in records)


def test_the_lane_picks_fast_path_gives_the_full_searchs_lane(towns, monkeypatch):
    """EgoLanes.pick keeps the last lane while the front is well inside it; on every tick
    of 60 s of Town03 route 22 (lane changes, junctions, standing at lights) that is the
    lane the search over every candidate finds."""
    from sumo_bridge import ego_lane

    picks, differ = 0, []
    fast_pick = ego_lane.EgoLanes.pick

    def checked(self, edges, x, y, yaw):
        got = fast_pick(self, edges, x, y, yaw)
        saved = self._last, self._last_pose, self._last_lane
        self._last = None  # the full search
        full = fast_pick(self, edges, x, y, yaw)
        self._last, self._last_pose, self._last_lane = saved
        nonlocal picks
        picks += 1
        if full != got:
            differ.append((x, y, got, full))
        return got

    kept = []
    same_lane = ego_lane.EgoLanes._same_lane

    def counted(self, *args):
        k = same_lane(self, *args)
        kept.append(k >= 0)
        return k

    monkeypatch.setattr(ego_lane.EgoLanes, "pick", checked)
    monkeypatch.setattr(ego_lane.EgoLanes, "_same_lane", counted)
    route = _carla_route("routes_town03_long.xml", towns["03"], "22")
    expert = ExpertAgent()
    with Rollout(route, seed=0, agent=expert) as rollout:
        while not rollout.done and rollout.snapshot.time_s < 60.0:
            rollout.step(expert.act(rollout.observation))
    assert picks > 1000 and differ == []
    assert sum(kept) > 100  # the fast path did keep lanes
