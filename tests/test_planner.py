"""Global planner on real CARLA nets and on a tiny hand-made net."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from networks.errors import RouteError
from networks.routing.plan import RoadOption, RouteSpec
from networks.routing.planner import plan_route
from networks.routing.road_graph import CARLA_SNAP_M, road_graph
from pipeline.routes.leaderboard import load_routes
from tests.conftest import CARLA_MAPS, CARLA_ROUTES, needs_shared

TOWNS = {"01": "Town01", "02": "Town02", "03": "Town03", "04": "Town04", "06": "Town06",
         "07": "Town07", "10": "Town10HD"}


def _routes(number: str, kind: str) -> tuple[list[RouteSpec], Path]:
    net = CARLA_MAPS / f"{TOWNS[number]}.net.xml"
    return load_routes(CARLA_ROUTES / f"routes_town{number}_{kind}.xml", {TOWNS[number]: net}), net


@pytest.fixture(scope="module")
def cross_net(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4-arm crossing at (0, 0) with 100 m arms (2 lanes each way) plus an isolated road."""
    d = tmp_path_factory.mktemp("cross")
    (d / "n.nod.xml").write_text(
        '<nodes><node id="C" x="0" y="0" type="priority"/><node id="E" x="100" y="0"/>'
        '<node id="W" x="-100" y="0"/><node id="N" x="0" y="100"/><node id="S" x="0" y="-100"/>'
        '<node id="I1" x="500" y="500"/><node id="I2" x="600" y="500"/></nodes>')
    edges = "".join(
        f'<edge id="{a}{b}" from="{a}" to="{b}" numLanes="2" speed="13.89"/>'
        for a, b in [("W", "C"), ("C", "W"), ("E", "C"), ("C", "E"), ("N", "C"), ("C", "N"),
                     ("S", "C"), ("C", "S"), ("I1", "I2")])
    (d / "n.edg.xml").write_text(f"<edges>{edges}</edges>")
    net = d / "cross.net.xml"
    subprocess.run(["netconvert", "-n", str(d / "n.nod.xml"), "-e", str(d / "n.edg.xml"),
                    "-o", str(net), "--no-turnarounds", "true", "--offset.disable-normalization",
                    "true"], check=True, capture_output=True)
    return net


def _spec(points: list[tuple[float, float]], yaw: list[float]) -> RouteSpec:
    return RouteSpec("t", "Cross", np.array(points, float), np.array(yaw, float))


def test_left_turn_on_crossing(cross_net: Path) -> None:
    # from the west arm (eastbound, right-hand traffic: y < 0) to the north arm (northbound)
    route = plan_route(_spec([(-60.0, -1.6), (1.6, 60.0)], [0.0, math.pi / 2]), cross_net)
    assert route.edges == ("WC", "CN")
    spacing = np.diff(route.s_m)
    assert np.all(np.abs(spacing - 1.0) < 0.05)
    # ~50 m on each arm plus the turn through the junction
    assert 100.0 < route.length_m < 130.0
    assert np.linalg.norm(route.points[-1] - [1.6, 60.0]) < 1.0
    cmds = route.commands
    assert cmds[0] == RoadOption.LANEFOLLOW and cmds[-1] == RoadOption.LANEFOLLOW
    junction = [i for i, lane in enumerate(route.lane_ids) if lane.startswith(":")]
    assert junction and all(cmds[i] == RoadOption.LEFT for i in junction)
    # the command starts before the junction (CARLA-like lead) and only a few metres before
    first_left = int(np.argmax(cmds == RoadOption.LEFT))
    assert 3.0 < route.s_m[junction[0]] - route.s_m[first_left] < 12.0
    # heading turns by +90 deg (left)
    assert math.isclose(route.yaw_rad[-1] - route.yaw_rad[0], math.pi / 2, abs_tol=0.05)


def test_lane_change_needed_for_left_turn(cross_net: Path) -> None:
    # lanes are 3.2 m wide: WC_0 (right) at y = -4.8, WC_1 at y = -1.6; only WC_1 turns left
    graph = road_graph(cross_net)
    assert graph.connected_lanes("WC", 0, "CN") == [] and graph.connected_lanes("WC", 1, "CN")
    route = plan_route(_spec([(-90.0, -4.8), (1.6, 60.0)], [0.0, math.pi / 2]), cross_net)
    assert route.lane_ids[0] == "WC_0"
    assert [lane for lane in route.lane_ids if lane.startswith("WC")][-1] == "WC_1"
    change = np.flatnonzero(route.commands == RoadOption.CHANGELANELEFT)
    assert len(change) >= 5
    # the lateral move happens during the change: y goes from -4.8 to -1.6
    assert route.points[change[0] - 1, 1] == pytest.approx(-4.8, abs=0.05)
    assert route.points[change[-1] + 1, 1] == pytest.approx(-1.6, abs=0.05)
    # going straight from the right lane needs no change
    straight = plan_route(_spec([(-90.0, -4.8), (60.0, -4.8)], [0.0, 0.0]), cross_net)
    assert RoadOption.CHANGELANELEFT not in straight.commands.tolist()
    assert RoadOption.STRAIGHT in straight.commands.tolist()


def test_off_road_and_unreachable(cross_net: Path) -> None:
    with pytest.raises(RouteError, match=r"waypoint 1 at \(50.0, 50.0\) is off the road"):
        plan_route(_spec([(-60.0, -1.6), (50.0, 50.0)], [0.0, 0.0]), cross_net)
    with pytest.raises(RouteError, match="waypoint 1 is unreachable from waypoint 0"):
        plan_route(_spec([(-60.0, -1.6), (550.0, 495.2)], [0.0, 0.0]), cross_net)
    # CARLA-style snapping accepts the far keypoint
    route = plan_route(_spec([(-60.0, -1.6), (50.0, 50.0)], [0.0, 0.0]), cross_net,
                       max_snap_m=CARLA_SNAP_M)
    assert route.length_m > 50.0


@needs_shared
@pytest.mark.parametrize("number", sorted(TOWNS))
def test_carla_tiny_routes_plan_and_turn_the_right_way(number: str) -> None:
    specs, net = _routes(number, "tiny")
    bad = 0
    for spec in specs:
        route = plan_route(spec, net)
        # a start keypoint inside a junction starts the route where its junction lane ends
        assert np.linalg.norm(route.points[0] - spec.keypoints[0]) < 20.0
        assert np.linalg.norm(route.points[-1] - spec.keypoints[-1]) < 12.0
        bad += not _turns_match_commands(route)
    # SUMO's connection direction disagrees with the geometry on a few lanes of Town03's
    # roundabout; elsewhere a LEFT stretch turns left and a RIGHT stretch turns right
    assert bad <= 0.03 * len(specs), bad


def _turns_match_commands(route) -> bool:  # noqa: ANN001
    """Within each junction stretch tagged LEFT (RIGHT) the heading turns left (right)."""
    cmds = route.commands
    edges = np.flatnonzero(np.diff(cmds) != 0) + 1
    for lo, hi in zip(np.r_[0, edges], np.r_[edges, len(cmds)], strict=True):
        if cmds[lo] not in (RoadOption.LEFT, RoadOption.RIGHT) or hi - lo < 4:
            continue
        turn = math.degrees(math.remainder(route.yaw_rad[hi - 1] - route.yaw_rad[lo], 2 * math.pi))
        if (turn > 10.0) != (cmds[lo] == RoadOption.LEFT) or abs(turn) <= 10.0:
            return False
    return True


@needs_shared
@pytest.mark.parametrize("number", ["01", "02", "03", "04", "06"])
def test_carla_long_routes_plan(number: str) -> None:
    specs, net = _routes(number, "long")
    planned = 0
    for spec in specs:
        try:
            route = plan_route(spec, net)
        except RouteError as exc:
            # Town04 long: one keypoint lies 9.3 m from any drivable lane
            assert number == "04" and "off the road" in str(exc)
            route = plan_route(spec, net, max_snap_m=CARLA_SNAP_M)
        planned += 1
        assert route.length_m > 500.0
        assert np.linalg.norm(route.points[-1] - spec.keypoints[-1]) < 2.0
    assert planned == len(specs)


@needs_shared
@pytest.mark.parametrize("number", sorted(TOWNS))
def test_carla_short_routes_need_carla_snapping(number: str) -> None:
    """TransFuser's short files keep the raw square corners (up to ~105 m off the road);
    CARLA's get_waypoint projects them, and so do CARLA_SNAP_M and evaluation's limit."""
    from pipeline.evaluation.batch import KEYPOINT_SNAP_M

    specs, net = _routes(number, "short")
    for spec in specs:
        route = plan_route(spec, net, max_snap_m=CARLA_SNAP_M)
        assert route.length_m > 5.0 and len(route.points) == len(route.lane_ids)
        assert plan_route(spec, net, max_snap_m=KEYPOINT_SNAP_M).length_m == route.length_m


@needs_shared
def test_carla_routes_plan_on_an_imported_carla_town() -> None:
    from networks import registry

    files = registry.import_town("CarlaTown02", sumo_net=CARLA_MAPS / "Town02.net.xml")
    nets = {"Town02": files.net_path}  # the route files name the CARLA town
    for kind in ("tiny", "long"):
        specs = load_routes(CARLA_ROUTES / f"routes_town02_{kind}.xml", nets)
        for spec in specs:
            route = plan_route(spec, files.net_path)
            assert np.linalg.norm(route.points[-1] - spec.keypoints[-1]) < 2.0
