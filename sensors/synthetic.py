"""Constructed scenes for the sensor benchmark and tests: a grid town and a busy snapshot.

The grid town has square blocks, two lanes each way (right-hand traffic), sidewalks,
zebra crossings, a signalised junction at every grid node, buildings filling the blocks
and poles and trees along the kerbs. It exists so the sensors can be measured and looked
at without a SUMO net; real towns come from :mod:`networks.registry`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from networks.geometry import (
    Building,
    Junction,
    JunctionKind,
    Lane,
    MapGeometry,
    Marking,
    MarkingKind,
    Prop,
    PropKind,
    SignalLink,
)
from sumo_bridge.snapshot import ActorKind, Actors, Control, EgoState, Snapshot

FloatArray = npt.NDArray[np.float64]

LANE_W = 3.5
LANES = 2  # per direction
SIDEWALK_W = 3.0
HALF_ROAD = LANE_W * LANES
CAR_SIZE = (4.6, 1.9, 1.5)
PED_SIZE = (0.45, 0.55, 1.8)


def _rect(x0: float, y0: float, x1: float, y1: float) -> FloatArray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def _road(a: FloatArray, b: FloatArray, name: str) -> tuple[list[Lane], list[Marking], list]:
    """Lanes, markings and sidewalks of a two-way road from a to b (axis-aligned)."""
    d = (b - a) / np.linalg.norm(b - a)
    left = np.array([-d[1], d[0]])
    length = float(np.linalg.norm(b - a))
    lanes, marks = [], []
    for k in range(LANES):
        off = -(k + 0.5) * LANE_W  # forward lanes on the right
        fwd = np.stack([a + left * off, b + left * off])
        lanes.append(Lane(f"{name}_f_{k}", f"{name}_f", k, fwd, LANE_W, 13.9, length, False))
        back = np.stack([b - left * off, a - left * off])
        lanes.append(Lane(f"{name}_b_{k}", f"{name}_b", k, back, LANE_W, 13.9, length, False))
    for off, kind in ((0.0, MarkingKind.SOLID), (HALF_ROAD, MarkingKind.SOLID),
                      (-HALF_ROAD, MarkingKind.SOLID), (LANE_W, MarkingKind.DASHED),
                      (-LANE_W, MarkingKind.DASHED)):
        marks.append(Marking(kind, np.stack([a + left * off, b + left * off])))
    walks = []
    for sign in (1.0, -1.0):
        inner, outer = left * sign * HALF_ROAD, left * sign * (HALF_ROAD + SIDEWALK_W)
        walks.append(np.stack([a + inner, b + inner, b + outer, a + outer]))
    return lanes, marks, walks


def grid_town(blocks: int = 4, block_m: float = 90.0, seed: int = 0) -> MapGeometry:
    """A (blocks x blocks) grid town; deterministic for a seed."""
    rng = np.random.default_rng(seed)
    lanes: list[Lane] = []
    marks: list[Marking] = []
    walks: list[FloatArray] = []
    crossings: list[FloatArray] = []
    junctions: list[Junction] = []
    buildings: list[Building] = []
    props: list[Prop] = []
    links: list[SignalLink] = []
    gap = HALF_ROAD + SIDEWALK_W
    nodes = [(i * block_m, j * block_m) for i in range(blocks + 1) for j in range(blocks + 1)]
    for n, (x, y) in enumerate(nodes):
        junctions.append(Junction(f"j{n}", JunctionKind.TRAFFIC_LIGHT,
                                  _rect(x - gap, y - gap, x + gap, y + gap), np.array([x, y])))
        for sx in (-1, 1):
            for sy in (-1, 1):
                corner = HALF_ROAD + SIDEWALK_W / 2
                cx, cy = x + sx * corner, y + sy * corner
                walks.append(_rect(cx - SIDEWALK_W / 2, cy - SIDEWALK_W / 2,
                                   cx + SIDEWALK_W / 2, cy + SIDEWALK_W / 2))
    for i in range(blocks + 1):
        for j in range(blocks + 1):
            x, y = i * block_m, j * block_m
            for di, dj in ((1, 0), (0, 1)):
                if i + di > blocks or j + dj > blocks:
                    continue
                a = np.array([x, y]) + np.array([di, dj]) * gap
                b = np.array([x + di * block_m, y + dj * block_m]) - np.array([di, dj]) * gap
                name = f"r{i}_{j}_{'x' if di else 'y'}"
                ln, mk, wk = _road(a, b, name)
                lanes += ln
                marks += mk
                walks += wk
                _crossings_and_signals(a, b, ln, name, crossings, links, marks)
                _kerb_props(a, b, rng, props)
    for i in range(blocks):
        for j in range(blocks):
            _block_buildings(i * block_m + gap + 2, j * block_m + gap + 2,
                             (i + 1) * block_m - gap - 2, (j + 1) * block_m - gap - 2,
                             rng, buildings)
    span = blocks * block_m
    return MapGeometry(
        name="SyntheticGrid", net_path="", bounds=np.array([-gap, -gap, span + gap, span + gap]),
        net_offset=np.zeros(2), lanes=tuple(lanes), junctions=tuple(junctions),
        sidewalks=tuple(walks), crossings=tuple(crossings), markings=tuple(marks),
        buildings=tuple(buildings), props=tuple(props), signal_links=tuple(links),
        stop_zones=())


def _crossings_and_signals(a, b, lanes, name, crossings, links, marks) -> None:
    d = (b - a) / np.linalg.norm(b - a)
    left = np.array([-d[1], d[0]])
    for end, inward in ((a, d), (b, -d)):
        c0, c1 = end + inward * 0.5, end + inward * 4.5
        crossings.append(np.stack([c0 + left * HALF_ROAD, c1 + left * HALF_ROAD,
                                   c1 - left * HALF_ROAD, c0 - left * HALF_ROAD]))
    for lane in lanes:
        if not lane.id.startswith(f"{name}_"):
            continue
        end = lane.centreline[-1]
        fwd = lane.centreline[-1] - lane.centreline[-2]
        fwd = fwd / np.linalg.norm(fwd)
        right = np.array([fwd[1], -fwd[0]])
        stop_c = end - fwd * 5.0
        stop = np.stack([stop_c + right * LANE_W / 2, stop_c - right * LANE_W / 2])
        road_right = stop_c + right * (HALF_ROAD - (lane.index + 0.5) * LANE_W + 0.5)
        head = np.array([*(road_right + fwd * 5.0 - right * (lane.index * LANE_W)), 5.0])
        links.append(SignalLink("tls", len(links), lane.id, "", "", stop, head))


def _kerb_props(a, b, rng, props) -> None:
    d = (b - a) / np.linalg.norm(b - a)
    left = np.array([-d[1], d[0]])
    length = float(np.linalg.norm(b - a))
    yaw = float(np.arctan2(d[1], d[0]))
    for s in np.arange(12.0, length - 8.0, 20.0):
        for sign in (1.0, -1.0):
            p = a + d * s + left * sign * (HALF_ROAD + SIDEWALK_W - 0.5)
            if rng.random() < 0.5:
                props.append(Prop(PropKind.TREE, p, yaw, np.array([2.5, 2.5, 6.0])))
            else:
                props.append(Prop(PropKind.POLE, p, yaw, np.array([0.2, 0.2, 6.0])))


def _block_buildings(x0, y0, x1, y1, rng, buildings) -> None:
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    for bx0, bx1 in ((x0, xm - 1), (xm + 1, x1)):
        for by0, by1 in ((y0, ym - 1), (ym + 1, y1)):
            buildings.append(Building(_rect(bx0, by0, bx1, by1), float(rng.uniform(6.0, 30.0))))


def busy_snapshot(geometry: MapGeometry, seed: int = 0, vehicles: int = 120,
                  pedestrians: int = 25, ego_lane: int = 0, ego_s: float = 20.0) -> Snapshot:
    """A snapshot with the ego on a lane, ``vehicles`` cars spread over all lanes and
    ``pedestrians`` walkers on sidewalks within 30 m of the ego."""
    rng = np.random.default_rng(seed)
    straight = [ln for ln in geometry.lanes if not ln.internal]
    ego_ln = straight[ego_lane % len(straight)]
    ego_xy, ego_yaw = _on_lane(ego_ln, ego_s)
    ids, kinds, pos, yaws, sizes = [], [], [], [], []
    for k in range(vehicles):
        ln = straight[int(rng.integers(len(straight)))]
        s = float(rng.uniform(0.0, ln.length_m))
        xy, yaw = _on_lane(ln, s)
        if np.hypot(*(xy - ego_xy)) < 8.0:
            continue
        ids.append(f"veh{k}")
        kinds.append(ActorKind.VEHICLE)
        pos.append(xy)
        yaws.append(yaw)
        sizes.append(CAR_SIZE)
    walks = [w for w in geometry.sidewalks if np.hypot(*(w.mean(axis=0) - ego_xy)) < 40.0]
    for k in range(pedestrians if walks else 0):
        w = walks[int(rng.integers(len(walks)))]
        lo, hi = w.min(axis=0), w.max(axis=0)
        ids.append(f"ped{k}")
        kinds.append(ActorKind.PEDESTRIAN)
        pos.append(rng.uniform(lo, hi))
        yaws.append(float(rng.uniform(-np.pi, np.pi)))
        sizes.append(PED_SIZE)
    n = len(ids)
    actors = Actors(ids=tuple(ids), kind=np.array(kinds, np.int64).reshape(n),
                    position=np.array(pos).reshape(n, 2), yaw_rad=np.array(yaws).reshape(n),
                    speed_mps=np.zeros(n), size=np.array(sizes).reshape(n, 3),
                    lane_ids=("",) * n, signals=np.zeros(n, np.int64))
    state = rng.integers(0, 3, size=len(geometry.signal_links)).astype(np.int64)
    return Snapshot(tick=0, time_s=0.0, ego=ego_state(ego_xy, ego_yaw), actors=actors,
                    signal_state=state)


def _on_lane(lane: Lane, s: float) -> tuple[FloatArray, float]:
    pts = lane.centreline
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    i = int(np.clip(np.searchsorted(cum, s) - 1, 0, len(seg) - 1))
    t = (s - cum[i]) / max(seg[i], 1e-9)
    d = pts[i + 1] - pts[i]
    return pts[i] + t * d, float(np.arctan2(d[1], d[0]))


def ego_state(position: FloatArray, yaw_rad: float, speed_mps: float = 0.0) -> EgoState:
    """An ego of a mid-size car (4.9 x 2.1 x 1.5 m) at a pose."""
    return EgoState(position=np.asarray(position, dtype=np.float64), yaw_rad=float(yaw_rad),
                    speed_mps=speed_mps, accel_mps2=0.0, steer_angle_rad=0.0, length_m=4.9,
                    width_m=2.1, height_m=1.5, lane_id="", control=Control())
