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


class EgoLanes:
    """The lanes a route's window can use, and which of them the ego is on."""

    def __init__(self, geometry: MapGeometry) -> None:
        self._lines = {lane.id: lane.centreline for lane in geometry.lanes
                       if len(lane.centreline) >= 2}
        self._links: dict[str, tuple[tuple[str, str], ...]] = {}  # lane: (to lane, via lane)
        self._tables: dict[tuple[str, ...], _Table] = {}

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
        rx, ry = x - table.start[:, 0], y - table.start[:, 1]
        t = np.clip((rx * table.delta[:, 0] + ry * table.delta[:, 1]) / table.len2, 0.0, 1.0)
        dx, dy = rx - t * table.delta[:, 0], ry - t * table.delta[:, 1]
        dist = np.sqrt(dx * dx + dy * dy)
        turn = np.abs((yaw_rad - table.heading + np.pi) % (2.0 * np.pi) - np.pi)
        # the nearest, and of lanes about as near (a junction's lanes fanning out of one
        # lane) the one heading most nearly as the ego does
        score = np.where(turn < MAX_TURN_RAD, dist + HEADING_WEIGHT_M * turn, np.inf)
        k = int(np.argmin(score))  # the first of equals: lanes in route order
        return table.lane_ids[table.lane_of[k]] if dist[k] < ON_LANE_M else None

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
