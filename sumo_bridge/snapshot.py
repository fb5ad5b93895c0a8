"""Frozen world state handed out by the bridge every tick.

Consumers (sensors, expert, criteria) read only these types and a
:class:`networks.geometry.MapGeometry`; they never touch libsumo. All positions are in
the world frame of :mod:`networks.frames` (metres), yaw in radians CCW from east.
This module must not import libsumo.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

SIM_STEP_S = 0.05  # 20 Hz, as the CARLA Leaderboard
# No actor's footprint reaches farther than this from its centre [m] (the largest type's
# half diagonal is 2.6 m; tests/test_region.py checks every type): regions add it where
# a reader looks at what an actor's box touches rather than at its centre.
ACTOR_REACH_M = 10.0
# Actors whose height differs from the ego's by more than this [m] are on another level
# (a bridge over the road, the road under it): no contact, no hazard (ours; the tallest
# vehicle type is 3.5 m, a bridge's clearance at least 4.5 m).
LEVEL_CLEAR_M = 4.0
# The ego moves less than this in one tick [m] (100 m/s): regions add it where a reader
# looks at one tick's snapshot from the next tick's pose.
EGO_TICK_MOTION_M = 5.0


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
    """The ego vehicle. position (2,) [m] footprint centre; yaw [rad]; speed [m/s] >= 0;
    z_m the height [m] of the road under it (0 on a flat map)."""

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
    z_m: float = 0.0


@dataclass(frozen=True, slots=True)
class Actors:
    """All non-ego actors as parallel arrays (N actors).

    ids (N,), kind (N,) ActorKind values, position (N, 2) [m] footprint centre,
    yaw_rad (N,), speed_mps (N,), size (N, 3) [m] length, width, height,
    lane_ids (N,) SUMO lane or edge id ("" for none), signals (N,) SUMO signal bits
    (bit 3 = brake light), z_m (N,) height [m] of the ground under each (None: all at 0).
    """

    ids: tuple[str, ...]
    kind: IntArray
    position: FloatArray
    yaw_rad: FloatArray
    speed_mps: FloatArray
    size: FloatArray
    lane_ids: tuple[str, ...]
    signals: IntArray
    z_m: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def on_level(self, z_m: float) -> npt.NDArray[np.bool_]:
        """(N,) whether each actor is on the level of height ``z_m`` [m]: within
        LEVEL_CLEAR_M of it (every actor when the actors have no heights)."""
        if self.z_m is None:
            return np.ones(len(self.ids), dtype=bool)
        return np.abs(self.z_m - z_m) <= LEVEL_CLEAR_M

    def of_kind(self, kind: ActorKind) -> npt.NDArray[np.bool_]:
        """(N,) whether each actor is a ``kind``. Compared as a plain int: numpy converts an
        IntEnum operand ~2 us slower, and the expert asks a few times a tick."""
        return np.asarray(self.kind) == int(kind)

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
            z_m=np.zeros(0),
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
class ActorRegion:
    """Where the readers of a snapshot look for actors: a union of discs, each (x, y,
    radius) [m] in the world frame. A snapshot read for a region holds exactly the actors
    whose footprint centre is inside one of its discs (closer than the radius); the bridge
    skips every other actor's getters. ``None`` in its place means every actor. Each
    reader states its region as a bound on what it looks at, so that its results are the
    same as with every actor (tests/test_region.py)."""

    discs: tuple[tuple[float, float, float], ...] = ()

    @staticmethod
    def disc(centre: FloatArray, radius_m: float) -> ActorRegion:
        x, y = centre.tolist()
        return ActorRegion(((float(x), float(y), float(radius_m)),))

    def __or__(self, other: ActorRegion) -> ActorRegion:
        """Both regions' discs (discs with the same centre merged into the larger)."""
        if not other.discs:
            return self
        if not self.discs:
            return other
        discs = list(self.discs)
        for x, y, r in other.discs:
            for k, (x0, y0, r0) in enumerate(discs):
                if x0 == x and y0 == y:
                    discs[k] = (x, y, max(r, r0))
                    break
            else:
                discs.append((x, y, r))
        return ActorRegion(tuple(discs))

    @staticmethod
    def union(regions: Iterable[ActorRegion | None]) -> ActorRegion | None:
        """All the regions' discs; None (every actor) as soon as one of them is None."""
        out = NOTHING
        for region in regions:
            if region is None:
                return None
            out = out | region
        return out

    def contains(self, points: FloatArray, slack_m: FloatArray | float = 0.0
                 ) -> npt.NDArray[np.bool_]:
        """(N,) whether each point (N, 2) is closer than radius + slack (scalar or (N,))
        to some disc's centre."""
        inside = np.zeros(len(points), dtype=bool)
        x, y = points[:, 0], points[:, 1]
        for cx, cy, radius in self.discs:
            dx, dy = x - cx, y - cy
            reach = radius + slack_m
            inside |= dx * dx + dy * dy < reach * reach
        return inside


NOTHING = ActorRegion()  # no actor at all: for a reader that looks at none on a tick


# What the readers of the next snapshot look at, given its tick and ego (None: every actor).
Interest = Callable[[int, EgoState], ActorRegion | None]


@dataclass(frozen=True, slots=True)
class Snapshot:
    """The whole world at one tick.

    signal_state (L,) LightState values, one per entry of ``MapGeometry.signal_links``
    (same order). Stop-sign zones are static and live in ``MapGeometry.stop_zones``.
    region: the :class:`ActorRegion` the actors were read for (None: every actor).
    signal_yield (L,) whether a link that lets traffic go must yield to its foes on the
    way (SUMO's 'g', a green without priority such as a left turn across oncoming
    traffic, and 'o', a light off and blinking); None: no link must.
    """

    tick: int
    time_s: float
    ego: EgoState | None
    actors: Actors
    signal_state: IntArray
    region: ActorRegion | None = None
    signal_yield: BoolArray | None = None
