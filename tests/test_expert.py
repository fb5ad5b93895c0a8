"""Expert decisions on constructed snapshots (no simulator): a straight road a_0 from
x = 0 to 100 m, a junction lane :J_0_0 to x = 110 m, then b_0 to x = 200 m, all at y = 0."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from model.agents import AgentInput
from networks.geometry import (
    Junction,
    JunctionKind,
    Lane,
    MapGeometry,
    SignalLink,
    StopZone,
)
from networks.routing.plan import (
    DenseRoute,
    RoadOption,
    RoutePlanner,
    RouteSpec,
    downsample_indices,
)
from pipeline.expert.agent import ExpertAgent
from sumo_bridge.snapshot import ActorKind, Actors, Control, EgoState, LightState, Snapshot

EGO_LENGTH, EGO_WIDTH = 4.5, 2.0


def _lane(lane_id: str, x0: float, x1: float, internal: bool = False) -> Lane:
    return Lane(lane_id, lane_id.rsplit("_", 1)[0], 0, np.array([[x0, 0.0], [x1, 0.0]]), 3.5,
                13.89, x1 - x0, internal)


def _geometry(light: bool = True, stop: bool = False) -> MapGeometry:
    links = (SignalLink("T", 0, "a_0", ":J_0_0", "b_0", np.array([[100, -1.75], [100, 1.75]]),
                        np.array([100.0, -3.0, 5.0])),) if light else ()
    zones = (StopZone("a_0", "J", np.array([[100, -1.75], [100, 1.75]]),
                      np.array([[94, -1.75], [100, -1.75], [100, 1.75], [94, 1.75]])),) \
        if stop else ()
    square = np.array([[100, -5], [110, -5], [110, 5], [100, 5]], float)
    return MapGeometry(
        "Line", "", np.array([0, -10, 200, 10], float), np.zeros(2),
        (_lane("a_0", 0, 100), _lane(":J_0_0", 100, 110, True), _lane("b_0", 110, 200)),
        (Junction("J", JunctionKind.TRAFFIC_LIGHT if light else JunctionKind.ALLWAY_STOP,
                  square, np.array([105.0, 0.0])),),
        (), (), (), (), (), links, zones)


def _route() -> DenseRoute:
    x = np.arange(0.0, 201.0)
    lanes = tuple("a_0" if v < 100 else ":J_0_0" if v < 110 else "b_0" for v in x)
    cmds = np.full(len(x), int(RoadOption.LANEFOLLOW))
    cmds[92:110] = int(RoadOption.STRAIGHT)
    spec = RouteSpec("line", "Line", np.array([[0.0, 0.0], [200.0, 0.0]]), np.zeros(2))
    return DenseRoute(spec, np.stack([x, np.zeros_like(x)], 1), np.zeros(len(x)), lanes,
                      cmds.astype(np.int64), x.copy(), ("a", "b"))


def _ego(x: float, speed: float) -> EgoState:
    return EgoState(np.array([x, 0.0]), 0.0, speed, 0.0, 0.0, EGO_LENGTH, EGO_WIDTH, 1.5,
                    "a_0" if x < 100 else "b_0", Control())


def _actors(rows: list[tuple[ActorKind, float, float, float, float]]) -> Actors:
    """rows: kind, x, y, yaw, speed."""
    if not rows:
        return Actors.empty()
    arr = np.array([[r[1], r[2], r[3], r[4]] for r in rows], float)
    kinds = [r[0] for r in rows]
    size = np.array([[4.5, 2.0, 1.5] if k != ActorKind.PEDESTRIAN else [0.5, 0.5, 1.8]
                     for k in kinds])
    return Actors(tuple(f"a{i}" for i in range(len(rows))), np.array(kinds, np.int64),
                  arr[:, :2], arr[:, 2], arr[:, 3], size, ("",) * len(rows),
                  np.zeros(len(rows), np.int64))


def _drive(expert: ExpertAgent, geometry: MapGeometry, xs: list[float], speed: float,
           light: LightState = LightState.GREEN,
           actors: Actors | None = None) -> Control:
    """Advance the expert through ego positions xs (so its planners progress); the last
    control is returned."""
    control = Control()
    for tick, x in enumerate(xs):
        snap = Snapshot(tick, tick * 0.05, _ego(x, speed), actors or Actors.empty(),
                        np.array([int(light)] * len(geometry.signal_links), np.int64))
        control = expert.act(AgentInput(tick, tick * 0.05, None, snap, geometry, _route()))
    return control


def _expert(seed: int = 0) -> ExpertAgent:
    expert = ExpertAgent()
    expert.reset(_route(), np.random.default_rng(seed))
    return expert


APPROACH = [float(x) for x in range(0, 97)]  # ends at x = 96: front 1.75 m before the line


def test_red_light_ahead_brakes_green_goes() -> None:
    geometry = _geometry()
    red = _drive(_expert(), geometry, APPROACH, speed=4.0, light=LightState.RED)
    assert red.brake == 1.0 and red.throttle == 0.0
    # yellow: stop when it takes < 6 m/s^2 (x = 95: front 2.75 m before the line, stop
    # point 1 m before it, 4^2 / (2 * 1.75) = 4.6 m/s^2)
    yellow = _drive(_expert(), geometry, APPROACH[:-1], speed=4.0,
                    light=LightState.YELLOW)
    assert yellow.brake == 1.0
    # ... but run one that turns yellow when stopping would take more (x = 96: 0.75 m at
    # 4 m/s: 10.7 m/s^2)
    expert = _expert()
    _drive(expert, geometry, APPROACH[:-1], speed=4.0, light=LightState.GREEN)
    late = _drive(expert, geometry, APPROACH[-1:], speed=4.0, light=LightState.YELLOW)
    assert late.brake == 0.0
    # once it brakes for a yellow it stops, although the last metres then take more: going
    # on from a crawl would take its tail over the line on red
    expert = _expert()
    _drive(expert, geometry, APPROACH[:-1], speed=4.0, light=LightState.YELLOW)
    assert _drive(expert, geometry, APPROACH[-1:], speed=4.0,
                  light=LightState.YELLOW).brake == 1.0
    green = _drive(_expert(), geometry, APPROACH, speed=4.0, light=LightState.GREEN)
    assert green.brake == 0.0 and green.throttle > 0.0


def test_a_green_without_priority_yields_to_crossing_traffic_and_a_full_green_does_not():
    """SUMO's 'g' (a green that must yield, e.g. a left turn across oncoming traffic):
    the expert waits at the line for a car that reaches the junction within 4 s; on 'G'
    it drives on."""
    geometry = _geometry()
    crossing = _actors([(ActorKind.VEHICLE, 105.0, 30.0, -math.pi / 2, 8.0)])
    assert _on_green(geometry, crossing, must_yield=True).brake == 1.0
    assert _on_green(geometry, crossing, must_yield=False).brake == 0.0


def _on_green(geometry: MapGeometry, actors: Actors, must_yield: bool) -> Control:
    """The expert's last control approaching the line at 4 m/s on green, with SUMO's
    'g' (must_yield) or 'G'."""
    expert, control = _expert(), Control()
    for tick, x in enumerate(APPROACH):
        snap = Snapshot(tick, tick * 0.05, _ego(x, 4.0), actors,
                        np.array([int(LightState.GREEN)], np.int64),
                        signal_yield=np.array([must_yield]))
        control = expert.act(AgentInput(tick, tick * 0.05, None, snap, geometry, _route()))
    return control


def test_a_green_without_priority_yields_to_a_car_creeping_inside_the_junction() -> None:
    """On 'g' a car already inside the junction, on an internal lane off the route, heading
    for its centre at 0.2 m/s (below the moving threshold that approaching cars need) holds
    the expert at the line; the same car on a lane outside the junction does not."""
    geometry = _geometry()
    geometry = dataclasses.replace(geometry, lanes=geometry.lanes + (
        Lane(":J_1_0", ":J_1", 0, np.array([[105.0, 5.0], [105.0, -5.0]]), 3.5, 13.89, 10.0,
             True),))

    car = _actors([(ActorKind.VEHICLE, 105.0, 4.0, -math.pi / 2, 0.2)])
    inside = dataclasses.replace(car, lane_ids=(":J_1_0",))
    outside = dataclasses.replace(car, lane_ids=("c_0",))
    assert _on_green(geometry, inside, must_yield=True).brake == 1.0
    assert _on_green(geometry, outside, must_yield=True).brake == 0.0


def _change_left(lanes: int) -> tuple[MapGeometry, DenseRoute]:
    """Lanes a_0 .. a_{lanes-1}, 3.5 m apart (y = 3.5 k), and a route that changes from a_0
    to the last between x = 44 and 44 + 12 m per lane crossed."""
    geometry = MapGeometry("Lanes", "", np.array([0, -10, 100, 20], float), np.zeros(2),
                           tuple(Lane(f"a_{k}", "a", k, np.array([[0.0, 3.5 * k],
                                                                   [100.0, 3.5 * k]]),
                                      3.5, 13.89, 100.0, False) for k in range(lanes)),
                           (), (), (), (), (), (), (), ())
    x = np.arange(0.0, 101.0)
    t = np.clip((x - 44.0) / (12.0 * (lanes - 1)), 0.0, 1.0)
    y = 3.5 * (lanes - 1) * t * t * (3.0 - 2.0 * t)
    cmds = np.where((t > 0) & (t < 1), int(RoadOption.CHANGELANELEFT),
                    int(RoadOption.LANEFOLLOW)).astype(np.int64)
    spec = RouteSpec("change", "Lanes", np.array([[0.0, 0.0], [100.0, y[-1]]]), np.zeros(2))
    lane_ids = tuple(f"a_{min(int((v + 1.75) // 3.5), lanes - 1)}" for v in y)
    return geometry, DenseRoute(spec, np.stack([x, y], 1), np.zeros(len(x)), lane_ids, cmds,
                                x.copy(), ("a",))


def _control_before_the_change(lanes: int, car_lane: int, behind_m: float) -> Control:
    """The expert's control with its front 2.75 m before the change of _change_left,
    having driven at 4 m/s, while a car in a_{car_lane} at 12 m/s ends up ``behind_m``
    behind the ego."""
    geometry, route = _change_left(lanes)
    expert, control = ExpertAgent(), Control()
    expert.reset(route, np.random.default_rng(0))
    xs = [float(v) for v in np.arange(10.0, 40.01, 0.2)]  # 4 m/s, 20 Hz
    for tick, ego_x in enumerate(xs):
        car_x = xs[-1] - behind_m - 12.0 * (len(xs) - 1 - tick) * 0.05  # at 12 m/s
        car = dataclasses.replace(
            _actors([(ActorKind.VEHICLE, car_x, 3.5 * car_lane, 0.0, 12.0)]),
            lane_ids=(f"a_{car_lane}",))
        ego = dataclasses.replace(_ego(ego_x, 4.0), lane_id="a_0")
        snap = Snapshot(tick, tick * 0.05, ego, car, np.zeros(0, np.int64))
        control = expert.act(AgentInput(tick, tick * 0.05, None, snap, geometry, route))
    return control


def test_the_expert_waits_before_a_lane_change_for_a_car_coming_up_in_the_target_lane():
    """A lane change from a_0 to a_1 between x = 44 and 56, the ego at 4 m/s, its front
    2.75 m before it: a car in a_1 10 m behind the ego at 12 m/s, which would be there
    before the ego is across, holds the expert before the change; the same car 90 m behind
    does not."""
    assert _control_before_the_change(2, 1, 10.0).brake > 0.0
    far = _control_before_the_change(2, 1, 90.0)
    assert far.brake == 0.0 and far.throttle > 0.0


def test_a_change_across_two_lanes_waits_for_a_car_in_the_lane_between():
    """From a_0 to a_2 across a_1 (x = 44 to 68): a car 10 m behind the ego in a_1, the
    lane crossed on the way, holds the expert before the change as one in a_2 does (only
    the target lane counted: CARLA's Town06, short routes 15-17, a four-lane change);
    150 m behind (12.5 s away, the crossing takes 8), neither does."""
    for lane in (1, 2):
        assert _control_before_the_change(3, lane, 10.0).brake > 0.0
        far = _control_before_the_change(3, lane, 150.0)
        assert far.brake == 0.0 and far.throttle > 0.0


def test_red_light_far_away_does_not_brake() -> None:
    control = _drive(_expert(), _geometry(), [float(x) for x in range(0, 40)], speed=5.0,
                     light=LightState.RED)
    assert control.brake == 0.0 and control.throttle > 0.0


def test_a_car_on_a_bridge_over_the_road_is_no_hazard() -> None:
    geometry = _geometry(light=False)
    xs = [float(x) for x in range(0, 41)]
    across = _actors([(ActorKind.VEHICLE, 45.0, 0.0, math.pi / 2, 0.0)])  # across the road
    assert _drive(_expert(), geometry, xs, 3.0, actors=across).brake == 1.0
    bridge = dataclasses.replace(across, z_m=np.array([7.0]))  # the same car, 7 m up
    control = _drive(_expert(), geometry, xs, 3.0, actors=bridge)
    assert control.brake == 0.0 and control.throttle > 0.0


def test_a_queue_beyond_the_junction_holds_the_expert_at_the_stop_line() -> None:
    """Keep the junction clear: a car standing just past the junction's exit (x = 114,
    its rear 1.75 m past it) stops the expert at the stop line, not inside the junction
    behind it; the same car driving off does not."""
    geometry = _geometry()
    xs = [float(x) for x in range(0, 96)]  # front 1.75 m before the stop line at x = 100
    standing = _actors([(ActorKind.VEHICLE, 114.0, 0.0, 0.0, 0.0)])
    assert _drive(_expert(), geometry, xs, 5.0, actors=standing).brake == 1.0
    leaving = _actors([(ActorKind.VEHICLE, 114.0, 0.0, 0.0, 8.0)])
    assert _drive(_expert(), geometry, xs, 5.0, actors=leaving).brake == 0.0


def test_vehicle_ahead_at_5m_brakes_and_clear_road_goes() -> None:
    geometry = _geometry(light=False)
    xs = [float(x) for x in range(0, 41)]
    ahead = _actors([(ActorKind.VEHICLE, 45.0, 0.0, 0.0, 0.0)])  # centre 5 m ahead, stopped
    assert _drive(_expert(), geometry, xs, 3.0, actors=ahead).brake == 1.0
    # the same car one lane to the left (3.5 m) is not in the path
    beside = _actors([(ActorKind.VEHICLE, 45.0, 3.5, 0.0, 0.0)])
    assert _drive(_expert(), geometry, xs, 3.0, actors=beside).brake == 0.0
    # behind the ego does not matter
    behind = _actors([(ActorKind.VEHICLE, 35.0, 0.0, 0.0, 0.0)])
    assert _drive(_expert(), geometry, xs, 3.0, actors=behind).brake == 0.0


def test_walker_crossing_brakes_walker_leaving_does_not() -> None:
    geometry = _geometry(light=False)
    xs = [float(x) for x in range(0, 96)]
    crossing = _actors([(ActorKind.PEDESTRIAN, 103.0, -3.0, math.pi / 2, 1.4)])
    assert _drive(_expert(), geometry, xs, 5.0, actors=crossing).brake == 1.0
    leaving = _actors([(ActorKind.PEDESTRIAN, 103.0, -3.0, -math.pi / 2, 1.4)])
    assert _drive(_expert(), geometry, xs, 5.0, actors=leaving).brake == 0.0


def test_stop_sign_brakes_until_halted_then_goes() -> None:
    geometry = _geometry(light=False, stop=True)
    expert = _expert()
    # x = 96: front 1.75 m before the line, stop point 1 m before it: the 3 m/s^2 profile
    # allows sqrt(2 * 3 * 0.75) = 2.12 m/s; at 5 m/s that brakes
    assert _drive(expert, geometry, APPROACH, speed=5.0).brake == 1.0
    assert expert.last_reason == "stop sign"
    assert expert.last_desired_mps == pytest.approx(math.sqrt(4.5))
    # creeping at 0.5 m/s 0.25 m before the stop point is not a halt: still limited
    _drive(expert, geometry, [96.5], speed=0.5)
    assert expert.last_reason == "stop sign"
    assert expert.last_desired_mps == pytest.approx(math.sqrt(1.5))
    # halted (0.05 < 0.1 m/s): the sign is cleared, the expert drives on at cruise speed
    control = _drive(expert, geometry, [96.5, 96.5], speed=0.05)
    assert control.brake == 0.0 and control.throttle > 0.0
    assert expert.last_reason == "" and expert.last_desired_mps == 7.0
    # the same approach without a sign or light: no braking
    assert _drive(_expert(), _geometry(light=False), APPROACH, speed=5.0).brake == 0.0


def test_speed_cruise_and_lane_limit() -> None:
    expert = _expert()
    xs = [float(x) for x in range(0, 30)]
    _drive(expert, _geometry(light=False), xs, 7.0)
    snap = Snapshot(0, 0.0, _ego(30.0, 7.0), Actors.empty(), np.zeros(0, np.int64))
    assert expert.desired_speed(snap, _geometry(light=False), np.array([34.0, 0.0])) == 7.0


def test_target_point_and_command_follow_the_far_node() -> None:
    expert = _expert()
    geometry = _geometry(light=False)
    _drive(expert, geometry, [float(x) for x in range(0, 60)], 5.0)
    # far plan: 0, 50, 92 (command change), 100 (50 m spacing), 110, 150, 200
    assert expert.target_point_world.tolist() == [92.0, 0.0]
    assert expert.command == RoadOption.STRAIGHT
    # at x = 95 the far node is the junction exit (110, follow lane), but the ego is in the
    # manoeuvre (92..109): the command stays STRAIGHT until the exit, then follows the lane
    _drive(expert, geometry, [float(x) for x in range(60, 96)], 5.0)
    assert expert.target_point_world.tolist() == [110.0, 0.0]
    assert expert.command == RoadOption.STRAIGHT
    _drive(expert, geometry, [float(x) for x in range(96, 112)], 5.0)
    assert expert.command == RoadOption.LANEFOLLOW


def test_route_planner_pops_to_farthest_point_in_range() -> None:
    points = np.stack([np.arange(0.0, 30.0), np.zeros(30)], 1)
    planner = RoutePlanner(points, 4.0, 50.0)
    # from x = 10.3 the points within 4 m are x = 7..14; 14 is reached, aim at 15
    assert planner.step(np.array([10.3, 0.0])) == 15
    assert planner.step(np.array([10.3, 0.0])) == 15  # never goes back
    # near the end: x = 26..29 lie within 4 m, the farthest (26) is reached, aim at 27
    assert planner.step(np.array([29.5, 0.0])) == 27


def test_downsampled_plan() -> None:
    # the Leaderboard's downsample_route: the start, each command change, the first point
    # after more than 50 m travelled since the last kept one, and the end
    assert downsample_indices(_route(), 50.0).tolist() == [0, 52, 92, 110, 162, 200]


def test_downsampled_plan_keeps_lane_changes_and_drops_their_end() -> None:
    route = _route()
    commands = np.full(101, int(RoadOption.LANEFOLLOW), np.int64)
    commands[20:25] = int(RoadOption.CHANGELANELEFT)
    route = dataclasses.replace(route, points=route.points[:101], yaw_rad=route.yaw_rad[:101],
                                lane_ids=route.lane_ids[:101], commands=commands,
                                s_m=route.s_m[:101])
    # every lane-change point is kept and resets the count; 25, where it ends, is not kept
    # and the 50 m count runs from 24: more than 50 m travelled first at 76
    assert downsample_indices(route).tolist() == [0, 20, 21, 22, 23, 24, 76, 100]


def test_same_rng_same_controls_and_noise_is_seeded() -> None:
    xs = [float(x) for x in range(0, 20)]
    a = [_drive(_expert(3), _geometry(), xs[: i + 1], 5.0).steer for i in range(5)]
    b = [_drive(_expert(3), _geometry(), xs[: i + 1], 5.0).steer for i in range(5)]
    c = [_drive(_expert(4), _geometry(), xs[: i + 1], 5.0).steer for i in range(5)]
    assert a == b and a != c
    assert max(abs(v) for v in a) < 0.06  # straight road: only N(0, 0.01) noise


def test_needs_privileged_input() -> None:
    with pytest.raises(ValueError, match="privileged"):
        _expert().act(AgentInput(0, 0.0, None, None, None, None))


def test_nudges_past_a_parked_obstacle_unless_traffic_comes() -> None:
    geometry = _geometry(light=False)
    xs = [float(x) for x in range(0, 31)]
    parked = (ActorKind.STATIC, 60.0, -0.8, 0.0, 0.0)  # 0.8 m right of the lane centre
    expert = _expert()
    route = _route()
    expert.reset(route, np.random.default_rng(0))
    control = _drive(expert, geometry, xs, 5.0, actors=_actors([parked]))
    # shift = -0.8 + (2.0 / 2 + 2.0 / 2 + 0.5) = 1.7 m to the left, alongside the obstacle
    assert expert._index.points[60, 1] == pytest.approx(1.7)
    assert expert._index.points[20, 1] == 0.0 and expert._index.points[100, 1] == 0.0
    assert route.points[60, 1] == 0.0  # the shared route itself is untouched
    assert control.brake == 0.0 and expert.last_reason == ""
    # an oncoming car in the shifted path (opposite lane, y = 3.5) stops the pass
    oncoming = (ActorKind.VEHICLE, 52.0, 3.5, math.pi, 8.0)
    blocked = _expert()
    control = _drive(blocked, geometry, xs, 5.0, actors=_actors([parked, oncoming]))
    assert control.brake == 1.0 and blocked.last_reason == "vehicle"


def test_nudge_clears_the_corners_of_an_obstacle_standing_askew() -> None:
    """The shift is worked out from the obstacle's corners where the path passes them, not
    from its centre: a car parked 30 degrees askew reaches 1.96 m farther into the lane
    than a straight one, and the expert must still pass it without stopping."""
    geometry = _geometry(light=False)
    yaw = 0.5
    parked = (ActorKind.STATIC, 60.0, -1.6, yaw, 0.0)
    expert = _expert()
    control = _drive(expert, geometry, [float(x) for x in range(0, 31)], 5.0,
                     actors=_actors([parked]))
    reach = -1.6 + 2.25 * math.sin(yaw) + 1.0 * math.cos(yaw)  # its corner nearest the path
    shifted = expert._index.points[57:64, 1]
    assert shifted.min() == pytest.approx(reach + 1.0 + 0.5, abs=1e-6)  # half width + margin
    assert control.brake == 0.0 and expert.last_reason == ""


def test_nudge_waits_for_traffic_coming_from_behind() -> None:
    geometry = _geometry(light=False)
    parked = (ActorKind.STATIC, 60.0, -0.8, 0.0, 0.0)
    overtaking = (ActorKind.VEHICLE, 25.0, 3.0, 0.0, 10.0)  # behind-left, faster than us
    expert = _expert()
    _drive(expert, geometry, [float(x) for x in range(0, 31)], 5.0,
           actors=_actors([parked, overtaking]))
    assert expert._index.points[60, 1] == 0.0  # not shifted yet
    _drive(expert, geometry, [31.0], 5.0, actors=_actors([parked]))  # it has gone by
    assert expert._index.points[60, 1] == pytest.approx(1.7)


def test_route_progress_is_remembered_only_while_position_and_path_stay() -> None:
    from pipeline.expert.hazards import RouteIndex

    index, fresh = RouteIndex(_route()), RouteIndex(_route())
    for probe in (index, fresh):
        probe.progress(np.array([30.2, 0.5]))
    assert index.progress(np.array([30.2, 0.5])) == pytest.approx(30.2)  # remembered now
    index.points[:, 0] -= 5.0  # the nudger's kind of write: the path moves under the ego
    index.path_changed()
    fresh.points[:, 0] -= 5.0
    assert index.progress(np.array([30.2, 0.5])) == fresh.progress(np.array([30.2, 0.5]))
    assert index.progress(np.array([30.2, 0.5])) == pytest.approx(35.2)


def test_projection_onto_the_route_finds_the_nearest_point_of_the_window() -> None:
    # What every hazard check stands on: for each query point, the distance to the
    # nearest route point between s0 and s1, and that point's arc length, as a plain
    # search over the points finds them (first of equals).
    from pipeline.expert.hazards import RouteIndex

    route = _route()
    bent = route.points.copy()
    bent[:, 1] = 8.0 * np.sin(bent[:, 0] / 25.0)
    index = RouteIndex(route)
    index.points = bent
    queries = np.random.default_rng(0).uniform([0.0, -15.0], [200.0, 15.0], (60, 2))
    lat, s = index.project(queries, 40.0, 120.0)
    window = [k for k in range(len(bent)) if 40.0 <= route.s_m[k] <= 120.0]
    for q, d, s_q in zip(queries, lat, s, strict=True):
        dists = [math.hypot(*(q - bent[k])) for k in window]
        best = window[int(np.argmin(dists))]
        assert s_q == route.s_m[best]
        assert d == pytest.approx(min(dists), abs=1e-12)


def test_squared_distances_equal_numpys_own_sums_bit_for_bit() -> None:
    from networks.polylines import squared_distances

    rng = np.random.default_rng(7)
    points, xy = rng.normal(0.0, 300.0, (5000, 2)), rng.normal(0.0, 300.0, 2)
    d2 = squared_distances(points, xy)
    assert np.array_equal(d2, np.sum((points - xy) ** 2, axis=1))
    assert np.array_equal(np.sqrt(d2), np.linalg.norm(points - xy, axis=1))
