"""Frozen world state handed out by the bridge every tick.

Consumers (sensors, expert, criteria) read only these types and a
:class:`networks.geometry.MapGeometry`; they never touch libsumo. All positions are in
the world frame of :mod:`sumo_bridge.frames` (metres), yaw in radians CCW from east.
This module must not import libsumo.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SIM_STEP_S = 0.05  # 20 Hz, as the CARLA Leaderboard


class ActorKind(enum.IntEnum):
    VEHICLE = 0
    PEDESTRIAN = 1
    BICYCLE = 2
    STATIC = 3  # scenario obstacles placed as stopped vehicles


@dataclass(frozen=True, slots=True)
class Control:
    """One tick's driving command. steer in [-1, 1] (positive = left), throttle/brake in [0, 1]."""

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0

    def __post_init__(self) -> None:
        if not -1.0 <= self.steer <= 1.0:
            raise ValueError(f"steer {self.steer} outside [-1, 1]")
        if not 0.0 <= self.throttle <= 1.0 or not 0.0 <= self.brake <= 1.0:
            raise ValueError(f"throttle/brake {self.throttle}/{self.brake} outside [0, 1]")


@dataclass(frozen=True, slots=True)
class EgoState:
    """The ego vehicle. position (2,) [m] footprint centre; yaw [rad]; speed [m/s] >= 0."""

    position: FloatArray
    yaw_rad: float
    speed_mps: float
    accel_mps2: float
    steer_angle_rad: float
    length_m: float
    width_m: float
    height_m: float
    lane_id: str  # SUMO lane the ego was mapped onto this tick ("" if none)
    control: Control  # the command applied in the tick that produced this state


@dataclass(frozen=True, slots=True)
class Actors:
    """All non-ego actors as parallel arrays (N actors).

    ids (N,), kind (N,) ActorKind values, position (N, 2) [m] footprint centre,
    yaw_rad (N,), speed_mps (N,), size (N, 3) [m] length, width, height,
    lane_ids (N,) SUMO lane or edge id ("" for none), signals (N,) SUMO signal bits
    (bit 3 = brake light).
    """

    ids: tuple[str, ...]
    kind: IntArray
    position: FloatArray
    yaw_rad: FloatArray
    speed_mps: FloatArray
    size: FloatArray
    lane_ids: tuple[str, ...]
    signals: IntArray

    def __len__(self) -> int:
        return len(self.ids)

    @staticmethod
    def empty() -> Actors:
        return Actors(
            ids=(),
            kind=np.zeros(0, np.int64),
            position=np.zeros((0, 2)),
            yaw_rad=np.zeros(0),
            speed_mps=np.zeros(0),
            size=np.zeros((0, 3)),
            lane_ids=(),
            signals=np.zeros(0, np.int64),
        )


class LightState(enum.IntEnum):
    """Signal state of one controlled link, reduced from SUMO's state characters."""

    RED = 0  # 'r', 's' (red, or stop-then-go on a red light)
    YELLOW = 1  # 'y', 'u'
    GREEN = 2  # 'g', 'G'
    OFF = 3  # 'o', 'O'

    @staticmethod
    def from_sumo(char: str) -> LightState:
        return _SUMO_LIGHT[char]


_SUMO_LIGHT = {
    "r": LightState.RED, "s": LightState.RED, "y": LightState.YELLOW, "u": LightState.YELLOW,
    "g": LightState.GREEN, "G": LightState.GREEN, "o": LightState.OFF, "O": LightState.OFF,
}


@dataclass(frozen=True, slots=True)
class Snapshot:
    """The whole world at one tick.

    signal_state (L,) LightState values, one per entry of ``MapGeometry.signal_links``
    (same order). Stop-sign zones are static and live in ``MapGeometry.stop_zones``.
    """

    tick: int
    time_s: float
    ego: EgoState | None
    actors: Actors
    signal_state: IntArray
