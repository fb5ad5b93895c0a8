"""Every Leaderboard criterion fires in a constructed situation and stays silent without it.

The scene: a straight two-way road along x (eastbound lane E0_0 centred on y = -1.6, westbound
-E0_0 on y = +1.6, 3.2 m wide) from x = 0 to x = 100, a signalised junction (internal lane
x = 100..110) and the road on to x = 200. The route drives the eastbound lane, 1 m spacing.
The ego is 4.5 m x 2.0 m, so its front bumper is 2.25 m ahead of its centre.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from networks.geometry import (
    Building,
    Junction,
    JunctionKind,
    Lane,
    MapGeometry,
    Prop,
    PropKind,
    SignalLink,
    StopZone,
)
from networks.routing.plan import DenseRoute, RoadOption, RouteSpec
from pipeline.evaluation.criteria import (
    ALL_CRITERIA,
    TERMINAL_CRITERIA,
    InfractionKind,
    route_time_limit_s,
)
from pipeline.evaluation.monitor import RouteMonitor
from sumo_bridge.snapshot import SIM_STEP_S, ActorKind, Actors, Control, EgoState, Snapshot

EGO_LENGTH, EGO_WIDTH = 4.5, 2.0
LANE_Y, LANE_W = -1.6, 3.2
STOP_X = 100.0


def _lane(lane_id: str, xs: tuple[float, float], y: float, internal: bool = False) -> Lane:
    line = np.array([[xs[0], y], [xs[1], y]])
    return Lane(lane_id, lane_id.split("_")[0], 0, line, LANE_W, 13.9, abs(xs[1] - xs[0]),
                internal)


def make_geometry(*, stop_sign: bool = False, building: bool = False,
                  prop: bool = False) -> MapGeometry:
    lanes = (
        _lane("E0_0", (0.0, STOP_X), LANE_Y), _lane("-E0_0", (STOP_X, 0.0), -LANE_Y),
        _lane(":J_0_0", (STOP_X, 110.0), LANE_Y, internal=True),
        _lane(":J_1_0", (110.0, STOP_X), -LANE_Y, internal=True),
        _lane("E1_0", (110.0, 200.0), LANE_Y), _lane("-E1_0", (200.0, 110.0), -LANE_Y),
    )
    stop_line = np.array([[STOP_X, 0.0], [STOP_X, -LANE_W]])
    links = () if stop_sign else (
        SignalLink("J", 0, "E0_0", ":J_0_0", "E1_0", stop_line, np.array([STOP_X, -4.0, 5.0])),)
    zones = (StopZone("E0_0", "J", stop_line,
                      np.array([[90.0, 0.0], [90.0, -LANE_W], [STOP_X, -LANE_W],
                                [STOP_X, 0.0]])),) if stop_sign else ()
    square = np.array([[45.0, 15.0], [55.0, 15.0], [55.0, 25.0], [45.0, 25.0]])
    return MapGeometry(
        name="straight", net_path=f"straight-{stop_sign}", bounds=np.array([0, -20, 200, 30.0]),
        net_offset=np.zeros(2), lanes=lanes,
        junctions=(Junction("J", JunctionKind.ALLWAY_STOP if stop_sign
                            else JunctionKind.TRAFFIC_LIGHT,
                            np.array([[100, -3.2], [110, -3.2], [110, 3.2], [100, 3.2]]),
                            np.array([105.0, 0.0])),),
        sidewalks=(), crossings=(), markings=(),
        buildings=(Building(square, 10.0),) if building else (),
        props=(Prop(PropKind.PARKED_CAR, np.array([60.0, -6.0]), 0.0,
                    np.array([4.5, 1.8, 1.5])),) if prop else (),
        signal_links=links, stop_zones=zones,
    )


def make_route(x_end: float = 200.0, x_start: float = 0.0) -> DenseRoute:
    xs = np.arange(x_start, x_end + 0.5, 1.0)
    lanes = tuple("E0_0" if x < STOP_X else ":J_0_0" if x < 110 else "E1_0" for x in xs)
    return DenseRoute(
        spec=RouteSpec("r0", "straight", np.array([[x_start, LANE_Y], [x_end, LANE_Y]]),
                       np.zeros(2)),
        points=np.stack([xs, np.full_like(xs, LANE_Y)], axis=1), yaw_rad=np.zeros(len(xs)),
        lane_ids=lanes, commands=np.full(len(xs), RoadOption.LANEFOLLOW, np.int64),
        s_m=xs - x_start,
        edges=("E0", "E1"),
    )


def ego(x: float, y: float = LANE_Y, yaw: float = 0.0, speed: float = 5.0,
        lane: str = "E0_0") -> EgoState:
    return EgoState(np.array([x, y]), yaw, speed, 0.0, 0.0, EGO_LENGTH, EGO_WIDTH, 1.5, lane,
                    Control())


def actors(*rows: tuple[str, ActorKind, float, float, float, float, float]) -> Actors:
    """rows: id, kind, x, y, yaw, length, width."""
    if not rows:
        return Actors.empty()
    return Actors(
        ids=tuple(r[0] for r in rows), kind=np.array([int(r[1]) for r in rows], np.int64),
        position=np.array([[r[2], r[3]] for r in rows]), yaw_rad=np.array([r[4] for r in rows]),
        speed_mps=np.zeros(len(rows)), size=np.array([[r[5], r[6], 1.5] for r in rows]),
        lane_ids=tuple("" for _ in rows), signals=np.zeros(len(rows), np.int64))


def run(geometry: MapGeometry, route: DenseRoute, egos, actor_fn=None, signal_fn=None,
        criteria=ALL_CRITERIA):
    """Feed the monitor one snapshot per ego state (tick i at t = i * SIM_STEP_S)."""
    monitor = RouteMonitor(criteria)
    reasons: list[str] = []
    n_links = len(geometry.signal_links)
    for i, state in enumerate(egos):
        t = i * SIM_STEP_S
        snap = Snapshot(i, t, state, actor_fn(t) if actor_fn else Actors.empty(),
                        np.asarray(signal_fn(t) if signal_fn else [2] * n_links, np.int64))
        if i == 0:
            monitor.on_start(route, geometry, snap)
            continue
        reason = monitor.on_tick(snap, Control())
        if reason:  # the rollout ends the route here
            reasons.append(reason)
            break
    return monitor.outcome(), reasons


def drive(x0: float, x1: float, speed: float = 5.0, y: float = LANE_Y, yaw: float = 0.0):
    """Ego states driving from x0 to x1 at a constant speed (one tick = speed * 0.05 m)."""
    n = int(round(abs(x1 - x0) / (speed * SIM_STEP_S))) + 1
    return [ego(x, y, yaw, speed) for x in np.linspace(x0, x1, n)]


def kinds(outcome) -> list[InfractionKind]:
    return [e.kind for e in outcome.events]


def static_hits(outcome) -> list[str]:
    return [e.other_id for e in outcome.events if e.kind is InfractionKind.COLLISION_STATIC]


# --- collisions -------------------------------------------------------------------------

def test_driving_into_a_parked_car_counts_once_even_when_pushing_against_it():
    geo, route = make_geometry(), make_route()
    car = ("scenario.parked", ActorKind.STATIC, 50.0, LANE_Y, 0.0, 4.5, 1.8)
    # front bumper touches the parked car's rear (x = 47.75) when the centre reaches 45.5
    states = drive(30.0, 45.6) + [ego(45.6, speed=0.0)] * 200  # then 10 s in contact
    outcome, _ = run(geo, route, states, actor_fn=lambda t: actors(car))
    assert kinds(outcome) == [InfractionKind.COLLISION_STATIC]
    event = outcome.events[0]
    assert event.other_id == "scenario.parked"
    assert event.position[0] == pytest.approx(45.5, abs=0.26)  # first tick in contact
    clear, _ = run(geo, route, drive(30.0, 45.0), actor_fn=lambda t: actors(car))
    assert kinds(clear) == []


def test_a_car_on_a_bridge_above_touches_nothing_and_one_on_the_ramp_does():
    """Overlapping footprints collide only on the same level: a car 6 m above the ego (a
    bridge over its road) is no collision, one 1 m above (the ramp up) is."""
    geo, route = make_geometry(), make_route()
    car = ("bg.1", ActorKind.VEHICLE, 50.0, LANE_Y, math.pi / 2, 4.5, 1.8)

    def at_height(z: float):
        def fn(t: float) -> Actors:
            return dataclasses.replace(actors(car), z_m=np.array([z]))
        return fn

    above, _ = run(geo, route, drive(30.0, 60.0), actor_fn=at_height(6.0))
    assert kinds(above) == []
    ramp, _ = run(geo, route, drive(30.0, 60.0), actor_fn=at_height(1.0))
    assert kinds(ramp) == [InfractionKind.COLLISION_VEHICLE]


def test_pedestrian_in_the_lane_is_a_pedestrian_collision():
    geo, route = make_geometry(), make_route()
    walker = ("ped0", ActorKind.PEDESTRIAN, 40.0, LANE_Y, math.pi / 2, 0.5, 0.5)
    outcome, _ = run(geo, route, drive(30.0, 50.0), actor_fn=lambda t: actors(walker))
    assert kinds(outcome) == [InfractionKind.COLLISION_PEDESTRIAN]
    assert outcome.events[0].other_id == "ped0"
    aside = ("ped0", ActorKind.PEDESTRIAN, 40.0, -4.0, 0.0, 0.5, 0.5)  # on the kerb, 1.4 m clear
    outcome, _ = run(geo, route, drive(30.0, 50.0), actor_fn=lambda t: actors(aside))
    assert kinds(outcome) == []


def _crossing_vehicle(t: float, t_hit: float) -> Actors:
    """A car driving north across x = 40 at 10 m/s, its centre on the ego lane at t_hit."""
    return actors(("veh7", ActorKind.VEHICLE, 40.0, LANE_Y + 10.0 * (t - t_hit), math.pi / 2,
                   4.5, 1.8))


def test_collisions_count_as_scenario_runners_collision_test_counts_them():
    geo, route = make_geometry(), make_route()
    # a standing ego hit at 2 s, 4 s and 10 s by one car: once (every later contact is
    # within 3 m of the counted spot)
    parked_ego = [ego(40.0, speed=0.0)] * 241  # 12 s standing on x = 40

    def thrice(t: float) -> Actors:
        return _crossing_vehicle(t, 2.0 if t < 3.0 else 4.0 if t < 7.0 else 10.0)

    outcome, _ = run(geo, route, parked_ego, actor_fn=thrice)
    assert kinds(outcome) == [InfractionKind.COLLISION_VEHICLE]
    missing, _ = run(geo, route, parked_ego, actor_fn=lambda t: actors(
        ("veh7", ActorKind.VEHICLE, 40.0, 30.0, 0.0, 4.5, 1.8)))
    assert kinds(missing) == []
    # a moving ego (2 m/s): the car last hit is not counted again within 5 s of being
    # counted, even 4 m on; another car there is; the first car again after 5 s is
    moving = [ego(30.0 + 2.0 * i * SIM_STEP_S, speed=2.0) for i in range(241)]

    def beside(*hits: tuple[str, float]):
        def fn(t: float) -> Actors:
            return actors(*((name, ActorKind.VEHICLE, 30.0 + 2.0 * t, LANE_Y + 1.5, 0.0, 4.5,
                             1.8) for name, at in hits if at <= t < at + 0.5))
        return fn

    outcome, _ = run(geo, route, moving, actor_fn=beside(("veh7", 2.0), ("veh7", 4.0),
                                                         ("veh7", 8.0)))
    assert [round(e.time_s) for e in outcome.events] == [2, 8]
    outcome, _ = run(geo, route, moving, actor_fn=beside(("veh7", 2.0), ("veh8", 4.0)))
    assert [(e.other_id, round(e.time_s)) for e in outcome.events] == [("veh7", 2),
                                                                       ("veh8", 4)]
    # two cars touching the ego on the same tick: one collision
    outcome, _ = run(geo, route, moving, actor_fn=beside(("veh7", 2.0), ("veh8", 2.0)))
    assert len(outcome.events) == 1


def test_scraping_along_a_building_counts_again_every_3_m():
    geo, route = make_geometry(building=True), make_route()
    # the building's south wall is y = 15, x = 45..55; the ego's left side 0.1 m into it
    along = [ego(x, 15.0 - EGO_WIDTH / 2 + 0.1, 0.0, 5.0) for x in np.arange(35.0, 65.0, 0.25)]
    outcome, _ = run(geo, route, along)
    assert static_hits(outcome) == ["building:0"] * 5  # contact over x = 42.75 .. 57.25
    xs = [e.position[0] for e in outcome.events if e.kind is InfractionKind.COLLISION_STATIC]
    assert min(np.diff(xs)) > 3.0


def test_building_and_prop_are_static_collisions():
    geo, route = make_geometry(building=True, prop=True), make_route()
    # drive north at x = 50 from the lane into the building (its wall is at y = 15)
    north = [ego(50.0, y, math.pi / 2, 5.0) for y in np.arange(LANE_Y, 14.0, 0.25)]
    outcome, _ = run(geo, route, north)
    assert static_hits(outcome) == ["building:0"]
    assert outcome.events[0].position[1] == pytest.approx(15.0 - EGO_LENGTH / 2, abs=0.26)
    south = [ego(60.0, y, -math.pi / 2, 5.0) for y in np.arange(LANE_Y, -6.0, -0.25)]
    outcome, _ = run(geo, route, south)
    assert static_hits(outcome) == ["prop:0:parked_car"]
    # driving past both on the lane touches neither
    outcome, _ = run(geo, route, drive(30.0, 80.0))
    assert static_hits(outcome) == []


# --- traffic lights and stop signs -------------------------------------------------------

RED, GREEN = 0, 2


def test_crossing_the_stop_line_on_red_is_a_red_light_infraction():
    geo, route = make_geometry(), make_route(x_start=80.0)
    outcome, _ = run(geo, route, drive(80.0, 120.0), signal_fn=lambda t: [RED])
    assert kinds(outcome) == [InfractionKind.RED_LIGHT]
    # Leaderboard 1.0 tests the tail: the point 0.8 half-lengths behind the centre
    # (1.8 m) crosses x = 100 when the centre passes 101.8
    assert outcome.events[0].position[0] == pytest.approx(STOP_X + 0.4 * EGO_LENGTH, abs=0.26)
    green, _ = run(geo, route, drive(80.0, 120.0), signal_fn=lambda t: [GREEN])
    assert kinds(green) == []
    # stopping with the bumper 0.5 m before the line on red, then going on green: fine
    stop_x = STOP_X - EGO_LENGTH / 2 - 0.5
    states = drive(80.0, stop_x) + [ego(stop_x, speed=0.0)] * 100 + drive(stop_x, 120.0)
    waited, _ = run(geo, route, states, signal_fn=lambda t: [RED if t < 8.0 else GREEN])
    assert kinds(waited) == []


def test_a_red_light_counts_by_the_tail_once_per_light():
    geo, route = make_geometry(), make_route(x_start=80.0)
    # the nose 1 m past the line on red, standing there until green: no infraction, as
    # the Leaderboard's tail test (a front-bumper rule would count it)
    nose_x = STOP_X + 1.0 - EGO_LENGTH / 2
    states = drive(80.0, nose_x) + [ego(nose_x, speed=0.0)] * 100 + drive(nose_x, 120.0)
    assert kinds(run(geo, route, states, signal_fn=lambda t: [RED if t < 8.0 else GREEN])[0]) \
        == []
    # the front crosses on green, the light turns red before the tail does: counted
    front_at_line = (STOP_X - EGO_LENGTH / 2 - 80.0) / 5.0  # s, driving at 5 m/s from 80
    late, _ = run(geo, route, drive(80.0, 120.0),
                  signal_fn=lambda t: [GREEN if t < front_at_line + 0.2 else RED])
    assert kinds(late) == [InfractionKind.RED_LIGHT]
    # standing across the line (the tail segment over it) when the light turns red:
    # counted, as the Leaderboard tests the segment on every red tick; with the whole
    # segment past the line: not
    for centre_x, expected in ((STOP_X + 2.5, [InfractionKind.RED_LIGHT]), (STOP_X + 3.5, [])):
        states = drive(80.0, centre_x) + [ego(centre_x, speed=0.0)] * 100
        turned = run(geo, route, states, signal_fn=lambda t: [GREEN if t < 9.0 else RED])[0]
        assert kinds(turned) == expected, centre_x
    # two lanes of one approach, driven 0.4 m off the boundary between them: one light
    # (the lines span 0.4 lane widths either side of each centre; full-width lines with
    # slack counted both lanes)
    lane_1 = dataclasses.replace(geo.lanes[0], id="E0_1", index=1,
                                 centreline=geo.lanes[0].centreline + [0.0, -LANE_W])
    line_1 = np.array([[STOP_X, -LANE_W], [STOP_X, -2 * LANE_W]])
    link_1 = SignalLink("J", 1, "E0_1", ":J_0_0", "E1_0", line_1, np.array([STOP_X, -7.0, 5.0]))
    two = dataclasses.replace(geo, lanes=geo.lanes + (lane_1,),
                              signal_links=geo.signal_links + (link_1,))
    both, _ = run(two, route, drive(80.0, 120.0, y=-LANE_W + 0.4),
                  signal_fn=lambda t: [RED, RED])
    assert kinds(both) == [InfractionKind.RED_LIGHT]


def test_rolling_through_a_stop_sign_is_an_infraction_and_stopping_is_not():
    geo, route = make_geometry(stop_sign=True), make_route(x_start=50.0)
    outcome, _ = run(geo, route, drive(60.0, 120.0, speed=3.0))
    assert kinds(outcome) == [InfractionKind.STOP_SIGN]
    assert outcome.events[0].other_id == "J"
    # counted when the centre leaves the zone across the stop line (x = 100)
    assert outcome.events[0].position[0] == pytest.approx(STOP_X, abs=0.16)

    def stop_at(x: float, speed: float = 0.0):
        return drive(60.0, x, 3.0) + [ego(x, speed=speed)] * 5 + drive(x, 120.0, 3.0)

    assert kinds(run(geo, route, stop_at(STOP_X - EGO_LENGTH / 2 - 0.3))[0]) == []
    # RunningStopTest: once the zone (x 90..100) is within 20 m ahead along the lane, a
    # stop anywhere counts: 15 m short of the zone, as in a queue
    assert kinds(run(geo, route, stop_at(75.0))[0]) == []
    # ... but not with the zone farther ahead than that (the centre at 65: 25 m)
    assert kinds(run(geo, route, stop_at(65.0))[0]) == [InfractionKind.STOP_SIGN]
    # slowing to 0.2 m/s is not a stop (threshold 0.1 m/s)
    crawled = stop_at(STOP_X - EGO_LENGTH / 2 - 0.3, speed=0.2)
    assert kinds(run(geo, route, crawled)[0]) == [InfractionKind.STOP_SIGN]
    # driving the other way (the westbound lane) past the eastbound stop: nothing
    west = [ego(x, -LANE_Y, math.pi, 3.0, "-E0_0") for x in np.arange(120.0, 60.0, -0.15)]
    assert InfractionKind.STOP_SIGN not in kinds(run(geo, route, west)[0])


def test_the_stop_zone_is_seen_ahead_across_the_lane_before_it():
    """A stop lane shorter than the zone and the 20 m look-ahead: the lane leading into
    it carries the rest, so stopping there counts."""
    from pipeline.evaluation.criteria_geometry import LaneChain

    lead = _lane("A0_0", (0.0, 92.0), LANE_Y)
    short = _lane("E0_0", (92.0, STOP_X), LANE_Y)
    other = _lane("B0_0", (0.0, 50.0), LANE_Y + 20.0)
    pieces = LaneChain((lead, short, other), 0.5).pieces_back(short, 24.0)
    assert [lane.id for lane, _ in pieces] == ["E0_0", "A0_0"]
    assert pieces[1][1][0, 0] == pytest.approx(76.0)  # 8 m on the short lane, 16 before it
    geo = dataclasses.replace(make_geometry(stop_sign=True),
                              lanes=(lead, short) + make_geometry().lanes[1:])
    route = make_route(x_start=50.0)
    states = drive(60.0, 80.0, 3.0) + [ego(80.0, speed=0.0)] * 5 + drive(80.0, 120.0, 3.0)
    assert kinds(run(geo, route, states)[0]) == []
    # the zone is x 90..100 here: ahead within 20 m from x = 70 on, across both lanes
    states = drive(60.0, 66.0, 3.0) + [ego(66.0, speed=0.0)] * 5 + drive(66.0, 120.0, 3.0)
    assert kinds(run(geo, route, states)[0]) == [InfractionKind.STOP_SIGN]


# --- lanes, route, time -------------------------------------------------------------------

def test_leaving_the_road_counts_the_progress_made_outside():
    geo, route = make_geometry(), make_route()
    # 1 m per tick along x; x = 40..59 at y = -6 (4.4 m from the lane centre > 1.6 + 1.3)
    states = [ego(float(x), -6.0 if 40 <= x < 60 else LANE_Y) for x in range(0, 90)]
    outcome, _ = run(geo, route, states)
    # route progress made while outside (OutsideRouteLanesTest), not the distance travelled
    # (the step out is 4.5 m long but gains 1 m of route): the route points 40..59 passed
    outside_m = 20.0
    assert kinds(outcome) == [InfractionKind.OUTSIDE_LANES]
    assert outcome.events[0].distance_m == pytest.approx(outside_m)
    assert outcome.outside_m == pytest.approx(outside_m)
    # the event's share is of the completed distance (the monitor's progress), not the route
    completed_m = outcome.progress_pct / 100.0 * route.length_m
    assert outcome.events[0].share == pytest.approx(outside_m / completed_m)
    assert int(outcome.path_outside.sum()) == 20
    # 2.8 m from the lane centre is still within 1.6 + 1.3: not outside
    near = [ego(float(x), -4.4 if 40 <= x < 60 else LANE_Y) for x in range(0, 90)]
    assert kinds(run(geo, route, near)[0]) == []


def test_driving_against_the_lane_direction_is_outside_lanes_but_not_in_a_junction():
    geo, route = make_geometry(), make_route()
    wrong = [ego(float(x), -LANE_Y) for x in range(10, 60)]  # eastbound on the westbound lane
    outcome, _ = run(geo, route, wrong)
    assert kinds(outcome) == [InfractionKind.OUTSIDE_LANES]
    # route progress made while wrong-way, from the first tick (x = 11) to x = 59
    assert outcome.events[0].distance_m == pytest.approx(48.0)
    junction = [ego(x, -LANE_Y) for x in np.arange(101.0, 109.0, 0.5)]  # internal lanes
    assert kinds(run(geo, make_route(x_start=100.0), junction)[0]) == []
    centre_line = [ego(float(x), 0.0) for x in range(10, 60)]  # straddling both lanes
    assert kinds(run(geo, route, centre_line)[0]) == []


def test_standing_still_for_181_s_blocks_the_agent_and_ends_the_route():
    geo, route = make_geometry(), make_route(x_end=300.0)  # time limit 245 s
    n = int(181.0 / SIM_STEP_S) + 1
    outcome, reasons = run(geo, route, [ego(10.0, speed=0.0)] * n)
    assert kinds(outcome) == [InfractionKind.AGENT_BLOCKED]
    # criteria see ticks from t = 0.05 s (t = 0 is the start snapshot): > 180 s at 180.10 s
    assert outcome.events[0].time_s == pytest.approx(180.10)
    assert reasons[0] == "agent_blocked"
    outcome, reasons = run(geo, route, [ego(10.0, speed=0.0)] * int(179.0 / SIM_STEP_S))
    assert kinds(outcome) == [] and reasons == []


def test_the_terminal_criteria_alone_end_a_route_on_the_same_tick():
    # Pushing against a parked car until blocked: the full monitor records the collision
    # and the block; the collector's monitor (terminal criteria only) the block alone, on
    # the same tick. Driving the route to its end completes both on one tick too.
    geo, route = make_geometry(), make_route(x_end=300.0)
    car = ("scenario.parked", ActorKind.STATIC, 50.0, LANE_Y, 0.0, 4.5, 1.8)
    states = drive(30.0, 45.6) + [ego(45.6, speed=0.0)] * int(181.0 / SIM_STEP_S)
    full, full_reasons = run(geo, route, states, actor_fn=lambda t: actors(car))
    ends, end_reasons = run(geo, route, states, actor_fn=lambda t: actors(car),
                            criteria=TERMINAL_CRITERIA)
    assert kinds(full) == [InfractionKind.COLLISION_STATIC, InfractionKind.AGENT_BLOCKED]
    assert kinds(ends) == [InfractionKind.AGENT_BLOCKED]
    assert full_reasons == end_reasons == ["agent_blocked"]
    assert (full.ticks, full.events[-1].time_s) == (ends.ticks, ends.events[-1].time_s)
    done = [run(geo, route, drive(0.0, 310.0), criteria=c)[0] for c in (ALL_CRITERIA,
                                                                         TERMINAL_CRITERIA)]
    assert done[0].end_reason == done[1].end_reason == "completed"
    assert done[0].ticks == done[1].ticks


def test_driving_30_m_away_from_the_route_is_a_route_deviation():
    geo, route = make_geometry(), make_route()
    north = [ego(50.0, LANE_Y + dy, math.pi / 2) for dy in np.arange(0.0, 40.0, 0.5)]
    outcome, reasons = run(geo, route, north)
    deviation = [e for e in outcome.events if e.kind is InfractionKind.ROUTE_DEVIATION]
    assert deviation[0].distance_m == pytest.approx(30.0)
    assert reasons[0] == "route_deviation"


def test_driving_parallel_16_m_off_the_route_for_over_30_percent_is_a_deviation():
    geo, route = make_geometry(), make_route(x_end=100.0)  # 100 m route: 30 m allowed
    states = [ego(float(x), LANE_Y + 16.0) for x in range(0, 60)]
    outcome, reasons = run(geo, route, states)
    deviation = [e for e in outcome.events if e.kind is InfractionKind.ROUTE_DEVIATION]
    assert reasons[0] == "route_deviation"
    # the ego at x has passed the route point at x - 1: the 31st metre of progress made away
    assert deviation[0].position[0] == pytest.approx(32.0)
    assert deviation[0].distance_m == pytest.approx(16.0)


def test_progress_goes_on_beside_the_route_and_the_ego_can_come_back():
    """Leaderboard 1.0 counts a route point as passed by the along-route test alone: an ego
    12 m to the side for 30 m (three lanes over) keeps making progress, and once back on
    the route it is not a deviation (12 m is under 15 m)."""
    geo, route = make_geometry(), make_route()
    states = (drive(0.0, 80.0, speed=10.0) + drive(80.0, 110.0, speed=10.0, y=LANE_Y + 12.0)
              + drive(110.0, 200.0, speed=10.0))
    outcome, reasons = run(geo, route, states)
    assert InfractionKind.ROUTE_DEVIATION not in kinds(outcome)
    assert reasons == ["completed"]
    assert outcome.progress_pct == 100.0
    aside, _ = run(geo, route, drive(0.0, 60.0, speed=10.0, y=LANE_Y + 10.5))
    assert aside.progress_pct == pytest.approx(29.5, abs=0.6)  # progress made 10.5 m aside


def test_route_timeout_after_0_8_s_per_metre_plus_5_s():
    geo, route = make_geometry(), make_route(x_end=100.0)
    assert route_time_limit_s(100.0) == pytest.approx(85.0)
    n = int(85.0 / SIM_STEP_S) + 2  # last tick at 85.05 s
    crawl = [ego(1.0 + 0.001 * i, speed=0.5) for i in range(n)]
    outcome, reasons = run(geo, route, crawl)
    assert kinds(outcome) == [InfractionKind.ROUTE_TIMEOUT]
    assert reasons == ["route_timeout"]
    assert outcome.events[0].time_s == pytest.approx(85.05)


def test_route_completion_is_the_share_of_the_route_driven_and_100_near_the_end():
    geo, route = make_geometry(), make_route()
    half, reasons = run(geo, route, drive(0.0, 100.0, speed=10.0))
    assert half.progress_pct == pytest.approx(50.0, abs=0.6)
    assert reasons == []
    short, reasons = run(geo, route, drive(0.0, 192.0, speed=10.0))
    assert short.progress_pct == pytest.approx(95.5, abs=0.6)  # 8 m short: not over 99 %
    assert reasons == []
    full, reasons = run(geo, route, drive(0.0, 199.5, speed=10.0))
    assert full.progress_pct == 100.0  # over 99 % and within 10 m of the end
    assert reasons == ["completed"]
    assert kinds(full) == []
