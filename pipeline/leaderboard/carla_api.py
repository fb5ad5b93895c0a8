"""What Leaderboard agents use of CARLA's ``carla`` module, for agents run by the adapter.

Only the value types an agent builds or reads: ``Vector3D``, ``Location``, ``Rotation``,
``Transform``, ``VehicleControl`` and the route option enum ``RoadOption`` (CARLA's values,
the one of :mod:`networks.routing.plan`). Coordinates are CARLA's (x forward/east,
y right/south, z up; angles in degrees, yaw clockwise seen from above).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from networks.routing.plan import RoadOption


@dataclass(slots=True)
class Vector3D:
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0

    def __add__(self, other: Vector3D) -> Vector3D:
        return type(self)(self.x + other.x, self.y + other.y, self.z + other.z)

    def __sub__(self, other: Vector3D) -> Vector3D:
        return type(self)(self.x - other.x, self.y - other.y, self.z - other.z)

    def __mul__(self, k: float) -> Vector3D:
        return type(self)(self.x * k, self.y * k, self.z * k)

    __rmul__ = __mul__

    def length(self) -> float:
        return math.sqrt(self.x * self.x + self.y * self.y + self.z * self.z)

    def distance(self, other: Vector3D) -> float:
        return (self - other).length()

    def dot(self, other: Vector3D) -> float:
        return self.x * other.x + self.y * other.y + self.z * other.z


class Location(Vector3D):
    """A position [m] in CARLA's world frame."""

    __slots__ = ()


@dataclass(slots=True)
class Rotation:
    pitch: float = 0.0
    yaw: float = 0.0
    roll: float = 0.0

    def get_forward_vector(self) -> Vector3D:
        p, y = math.radians(self.pitch), math.radians(self.yaw)
        return Vector3D(math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p))


@dataclass(slots=True)
class Transform:
    location: Location
    rotation: Rotation

    def __init__(self, location: Location | None = None,
                 rotation: Rotation | None = None) -> None:
        self.location = location if location is not None else Location()
        self.rotation = rotation if rotation is not None else Rotation()

    def get_forward_vector(self) -> Vector3D:
        return self.rotation.get_forward_vector()


@dataclass(slots=True)
class VehicleControl:
    """CARLA's command: steer in [-1, 1] (positive: right), throttle and brake in [0, 1]."""

    throttle: float = 0.0
    steer: float = 0.0
    brake: float = 0.0
    hand_brake: bool = False
    reverse: bool = False
    manual_gear_shift: bool = False
    gear: int = 0


__all__ = ["Location", "RoadOption", "Rotation", "Transform", "Vector3D", "VehicleControl"]
