"""What the sensors see, as arrays: static parts per town (cached) and boxes per snapshot.

Everything solid is a vertical prism: buildings are extruded footprints (kept as wall
segments), everything else is an oriented box (vehicles, pedestrians, props, signal
heads). Camera and LiDAR both read these, so they agree on what exists.
"""

from __future__ import annotations

import functools
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry, PropKind
from sensors.raster import (
    GroundPrimitives,
    GroundRaster,
    GroundTile,
    build_ground_raster,
    ground_primitives,
    render_tile,
    tile_cell,
)
from sumo_bridge.snapshot import ActorKind, Actors, LightState

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

WALL_PIECE_M = 6.0  # walls split so that depth sorting of pieces stays right
PROP_REACH_M = 5.0  # props are smaller than this around their centre
HEAD_SIZE_M = (0.35, 0.35, 1.0)  # signal head box: depth, width, height
KERB_HEIGHT_M = 0.15  # sidewalks are raised by this much (LiDAR)
PEDESTRIAN_SIZE_M = (0.45, 0.5, 1.8)  # fallback when a snapshot has zero sizes
VEHICLE_PALETTE = np.array([
    (200, 40, 40), (40, 80, 190), (230, 230, 230), (30, 30, 32), (150, 150, 155),
    (220, 180, 40), (40, 140, 70), (120, 40, 120), (230, 110, 30), (90, 160, 200),
    (160, 110, 70), (200, 200, 120),
], dtype=np.float64)
CLOTHES_PALETTE = np.array([
    (180, 40, 40), (40, 60, 150), (60, 130, 60), (200, 170, 60), (90, 90, 90),
    (150, 70, 140), (230, 230, 230), (40, 40, 40),
], dtype=np.float64)
FACADE_PALETTE = np.array([
    (170, 150, 130), (150, 120, 100), (190, 180, 160), (120, 110, 105), (160, 160, 170),
    (140, 100, 80), (200, 190, 170),
], dtype=np.float64)
PROP_RGB = {
    PropKind.POLE: (120, 120, 125), PropKind.PARKED_CAR: (110, 120, 140),
    PropKind.TREE: (60, 110, 50), PropKind.STOP_SIGN: (200, 30, 30),
    PropKind.TRAFFIC_LIGHT_POLE: (70, 70, 75),
}
SKIN_RGB = (210, 170, 140)
GLASS_RGB = (40, 50, 60)
HEAD_RGB = (35, 35, 35)


def id_colour(ident: str, palette: FloatArray) -> FloatArray:
    """A stable colour (3,) for an actor id (CRC32, not Python's salted hash)."""
    return palette[_palette_index(ident, len(palette))]


def _row_index(which: npt.NDArray) -> IntArray:
    """Row indices of a mask or an index array. Gathering rows with ``take`` gives what
    fancy indexing gives at a tenth of its cost on the (N, 2) and (N, 3) fields."""
    which = np.asarray(which)
    return np.flatnonzero(which) if which.dtype == np.bool_ else which


@dataclass(frozen=True, slots=True)
class Boxes:
    """N oriented boxes. centre (N, 2) [m]; yaw (N,) [rad]; size (N, 3) [m] length (along
    yaw), width, height; z0 (N,) [m] base height; rgb (N, 3) float 0..255; group (N,)
    painter's group (boxes of one object share it); order (N,) draw order inside a group."""

    centre: FloatArray
    yaw: FloatArray
    size: FloatArray
    z0: FloatArray
    rgb: FloatArray
    group: IntArray
    order: IntArray

    def __len__(self) -> int:
        return len(self.yaw)

    def take(self, which: npt.NDArray) -> Boxes:
        """The boxes selected by a mask or an index array."""
        index = _row_index(which)
        return Boxes(*(getattr(self, f).take(index, axis=0) for f in Boxes.__slots__))

    @staticmethod
    def concat(parts: list[Boxes]) -> Boxes:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Boxes(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), np.zeros(0),
                         np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64))
        offset, groups = 0, []
        for p in parts:
            groups.append(p.group + offset)
            offset += int(p.group.max()) + 1
        def cat(field: str) -> npt.NDArray:
            return np.concatenate([getattr(p, field) for p in parts])

        return Boxes(centre=cat("centre"), yaw=cat("yaw"), size=cat("size"), z0=cat("z0"),
                     rgb=cat("rgb"), group=np.concatenate(groups), order=cat("order"))


GRID_CELL_M = 32.0  # spatial index cell of walls and props


@dataclass(frozen=True, slots=True)
class GridIndex:
    """Items bucketed by a square grid of their centres: ``order`` lists item indices cell
    by cell (row-major), ``starts`` (nx * ny + 1,) the offset of each cell in it."""

    x0: float
    y0: float
    nx: int
    ny: int
    order: IntArray
    starts: IntArray

    @staticmethod
    def of(centres: FloatArray) -> GridIndex:
        c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
        lo = c.min(axis=0) if len(c) else np.zeros(2)
        ij = np.floor((c - lo) / GRID_CELL_M).astype(np.int64)
        nx, ny = (int(v) + 1 for v in (ij.max(axis=0) if len(c) else (0, 0)))
        cell = ij[:, 1] * nx + ij[:, 0]
        order = np.argsort(cell, kind="stable")
        starts = np.searchsorted(cell[order], np.arange(nx * ny + 1))
        return GridIndex(float(lo[0]), float(lo[1]), nx, ny, order, starts)

    def cells(self, xy: FloatArray, radius_m: float) -> tuple[int, int, int, int]:
        """The cell range (i0, i1, j0, j1) within radius_m of xy (empty if i1 < i0)."""
        i0 = max(0, math.floor((xy[0] - radius_m - self.x0) / GRID_CELL_M))
        i1 = min(self.nx - 1, math.floor((xy[0] + radius_m - self.x0) / GRID_CELL_M))
        j0 = max(0, math.floor((xy[1] - radius_m - self.y0) / GRID_CELL_M))
        j1 = min(self.ny - 1, math.floor((xy[1] + radius_m - self.y0) / GRID_CELL_M))
        return i0, i1, j0, j1

    def near(self, xy: FloatArray, radius_m: float) -> IntArray:
        """Indices of the items in cells within radius_m of xy (a superset of those
        within radius_m; callers still test exactly)."""
        return self.in_cells(self.cells(xy, radius_m))

    def in_cells(self, cells: tuple[int, int, int, int]) -> IntArray:
        """Indices of the items in a cell range, cell by cell."""
        i0, i1, j0, j1 = cells
        if i1 < i0 or j1 < j0:
            return np.zeros(0, np.int64)
        rows = [self.order[self.starts[j * self.nx + i0]:self.starts[j * self.nx + i1 + 1]]
                for j in range(j0, j1 + 1)]
        return np.concatenate(rows)


@dataclass(frozen=True, slots=True)
class Walls:
    """S vertical wall pieces of buildings: p0, p1 (S, 2) [m] in counter-clockwise outline
    order; height (S,) [m]; rgb (S, 3); derived: mid (S, 2) [m] midpoints, normal (S, 2)
    unit outward normals (right of p0 -> p1), half_len (S,) [m]."""

    p0: FloatArray
    p1: FloatArray
    height: FloatArray
    rgb: FloatArray
    mid: FloatArray
    normal: FloatArray
    half_len: FloatArray

    @staticmethod
    def of(p0: FloatArray, p1: FloatArray, height: FloatArray, rgb: FloatArray) -> Walls:
        d = p1 - p0
        length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        normal = np.stack([d[:, 1], -d[:, 0]], 1) / length[:, None]
        return Walls(p0, p1, height, rgb, (p0 + p1) / 2.0, normal, length / 2.0)

    def take(self, which: npt.NDArray) -> Walls:
        """The wall pieces selected by a mask or an index array."""
        index = _row_index(which)
        return Walls(*(getattr(self, f).take(index, axis=0) for f in Walls.__slots__))


@dataclass(frozen=True, slots=True)
class SignalHeads:
    """K traffic-light heads in G groups (a group shows one state): position (K, 3) [m]
    head centre; yaw (K,) direction the lamps face [rad]; link_head (L,) the group of each
    entry of ``signal_links``; group (K,) the group of each head."""

    position: FloatArray
    yaw: FloatArray
    link_head: IntArray
    group: IntArray


@dataclass(frozen=True, slots=True)
class StaticScene:
    """The per-town part: ground rasters, walls, props as boxes, signal heads; the ground
    primitives, and small caches of high-resolution near-ground tiles (see near_tile)
    and of the last wall and prop selections (walls_near, props_near)."""

    ground: GroundRaster
    walls: Walls
    props: Boxes
    heads: SignalHeads
    prims: GroundPrimitives
    tiles: dict[tuple[int, int], GroundTile]
    wall_index: GridIndex
    prop_index: GridIndex
    walls_cache: dict[tuple[int, int, int, int], Walls]
    props_cache: dict[tuple[int, int, int, int], Boxes]

    def walls_near(self, xy: FloatArray, radius_m: float) -> Walls:
        """Wall pieces in grid cells within radius_m (+ the longest half piece) of xy."""
        cells = self.wall_index.cells(xy, radius_m + WALL_PIECE_M / 2.0)
        return _kept(self.walls_cache, cells, NEARBY_CACHE,
                     lambda: self.walls.take(self.wall_index.in_cells(cells)))

    def props_near(self, xy: FloatArray, radius_m: float) -> Boxes:
        """Prop boxes in grid cells within radius_m (+ PROP_REACH_M) of xy."""
        cells = self.prop_index.cells(xy, radius_m + PROP_REACH_M)
        return _kept(self.props_cache, cells, NEARBY_CACHE,
                     lambda: self.props.take(self.prop_index.in_cells(cells)))


_Key = TypeVar("_Key")
_Value = TypeVar("_Value")


def _kept(cache: dict[_Key, _Value], key: _Key, limit: int,
          make: Callable[[], _Value]) -> _Value:
    """``cache[key]``, made on first use; beyond ``limit`` entries the oldest goes. For
    pure functions of the town and the key only (tiles, wall and prop selections: the
    LiDAR's two half sweeps ask for the same place), whose values nobody writes into."""
    hit = cache.get(key)
    if hit is None:
        hit = make()
        if len(cache) >= limit:
            cache.pop(next(iter(cache)))
        cache[key] = hit
    return hit


def _walls(geometry: MapGeometry) -> Walls:
    p0s, p1s, hs, rgbs = [], [], [], []
    for i, b in enumerate(geometry.buildings):
        ring = np.asarray(b.outline, dtype=np.float64)
        if len(ring) > 2 and np.allclose(ring[0], ring[-1]):
            ring = ring[:-1]
        a, c = ring, np.roll(ring, -1, axis=0)
        length = np.linalg.norm(c - a, axis=1)
        pieces = np.maximum(1, np.ceil(length / WALL_PIECE_M)).astype(np.int64)
        seg = np.repeat(np.arange(len(a)), pieces)
        k = np.arange(len(seg)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
        t0, t1 = k / pieces[seg], (k + 1) / pieces[seg]
        d = c[seg] - a[seg]
        p0s.append(a[seg] + d * t0[:, None])
        p1s.append(a[seg] + d * t1[:, None])
        hs.append(np.full(len(seg), b.height_m))
        rgbs.append(np.tile(FACADE_PALETTE[i % len(FACADE_PALETTE)], (len(seg), 1)))
    if not p0s:
        return Walls.of(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)))
    return Walls.of(np.concatenate(p0s), np.concatenate(p1s), np.concatenate(hs),
                    np.concatenate(rgbs))


def _box_rows(rows: list[tuple]) -> Boxes:
    """Boxes from rows (cx, cy, yaw, l, w, h, z0, rgb, group, order)."""
    if not rows:
        return Boxes.concat([])
    cols = list(zip(*rows, strict=True))
    return Boxes(
        centre=np.stack([np.asarray(cols[0], float), np.asarray(cols[1], float)], axis=1),
        yaw=np.asarray(cols[2], float), size=np.stack([np.asarray(c, float) for c in cols[3:6]], 1),
        z0=np.asarray(cols[6], float), rgb=np.asarray(cols[7], float).reshape(-1, 3),
        group=np.asarray(cols[8], np.int64), order=np.asarray(cols[9], np.int64))


def _props(geometry: MapGeometry) -> Boxes:
    """Props as boxes: trees are a trunk and a crown, stop signs a pole and a plate."""
    rows: list[tuple] = []
    for g, p in enumerate(geometry.props):
        (x, y), yaw = p.position, p.yaw_rad
        length, width, height = (float(v) for v in p.size)
        rgb = PROP_RGB.get(p.kind, (120, 120, 120))
        if p.kind == PropKind.TREE:
            rows.append((x, y, yaw, 0.3, 0.3, height * 0.45, 0.0, (90, 65, 40), g, 0))
            rows.append((x, y, yaw, length, width, height * 0.6, height * 0.4, rgb, g, 1))
        elif p.kind == PropKind.STOP_SIGN:
            rows.append((x, y, yaw, 0.08, 0.08, height - 0.75, 0.0, (150, 150, 150), g, 0))
            rows.append((x, y, yaw, 0.05, 0.75, 0.75, height - 0.75, rgb, g, 1))
        else:
            rows.append((x, y, yaw, length, width, height, 0.0, rgb, g, 0))
    return _box_rows(rows)


FAR_HEAD_BEYOND_M = 2.0  # far-side copy: this far past the junction's exit
MIN_FAR_DEPTH_M = 3.0  # junctions shallower than this get no far-side copy


def _heads(geometry: MapGeometry) -> SignalHeads:
    """Heads grouped by hanging position, lamps facing against the from_lane's end; each
    group also gets a copy across the junction (far-right corner, at the depth of its
    longest straight-ahead connection), so a car waiting at the stop line still sees it."""
    lanes = {ln.id: ln.centreline for ln in geometry.lanes if len(ln.centreline) >= 2}
    keyed: dict[tuple[int, int, int], list[int]] = {}
    for i, link in enumerate(geometry.signal_links):
        hx, hy, hz = (int(v) for v in np.rint(np.asarray(link.head_position) * 10.0))
        keyed.setdefault((hx, hy, hz), []).append(i)
    pos, yaw, group = [], [], []
    link_head = np.zeros(len(geometry.signal_links), dtype=np.int64)
    for g, members in enumerate(keyed.values()):
        link_head[members] = g
        first = geometry.signal_links[members[0]]
        p = np.asarray(first.head_position, dtype=np.float64)
        line = lanes.get(first.from_lane)
        d = np.array([1.0, 0.0]) if line is None else line[-1] - line[-2]
        d = d / max(float(np.linalg.norm(d)), 1e-9)
        pos.append(p)
        yaw.append(float(np.arctan2(-d[1], -d[0])))  # facing oncoming traffic
        group.append(g)
        vias = [lanes[geometry.signal_links[i].via_lane] for i in members
                if geometry.signal_links[i].via_lane in lanes]
        depth = max((float(np.dot(v[-1] - v[0], d)) for v in vias), default=0.0)
        if depth >= MIN_FAR_DEPTH_M:
            pos.append(p + np.array([*(d * (depth + FAR_HEAD_BEYOND_M)), 0.0]))
            yaw.append(yaw[-1])
            group.append(g)
    return SignalHeads(position=np.array(pos, dtype=np.float64).reshape(-1, 3),
                       yaw=np.array(yaw, dtype=np.float64), link_head=link_head,
                       group=np.array(group, dtype=np.int64))


def build_static_scene(geometry: MapGeometry) -> StaticScene:
    """Everything the sensors need from a town that does not change with time."""
    prims = ground_primitives(geometry)
    walls, props = _walls(geometry), _props(geometry)
    return StaticScene(ground=build_ground_raster(geometry, prims=prims),
                       walls=walls, props=props, heads=_heads(geometry),
                       prims=prims, tiles={}, wall_index=GridIndex.of(walls.mid),
                       walls_cache={}, props_cache={},
                       prop_index=GridIndex.of(props.centre))


TILE_CACHE = 9  # tiles kept per town (a 3 x 3 neighbourhood of cells)
NEARBY_CACHE = 4  # wall / prop selections kept per town (a few places and radii)


def near_tile(scene: StaticScene, xy: FloatArray) -> GroundTile:
    """The high-resolution ground tile around a world point (rendered on first use; a tile
    is a pure function of the town and its cell, so caching changes no output)."""
    cell = tile_cell(xy)
    return _kept(scene.tiles, cell, TILE_CACHE, lambda: render_tile(scene.prims, cell))


_CACHE: dict[int, tuple[MapGeometry, StaticScene]] = {}
_CACHE_SIZE = 2


def static_scene(geometry: MapGeometry) -> StaticScene:
    """:func:`build_static_scene`, memoised per geometry object (a pure cache: the scene is
    a function of the frozen geometry)."""
    hit = _CACHE.get(id(geometry))
    if hit is not None and hit[0] is geometry:
        return hit[1]
    scene = build_static_scene(geometry)
    if len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[id(geometry)] = (geometry, scene)
    return scene


_HEAD_RANK = np.array([1, 2, 3, 0])  # by LightState value: RED, YELLOW, GREEN, OFF
_RANK_STATE = np.array([LightState.OFF, LightState.RED, LightState.YELLOW, LightState.GREEN])


def group_states(heads: SignalHeads, signal_state: IntArray) -> IntArray:
    """LightState (G,) per head group: green if any of its links is green, else yellow if
    any is yellow, else red if any is red, else off (also when the snapshot lacks them)."""
    state = np.asarray(signal_state, dtype=np.int64)
    n = min(len(state), len(heads.link_head))
    groups = int(heads.group.max()) + 1 if len(heads.group) else 0
    rank = np.zeros(groups, dtype=np.int64)
    np.maximum.at(rank, heads.link_head[:n], _HEAD_RANK[np.clip(state[:n], 0, 3)])
    return _RANK_STATE[rank]


def head_states(heads: SignalHeads, signal_state: IntArray) -> IntArray:
    """LightState (K,) per head: its group's state (:func:`group_states`)."""
    return group_states(heads, signal_state)[heads.group]


@functools.lru_cache(maxsize=1 << 16)
def _palette_index(ident: str, size: int) -> int:
    return zlib.crc32(ident.encode()) % size


def actor_boxes(actors: Actors, detailed: bool, near_xy: FloatArray | None = None,
                radius_m: float = np.inf) -> Boxes:
    """Boxes of the actors within ``radius_m`` of ``near_xy`` (vectorised). ``detailed``
    (camera): vehicles get a body and a glass cabin, pedestrians a body and a head;
    otherwise (LiDAR, top-down) one box each, uncoloured (rgb zeros)."""
    keep = np.arange(len(actors))
    if near_xy is not None and len(actors):
        d = np.hypot(*(np.asarray(actors.position, float) - near_xy).T)
        keep = np.flatnonzero(d < radius_m)
    n = len(keep)
    if n == 0:
        return Boxes.concat([])
    size = np.asarray(actors.size, dtype=np.float64)[keep].copy()
    ped = actors.of_kind(ActorKind.PEDESTRIAN)[keep]
    bad = np.any(size <= 0.0, axis=1)
    size[bad & ped] = PEDESTRIAN_SIZE_M
    size[bad & ~ped] = (4.5, 1.8, 1.5)
    centre = np.asarray(actors.position, float)[keep]
    yaw = np.asarray(actors.yaw_rad, float)[keep]
    group = np.arange(n, dtype=np.int64)
    if not detailed:  # geometry only: nothing draws these colours
        return Boxes(centre, yaw, size, np.zeros(n), np.zeros((n, 3)), group,
                     np.zeros(n, np.int64))
    ids = [actors.ids[i] for i in keep]
    rgb = np.array([id_colour(i, CLOTHES_PALETTE if p else VEHICLE_PALETTE)
                    for i, p in zip(ids, ped, strict=True)]).reshape(n, 3)
    body_h = np.where(ped, 0.85, 0.55) * size[:, 2]
    body = Boxes(centre, yaw, np.stack([size[:, 0], size[:, 1], body_h], 1), np.zeros(n), rgb,
                 group, np.zeros(n, np.int64))
    back = np.where(ped, 0.0, -0.08 * size[:, 0])
    top_centre = centre + back[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], 1)
    top_size = np.stack([np.where(ped, 0.25, 0.55 * size[:, 0]),
                         np.where(ped, 0.25, 0.9 * size[:, 1]), size[:, 2] - body_h], 1)
    top_rgb = np.where(ped[:, None], np.array(SKIN_RGB, float), np.array(GLASS_RGB, float))
    top = Boxes(top_centre, yaw, top_size, body_h, top_rgb, group, np.ones(n, np.int64))
    return Boxes(*(np.concatenate([getattr(body, f), getattr(top, f)])
                   for f in ("centre", "yaw", "size", "z0", "rgb", "group", "order")))


_HEAD_BOXES: dict[int, tuple[SignalHeads, Boxes]] = {}  # id(heads) -> (heads, boxes)


def head_boxes(heads: SignalHeads) -> Boxes:
    """Signal heads as dark boxes (lamps are drawn by the camera on their front face);
    static, so built once per SignalHeads object (read-only arrays)."""
    hit = _HEAD_BOXES.get(id(heads))
    if hit is not None and hit[0] is heads:
        return hit[1]
    boxes = _build_head_boxes(heads)
    for f in Boxes.__slots__:
        getattr(boxes, f).setflags(write=False)
    if len(_HEAD_BOXES) >= 8:  # towns rendered in one process: a handful
        _HEAD_BOXES.clear()
    _HEAD_BOXES[id(heads)] = (heads, boxes)
    return boxes


def _build_head_boxes(heads: SignalHeads) -> Boxes:
    n = len(heads.yaw)
    d, w, h = HEAD_SIZE_M
    return Boxes(heads.position[:, :2].copy(), heads.yaw.copy(), np.tile([d, w, h], (n, 1)),
                 heads.position[:, 2] - h / 2.0, np.tile(np.array(HEAD_RGB, float), (n, 1)),
                 np.arange(n, dtype=np.int64), np.zeros(n, np.int64))


def box_corners(boxes: Boxes) -> FloatArray:
    """Corners (N, 8, 3) [m]: bottom 0..3 then top 4..7, counter-clockwise from rear-right."""
    c, s = np.cos(boxes.yaw), np.sin(boxes.yaw)
    hl, hw = boxes.size[:, 0] / 2.0, boxes.size[:, 1] / 2.0
    lx = np.array([-1.0, 1.0, 1.0, -1.0])[None, :] * hl[:, None]
    ly = np.array([-1.0, -1.0, 1.0, 1.0])[None, :] * hw[:, None]
    x = boxes.centre[:, 0:1] + lx * c[:, None] - ly * s[:, None]
    y = boxes.centre[:, 1:2] + lx * s[:, None] + ly * c[:, None]
    z0 = np.repeat(boxes.z0[:, None], 4, axis=1)
    z1 = z0 + boxes.size[:, 2:3]
    bottom = np.stack([x, y, z0], axis=-1)
    top = np.stack([x, y, z1], axis=-1)
    return np.concatenate([bottom, top], axis=1)
