"""The ego's kinematic bicycle model against hand-derived closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_bridge.dynamics import VehicleParams, VehicleState, step
from sumo_bridge.snapshot import Control

DT = 0.05
FRICTIONLESS = VehicleParams(rolling_mps2=0.0, drag_per_m=0.0)


def drive(state: VehicleState, control: Control, params: VehicleParams, ticks: int,
          dt: float = DT) -> list[VehicleState]:
    states = [state]
    for _ in range(ticks):
        states.append(step(states[-1], control, params, dt))
    return states


def at_rest(yaw: float = 0.0) -> VehicleState:
    return VehicleState(position=np.array([10.0, -5.0]), yaw_rad=yaw)


def test_full_throttle_without_losses_is_uniform_acceleration() -> None:
    # a = 3.5 m/s^2 for 10 s from rest: v = 35 m/s, x = a t^2 / 2 = 175 m.
    end = drive(at_rest(), Control(throttle=1.0), FRICTIONLESS, 200)[-1]
    assert end.speed_mps == pytest.approx(35.0, abs=1e-9)
    np.testing.assert_allclose(end.position, [10.0 + 175.0, -5.0], atol=1e-9)
    assert end.yaw_rad == 0.0


def test_constant_throttle_with_drag_matches_closed_form() -> None:
    # dv/dt = A - c v^2, A = 0.5 * 3.5 - 0.12 = 1.63, c = 2.6e-4, from rest:
    # v(t) = sqrt(A/c) tanh(sqrt(A c) t),  x(t) = ln(cosh(sqrt(A c) t)) / c.
    # At t = 20 s: sqrt(A c) t = 0.41173, v = 79.178 * tanh(0.41173) = 30.875 m/s,
    # x = ln(cosh(0.41173)) / c = 317.19 m.
    params = VehicleParams()
    yaw = math.radians(30.0)
    end = drive(at_rest(yaw), Control(throttle=0.5), params, 400)[-1]
    a, c, t = 0.5 * 3.5 - 0.12, 2.6e-4, 20.0
    k = math.sqrt(a * c)
    assert end.speed_mps == pytest.approx(math.sqrt(a / c) * math.tanh(k * t), rel=1e-9)
    assert end.speed_mps == pytest.approx(30.875, abs=1e-3)
    dist = math.log(math.cosh(k * t)) / c
    assert dist == pytest.approx(317.19, abs=1e-2)
    np.testing.assert_allclose(
        end.position, [10.0 + dist * math.cos(yaw), -5.0 + dist * math.sin(yaw)], atol=1e-6)


def test_result_does_not_depend_on_the_step_for_constant_inputs() -> None:
    fine = drive(at_rest(), Control(throttle=0.8), VehicleParams(), 400, dt=0.025)[-1]
    coarse = drive(at_rest(), Control(throttle=0.8), VehicleParams(), 100, dt=0.1)[-1]
    assert fine.speed_mps == pytest.approx(coarse.speed_mps, rel=1e-9)
    np.testing.assert_allclose(fine.position, coarse.position, atol=1e-6)


def test_full_brake_without_losses_stops_at_v_squared_over_two_a() -> None:
    # 20 m/s at 8 m/s^2: stops after 2.5 s (50 ticks) and 20^2 / 16 = 25 m.
    start = VehicleState(position=np.zeros(2), yaw_rad=0.0, speed_mps=20.0)
    states = drive(start, Control(brake=1.0), FRICTIONLESS, 60)
    stopped_at = next(i for i, s in enumerate(states) if s.speed_mps == 0.0)
    assert stopped_at == 50
    assert states[-1].position[0] == pytest.approx(25.0, abs=1e-9)
    assert all(s.speed_mps >= 0.0 for s in states)


@pytest.mark.parametrize("v0", [5.0, 13.9, 30.0])
def test_full_brake_with_losses_stops_within_the_bound(v0: float) -> None:
    start = VehicleState(position=np.zeros(2), yaw_rad=0.0, speed_mps=v0)
    states = drive(start, Control(brake=1.0), VehicleParams(), 200)
    assert states[-1].speed_mps == 0.0
    bound = v0 * v0 / (2 * 8.0)
    assert bound * 0.9 < states[-1].position[0] <= bound + v0 * DT
    assert states[-1].position[0] == pytest.approx(states[-2].position[0])


def test_full_lock_drives_the_rear_axle_on_radius_l_over_tan_delta() -> None:
    # L = 2.87 m, delta = 70 deg (CARLA's MKZ): rear-axle radius 2.87 / tan(70 deg) =
    # 1.0446 m; the centre, L/2 ahead of it, runs on sqrt(1.0446^2 + 1.435^2) = 1.7749 m.
    start = VehicleState(position=np.zeros(2), yaw_rad=0.0, speed_mps=5.0)
    states = drive(start, Control(steer=1.0), FRICTIONLESS, 120)[1:]
    centre = np.array([s.position for s in states])
    yaw = np.array([s.yaw_rad for s in states])
    rear = centre - 1.435 * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    pivot = np.array([0.0, 0.0]) + np.array([-1.435, 1.0446])  # left of the start's rear axle
    np.testing.assert_allclose(np.linalg.norm(rear - pivot, axis=1), 1.0446, atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(centre - pivot, axis=1), 1.7749, atol=1e-3)
    assert all(s.speed_mps == pytest.approx(5.0) for s in states)


def test_right_steer_turns_clockwise_and_half_steer_halves_the_angle() -> None:
    start = VehicleState(position=np.zeros(2), yaw_rad=0.0, speed_mps=5.0)
    s = step(start, Control(steer=-0.5), FRICTIONLESS, DT)
    assert s.steer_angle_rad == pytest.approx(-math.radians(35.0))
    assert s.yaw_rad < 0.0 and s.position[1] < 0.0


def test_steer_rate_limit() -> None:
    params = VehicleParams(steer_rate_rps=math.radians(100.0))
    s = step(at_rest(), Control(steer=1.0), params, DT)
    assert s.steer_angle_rad == pytest.approx(math.radians(5.0))


def test_standstill_brake_and_weak_throttle_do_not_move_or_reverse() -> None:
    for control in (Control(brake=1.0), Control(throttle=0.03)):  # 0.105 < rolling 0.12
        s = drive(at_rest(), control, VehicleParams(), 20)[-1]
        assert s.speed_mps == 0.0
        np.testing.assert_array_equal(s.position, [10.0, -5.0])


def test_governor_caps_speed() -> None:
    params = VehicleParams(max_speed_mps=10.0, drag_per_m=0.0, rolling_mps2=0.0)
    states = drive(at_rest(), Control(throttle=1.0), params, 100)
    assert max(s.speed_mps for s in states) == pytest.approx(10.0)
    # 10 / 3.5 s accelerating (14.286 m), then 5 - 2.857 s at 10 m/s (21.429 m): 35.714 m.
    assert states[-1].position[0] - 10.0 == pytest.approx(35.714, abs=1e-3)


def test_invalid_params_raise() -> None:
    with pytest.raises(ValueError):
        VehicleParams(wheelbase_m=0.0)
    with pytest.raises(ValueError):
        VehicleParams(max_steer_rad=2.0)
    with pytest.raises(ValueError):
        step(at_rest(), Control(), VehicleParams(), 0.0)
