"""Top-down rasters of a town's flat ground: one semantic class raster, one RGB texture.

The camera warps the RGB raster onto the image plane (the ground is a plane, so that is a
homography), the LiDAR reads the class raster to know where the raised sidewalk is, and
the debug top-down view warps the class raster. Built once per town.

Raster frame: pixel (u, v) (column, row; centres at integers) covers the world point
x = x0 + (u + 0.5) / ppm, y = y1 - (v + 0.5) / ppm: north up, east right.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry, MarkingKind

FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]

MAX_PIXELS_PER_M = 10.0  # enough for 0.15 m lines to cover 1.5 px
MAX_RASTER_PIXELS = 16_000_000  # 48 MB RGB + 16 MB classes per town and process
MARGIN_M = 20.0
LINE_WIDTH_M = 0.15  # painted lane lines
STOP_LINE_WIDTH_M = 0.4
KERB_WIDTH_M = 0.3
DASH_ON_M, DASH_OFF_M = 3.0, 6.0  # dashed lane line pattern (European 3 m / 6 m)
ZEBRA_STRIPE_M = 0.5  # crossing stripes 0.5 m wide, 0.5 m apart
TEXTURE_AMPLITUDE = 6  # +- grey levels of fixed asphalt grain (gives the camera texture)
SHIFT = 4  # cv2 sub-pixel bits
SUB = float(1 << SHIFT)


class GroundClass(enum.IntEnum):
    """Semantic class of a ground cell."""

    TERRAIN = 0
    ROAD = 1
    SIDEWALK = 2
    KERB = 3
    CROSSING = 4  # the white stripes of a zebra crossing
    MARKING = 5  # lane lines
    STOP_LINE = 6
    BUILDING = 7  # building footprint


GROUND_RGB = np.array([
    (92, 100, 78),  # terrain
    (66, 66, 70),  # road
    (138, 136, 130),  # sidewalk
    (176, 174, 166),  # kerb
    (214, 214, 208),  # crossing stripe
    (222, 222, 214),  # lane line
    (230, 230, 224),  # stop line
    (110, 96, 88),  # building footprint (hidden under the walls)
], dtype=np.uint8)


@dataclass(frozen=True, slots=True)
class GroundRaster:
    """classes (H, W) uint8 GroundClass; rgb (H, W, 3) uint8; rgb_half the RGB at half
    resolution (for distant ground); origin (x0, y1) [m]; pixels_per_m."""

    classes: UInt8Array
    rgb: UInt8Array
    rgb_half: UInt8Array
    origin: tuple[float, float]
    pixels_per_m: float

    def world_to_pixel(self, xy: FloatArray) -> FloatArray:
        """World points (N, 2) [m] to raster (u, v) (N, 2) [px]."""
        p = np.asarray(xy, dtype=np.float64)
        u = (p[..., 0] - self.origin[0]) * self.pixels_per_m - 0.5
        v = (self.origin[1] - p[..., 1]) * self.pixels_per_m - 0.5
        return np.stack([u, v], axis=-1)

    def pixel_to_world_matrix(self) -> FloatArray:
        """(3, 3) affine taking homogeneous raster (u, v, 1) to world (x, y, 1)."""
        s = 1.0 / self.pixels_per_m
        return np.array([
            [s, 0.0, self.origin[0] + 0.5 * s],
            [0.0, -s, self.origin[1] - 0.5 * s],
            [0.0, 0.0, 1.0],
        ])

    def classes_at(self, xy: FloatArray) -> UInt8Array:
        """Ground class at world points (N, 2) (terrain outside the raster)."""
        uv = np.rint(self.world_to_pixel(xy)).astype(np.int64)
        h, w = self.classes.shape
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        out = np.full(len(uv), GroundClass.TERRAIN, dtype=np.uint8)
        out[inside] = self.classes[uv[inside, 1], uv[inside, 0]]
        return out


def _pixels(raster_origin: tuple[float, float], ppm: float, pts: FloatArray) -> npt.NDArray:
    """World polyline (N, 2) to cv2 fixed-point int32 (N, 2) with SHIFT fractional bits."""
    u = (pts[:, 0] - raster_origin[0]) * ppm - 0.5
    v = (raster_origin[1] - pts[:, 1]) * ppm - 0.5
    return np.rint(np.stack([u, v], axis=1) * SUB).astype(np.int32)


def _band(pts: FloatArray, width_m: float) -> FloatArray:
    """Polygon (2N, 2) of a band of width_m around a polyline (N, 2)."""
    d = np.diff(pts, axis=0)
    seg_n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    seg_n /= np.maximum(np.linalg.norm(seg_n, axis=1, keepdims=True), 1e-9)
    n = np.empty_like(pts)
    n[0], n[-1] = seg_n[0], seg_n[-1]
    if len(pts) > 2:
        mid = seg_n[:-1] + seg_n[1:]
        n[1:-1] = mid / np.maximum(np.linalg.norm(mid, axis=1, keepdims=True), 1e-9)
    half = width_m / 2.0
    return np.concatenate([pts + n * half, (pts - n * half)[::-1]])


def dashes(pts: FloatArray, on_m: float = DASH_ON_M, off_m: float = DASH_OFF_M) -> list[FloatArray]:
    """Split a polyline (N, 2) into dash polylines of on_m every on_m + off_m metres."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    out = []
    for start in np.arange(0.0, s[-1], on_m + off_m):
        t = np.concatenate([[start], s[(s > start) & (s < start + on_m)],
                            [min(start + on_m, s[-1])]])
        piece = np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], axis=1)
        if len(piece) >= 2:
            out.append(piece)
    return out


def _zebra(polygon: FloatArray) -> list[FloatArray]:
    """White stripe rectangles of a crossing: across the walking direction (the long side
    of the crossing's minimum-area rectangle), ZEBRA_STRIPE_M wide, as wide as the crossing."""
    (cx, cy), (w, h), angle = cv2.minAreaRect(polygon.astype(np.float32))
    a = math.radians(angle)
    ax_w = np.array([math.cos(a), math.sin(a)])
    ax_h = np.array([-math.sin(a), math.cos(a)])
    walk, across, length, width = (ax_w, ax_h, w, h) if w >= h else (ax_h, ax_w, h, w)
    centre = np.array([cx, cy])
    stripes = []
    for t in np.arange(-length / 2.0 + ZEBRA_STRIPE_M / 2.0, length / 2.0, 2.0 * ZEBRA_STRIPE_M):
        c = centre + walk * t
        hw, ha = walk * ZEBRA_STRIPE_M / 2.0, across * width * 0.45
        stripes.append(np.stack([c - hw - ha, c + hw - ha, c + hw + ha, c - hw + ha]))
    return stripes


@dataclass(frozen=True, slots=True)
class _Layer:
    """Polygons (world [m]) painted with one class, and their boxes (N, 4) xmin ymin xmax ymax."""

    value: int
    polygons: tuple[FloatArray, ...]
    boxes: FloatArray

    @staticmethod
    def of(value: int, polygons: list[FloatArray]) -> _Layer:
        polys = tuple(np.asarray(p, dtype=np.float64) for p in polygons if len(p) >= 3)
        boxes = np.array([[*p.min(axis=0), *p.max(axis=0)] for p in polys]).reshape(-1, 4)
        return _Layer(int(value), polys, boxes)

    def within(self, x0: float, y0: float, x1: float, y1: float) -> list[FloatArray]:
        b = self.boxes
        hit = (b[:, 2] >= x0) & (b[:, 0] <= x1) & (b[:, 3] >= y0) & (b[:, 1] <= y1)
        return [self.polygons[i] for i in np.flatnonzero(hit)]


@dataclass(frozen=True, slots=True)
class GroundPrimitives:
    """A town's ground as class layers in paint order; the kerb is derived after
    ``sidewalk_layer`` as sidewalk cells within KERB_WIDTH_M of road cells."""

    layers: tuple[_Layer, ...]
    sidewalk_layer: int


def ground_primitives(geometry: MapGeometry) -> GroundPrimitives:
    """Every ground polygon of a town (lane bands, dashes, zebra stripes precomputed)."""
    solid = [m.polyline for m in geometry.markings if m.kind == MarkingKind.SOLID]
    dashed = [d for m in geometry.markings if m.kind == MarkingKind.DASHED
              for d in dashes(m.polyline)]
    stops = [m.polyline for m in geometry.markings if m.kind == MarkingKind.STOP]
    stops += [s.stop_line for s in geometry.signal_links]
    stops += [z.stop_line for z in geometry.stop_zones]
    layers = (
        _Layer.of(GroundClass.BUILDING, [b.outline for b in geometry.buildings]),
        _Layer.of(GroundClass.ROAD, [j.polygon for j in geometry.junctions]
                  + [_band(ln.centreline, ln.width_m) for ln in geometry.lanes
                     if len(ln.centreline) >= 2]),
        _Layer.of(GroundClass.SIDEWALK, list(geometry.sidewalks)),
        _Layer.of(GroundClass.ROAD, list(geometry.crossings)),
        _Layer.of(GroundClass.CROSSING, [z for c in geometry.crossings if len(c) >= 3
                                         for z in _zebra(c)]),
        _Layer.of(GroundClass.MARKING, [_band(p, LINE_WIDTH_M) for p in solid + dashed
                                        if len(p) >= 2]),
        _Layer.of(GroundClass.STOP_LINE, [_band(p, STOP_LINE_WIDTH_M) for p in stops
                                          if len(p) >= 2]),
    )
    return GroundPrimitives(layers, sidewalk_layer=2)


def render_classes(prims: GroundPrimitives, origin: tuple[float, float], ppm: float,
                   shape: tuple[int, int]) -> UInt8Array:
    """Class raster (H, W) of the window whose top-left pixel centre is at origin + 0.5 px."""
    img = np.zeros(shape, dtype=np.uint8)
    x0, y1 = origin
    x1, y0 = x0 + shape[1] / ppm, y1 - shape[0] / ppm
    for k, layer in enumerate(prims.layers):
        if k == prims.sidewalk_layer:
            road = (img == GroundClass.ROAD).astype(np.uint8)
        for p in layer.within(x0, y0, x1, y1):  # one call each: fillPoly is even-odd
            cv2.fillPoly(img, [_pixels(origin, ppm, p)], layer.value, cv2.LINE_8, SHIFT)
        if k == prims.sidewalk_layer:
            r = max(1, round(KERB_WIDTH_M * ppm))
            near_road = cv2.dilate(road, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
            img[near_road & (img == GroundClass.SIDEWALK)] = GroundClass.KERB
    return img


GRAIN_PERIOD = 64  # the grain pattern repeats every 64 cells
_GRAIN = np.random.default_rng(0).integers(0, 2 * TEXTURE_AMPLITUDE + 1,
                                           size=(GRAIN_PERIOD, GRAIN_PERIOD), dtype=np.uint8)
_GRAIN_LEVELS = 2 * TEXTURE_AMPLITUDE + 1
# Colour of class c under grain g at index c * _GRAIN_LEVELS + g (one uint8: at most 256
# entries): the class colour lifted by the amplitude, minus the grain, saturated at 0 and
# 255; one cv2.LUT table (256,) per channel.
_texture = np.zeros((256, 3), np.uint8)
_texture[:len(GROUND_RGB) * _GRAIN_LEVELS] = np.clip(
    GROUND_RGB.astype(np.int16)[:, None, :] + TEXTURE_AMPLITUDE
    - np.arange(_GRAIN_LEVELS, dtype=np.int16)[None, :, None], 0, 255).reshape(-1, 3)
_TEXTURE_LUTS = tuple(np.ascontiguousarray(_texture[:, c]) for c in range(3))


def textured(classes: UInt8Array, origin: tuple[float, float], ppm: float) -> UInt8Array:
    """RGB (H, W, 3) of a class raster with a fixed +-TEXTURE_AMPLITUDE grain indexed by
    the world cell, so overlapping tiles at one resolution agree pixel for pixel."""
    h, w = classes.shape
    # grain[v, u] = _GRAIN[(v0 + v) % period, (u0 + u) % period]: the pattern rolled, tiled
    u0, v0 = round(origin[0] * ppm), -round(origin[1] * ppm)
    rolled = np.roll(_GRAIN, (-v0 % GRAIN_PERIOD, -u0 % GRAIN_PERIOD), axis=(0, 1))
    grain = np.tile(rolled, (-(-h // GRAIN_PERIOD), -(-w // GRAIN_PERIOD)))[:h, :w]
    index = classes * np.uint8(_GRAIN_LEVELS)
    index += grain
    return np.asarray(cv2.merge([cv2.LUT(index, lut) for lut in _TEXTURE_LUTS]), dtype=np.uint8)


def build_ground_raster(geometry: MapGeometry, max_pixels: int = MAX_RASTER_PIXELS,
                        prims: GroundPrimitives | None = None) -> GroundRaster:
    """Rasterise a town's ground at up to MAX_PIXELS_PER_M within ``max_pixels`` cells."""
    xmin, ymin, xmax, ymax = (float(v) for v in geometry.bounds)
    width_m, height_m = xmax - xmin + 2 * MARGIN_M, ymax - ymin + 2 * MARGIN_M
    ppm = min(MAX_PIXELS_PER_M, math.sqrt(max_pixels / (width_m * height_m)))
    shape = (math.ceil(height_m * ppm), math.ceil(width_m * ppm))
    origin = (xmin - MARGIN_M, ymax + MARGIN_M)
    classes = render_classes(prims or ground_primitives(geometry), origin, ppm, shape)
    rgb = textured(classes, origin, ppm)
    half = np.asarray(cv2.resize(rgb, (shape[1] // 2, shape[0] // 2),
                                 interpolation=cv2.INTER_AREA), dtype=np.uint8)
    return GroundRaster(classes=classes, rgb=rgb, rgb_half=half, origin=origin,
                        pixels_per_m=ppm)


TILE_CELL_M = 32.0  # near tiles are cached per cell of this size
TILE_SPAN_M = 96.0  # each tile covers its cell and one cell around it
TILE_PIXELS_PER_M = 10.0


@dataclass(frozen=True, slots=True)
class GroundTile:
    """A high-resolution RGB window (H, W, 3) of the ground; origin (x0, y1) [m]."""

    rgb: UInt8Array
    origin: tuple[float, float]
    pixels_per_m: float


def render_tile(prims: GroundPrimitives, cell: tuple[int, int]) -> GroundTile:
    """The tile of a cell (i, j): world window centred on the cell, TILE_SPAN_M wide."""
    cx, cy = (cell[0] + 0.5) * TILE_CELL_M, (cell[1] + 0.5) * TILE_CELL_M
    n = round(TILE_SPAN_M * TILE_PIXELS_PER_M)
    origin = (cx - TILE_SPAN_M / 2.0, cy + TILE_SPAN_M / 2.0)
    classes = render_classes(prims, origin, TILE_PIXELS_PER_M, (n, n))
    return GroundTile(textured(classes, origin, TILE_PIXELS_PER_M), origin, TILE_PIXELS_PER_M)


def tile_cell(xy: FloatArray) -> tuple[int, int]:
    """The cell of a world point."""
    return int(math.floor(xy[0] / TILE_CELL_M)), int(math.floor(xy[1] / TILE_CELL_M))
