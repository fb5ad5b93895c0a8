"""PID control against hand-computed values (TransFuser cvpr2021 constants).

Turn PID: KP 1.25, KI 0.75, KD 0.3; speed PID: KP 5.0, KI 0.5, KD 1.0; windows of 40,
integral = window mean, derivative = last - previous. desired = 2 |wp0 - wp1|.
"""

from __future__ import annotations

import numpy as np
import pytest

from model.controller import PID, ControllerConfig, WaypointController


def test_straight_waypoints_1m_apart_from_standstill() -> None:
    """desired 2 m/s, steer 0; speed error clip(2 - 0, 0, 0.25) = 0.25 gives
    5 * 0.25 + 0.5 * 0.25 / 40 + 1.0 * 0.25 = 1.503 -> clipped to max throttle 0.75."""
    ctl = WaypointController()
    control = ctl.from_waypoints(np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0], [4.0, 0]]), 0.0)
    assert control.steer == 0.0
    assert control.brake == 0.0
    assert control.throttle == pytest.approx(0.75)


def test_small_speed_error_unclipped() -> None:
    """At 1.9 m/s for 2 m/s: error 0.1 -> 5 * 0.1 + 0.5 * 0.1 / 40 + 1.0 * 0.1 = 0.60125."""
    control = WaypointController().from_waypoints(np.array([[1.0, 0.0], [2.0, 0.0]]), 1.9)
    assert control.throttle == pytest.approx(0.60125)


def test_aim_left_steers_left_with_pid_memory() -> None:
    """Aim (1.5, 1.5): 45 deg -> 0.5. First tick 1.25 * 0.5 + 0.75 * 0.5 / 40 + 0.3 * 0.5
    = 0.784375; second tick 0.625 + 0.75 * 1.0 / 40 + 0 = 0.64375."""
    ctl = WaypointController()
    wps = np.array([[1.0, 1.0], [2.0, 2.0]])
    assert ctl.from_waypoints(wps, 1.0).steer == pytest.approx(0.784375)
    assert ctl.from_waypoints(wps, 1.0).steer == pytest.approx(0.64375)
    right = WaypointController().from_waypoints(np.array([[1.0, -1.0], [2.0, -2.0]]), 1.0)
    assert right.steer == pytest.approx(-0.784375)


def test_brake_when_too_fast_or_desired_tiny() -> None:
    ctl = WaypointController()
    too_fast = ctl.from_waypoints(np.array([[1.0, 0.0], [2.0, 0.0]]), 2.3)  # 2.3 / 2 > 1.1
    assert (too_fast.brake, too_fast.throttle) == (1.0, 0.0)
    ok = WaypointController().from_waypoints(np.array([[1.0, 0.0], [2.0, 0.0]]), 2.1)  # 1.05
    assert ok.brake == 0.0 and ok.throttle == 0.0  # above desired: no throttle, no brake
    stop = WaypointController().from_waypoints(np.array([[0.1, 0.0], [0.2, 0.0]]), 0.0)
    assert stop.brake == 1.0  # desired 0.2 m/s < 0.4


def test_steer_clipped_at_one() -> None:
    """Aim straight left (90 deg -> 1.0): 1.25 + 0.75 / 40 + 0.3 = 1.57 -> clipped to 1."""
    control = WaypointController().from_waypoints(np.array([[0.0, 2.0], [0.0, 4.0]]), 1.0)
    assert control.steer == 1.0


def test_pid_window_and_reset() -> None:
    pid = PID(1.0, 1.0, 1.0, n=4)
    assert pid.step(1.0) == pytest.approx(1.0 + 0.25 + 1.0)
    assert pid.step(1.0) == pytest.approx(1.0 + 0.5 + 0.0)
    for _ in range(3):
        pid.step(1.0)
    assert pid.step(1.0) == pytest.approx(1.0 + 1.0 + 0.0)  # window of 4 full of ones
    pid.reset()
    assert pid.step(0.0) == 0.0


class _Cvpr2021ControlPid:
    """TransFuser cvpr2021 ``control_pid`` and the agent's brake clean-up, restated from
    their formulas in the original's own frame: waypoints (right, forward) after its y flip,
    steer positive = right."""

    def __init__(self) -> None:
        self.turn, self.speed = [0.0] * 40, [0.0] * 40

    @staticmethod
    def _pid(window: list[float], error: float, kp: float, ki: float, kd: float) -> float:
        window.append(error)
        del window[0]
        return kp * error + ki * float(np.mean(window)) + kd * (window[-1] - window[-2])

    def step(self, wp: np.ndarray, speed: float) -> tuple[float, float, float]:
        desired = float(np.linalg.norm(wp[0] - wp[1])) * 2.0
        brake = desired < 0.1 or (speed / desired if desired else np.inf) > 1.1
        aim = (wp[1] + wp[0]) / 2.0
        angle = np.degrees(np.pi / 2 - np.arctan2(aim[1], aim[0])) / 90
        if speed < 0.01:
            angle = 0.0
        steer = float(np.clip(self._pid(self.turn, float(angle), 1.25, 0.75, 0.3), -1.0, 1.0))
        delta = float(np.clip(desired - speed, 0.0, 0.25))
        throttle = float(np.clip(self._pid(self.speed, delta, 5.0, 0.5, 1.0), 0.0, 0.75))
        throttle = 0.0 if brake else throttle
        return steer, throttle, 1.0 if brake else 0.0


def test_learned_agent_pid_equals_cvpr2021_control_pid_on_random_inputs() -> None:
    from model.agent import STUDENT_BRAKE_SPEED_MPS

    rng = np.random.default_rng(7)
    ours = WaypointController(ControllerConfig(brake_speed_mps=STUDENT_BRAKE_SPEED_MPS,
                                               cvpr2021_steering=True))
    original = _Cvpr2021ControlPid()
    standstill = behind_left = 0
    for _ in range(1000):
        wp = rng.uniform(-6.0, 6.0, (4, 2))  # ours: x forward, y left, anywhere around
        speed = float(rng.choice([0.0, 0.005, rng.uniform(0.0, 8.0)]))
        steer, throttle, brake = original.step(np.stack([-wp[:, 1], wp[:, 0]], 1), speed)
        control = ours.from_waypoints(wp, speed)
        assert control.steer == pytest.approx(-steer, abs=1e-9)  # ours: positive = left
        assert control.throttle == pytest.approx(throttle, abs=1e-9)
        assert control.brake == brake
        aim = (wp[0] + wp[1]) / 2.0
        standstill += speed < 0.01
        behind_left += bool(aim[0] < 0.0 < aim[1])
    assert standstill > 300 and behind_left > 150  # both edge cases were exercised


def test_cvpr2021_steering_edge_cases() -> None:
    cvpr = ControllerConfig(cvpr2021_steering=True)
    # standing still: no heading error, whatever the aim (the integral does not wind up)
    assert WaypointController(cvpr).from_target(np.array([0.0, 5.0]), 2.0, 0.0).steer == 0.0
    assert WaypointController().from_target(np.array([0.0, 5.0]), 2.0, 0.0).steer > 0.0
    # behind and to the left: 90 - atan2(-1, -1) = 225 deg to the right -> full right
    assert WaypointController(cvpr).from_target(np.array([-1.0, 1.0]), 2.0, 1.0).steer == -1.0
    assert WaypointController().from_target(np.array([-1.0, 1.0]), 2.0, 1.0).steer == 1.0
