"""Types of a planned route: the dense lane-level path the expert, the criteria and the
dataset labels share, and the cursor that walks one. Positions in the world frame of
:mod:`networks.frames`."""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from networks.polylines import squared_distances

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class RoadOption(enum.IntEnum):
    """High-level command, CARLA's values (TransFuser one-hot uses value - 1)."""

    VOID = -1
    LEFT = 1
    RIGHT = 2
    STRAIGHT = 3
    LANEFOLLOW = 4
    CHANGELANELEFT = 5
    CHANGELANERIGHT = 6


@dataclass(frozen=True, slots=True)
class RouteSpec:
    """A route as a route file states it: id, town and sparse keypoints (K, 2) [m] world
    frame, keypoint yaw (K,) [rad]."""

    route_id: str
    town: str
    keypoints: FloatArray
    keypoint_yaw: FloatArray


@dataclass(frozen=True, slots=True)
class DenseRoute:
    """A planned route at ~1 m spacing.

    points (N, 2) [m]; yaw_rad (N,); lane_ids (N,) SUMO lane under each point;
    commands (N,) RoadOption values; s_m (N,) arc length from the start [m];
    edges: the SUMO edge sequence (non-internal) the route drives, for SUMO's own route
    of the ego vehicle. spec: the route it was planned from.
    """

    spec: RouteSpec
    points: FloatArray
    yaw_rad: FloatArray
    lane_ids: tuple[str, ...]
    commands: IntArray
    s_m: FloatArray
    edges: tuple[str, ...]

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1]) if len(self.s_m) else 0.0


LANE_CHANGES = frozenset({int(RoadOption.CHANGELANELEFT), int(RoadOption.CHANGELANERIGHT)})
PLAN_SAMPLE_M = 50.0  # Leaderboard 1.0 AutonomousAgent.set_global_plan: downsample_route(.., 50)


def downsample_indices(route: DenseRoute, sample_m: float = PLAN_SAMPLE_M) -> IntArray:
    """Dense-route indices of the global plan an agent receives, as the Leaderboard's
    ``downsample_route`` picks them (the expert's far node and the learned agent's target
    point both come from it); see :func:`downsample_plan`."""
    return downsample_plan(route.points, route.commands.tolist(), sample_m)


def downsample_plan(points: FloatArray, commands: Sequence[int],
                    sample_m: float = PLAN_SAMPLE_M) -> IntArray:
    """Indices kept of a plan of points (N, 2+) [m] and their RoadOption values. Walking
    the plan, a point is kept when its command is a lane change; else when its command
    differs from the previous point's and that one was no lane change (so the point where a
    lane change ends is not kept); else when more than ``sample_m`` metres were travelled
    since the last kept point; else when it is the last point. Every kept point resets the
    distance, and the step onto a kept point is not counted."""
    keep: list[int] = []
    previous: int | None = None
    travelled = 0.0
    for i, option in enumerate(commands):
        if (option in LANE_CHANGES
                or (option != previous and previous not in LANE_CHANGES)
                or travelled > sample_m or i == len(commands) - 1):
            keep.append(i)
            travelled = 0.0
        else:
            travelled += math.hypot(points[i, 0] - points[i - 1, 0],
                                    points[i, 1] - points[i - 1, 1])
        previous = option
    return np.array(keep, dtype=np.int64)


class RoutePlanner:
    """CARLA's RoutePlanner: advances to the farthest point within min_m of the ego (looking
    at most max_m along the plan) and returns the next one. points (N, 2) [m]."""

    def __init__(self, points: FloatArray, min_m: float, max_m: float) -> None:
        self.points = np.asarray(points, dtype=np.float64)
        self.min_m, self.max_m = min_m, max_m
        cum = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(cum)])
        self.index = 0

    def step(self, ego_xy: FloatArray) -> int:
        """Index of the node to aim at (the one after the reached one)."""
        n = len(self.points)
        if n == 1:
            return 0
        hi = int(np.searchsorted(self._cum, self._cum[self.index] + self.max_m, side="right"))
        first = self.index + 1  # the window: nodes first .. last - 1
        last = min(max(min(hi + 1, n), self.index + 2), n)
        d = np.sqrt(squared_distances(self.points[first:last], ego_xy))
        inside = np.flatnonzero(d <= self.min_m)
        if len(inside):
            best = first + int(inside[np.argmax(d[inside])])
            self.index = int(min(best, n - 2))
        return min(self.index + 1, n - 1)
