"""Leaderboard 1.0 scenario files (``--scenarios FILE.json``): trigger points to scenario actors.

The format (``leaderboard/data/all_towns_traffic_scenarios_public.json``)::

    {"available_scenarios": [{"Town01": [
        {"scenario_type": "Scenario3",
         "available_event_configurations": [
             {"transform": {"x": "..", "y": "..", "z": "..", "pitch": "..", "yaw": ".."},
              "other_actors": {...}}]}]}]}

As the Leaderboard's route scenario does, a trigger point belongs to a route where some
point of the dense route lies within 2 m of it with a heading within 10 deg
(``RouteParser``'s TRIGGER_THRESHOLD and TRIGGER_ANGLE_THRESHOLD); the first such point is
where it fires. Each scenario type maps to one of our scenario actors
(:mod:`sumo_bridge.scenarios`), placed at the first place of that kind from the trigger on;
the types we do not have are named in the route's record, never silently dropped.
``other_actors`` are not read: our actors take their paths from the map.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from networks.frames import carla_to_world
from networks.geometry import MapGeometry
from networks.routing.plan import DenseRoute
from pipeline.errors import PipelineError
from sumo_bridge.scenarios import ScenarioKind, ScenarioSite, candidate_sites

TRIGGER_THRESHOLD_M = 2.0  # Leaderboard 1.0 route_parser
TRIGGER_ANGLE_THRESHOLD_DEG = 10.0
PLACE_WITHIN_M = 60.0  # our actor goes to the first place of its kind this far past the trigger
SCENARIO_KINDS = {
    "Scenario2": ScenarioKind.HARD_BRAKING_LEADER,  # FollowLeadingVehicle
    "Scenario3": ScenarioKind.JAYWALKER,  # DynamicObjectCrossing
    "Scenario5": ScenarioKind.HARD_BRAKING_LEADER,  # OtherLeadingVehicle
    "Scenario7": ScenarioKind.RED_LIGHT_RUNNER,  # SignalJunctionCrossingRoute (straight)
    "Scenario8": ScenarioKind.RED_LIGHT_RUNNER,  # ... turning left
    "Scenario9": ScenarioKind.RED_LIGHT_RUNNER,  # ... turning right
    "Scenario10": ScenarioKind.JUNCTION_PRIORITY,  # NoSignalJunctionCrossingRoute
}
NOT_SIMULATED = {
    "Scenario1": "control loss (ControlLoss)",
    "Scenario4": "a cyclist crossing after a turn (VehicleTurningRoute)",
    "Scenario6": "overtaking through the oncoming lane (ManeuverOppositeDirection)",
}


class ScenarioFileError(PipelineError):
    """A scenario file that is not the Leaderboard 1.0 format."""


@dataclass(frozen=True, slots=True)
class Trigger:
    """One event configuration: scenario type and trigger pose in CARLA's frame."""

    scenario_type: str
    x: float
    y: float
    yaw_deg: float


def _float(value: Any, where: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ScenarioFileError(f"{where}: {value!r} is not a number") from None
    if not math.isfinite(out):
        raise ScenarioFileError(f"{where}: {value!r} is not a finite number")
    return out


@functools.lru_cache(maxsize=4)
def load_scenarios(path: str) -> dict[str, tuple[Trigger, ...]]:
    """Triggers per town name of a Leaderboard 1.0 scenario file (one-line errors)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioFileError(f"scenario file {path} not found") from None
    except (OSError, ValueError, RecursionError) as exc:  # bad text or JSON, nested too deep
        raise ScenarioFileError(f"scenario file {path}: not JSON ({type(exc).__name__}: "
                                f"{exc})") from None
    towns = data.get("available_scenarios") if isinstance(data, dict) else None
    if not isinstance(towns, list):
        raise ScenarioFileError(f"scenario file {path}: no 'available_scenarios' list")
    out: dict[str, list[Trigger]] = {}
    for entry in towns:
        if not isinstance(entry, dict):
            raise ScenarioFileError(f"scenario file {path}: 'available_scenarios' holds a "
                                    f"{type(entry).__name__}, not a town object")
        for town, scenarios in entry.items():
            if not isinstance(scenarios, list):
                raise ScenarioFileError(f"scenario file {path}: {town} is not a list")
            for k, scenario in enumerate(scenarios):
                where = f"scenario file {path}: {town} scenario {k}"
                if not isinstance(scenario, dict) or "scenario_type" not in scenario:
                    raise ScenarioFileError(f"{where}: no scenario_type")
                configs = scenario.get("available_event_configurations", [])
                if not isinstance(configs, list):
                    raise ScenarioFileError(f"{where}: available_event_configurations is not "
                                            "a list")
                for c, config in enumerate(configs):
                    pose = config.get("transform") if isinstance(config, dict) else None
                    if not isinstance(pose, dict):
                        raise ScenarioFileError(f"{where}, event {c}: no transform")
                    out.setdefault(town, []).append(Trigger(
                        str(scenario["scenario_type"]),
                        *(_float(pose.get(key), f"{where}, event {c}, {key}")
                          for key in ("x", "y", "yaw"))))
    return {town: tuple(triggers) for town, triggers in out.items()}


def match_triggers(triggers: tuple[Trigger, ...], route: DenseRoute,
                   net_offset: tuple[float, float]) -> list[tuple[Trigger, int]]:
    """The triggers that belong to the route, each with the first route point within the
    Leaderboard's distance and angle thresholds, in route order."""
    out = []
    for trigger in triggers:
        x, y, yaw = carla_to_world(trigger.x, trigger.y, trigger.yaw_deg, net_offset)
        near = np.hypot(route.points[:, 0] - x, route.points[:, 1] - y) < TRIGGER_THRESHOLD_M
        turn = np.abs((np.degrees(route.yaw_rad - yaw) + 180.0) % 360.0 - 180.0)
        hits = np.flatnonzero(near & (turn < TRIGGER_ANGLE_THRESHOLD_DEG))
        if len(hits):
            out.append((trigger, int(hits[0])))
    return sorted(out, key=lambda item: item[1])


def scenario_sites(triggers: tuple[Trigger, ...], route: DenseRoute, geometry: MapGeometry,
                   net_offset: tuple[float, float]
                   ) -> list[tuple[dict[str, Any], ScenarioSite | None]]:
    """One report entry per trigger on this route (its type, route position, and the kind
    placed or why none was) with the scenario site of our actor for it (None: none)."""
    candidates = candidate_sites(route.points, route.lane_ids, geometry)
    out: list[tuple[dict[str, Any], ScenarioSite | None]] = []
    taken: set[int] = set()
    for trigger, index in match_triggers(triggers, route, net_offset):
        s = float(route.s_m[index])
        entry: dict[str, Any] = {"type": trigger.scenario_type, "route_s_m": round(s, 1)}
        kind = SCENARIO_KINDS.get(trigger.scenario_type)
        site = None
        if kind is None:
            entry["skipped"] = NOT_SIMULATED.get(trigger.scenario_type,
                                                 "an unknown scenario type") + " is not simulated"
        else:
            options = [c for c in candidates.get(kind, [])
                       if s <= c.route_s_m <= s + PLACE_WITHIN_M and id(c) not in taken]
            if options:
                site = min(options, key=lambda c: c.route_s_m)
                taken.add(id(site))
                entry |= {"kind": kind.value, "site_s_m": round(site.route_s_m, 1)}
            else:
                entry["skipped"] = (f"no place for a {kind.value} within {PLACE_WITHIN_M:.0f} m "
                                    "past the trigger")
        out.append((entry, site))
    return out
