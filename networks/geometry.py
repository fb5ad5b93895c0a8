"""Static map geometry of a town: what sensors, the expert and the criteria read.

Types only here plus the loader entry point; everything in the world frame of
:mod:`networks.frames` (metres, yaw radians CCW from east). Built once per town from
the SUMO net and its polygon file with sumolib; never from libsumo.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class MarkingKind(enum.IntEnum):
    SOLID = 0  # road edge lines and lines between opposite directions
    DASHED = 1  # between lanes of the same direction
    STOP = 2  # stop lines at signalised and stop-sign junctions


class JunctionKind(enum.IntEnum):
    TRAFFIC_LIGHT = 0
    ALLWAY_STOP = 1
    PRIORITY_STOP = 2
    PRIORITY = 3  # plain priority / right-before-left / other unsignalised
    DEAD_END = 4


class PropKind(enum.IntEnum):
    POLE = 0
    PARKED_CAR = 1
    TREE = 2
    STOP_SIGN = 3
    TRAFFIC_LIGHT_POLE = 4


@dataclass(frozen=True, slots=True)
class Lane:
    """One SUMO lane that cars may use (internal junction lanes included).

    centreline (N, 2) [m] in driving direction; width_m; speed_mps limit; length_m along
    the centreline; internal = inside a junction (SUMO ids starting with ':').
    """

    id: str
    edge_id: str
    index: int
    centreline: FloatArray
    width_m: float
    speed_mps: float
    length_m: float
    internal: bool


@dataclass(frozen=True, slots=True)
class Junction:
    """A junction: id, kind, outline polygon (K, 2) [m], centre (2,) [m]."""

    id: str
    kind: JunctionKind
    polygon: FloatArray
    centre: FloatArray


@dataclass(frozen=True, slots=True)
class Marking:
    """A painted line: polyline (N, 2) [m]."""

    kind: MarkingKind
    polyline: FloatArray


@dataclass(frozen=True, slots=True)
class Building:
    """An extruded footprint: outline (K, 2) [m] counter-clockwise, height_m."""

    outline: FloatArray
    height_m: float


@dataclass(frozen=True, slots=True)
class Prop:
    """A static object: kind, position (2,) [m] centre, yaw_rad, size (3,) [m] l, w, h."""

    kind: PropKind
    position: FloatArray
    yaw_rad: float
    size: FloatArray


@dataclass(frozen=True, slots=True)
class SignalLink:
    """One traffic-light-controlled connection.

    tls_id and link_index as in SUMO; from_lane -> to_lane via the internal lane via_lane;
    stop_line (2, 2) [m] endpoints across the end of from_lane; head_position (3,) [m]
    where the signal head hangs (x, y, z), for the camera.
    """

    tls_id: str
    link_index: int
    from_lane: str
    via_lane: str
    to_lane: str
    stop_line: FloatArray
    head_position: FloatArray


@dataclass(frozen=True, slots=True)
class StopZone:
    """A stop sign on lane_id: stop_line (2, 2) [m]; polygon (K, 2) [m] the zone before it
    in which a vehicle must come to a halt; junction_id it guards."""

    lane_id: str
    junction_id: str
    stop_line: FloatArray
    polygon: FloatArray


@dataclass(frozen=True, slots=True)
class MapGeometry:
    """Everything static about a town.

    bounds (4,) [m] xmin, ymin, xmax, ymax; net_offset (2,) SUMO netOffset (for CARLA
    coordinates). sidewalks and crossings are polygons (K, 2) [m]. signal_links fixes the
    order of ``Snapshot.signal_state``.
    """

    name: str
    net_path: str
    bounds: FloatArray
    net_offset: FloatArray
    lanes: tuple[Lane, ...]
    junctions: tuple[Junction, ...]
    sidewalks: tuple[FloatArray, ...]
    crossings: tuple[FloatArray, ...]
    markings: tuple[Marking, ...]
    buildings: tuple[Building, ...]
    props: tuple[Prop, ...]
    signal_links: tuple[SignalLink, ...]
    stop_zones: tuple[StopZone, ...]
