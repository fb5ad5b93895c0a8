"""Nudging past a parked obstacle that blocks part of the ego's lane.

A static actor (ActorKind.STATIC, the scenario's parked obstacle) in the route corridor
ahead shifts the expert's path sideways just enough to clear it (left when the obstacle
sits right of the path, else right), ramped in and out with a smoothstep, never more
than MAX_NUDGE_M. Traffic in the shifted path is then handled by the normal leader
logic, so the expert waits for oncoming cars before it passes. Not in junctions.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pipeline.expert.hazards import RouteIndex, actors_near
from sumo_bridge.snapshot import ActorKind, Snapshot

FloatArray = npt.NDArray[np.float64]

NUDGE_LOOKAHEAD_M = 35.0  # ours: obstacles this far ahead are planned around
NUDGE_MARGIN_M = 0.5  # ours: lateral clearance kept to the obstacle
MAX_NUDGE_M = 2.5  # ours: larger shifts would leave the road; the expert waits instead
RAMP_IN_M = 12.0  # ours: length of the sideways move before the obstacle
RAMP_OUT_M = 10.0  # ours: and back after it
MIN_RAMP_M = 4.0  # ours: shortest sideways move (when the nudge starts close behind)
BEHIND_M = 30.0  # ours: the shifted band must be free of moving cars this far back
BESIDE_SLACK_M = 10.0  # ours: cars checked within BEHIND_M + the ego's length + this of it
CLEAR_BEFORE_M = 4.0  # ours: fully shifted this far before the obstacle's rear


def beside_radius_m(ego_length_m: float) -> float:
    """Cars farther than this [m] from the ego are not beside it (the band reaches BEHIND_M
    back along the path and the ego's length ahead; the slack covers the shift, the widths
    and the ego's offset from its path)."""
    return BEHIND_M + ego_length_m + BESIDE_SLACK_M


def actor_radius_m(ego_length_m: float) -> float:
    """Actors farther than this [m] from the ego are never looked at by the nudger."""
    return max(NUDGE_LOOKAHEAD_M + ego_length_m, beside_radius_m(ego_length_m))


def _smoothstep(t: FloatArray) -> FloatArray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


class Nudger:
    """Keeps the base route points and writes shifted ones into ``index.points``."""

    def __init__(self, index: RouteIndex) -> None:
        self.index = index
        self.base = index.points.copy()
        route = index.route
        self._normal = np.stack([-np.sin(route.yaw_rad), np.cos(route.yaw_rad)], axis=1)
        self._along = np.stack([np.cos(route.yaw_rad), np.sin(route.yaw_rad)], axis=1)
        self._internal = np.array([lane.startswith(":") for lane in route.lane_ids])
        self._shift = np.zeros(len(self.base))
        self.handled: set[str] = set()

    def update(self, snap: Snapshot, s_ego: float) -> bool:
        """Plan around new obstacles ahead; True when the path changed."""
        assert snap.ego is not None
        actors, ego = snap.actors, snap.ego
        static = [k for k in np.flatnonzero(actors.of_kind(ActorKind.STATIC))
                  if actors.ids[k] not in self.handled]
        changed = False
        for k in static:
            rel = actors.position[k] - ego.position
            if float(rel @ rel) > (NUDGE_LOOKAHEAD_M + ego.length_m) ** 2:
                continue
            lat, s = self.index.project(actors.position[k][None], s_ego, s_ego + NUDGE_LOOKAHEAD_M)
            i = self.index.index_at(float(s[0]))
            if s[0] <= s_ego or lat[0] > 0.5 * ego.width_m + actors.size[k, 1] or \
                    self._internal[max(i - 15, 0): i + 15].any():
                continue
            signed = float((actors.position[k] - self.base[i]) @ self._normal[i])
            # each corner's side of the path where the path passes it: on a curve, or for
            # an obstacle standing askew, the corners reach farther than its centre says
            side, s_lo, s_hi = self._corners_beside(snap, int(k), s_ego)
            need = 0.5 * ego.width_m + NUDGE_MARGIN_M
            shift = float(side.max()) + need if signed <= 0 else float(side.min()) - need
            if abs(shift) > MAX_NUDGE_M or shift * signed > 0 or abs(shift) < 1e-3:
                self.handled.add(actors.ids[k])
                continue
            if self._traffic_beside(snap, s_ego, shift):
                continue  # wait behind the obstacle and try again next tick
            self.handled.add(actors.ids[k])
            self._add(s_lo, s_hi, shift, s_ego)
            changed = True
        if changed:
            self.index.points[:] = self.base + self._normal * self._shift[:, None]
            self.index.path_changed()
        return changed

    def _corners_beside(self, snap: Snapshot, k: int,
                        s_ego: float) -> tuple[FloatArray, float, float]:
        """Signed offsets (4,) [m] (left positive) of actor k's corners from the base path
        at the path points nearest them, and the arc lengths [m] the corners span (each
        corner's nearest point's, plus how far along the path beyond it the corner lies)."""
        actors = snap.actors
        c, s = np.cos(actors.yaw_rad[k]), np.sin(actors.yaw_rad[k])
        half_l, half_w = 0.5 * actors.size[k, 0], 0.5 * actors.size[k, 1]
        offsets = np.array([[half_l, half_w], [half_l, -half_w], [-half_l, -half_w],
                            [-half_l, half_w]])
        corners = actors.position[k] + offsets @ np.array([[c, s], [-s, c]])
        lo = self.index.index_at(s_ego)
        hi = self.index.index_at(s_ego + NUDGE_LOOKAHEAD_M + float(actors.size[k, 0])) + 1
        base = self.base[lo:hi]
        j = lo + ((corners[:, None, :] - base[None]) ** 2).sum(axis=2).argmin(axis=1)
        rel = corners - self.base[j]
        side = (rel * self._normal[j]).sum(axis=1)
        arc = self.index.s_m[j] + (rel * self._along[j]).sum(axis=1)  # between route points
        return side, float(arc.min()), float(arc.max())

    def _traffic_beside(self, snap: Snapshot, s_ego: float, shift: float) -> bool:
        """Moving vehicles in the shifted lane band from BEHIND_M behind to beside the ego."""
        assert snap.ego is not None
        actors = snap.actors
        cars = actors_near(snap, actors.of_kind(ActorKind.VEHICLE) & (actors.speed_mps > 1.0),
                           beside_radius_m(snap.ego.length_m))
        if not len(cars):
            return False
        lo = self.index.index_at(s_ego - BEHIND_M)
        hi = self.index.index_at(s_ego + snap.ego.length_m) + 1
        band = self.base[lo:hi] + self._normal[lo:hi] * shift
        d = np.linalg.norm(actors.position[cars][:, None, :] - band[None], axis=2).min(axis=1)
        return bool(np.any(d < 0.5 * snap.ego.width_m + 0.5 * actors.size[cars, 1] + 0.4))

    def _add(self, s_rear: float, s_front: float, shift: float, s_ego: float) -> None:
        """Shift the path by ``shift`` [m] alongside the obstacle spanning arc lengths
        s_rear..s_front [m], ramped in before it and out after it."""
        s = self.index.s_m
        start = s_rear - CLEAR_BEFORE_M
        end = s_front + 2.0
        ramp_in = max(min(RAMP_IN_M, start - s_ego - 1.0), MIN_RAMP_M)  # late: move sooner
        w = np.minimum(_smoothstep((s - (start - ramp_in)) / ramp_in),
                       _smoothstep(((end + RAMP_OUT_M) - s) / RAMP_OUT_M))
        profile = shift * w
        self._shift = np.where(np.abs(profile) > np.abs(self._shift), profile, self._shift)
