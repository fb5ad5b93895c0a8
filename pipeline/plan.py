"""Types of a planned route: the dense lane-level path the expert, the criteria and the
dataset labels share. Positions in the world frame of :mod:`sumo_bridge.frames`."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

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


def downsample_indices(route: DenseRoute, spacing_m: float) -> IntArray:
    """Dense-route indices of the sparse plan target points come from (the expert's far
    node and the learned agent's target point share it): the first and last point, every
    command change (lane changes are commands too) and one every ``spacing_m`` metres."""
    cmds = route.commands
    keep = {0, len(cmds) - 1}
    keep.update((np.flatnonzero(np.diff(cmds) != 0) + 1).tolist())
    last = 0.0
    for i, s in enumerate(route.s_m):
        if s - last >= spacing_m:
            keep.add(i)
            last = s
    return np.array(sorted(keep), dtype=np.int64)
