"""Buildings and static props of a built-in town, placed deterministically from its net.

Everything is placed relative to the sidewalks of the built net: buildings fill the
frontage behind each sidewalk, set back from it; street-light poles, trees and parked
cars stand in the strip between sidewalk and building line; stop signs and signal poles
stand at the stop lines. An occupancy raster of roads, sidewalks and junctions keeps
every footprint off the carriageway and buildings apart from each other.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from networks.frames import yaw_to_sumo_angle
from networks.geometry import FloatArray, PropKind, SignalLink, StopZone
from networks.geometry_build import _RawLane, build_geometry, read_net
from networks.polylines import band_polygon, offset_polyline, parse_shape
from networks.spec import Furniture, TownSpec

RASTER_M = 0.5  # occupancy raster resolution
RASTER_MARGIN_M = 80.0  # room around the net's bounds for roadside buildings
BUILDING_CLEARANCE_M = 1.0  # buildings keep this far from any road, walk or other building
POLE_OFFSET_M = 1.0  # street lights in the verge, 1 m behind the sidewalk (> 2 raster cells)
TREE_OFFSET_M = 1.6
PARKED_CAR_OFFSET_M = 2.8  # centre of a car parked in the verge behind the sidewalk
PARKED_CAR_SIZE_M = (4.5, 1.9, 1.5)  # a mid-size car, l, w, h
STOP_SIGN_SIZE_M = (0.2, 0.8, 2.2)
SIGNAL_POLE_SIZE_M = (0.3, 0.3, 5.5)
POLE_SIZE_M = (0.3, 0.3, 7.0)
TREE_SIZE_M = (1.5, 1.5, 6.0)
BUILDING_COLOUR = "0.60,0.55,0.50"


@dataclass(frozen=True, slots=True)
class PlacedProp:
    """A prop to write: kind, centre (x, y) [m], yaw [rad], size (l, w, h) [m]."""

    kind: PropKind
    x: float
    y: float
    yaw_rad: float
    size: tuple[float, float, float]


class _Raster:
    """Boolean occupancy grid over the town; polygons are (K, 2) world points [m]."""

    def __init__(self, bounds: FloatArray) -> None:
        self.origin = bounds[:2] - RASTER_MARGIN_M
        span = bounds[2:] - bounds[:2] + 2 * RASTER_MARGIN_M
        self.grid = np.zeros((int(span[1] / RASTER_M) + 1, int(span[0] / RASTER_M) + 1),
                             dtype=np.uint8)

    def _pixels(self, poly: FloatArray) -> np.ndarray:
        return np.round((poly - self.origin) / RASTER_M).astype(np.int32)

    def fill(self, poly: FloatArray) -> None:
        cv2.fillPoly(self.grid, [self._pixels(poly)], 1)

    def free(self, poly: FloatArray) -> bool:
        px = self._pixels(poly)
        lo, hi = px.min(axis=0), px.max(axis=0) + 1
        if (lo < 0).any() or hi[0] > self.grid.shape[1] or hi[1] > self.grid.shape[0]:
            return False
        mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), dtype=np.uint8)
        cv2.fillPoly(mask, [px - lo], 1)
        return not (self.grid[lo[1]:hi[1], lo[0]:hi[0]] & mask).any()


def _rectangle(centre: FloatArray, direction: FloatArray, length: float, width: float
               ) -> FloatArray:
    """Counter-clockwise corners (4, 2) of a rectangle aligned with ``direction``."""
    t = direction * 0.5 * length
    n = np.array([-direction[1], direction[0]]) * 0.5 * width
    return np.stack([centre - t - n, centre + t - n, centre + t + n, centre - t + n])


def _occupancy(net_path: Path) -> tuple[_Raster, list[_RawLane]]:
    """Raster of every lane and junction area, plus the sidewalk lanes in id order."""
    net = read_net(net_path)
    raster = _Raster(net.bounds)
    for lane in net.lanes.values():
        if len(lane.shape) >= 2:
            raster.fill(band_polygon(lane.shape, lane.width_m) if lane.function != "walkingarea"
                        else lane.shape)
    for j in net.junctions:
        shape = parse_shape(j.attrib.get("shape", ""))
        if len(shape) >= 3:
            raster.fill(shape)
    walks = sorted((r for r in net.lanes.values()
                    if r.function in ("", "normal") and r.pedestrian_only and len(r.shape) >= 2),
                   key=lambda r: r.id)
    return raster, walks


def _along(line: FloatArray, s: float) -> tuple[FloatArray, FloatArray]:
    """Point (2,) and unit direction (2,) at arc length ``s`` [m] of a polyline."""
    seg = np.diff(line, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    d = seg[k] / max(float(seg_len[k]), 1e-9)
    return line[k] + d * (s - cum[k]), d


def _length(line: FloatArray) -> float:
    return float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())


def _buildings(walks: list[_RawLane], raster: _Raster, style: Furniture,
               rng: np.random.Generator) -> list[tuple[FloatArray, float]]:
    """Footprints (4, 2) and heights [m] behind every sidewalk, where the raster is free."""
    clear = _Raster.__new__(_Raster)
    clear.origin = raster.origin
    kernel = np.ones((2 * int(BUILDING_CLEARANCE_M / RASTER_M) + 1,) * 2, np.uint8)
    clear.grid = cv2.dilate(raster.grid, kernel).astype(np.uint8)
    out = []
    for walk in walks:
        edge = offset_polyline(walk.shape, -0.5 * walk.width_m)
        s, total = float(rng.uniform(*style.building_gap_m)), _length(edge)
        while s < total:
            frontage, depth = rng.uniform(*style.frontage_m), rng.uniform(*style.building_depth_m)
            height = float(rng.uniform(*style.building_height_m))
            p, d = _along(edge, min(s + 0.5 * frontage, total))
            right = np.array([d[1], -d[0]])
            rect = _rectangle(p + right * (style.setback_m + 0.5 * depth), d, frontage, depth)
            if clear.free(rect):
                out.append((rect, height))
                clear.fill(_rectangle(p + right * (style.setback_m + 0.5 * depth), d,
                                      frontage + 2 * BUILDING_CLEARANCE_M,
                                      depth + 2 * BUILDING_CLEARANCE_M))
            s += frontage + rng.uniform(*style.building_gap_m)
    return out


def _verge_props(walks: list[_RawLane], raster: _Raster, style: Furniture,
                 rng: np.random.Generator) -> list[PlacedProp]:
    """Street lights at a fixed spacing, random trees and parked cars behind sidewalks."""
    out = []
    for walk in walks:
        edge = offset_polyline(walk.shape, -0.5 * walk.width_m)
        total = _length(edge)
        spots = [(PropKind.POLE, s, POLE_OFFSET_M, POLE_SIZE_M)
                 for s in np.arange(0.5 * style.pole_spacing_m, total, style.pole_spacing_m)]
        for kind, rate, offset, size in (
            (PropKind.TREE, style.trees_per_km, TREE_OFFSET_M, TREE_SIZE_M),
            (PropKind.PARKED_CAR, style.parked_cars_per_km, PARKED_CAR_OFFSET_M,
             PARKED_CAR_SIZE_M),
        ):
            n = int(rng.poisson(rate * total / 1000.0))
            spots += [(kind, float(s), offset, size) for s in np.sort(rng.uniform(0, total, n))]
        for kind, s, offset, size in spots:
            p, d = _along(edge, s)
            centre = p + np.array([d[1], -d[0]]) * offset
            rect = _rectangle(centre, d, size[0], size[1])
            if raster.free(rect):
                raster.fill(rect)
                out.append(PlacedProp(kind, float(centre[0]), float(centre[1]),
                                      float(np.arctan2(d[1], d[0])), size))
    return out


def _junction_props(name: str, net_path: Path) -> list[PlacedProp]:
    """Stop signs beside stop-sign stop lines and one signal pole per signalled approach."""
    geometry = build_geometry(name, net_path, None)
    kerb_zones: dict[str, StopZone] = {}
    for zone in sorted(geometry.stop_zones, key=lambda z: z.lane_id.rsplit("_", 1)[1]):
        kerb_zones.setdefault(zone.lane_id.rsplit("_", 1)[0], zone)  # rightmost lane only
    out = []
    for _, zone in sorted(kerb_zones.items()):
        right_end, left_end = zone.stop_line
        d = np.array([left_end[1] - right_end[1], right_end[0] - left_end[0]])
        d /= max(float(np.linalg.norm(d)), 1e-9)  # lane direction
        pos = right_end + (right_end - left_end) / np.linalg.norm(right_end - left_end) * 0.8
        yaw = float(np.arctan2(-d[1], -d[0]))  # the sign faces the approaching driver
        out.append(PlacedProp(PropKind.STOP_SIGN, float(pos[0]), float(pos[1]), yaw,
                              STOP_SIGN_SIZE_M))
    heads: dict[tuple[float, ...], SignalLink] = {}
    for link in geometry.signal_links:
        heads.setdefault(tuple(np.round(link.head_position[:2], 2)), link)
    for (x, y), _ in sorted(heads.items()):
        out.append(PlacedProp(PropKind.TRAFFIC_LIGHT_POLE, x, y, 0.0, SIGNAL_POLE_SIZE_M))
    return out


def _f(v: float) -> str:
    return f"{v:.2f}"


def _poly_xml(buildings: list[tuple[FloatArray, float]], props: list[PlacedProp]) -> ET.Element:
    root = ET.Element("additional")
    for k, (rect, height) in enumerate(buildings):
        poly = ET.SubElement(root, "poly", {
            "id": f"building_{k}", "type": "building", "color": BUILDING_COLOUR, "fill": "1",
            "layer": "1", "shape": " ".join(f"{_f(x)},{_f(y)}" for x, y in rect)})
        ET.SubElement(poly, "param", {"key": "height", "value": _f(height)})
    for k, p in enumerate(props):
        poi = ET.SubElement(root, "poi", {
            "id": f"prop_{k}", "type": f"prop.{p.kind.name.lower()}", "x": _f(p.x),
            "y": _f(p.y), "angle": _f(yaw_to_sumo_angle(p.yaw_rad)), "layer": "2"})
        for key, value in zip(("length", "width", "height"), p.size, strict=True):
            ET.SubElement(poi, "param", {"key": key, "value": _f(value)})
    return root


def write_furniture(spec: TownSpec, net_path: Path, poly_path: Path) -> None:
    """Generate buildings and props for a built net and write the SUMO polygon file."""
    rng = np.random.default_rng(spec.seed)
    raster, walks = _occupancy(net_path)
    buildings = _buildings(walks, raster, spec.furniture, rng)
    for rect, _ in buildings:
        raster.fill(rect)
    props = _junction_props(spec.name, net_path) + _verge_props(walks, raster, spec.furniture,
                                                                rng)
    root = _poly_xml(buildings, props)
    ET.indent(root)
    ET.ElementTree(root).write(poly_path, encoding="UTF-8", xml_declaration=True)
