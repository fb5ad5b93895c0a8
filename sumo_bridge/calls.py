"""Calling libsumo the cheap way: its SWIG functions directly, with positional arguments.

``libsumo.<domain>.<name>`` is a Python staticmethod that only forwards to a SWIG function
(some with ``*args, **kwargs``, which builds a keyword dict per call); the bridge calls
the SWIG function itself, at about half the cost per call.
"""

from __future__ import annotations

import math
from typing import Any

import libsumo

from networks.frames import yaw_to_sumo_angle

KEEP_ROUTE = 1  # moveToXY: map onto the vehicle's own route edges (SUMO bitset)
FREE_PLACEMENT = 2  # moveToXY: map onto any lane (for a vehicle that has left its route)
NAMED_LANE = 0  # moveToXY: prefer the lane named by edge and index; keep the route there
# moveToXY scores every lane within its match threshold (100 m by default: 330 us a call
# on CARLA's Town03, against 17 us within 10 m); a named lane lies within a few metres
NAMED_LANE_MATCH_M = 10.0


def raw_libsumo(domain: str, name: str) -> Any:
    """libsumo's SWIG function behind ``libsumo.<domain>.<name>`` (the staticmethod itself
    where a libsumo build has no such function)."""
    raw = getattr(getattr(libsumo, "_libsumo", None), f"{domain}_{name}", None)
    return raw if raw is not None else getattr(getattr(libsumo, domain), name)


_MOVE_TO_XY = raw_libsumo("vehicle", "moveToXY")


def place_vehicle(vehicle_id: str, x: float, y: float, yaw_rad: float, length_m: float,
                  edge_id: str = "", lane_index: int = -1, keep_route: bool = True) -> None:
    """Put a vehicle's footprint centre at (x, y) [m] heading ``yaw_rad`` at the next step.
    SUMO places a vehicle by its front bumper and its own angle (networks/frames.py),
    converted here; ``edge_id`` and ``lane_index`` as moveToXY takes them ("" and -1 for
    any). With ``keep_route`` on its route's lanes where they are near, else (or without
    it) on any lane; SUMO's TraCIException when the vehicle is not there."""
    fx, fy = front_bumper(x, y, yaw_rad, length_m)
    angle = yaw_to_sumo_angle(yaw_rad)
    if keep_route:
        try:
            _MOVE_TO_XY(vehicle_id, edge_id, lane_index, fx, fy, angle, KEEP_ROUTE)
            return
        except libsumo.TraCIException:
            pass
    _MOVE_TO_XY(vehicle_id, edge_id, lane_index, fx, fy, angle, FREE_PLACEMENT)


def place_on_lane(vehicle_id: str, x: float, y: float, yaw_rad: float, length_m: float,
                  lane_id: str) -> None:
    """:func:`place_vehicle` on the lane ``lane_id`` (normal or internal): SUMO's lane
    scoring takes a lane named by the call over any nearer one, and a vehicle whose route
    runs over that lane keeps its route."""
    fx, fy = front_bumper(x, y, yaw_rad, length_m)
    edge_id, index = lane_id.rsplit("_", 1)
    _MOVE_TO_XY(vehicle_id, edge_id, int(index), fx, fy, yaw_to_sumo_angle(yaw_rad), NAMED_LANE,
                NAMED_LANE_MATCH_M)


def front_bumper(x: float, y: float, yaw_rad: float, length_m: float) -> tuple[float, float]:
    """The front bumper's middle [m] of a footprint centred at (x, y) heading ``yaw_rad``."""
    half = 0.5 * length_m
    return x + half * math.cos(yaw_rad), y + half * math.sin(yaw_rad)
