"""PID controllers that turn waypoints (or an aim point and a target speed) into controls.

Constants from TransFuser's cvpr2021 config (see ../shared/REFERENCE.md). The learned
agent and the expert both drive through :class:`WaypointController`, so they share one
inverse-dynamics model (the learned agent with cvpr2021's steering quirks switched on).
Ego frame: x forward, y left; steer positive = left.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sumo_bridge.snapshot import Control

FloatArray = npt.NDArray[np.float64]

TURN_KP, TURN_KI, TURN_KD, TURN_N = 1.25, 0.75, 0.3, 40  # TransFuser cvpr2021 config
SPEED_KP, SPEED_KI, SPEED_KD, SPEED_N = 5.0, 0.5, 1.0, 40  # TransFuser cvpr2021 config
BRAKE_SPEED_MPS = 0.4  # desired speed below this brakes (TransFuser 2022; 0.1 in 2021)
BRAKE_RATIO = 1.1  # speed / desired above this brakes
MAX_DELTA_MPS = 0.25  # speed error clip for the speed PID
MAX_THROTTLE = 0.75
STANDSTILL_MPS = 0.01  # cvpr2021 control_pid: below this speed the heading error is 0


def clamp(value: float, low: float, high: float) -> float:
    """``value`` limited to [low, high]: np.clip's result for a float, without its ~5 us
    of array machinery per call (the controllers run every tick)."""
    return min(max(float(value), low), high)


class PID:
    """PID over a sliding window: integral = mean of the window, derivative = last - previous."""

    def __init__(self, kp: float, ki: float, kd: float, n: int) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd
        self._window: collections.deque[float] = collections.deque([0.0] * n, maxlen=n)

    def step(self, error: float) -> float:
        self._window.append(error)
        integral = sum(self._window) / len(self._window)
        derivative = self._window[-1] - self._window[-2]
        return self.kp * error + self.ki * integral + self.kd * derivative

    def reset(self) -> None:
        n = self._window.maxlen or 1
        self._window = collections.deque([0.0] * n, maxlen=n)


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """``cvpr2021_steering``: the turn PID's input as TransFuser cvpr2021's ``control_pid``
    computes it (the learned agent's setting): no heading error below
    :data:`STANDSTILL_MPS`, so a standing car does not wind up the integral, and the angle
    90 deg - atan2(forward, right) without wrapping, so an aim point behind and to the left
    steers right. Off (the expert's setting), the heading error is atan2(left, forward)."""

    brake_speed_mps: float = BRAKE_SPEED_MPS
    brake_ratio: float = BRAKE_RATIO
    max_delta_mps: float = MAX_DELTA_MPS
    max_throttle: float = MAX_THROTTLE
    cvpr2021_steering: bool = False

    def __post_init__(self) -> None:
        if self.brake_ratio <= 1.0 or self.max_throttle <= 0.0 or self.max_throttle > 1.0:
            raise ValueError("brake_ratio must exceed 1 and max_throttle lie in (0, 1]")


class WaypointController:
    """Lateral and longitudinal PID control (TransFuser ``control_pid``)."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        self.turn = PID(TURN_KP, TURN_KI, TURN_KD, TURN_N)
        self.speed = PID(SPEED_KP, SPEED_KI, SPEED_KD, SPEED_N)

    def reset(self) -> None:
        self.turn.reset()
        self.speed.reset()

    def from_waypoints(self, waypoints: FloatArray, speed_mps: float) -> Control:
        """Waypoints (T >= 2, 2) [m] in the ego frame, 0.5 s apart, and the current speed."""
        wp = np.asarray(waypoints, dtype=np.float64)
        desired = 2.0 * float(np.linalg.norm(wp[0] - wp[1]))
        aim = (wp[0] + wp[1]) / 2.0
        return self.from_target(aim, desired, speed_mps)

    def from_target(self, aim: FloatArray, desired_mps: float, speed_mps: float) -> Control:
        """Steer towards an aim point (2,) [m] in the ego frame at a desired speed [m/s]."""
        cfg = self.config
        forward, left = float(aim[0]), float(aim[1])
        if not cfg.cvpr2021_steering:
            heading_error_deg = math.degrees(math.atan2(left, forward))
        elif speed_mps < STANDSTILL_MPS:
            heading_error_deg = 0.0
        else:  # cvpr2021: degrees(pi/2 - atan2(forward, right)) to the right; left is +
            heading_error_deg = -math.degrees(math.pi / 2.0 - math.atan2(forward, -left))
        steer = clamp(self.turn.step(heading_error_deg / 90.0), -1.0, 1.0)
        brake = desired_mps < cfg.brake_speed_mps or (
            desired_mps > 0.0 and speed_mps / desired_mps > cfg.brake_ratio
        )
        delta = clamp(desired_mps - speed_mps, 0.0, cfg.max_delta_mps)
        throttle = clamp(self.speed.step(delta), 0.0, cfg.max_throttle)
        if brake:
            throttle = 0.0
        return Control(steer=steer, throttle=throttle, brake=1.0 if brake else 0.0)
