"""Route progress and the monitor that runs every criterion on every tick.

:class:`RouteMonitor` implements the rollout's TickObserver contract
(``on_start(route, geometry, first)``, ``on_tick(snapshot, control) -> end reason | None``):
the rollout ends the route on "completed", "route_deviation", "agent_blocked" or
"route_timeout", and :meth:`RouteMonitor.outcome` hands back the events, route progress and
the driven path for scoring and rendering.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry
from networks.routing.plan import DenseRoute
from pipeline.evaluation.criteria import (
    ALL_CRITERIA,
    COMPLETION_PCT,
    COMPLETION_RADIUS_M,
    PROGRESS_WINDOW_M,
    ROUTE_SEARCH_AHEAD_M,
    ROUTE_SEARCH_BACK_M,
    TERMINAL_KINDS,
    Criterion,
    EgoTick,
    InfractionEvent,
    InfractionKind,
    OutsideLanes,
    contact_region,
    ego_footprint,
    touching_actors,
)
from sumo_bridge.snapshot import NOTHING, ActorKind, ActorRegion, Control, EgoState, Snapshot

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

END_COMPLETED = "completed"
_NO_CONTACTS = np.zeros(0, np.int64)  # touching, for monitors without contact criteria


class RouteProgress:
    """Tracks how far along the dense route the ego has come (Leaderboard 1.0
    RouteCompletionTest: a route point counts as passed once the ego is beyond it along the
    route direction, however far to the side it is; only points within PROGRESS_WINDOW_M
    ahead are examined each tick). The route is completed, as there, once progress is over
    COMPLETION_PCT % with the ego within COMPLETION_RADIUS_M of the route's end."""

    def __init__(self, route: DenseRoute) -> None:
        self._points = np.asarray(route.points, np.float64)
        self._dir = np.stack([np.cos(route.yaw_rad), np.sin(route.yaw_rad)], axis=1)
        s = np.asarray(route.s_m, np.float64)
        self._s = s
        n = len(s)
        # per route point: end of the progress window, and the deviation search window
        self._ahead_end = np.maximum(np.searchsorted(s, s + PROGRESS_WINDOW_M, "right"),
                                     np.arange(n) + 1)
        self._near_lo = np.searchsorted(s, s - ROUTE_SEARCH_BACK_M)
        self._near_hi = np.maximum(np.searchsorted(s, s + ROUTE_SEARCH_AHEAD_M, "right"),
                                   self._near_lo + 1)
        self.length_m = route.length_m
        self._end = (float(self._points[-1, 0]), float(self._points[-1, 1]))
        self.index = 0
        self.completed = False

    def update(self, position: FloatArray) -> float:
        """Advance with the ego centre (2,) [m]; returns the distance from the route [m]."""
        i = self.index
        rel = position - self._points[i:self._ahead_end[i]]
        along = rel[:, 0] * self._dir[i:self._ahead_end[i], 0] + rel[:, 1] * self._dir[
            i:self._ahead_end[i], 1]
        passed = np.flatnonzero(along > 0.0)
        if len(passed):
            i = self.index = i + int(passed[-1])
        window = self._points[self._near_lo[i]:self._near_hi[i]] - position
        distance = math.sqrt(float((window[:, 0] ** 2 + window[:, 1] ** 2).min()))
        if (100.0 * self._s[i] > COMPLETION_PCT * self.length_m and math.hypot(
                self._end[0] - position[0], self._end[1] - position[1]) < COMPLETION_RADIUS_M):
            self.completed = True
        return distance

    @property
    def completion_pct(self) -> float:
        """Route completion [%] (route progress); 100 once completed."""
        if self.completed:
            return 100.0
        return 100.0 * float(self._s[self.index]) / max(self.length_m, 1e-6)


@dataclass(frozen=True, slots=True)
class RouteOutcome:
    """What a monitored route produced.

    progress_pct [%] route completion (progress); outside_m [m] route progress made outside
    the route's lanes (Leaderboard 1.0's off-lane distance); path (T, 2) [m] ego centre per
    tick; path_outside (T,) whether each tick was outside lanes; end_reason the reason the
    monitor ended the route ("" if it did not)."""

    route_id: str
    length_m: float
    progress_pct: float
    outside_m: float
    events: tuple[InfractionEvent, ...]
    end_reason: str
    ticks: int
    sim_time_s: float
    path: FloatArray
    path_outside: BoolArray
    scenes: tuple[dict[str, Any], ...] = ()  # the world around the ego at events (scene_of)


class RouteMonitor:
    """Runs all criteria each tick; the rollout's TickObserver."""

    def __init__(self, criteria: tuple[type[Criterion], ...] = ALL_CRITERIA) -> None:
        self._criteria_types = criteria
        self._criteria: list[Criterion] = []
        self._events: list[InfractionEvent] = []
        self._path: list[tuple[float, float]] = []
        self._outside_flags: list[bool] = []
        self._outside: list[OutsideLanes] = []
        self._last_tick: EgoTick | None = None
        self.end_reason = ""

    def on_start(self, route: DenseRoute, geometry: MapGeometry, first: Snapshot) -> None:
        if len(route.points) == 0:
            raise ValueError(f"route {route.spec.route_id} has no points")
        self._route = route
        self._criteria = [cls(geometry, route) for cls in self._criteria_types]
        self._outside = [c for c in self._criteria if isinstance(c, OutsideLanes)]
        self._contacts = any(c.needs_contacts for c in self._criteria)
        self._progress = RouteProgress(route)
        self._start_s = first.time_s
        self._prev_pos: FloatArray | None = None
        self._events, self._path, self._outside_flags = [], [], []
        self._scenes: list[dict[str, Any]] = []
        self._last_tick = None
        self.end_reason = ""
        if first.ego is not None:
            self._prev_pos = np.asarray(first.ego.position, np.float64).copy()

    def actor_region(self, tick: int, ego: EgoState) -> ActorRegion:
        """The actors the next :meth:`on_tick` looks at: those that may touch the ego, and
        none when no criterion reads contacts."""
        return contact_region(ego) if self._contacts else NOTHING

    def on_tick(self, snapshot: Snapshot, control: Control) -> str | None:
        ego = snapshot.ego
        if ego is None:
            return None
        pos = np.asarray(ego.position, np.float64)
        step = 0.0 if self._prev_pos is None else float(np.hypot(*(pos - self._prev_pos)))
        distance = self._progress.update(pos)
        footprint = ego_footprint(ego)
        touching = touching_actors(snapshot, footprint) if self._contacts else _NO_CONTACTS
        tick = EgoTick(snapshot, ego, pos, step,
                       snapshot.time_s - self._start_s, self._progress.index, distance,
                       footprint, touching)
        before = len(self._events)
        for criterion in self._criteria:
            self._events.extend(criterion.update(tick))
        for index in range(before, len(self._events)):
            if len(self._scenes) < MAX_SCENES and self._events[index].kind in SCENE_KINDS:
                self._scenes.append(scene_of(snapshot, ego, index))
        self._prev_pos = pos.copy()
        self._last_tick = tick
        self._path.append((float(pos[0]), float(pos[1])))
        self._outside_flags.append(bool(self._outside) and self._outside[0].outside_now)
        self.end_reason = self._end_reason()
        return self.end_reason or None

    def _end_reason(self) -> str:
        if self._progress.completed:
            return END_COMPLETED
        for event in self._events:
            if event.kind in TERMINAL_KINDS:
                return event.kind.value
        return ""

    @property
    def progress_pct(self) -> float:
        """Route completion so far [%]."""
        return self._progress.completion_pct

    @property
    def events(self) -> tuple[InfractionEvent, ...]:
        """The events so far (those a criterion reports only at the end not yet)."""
        return tuple(self._events)

    @property
    def outside_m(self) -> float:
        """Route progress made outside the route's lanes so far [m]."""
        return self._outside[0].outside_m if self._outside else 0.0

    def outcome(self) -> RouteOutcome:
        """Finish the criteria (once) and return the route's result."""
        events = list(self._events)
        if self._last_tick is not None:
            for criterion in self._criteria:
                events.extend(criterion.finish(self._last_tick))
        outside = self._outside
        last = self._last_tick
        return RouteOutcome(
            route_id=self._route.spec.route_id,
            length_m=self._route.length_m,
            progress_pct=self._progress.completion_pct,
            outside_m=outside[0].outside_m if outside else 0.0,
            events=tuple(events),
            end_reason=self.end_reason,
            ticks=len(self._path),
            sim_time_s=0.0 if last is None else last.elapsed_s,
            path=np.asarray(self._path, np.float64).reshape(-1, 2),
            path_outside=np.asarray(self._outside_flags, bool),
            scenes=tuple(self._scenes),
        )


MAX_SCENES = 8  # events per route whose surroundings the record keeps
SCENE_RADIUS_M = 30.0
SCENE_KINDS = frozenset({InfractionKind.COLLISION_PEDESTRIAN, InfractionKind.COLLISION_VEHICLE,
                         InfractionKind.COLLISION_STATIC, InfractionKind.RED_LIGHT,
                         InfractionKind.STOP_SIGN, InfractionKind.ROUTE_DEVIATION,
                         InfractionKind.AGENT_BLOCKED})


def scene_of(snapshot: Snapshot, ego: EgoState, event: int) -> dict[str, Any]:
    """The ego and the actors of the snapshot within SCENE_RADIUS_M of it at an event's
    tick, rounded for a record: {"event": index, "tick", "ego": [x, y, yaw, length, width],
    "actors": [[id, kind, x, y, yaw, length, width], ...]} (the actors the tick read: those
    the agent, the sensors and the criteria look at)."""
    actors = snapshot.actors
    rows = []
    if len(actors):
        near = np.flatnonzero(np.hypot(*(actors.position - ego.position).T) < SCENE_RADIUS_M)
        for i in near.tolist():
            rows.append([actors.ids[i], ActorKind(int(actors.kind[i])).name.lower(),
                         *(round(float(v), 2) for v in (*actors.position[i], actors.yaw_rad[i],
                                                         actors.size[i][0], actors.size[i][1]))])
    return {"event": event, "tick": snapshot.tick,
            "ego": [round(float(v), 2) for v in (*ego.position, ego.yaw_rad, ego.length_m,
                                                 ego.width_m)],
            "actors": rows}
