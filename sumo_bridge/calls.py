"""Calling libsumo the cheap way: its SWIG functions directly, with positional arguments.

``libsumo.<domain>.<name>`` is a Python staticmethod that only forwards to a SWIG function
(some with ``*args, **kwargs``, which builds a keyword dict per call); the bridge calls
the SWIG function itself, at about half the cost per call.
"""

from __future__ import annotations

from typing import Any

import libsumo

KEEP_ROUTE = 1  # moveToXY: map onto the vehicle's own route edges (SUMO bitset)
FREE_PLACEMENT = 2  # moveToXY: map onto any lane (for a vehicle that has left its route)


def raw_libsumo(domain: str, name: str) -> Any:
    """libsumo's SWIG function behind ``libsumo.<domain>.<name>`` (the staticmethod itself
    where a libsumo build has no such function)."""
    raw = getattr(getattr(libsumo, "_libsumo", None), f"{domain}_{name}", None)
    return raw if raw is not None else getattr(getattr(libsumo, domain), name)


_MOVE_TO_XY = raw_libsumo("vehicle", "moveToXY")


def move_to_xy(vehicle_id: str, edge_id: str, lane_index: int, x: float, y: float,
               angle_deg: float) -> None:
    """Place a vehicle's front bumper at (x, y) [m, SUMO frame] heading ``angle_deg`` (SUMO
    degrees) at the next step, on its route's lanes where they are near (``edge_id`` and
    ``lane_index`` as moveToXY takes them: "" and -1 for any), else on any lane."""
    try:
        _MOVE_TO_XY(vehicle_id, edge_id, lane_index, x, y, angle_deg, KEEP_ROUTE)
    except libsumo.TraCIException:
        _MOVE_TO_XY(vehicle_id, edge_id, lane_index, x, y, angle_deg, FREE_PLACEMENT)
