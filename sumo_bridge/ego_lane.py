"""Which lane of its route the ego is on, for SUMO's map of where the ego is.

SUMO learns the ego's pose from ``moveToXY`` and keeps the ego on one lane. Left to its
own route matching, it takes the nearest lane of the route's edges and, inside a
junction, the internal lane of only the first connection between two route edges. On
maps with one internal edge per lane (CARLA's towns import so) a straight or turning ego
in a second lane is then held on the first lane's path through the junction, and a turn
that sweeps over a lane without any onward connection (a CARLA "bidirectional" lane) is
held on that lane: SUMO's drivers then see the ego where it is not, and drive into it
where it is.

:class:`EgoLanes` picks the lane the ego's front bumper is on itself, among the lanes its
route can use on SUMO's current route edge and the next one: the lanes of the current
edge that lead on to the next, every internal lane of those connections, and the lanes
of the next edge. No farther: a route may come back over or under the ego's road on a
bridge (CARLA's Town04), and its lanes there lie near the ego on the map.
The nearest centreline wins, among lanes heading within 90 degrees of the ego, each
radian of heading off the ego's counting a metre (lanes fanning out of one lane). The
session hands that lane to moveToXY, which keeps a vehicle's route where the lane lies
on it.
"""

from __future__ import annotations

import math

import libsumo
import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry

FloatArray = npt.NDArray[np.float64]
ON_LANE_M = 4.0  # ours: a front farther than this from every candidate is off its route
MAX_TURN_RAD = 0.5 * math.pi  # ours: lanes heading further from the ego's yaw do not count
HEADING_WEIGHT_M = 1.0  # ours: a lane heading 1 rad off the ego's yaw counts 1 m farther
FAST_OFFSET_M = 1.0  # ours: the fast path keeps a lane within this of its centreline...
FAST_TURN_RAD = 0.3  # ...heading within this of it...
FAST_END_M = 6.0  # ...and farther than this from its end


class _Table:
    """The centreline segments of a set of lanes, stacked for one vectorised projection."""

    def __init__(self, lane_ids: tuple[str, ...], lines: list[FloatArray]) -> None:
        self.lane_ids = lane_ids
        starts = np.concatenate([line[:-1] for line in lines]) if lines else np.zeros((0, 2))
        ends = np.concatenate([line[1:] for line in lines]) if lines else np.zeros((0, 2))
        self.start, self.delta = starts, ends - starts
        self.len2 = np.maximum(np.einsum("ij,ij->i", self.delta, self.delta), 1e-12)
        self.heading = np.arctan2(self.delta[:, 1], self.delta[:, 0])
        self.lane_of = np.repeat(np.arange(len(lines)), [len(line) - 1 for line in lines])
        # per segment, as plain floats for the fast path: start, delta, length^2, heading,
        # the lane's next segment (-1 at its end) and the lane's length after the segment
        self.segments = [(float(a[0]), float(a[1]), float(d[0]), float(d[1]), float(n), float(h))
                         for a, d, n, h in zip(starts, self.delta, self.len2, self.heading,
                                               strict=True)]
        self.next_of: list[int] = []
        self.after_m: list[float] = []
        for line in lines:
            lengths = np.hypot(*np.diff(line, axis=0).T)
            first = len(self.next_of)
            self.next_of += [*range(first + 1, first + len(lengths)), -1]
            self.after_m += (lengths[::-1].cumsum()[::-1] - lengths).tolist()


class EgoLanes:
    """The lanes a route's window can use, and which of them the ego is on."""

    def __init__(self, geometry: MapGeometry) -> None:
        self._lines = {lane.id: lane.centreline for lane in geometry.lanes
                       if len(lane.centreline) >= 2}
        self._links: dict[str, tuple[tuple[str, str], ...]] = {}  # lane: (to lane, via lane)
        self._tables: dict[tuple[str, ...], _Table] = {}
        self._last: tuple[_Table, int] | None = None  # the last pick's table and segment
        self._last_pose: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        self._last_lane: str | None = None

    def pick(self, edges: tuple[str, ...], x: float, y: float, yaw_rad: float) -> str | None:
        """The lane (id) the point (x, y) heading ``yaw_rad`` lies on, among the lanes that
        ``edges`` (SUMO's current route edge and the next one) can use: the nearest
        centreline segment heading within 90 degrees of the ego; None when none is within
        ON_LANE_M (the ego is off its route)."""
        table = self._tables.get(edges)
        if table is None:
            ids = tuple(lane for lane in self.candidates(edges) if lane in self._lines)
            table = self._tables[edges] = _Table(ids, [self._lines[lane] for lane in ids])
        if not len(table.len2):
            return None
        pose = (x, y, yaw_rad)
        if self._last is not None and self._last[0] is table:
            if pose == self._last_pose:  # standing still (at a light, in a queue)
                return self._last_lane
            still = self._same_lane(table, self._last[1], x, y, yaw_rad)
            if still >= 0:
                self._last = (table, still)
                self._last_pose, self._last_lane = pose, table.lane_ids[table.lane_of[still]]
                return self._last_lane
        rx, ry = x - table.start[:, 0], y - table.start[:, 1]
        t = np.clip((rx * table.delta[:, 0] + ry * table.delta[:, 1]) / table.len2, 0.0, 1.0)
        dx, dy = rx - t * table.delta[:, 0], ry - t * table.delta[:, 1]
        dist = np.sqrt(dx * dx + dy * dy)
        turn = np.abs((yaw_rad - table.heading + np.pi) % (2.0 * np.pi) - np.pi)
        # the nearest, and of lanes about as near (a junction's lanes fanning out of one
        # lane) the one heading most nearly as the ego does
        score = np.where(turn < MAX_TURN_RAD, dist + HEADING_WEIGHT_M * turn, np.inf)
        k = int(np.argmin(score))  # the first of equals: lanes in route order
        self._last, self._last_pose = (table, k), pose
        self._last_lane = table.lane_ids[table.lane_of[k]] if dist[k] < ON_LANE_M else None
        return self._last_lane

    def _same_lane(self, table: _Table, k: int, x: float, y: float, yaw_rad: float) -> int:
        """The fast path, most ticks: the segment (k or the next of its lane) the point
        lies on when it is still well inside the normal lane of the last pick: within
        FAST_OFFSET_M of its centreline, heading within FAST_TURN_RAD of it and more than
        FAST_END_M before its end. Every other candidate lies a lane's width away there
        (lanes of the same edge) or beyond the lane's end (the junction's and the next
        edge's), so the full search would pick the same lane. -1 otherwise."""
        if table.lane_ids[table.lane_of[k]].startswith(":"):
            return -1
        for j in (k, table.next_of[k]):
            if j < 0:
                return -1
            x0, y0, dx, dy, len2, heading = table.segments[j]
            t = ((x - x0) * dx + (y - y0) * dy) / len2
            if t > 1.0:
                continue  # beyond this segment: try the next
            t = max(t, 0.0)
            ox, oy = x - x0 - t * dx, y - y0 - t * dy
            turn = abs((yaw_rad - heading + math.pi) % (2.0 * math.pi) - math.pi)
            remaining = (1.0 - t) * math.sqrt(len2) + table.after_m[j]
            if ox * ox + oy * oy < FAST_OFFSET_M ** 2 and turn < FAST_TURN_RAD \
                    and remaining > FAST_END_M:
                return j
            return -1
        return -1

    def candidates(self, edges: tuple[str, ...]) -> tuple[str, ...]:
        """The lanes of ``edges`` that lead on to the next of them (all lanes of the last),
        with the internal lanes of those connections, in route order."""
        out: list[str] = []
        for k, edge in enumerate(edges):
            nxt = edges[k + 1] if k + 1 < len(edges) else None
            for index in range(libsumo.edge.getLaneNumber(edge)):
                lane = f"{edge}_{index}"
                onward = [(to, via) for to, via in self._lane_links(lane)
                          if nxt is None or to.rsplit("_", 1)[0] == nxt]
                if nxt is not None and not onward:
                    continue  # a lane that does not lead on (a turn pocket elsewhere, a dead end)
                out.append(lane)
                for _, via in onward:
                    while via and via not in out:  # a connection's internal lanes, in order
                        out.append(via)
                        via = next((v or to for to, v in self._lane_links(via)), "")
                        via = via if via.startswith(":") else ""
        return tuple(out)

    def _lane_links(self, lane: str) -> tuple[tuple[str, str], ...]:
        links = self._links.get(lane)
        if links is None:
            links = self._links[lane] = tuple(
                (str(link[0]), str(link[4])) for link in libsumo.lane.getLinks(lane))
        return links
