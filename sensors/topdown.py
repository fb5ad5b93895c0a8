"""Ego-centred semantic top-down view (debugging, and a privileged input for later use).

Pixel convention: forward up, left on the left (as the LiDAR BEV and the camera): an
ego-frame point (x forward, y left) [m] lands at row = ego_row - x * ppm and column =
pixels / 2 - y * ppm, where ego_row = ego_row_frac * pixels.
"""

from __future__ import annotations

import enum
import math

import cv2
import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry
from networks.routing.plan import DenseRoute
from sensors.config import TopDownConfig
from sensors.errors import NoEgoError
from sensors.raster import GROUND_RGB, GroundClass
from sensors.scene import actor_boxes, box_corners, group_states, static_scene
from sumo_bridge.snapshot import ActorKind, LightState, Snapshot

FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]
SHIFT = 4
SUB = float(1 << SHIFT)
ROUTE_WIDTH_M = 1.0
LIGHT_BAR_M = 0.8


class TopDownClass(enum.IntEnum):
    """Classes of the top-down view: the ground classes, then the dynamic layers."""

    TERRAIN = GroundClass.TERRAIN
    ROAD = GroundClass.ROAD
    SIDEWALK = GroundClass.SIDEWALK
    KERB = GroundClass.KERB
    CROSSING = GroundClass.CROSSING
    MARKING = GroundClass.MARKING
    STOP_LINE = GroundClass.STOP_LINE
    BUILDING = GroundClass.BUILDING
    ROUTE = 8
    VEHICLE = 9
    PEDESTRIAN = 10
    EGO = 11
    LIGHT_RED = 12
    LIGHT_YELLOW = 13
    LIGHT_GREEN = 14
    PROP = 15


TOPDOWN_RGB = np.zeros((256, 3), dtype=np.uint8)
TOPDOWN_RGB[: len(GROUND_RGB)] = GROUND_RGB
TOPDOWN_RGB[GroundClass.BUILDING] = (150, 120, 100)
TOPDOWN_RGB[TopDownClass.ROUTE] = (60, 110, 170)
TOPDOWN_RGB[TopDownClass.VEHICLE] = (40, 90, 230)
TOPDOWN_RGB[TopDownClass.PEDESTRIAN] = (240, 60, 200)
TOPDOWN_RGB[TopDownClass.EGO] = (250, 250, 60)
TOPDOWN_RGB[TopDownClass.LIGHT_RED] = (240, 30, 30)
TOPDOWN_RGB[TopDownClass.LIGHT_YELLOW] = (250, 200, 30)
TOPDOWN_RGB[TopDownClass.LIGHT_GREEN] = (40, 220, 80)
TOPDOWN_RGB[TopDownClass.PROP] = (90, 90, 90)
_LIGHT_CLASS = {LightState.RED: TopDownClass.LIGHT_RED,
                LightState.YELLOW: TopDownClass.LIGHT_YELLOW,
                LightState.GREEN: TopDownClass.LIGHT_GREEN}


def _ego_to_pixel_matrix(config: TopDownConfig) -> FloatArray:
    """(3, 3) affine: ego-frame (x, y, 1) -> pixel (column, row, 1)."""
    ppm, n = config.pixels_per_m, config.pixels
    return np.array([[0.0, -ppm, n / 2.0], [-ppm, 0.0, config.ego_row_frac * n], [0, 0, 1.0]])


def ego_to_pixels(points: FloatArray, config: TopDownConfig) -> FloatArray:
    """Ego-frame points (N, 2) [m] to (column, row) (N, 2) of the top-down view."""
    m = _ego_to_pixel_matrix(config)
    return np.asarray(points, np.float64) @ m[:2, :2].T + m[:2, 2]


def _world_to_ego_matrix(xy: FloatArray, yaw: float) -> FloatArray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, -(c * xy[0] + s * xy[1])], [-s, c, s * xy[0] - c * xy[1]],
                     [0.0, 0.0, 1.0]])


def _polys(world_to_px: FloatArray, polys: list[FloatArray]) -> list[npt.NDArray[np.int32]]:
    out = []
    for p in polys:
        h = np.column_stack([p, np.ones(len(p))]) @ world_to_px.T
        out.append(np.rint(h[:, :2] * SUB).astype(np.int32))
    return out


def render_topdown(snapshot: Snapshot, geometry: MapGeometry, config: TopDownConfig,
                   route: DenseRoute | FloatArray | None = None) -> UInt8Array:
    """Colour picture (pixels, pixels, 3) uint8 RGB of :func:`topdown_classes`."""
    return topdown_rgb(topdown_classes(snapshot, geometry, config, route))


def topdown_classes(snapshot: Snapshot, geometry: MapGeometry, config: TopDownConfig,
                    route: DenseRoute | FloatArray | None = None) -> UInt8Array:
    """Semantic classes (pixels, pixels) uint8 of :class:`TopDownClass` around the ego.

    Layers, later over earlier: ground raster, route (optional: a DenseRoute or a world
    polyline (N, 2) [m]), signal state bars on stop lines, props, vehicles, pedestrians,
    the ego."""
    ego = snapshot.ego
    if ego is None:
        raise NoEgoError("the snapshot has no ego vehicle to centre the top-down view on")
    scene = static_scene(geometry)
    ground = scene.ground
    w2p = _ego_to_pixel_matrix(config) @ _world_to_ego_matrix(ego.position, ego.yaw_rad)
    raster_to_world = ground.pixel_to_world_matrix()
    px_to_raster = np.linalg.inv(w2p @ raster_to_world)
    n = config.pixels
    out: UInt8Array = np.ascontiguousarray(cv2.warpAffine(
        ground.classes, px_to_raster[:2], (n, n), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT, borderValue=int(GroundClass.TERRAIN)), dtype=np.uint8)
    ppm = config.pixels_per_m
    route_points = route.points if isinstance(route, DenseRoute) else route
    if route_points is not None and len(route_points) >= 2:
        pts = _polys(w2p, [np.asarray(route_points, float)])
        cv2.polylines(out, pts, False, int(TopDownClass.ROUTE),
                      max(1, round(ROUTE_WIDTH_M * ppm)), cv2.LINE_8, SHIFT)
    states = group_states(scene.heads, snapshot.signal_state)
    for link, head in zip(geometry.signal_links, scene.heads.link_head, strict=True):
        cls = _LIGHT_CLASS.get(LightState(int(states[head])))
        if cls is not None:
            pts = _polys(w2p, [np.asarray(link.stop_line, float)])
            cv2.polylines(out, pts, False, int(cls), max(1, round(LIGHT_BAR_M * ppm)),
                          cv2.LINE_8, SHIFT)
    _fill_boxes(out, w2p, box_corners(scene.props)[:, :4, :2], TopDownClass.PROP, ego, 60.0)
    actors = snapshot.actors
    if len(actors):
        corners = box_corners(actor_boxes(actors, False))[:, :4, :2]
        ped = actors.of_kind(ActorKind.PEDESTRIAN)
        reach = n / ppm
        _fill_boxes(out, w2p, corners[~ped], TopDownClass.VEHICLE, ego, reach)
        _fill_boxes(out, w2p, corners[ped], TopDownClass.PEDESTRIAN, ego, reach)
    ego_box = _ego_corners(ego.position, ego.yaw_rad, ego.length_m, ego.width_m)
    _fill_boxes(out, w2p, ego_box[None], TopDownClass.EGO, ego, np.inf)
    return out


def _ego_corners(xy: FloatArray, yaw: float, length: float, width: float) -> FloatArray:
    c, s = math.cos(yaw), math.sin(yaw)
    lx = np.array([-1, 1, 1, -1]) * length / 2.0
    ly = np.array([-1, -1, 1, 1]) * width / 2.0
    return np.stack([xy[0] + lx * c - ly * s, xy[1] + lx * s + ly * c], axis=1)


def _fill_boxes(out: UInt8Array, w2p: FloatArray, corners: FloatArray, cls: int,
                ego, radius: float) -> None:
    if len(corners) == 0:
        return
    if np.isfinite(radius):
        near = np.hypot(*(corners.mean(axis=1) - np.asarray(ego.position)).T) < radius
        corners = corners[near]
    for poly in _polys(w2p, list(corners)):
        cv2.fillConvexPoly(out, poly, int(cls), cv2.LINE_8, SHIFT)


def topdown_rgb(classes: UInt8Array) -> UInt8Array:
    """Colour picture (H, W, 3) uint8 of a top-down class map."""
    return np.asarray(TOPDOWN_RGB[classes], dtype=np.uint8)
