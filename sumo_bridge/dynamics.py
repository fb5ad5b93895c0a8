"""Kinematic bicycle model of the ego vehicle (pure Python/numpy; no SUMO).

The reference point is the centre of the footprint, which sits half a wheelbase ahead of
the rear axle (a symmetric car). Steering turns the front wheel by ``delta``; the slip
angle at the centre is ``beta = atan(tan(delta) / 2)``, the path curvature of the centre
is ``cos(beta) tan(delta) / L`` and the rear axle drives on a circle of radius
``L / tan(delta)`` (Rajamani, *Vehicle Dynamics and Control*, 2nd ed., Sec. 2.2).

Longitudinal motion over one tick solves ``dv/dt = A - c v^2`` exactly, with
``A = throttle * a_max - brake * b_max - rolling`` (rolling only while moving) and
``c`` the aerodynamic drag per unit mass [1/m]. Because each tick is integrated in closed
form, constant inputs reproduce the analytic solution up to float rounding, whatever the
step. The vehicle never reverses: speed stays >= 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from networks.frames import wrap_angle
from sumo_bridge.snapshot import Control

FloatArray = npt.NDArray[np.float64]

# Defaults approximate CARLA's Lincoln MKZ 2017 (the TransFuser ego) and a mid-size car.
WHEELBASE_M = 2.87  # MKZ 2017 wheelbase
# CARLA's MKZ turns its front wheels 70 deg at steer 1 (a real car's lock is about 35), and
# TransFuser's turn PID, which the expert and the learned agent drive with, is tuned to it:
# at 35 deg the same steer turned half as hard, and the ego left tight turns 20 deg behind
# the lane, into the oncoming lane (Town07)
MAX_STEER_DEG = 70.0
MAX_ACCEL_MPS2 = 3.5  # ~0-100 km/h in 8 s
MAX_BRAKE_MPS2 = 8.0  # dry asphalt full braking, ~0.8 g
ROLLING_MPS2 = 0.12  # c_rr 0.012 * g
DRAG_PER_M = 2.6e-4  # 0.5 * rho 1.2 * Cd 0.29 * A 2.2 m^2 / m 1470 kg
MAX_SPEED_MPS = 40.0  # 144 km/h: a governor, far above any urban limit
_EPS = 1e-12
_STOP_TOL_S = 1e-9  # a stop this close after the tick counts as within it (float rounding)


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Limits of the ego vehicle.

    wheelbase_m [m]; max_steer_rad front-wheel angle at steer = +-1 [rad];
    max_accel_mps2 at full throttle; max_brake_mps2 at full brake; rolling_mps2 constant
    deceleration while moving; drag_per_m aerodynamic drag coefficient per unit mass
    (deceleration = drag_per_m * v^2) [1/m]; max_speed_mps governor; steer_rate_rps
    front-wheel angle rate limit [rad/s] (None = the wheel reaches its target in one tick);
    length_m, width_m, height_m the footprint box [m].
    """

    wheelbase_m: float = WHEELBASE_M
    max_steer_rad: float = math.radians(MAX_STEER_DEG)
    max_accel_mps2: float = MAX_ACCEL_MPS2
    max_brake_mps2: float = MAX_BRAKE_MPS2
    rolling_mps2: float = ROLLING_MPS2
    drag_per_m: float = DRAG_PER_M
    max_speed_mps: float = MAX_SPEED_MPS
    steer_rate_rps: float | None = None
    length_m: float = 4.9
    width_m: float = 2.1
    height_m: float = 1.5

    def __post_init__(self) -> None:
        positive = (self.wheelbase_m, self.max_steer_rad, self.max_accel_mps2,
                    self.max_brake_mps2, self.max_speed_mps, self.length_m, self.width_m,
                    self.height_m)
        if min(positive) <= 0.0:
            raise ValueError("vehicle dimensions and limits must be positive")
        if self.max_steer_rad >= math.pi / 2:
            raise ValueError("max_steer_rad must be below 90 deg")
        if self.rolling_mps2 < 0.0 or self.drag_per_m < 0.0:
            raise ValueError("rolling_mps2 and drag_per_m must be >= 0")
        if self.steer_rate_rps is not None and self.steer_rate_rps <= 0.0:
            raise ValueError("steer_rate_rps must be positive or None")


@dataclass(frozen=True, slots=True)
class VehicleState:
    """position (2,) [m] footprint centre, world frame; yaw_rad; speed_mps >= 0;
    steer_angle_rad front-wheel angle (positive = left); accel_mps2 mean over the last tick."""

    position: FloatArray
    yaw_rad: float
    speed_mps: float = 0.0
    steer_angle_rad: float = 0.0
    accel_mps2: float = 0.0


def longitudinal(v0: float, accel: float, drag: float, dt: float) -> tuple[float, float]:
    """Exact solution of ``dv/dt = accel - drag v^2`` over ``dt`` [s], clamped at v = 0.

    Returns (speed at the end [m/s], distance travelled [m]).
    """
    if drag <= _EPS:
        t_stop = v0 / -accel if accel < 0.0 else math.inf
        if t_stop <= dt + _STOP_TOL_S:
            return 0.0, 0.5 * v0 * t_stop
        return v0 + accel * dt, v0 * dt + 0.5 * accel * dt * dt
    if accel > _EPS:
        vt = math.sqrt(accel / drag)  # terminal speed
        k = math.sqrt(accel * drag)
        if v0 < vt:  # speeding up towards vt
            phi = math.atanh(v0 / vt)
            return vt * math.tanh(phi + k * dt), (
                math.log(math.cosh(phi + k * dt) / math.cosh(phi)) / drag)
        if v0 > vt:  # slowing down towards vt from above
            phi = math.atanh(vt / v0)
            return vt / math.tanh(phi + k * dt), (
                math.log(math.sinh(phi + k * dt) / math.sinh(phi)) / drag)
        return vt, vt * dt
    if accel >= -_EPS:  # drag only: v = v0 / (1 + c v0 t)
        return v0 / (1.0 + drag * v0 * dt), math.log1p(drag * v0 * dt) / drag
    k = math.sqrt(-accel * drag)
    theta0 = math.atan(v0 * math.sqrt(drag / -accel))
    stop_distance = -math.log(math.cos(theta0)) / drag
    if theta0 <= k * (dt + _STOP_TOL_S):
        return 0.0, stop_distance
    v = math.sqrt(-accel / drag) * math.tan(theta0 - k * dt)
    return v, math.log(math.cos(theta0 - k * dt) / math.cos(theta0)) / drag


def _speed_capped(v0: float, accel: float, p: VehicleParams, dt: float) -> tuple[float, float]:
    """:func:`longitudinal` with the governor: above max speed the car holds it."""
    v1, dist = longitudinal(v0, accel, p.drag_per_m, dt)
    if v1 <= p.max_speed_mps or v0 >= p.max_speed_mps:
        if v0 >= p.max_speed_mps and v1 > p.max_speed_mps:
            return p.max_speed_mps, p.max_speed_mps * dt
        return v1, dist
    lo, hi = 0.0, dt  # time the car reaches the governor speed (bisection; rare path)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if longitudinal(v0, accel, p.drag_per_m, mid)[0] < p.max_speed_mps \
            else (lo, mid)
    _, d1 = longitudinal(v0, accel, p.drag_per_m, hi)
    return p.max_speed_mps, d1 + p.max_speed_mps * (dt - hi)


def _next_steer(current: float, steer: float, p: VehicleParams, dt: float) -> float:
    target = steer * p.max_steer_rad
    if p.steer_rate_rps is None:
        return target
    step = p.steer_rate_rps * dt
    return current + min(max(target - current, -step), step)


def net_accel(control: Control, p: VehicleParams) -> float:
    """Drive minus brake minus rolling: ``A`` of ``dv/dt = A - c v^2`` [m/s^2]. At
    standstill a non-positive ``A`` keeps the car still (no reversing, no creeping)."""
    return control.throttle * p.max_accel_mps2 - control.brake * p.max_brake_mps2 \
        - p.rolling_mps2


def step(state: VehicleState, control: Control, params: VehicleParams, dt: float) -> VehicleState:
    """Advance the vehicle by one tick of ``dt`` [s] under a constant ``control``.

    The front wheel first turns (rate-limited), then the centre drives an exact circular
    arc of the distance the longitudinal solution gives.
    """
    if dt <= 0.0:
        raise ValueError(f"dt must be positive, got {dt}")
    delta = _next_steer(state.steer_angle_rad, control.steer, params, dt)
    accel = net_accel(control, params)
    if state.speed_mps <= 0.0 and accel <= 0.0:
        return replace(state, speed_mps=0.0, steer_angle_rad=delta, accel_mps2=0.0,
                       position=np.array(state.position, dtype=np.float64))
    v1, dist = _speed_capped(state.speed_mps, accel, params, dt)
    tan_d = math.tan(delta)
    beta = math.atan(0.5 * tan_d)
    curvature = math.cos(beta) * tan_d / params.wheelbase_m
    heading = state.yaw_rad + beta
    turn = curvature * dist
    if abs(turn) < 1e-9:
        dx, dy = dist * math.cos(heading), dist * math.sin(heading)
    else:
        dx = (math.sin(heading + turn) - math.sin(heading)) / curvature
        dy = (math.cos(heading) - math.cos(heading + turn)) / curvature
    x, y = state.position.tolist()
    position = np.array([x + dx, y + dy], dtype=np.float64)
    return VehicleState(position=position, yaw_rad=wrap_angle(state.yaw_rad + turn),
                        speed_mps=v1, steer_angle_rad=delta,
                        accel_mps2=(v1 - state.speed_mps) / dt)
