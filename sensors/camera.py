"""Synthetic front RGB camera: a pinhole rendering of a snapshot, TransFuser's centre crop.

How it draws (numpy, cv2 and the compiled per-face loops of :mod:`sensors.camera_kernels`;
no GPU):

1. Sky above the horizon; the flat ground below it is one ``cv2.warpPerspective`` of the
   town's pre-rasterised ground texture (a plane maps to the image by a homography), the
   far band from a half-resolution copy to reduce aliasing.
2. Solid things are quads: box faces (vehicles, pedestrians, props, signal heads) and
   building wall pieces, signal and brake lamps. Back faces and faces beyond the draw
   distance are culled, faces crossing the near plane are clipped, the rest projected.
3. Painter's algorithm: objects (a box group, a wall piece) are drawn far to near with
   ``cv2.fillConvexPoly``; inside a box group faces do not overlap (convex, back-culled).

Camera frame: x right, y down, z forward; the camera sits ``mount_x_m`` ahead of the ego
centre (``mount_y_m`` to its left) at ``mount_z_m`` height, looking along the ego's yaw
turned by ``yaw_deg`` and tilted by ``pitch_deg`` (TransFuser's camera: level, ahead).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from networks.geometry import MapGeometry
from sensors import camera_kernels
from sensors.config import CameraConfig
from sensors.errors import NoEgoError
from sensors.raster import GROUND_RGB, GroundClass
from sensors.scene import (
    HEAD_SIZE_M,
    Boxes,
    StaticScene,
    Walls,
    actor_boxes,
    head_boxes,
    head_states,
    near_tile,
    static_scene,
)
from sumo_bridge.snapshot import ActorKind, Actors, LightState, Snapshot

FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]

SUN = np.array([0.35, 0.55, 0.76]) / np.linalg.norm([0.35, 0.55, 0.76])  # light direction
AMBIENT, DIFFUSE = 0.55, 0.45
SKY_TOP, SKY_HORIZON = np.array([70, 120, 190.0]), np.array([175, 200, 225.0])
FAR_BAND_M = 20.0  # ground nearer than this comes from the high-resolution near tile
MIN_FAR_PPM = 3.0  # use the half-resolution town raster for far ground down to this
SHIFT = 4
SUB = float(1 << SHIFT)
LAMP_SIDE_M = 0.24
LAMP_OFFSETS_M = {LightState.RED: 0.32, LightState.YELLOW: 0.0, LightState.GREEN: -0.32}
LAMP_LIT = {LightState.RED: (255, 40, 30), LightState.YELLOW: (255, 200, 20),
            LightState.GREEN: (40, 255, 90)}
LAMP_DARK = (55, 50, 45)
# A lit lamp is a light source: a lens spreads a bright point over a few pixels, so a lit
# lamp never images smaller than this many output pixels across (it grows with distance,
# centred on the lens). Without it a signal 25 m ahead is under one pixel at 128 px and a
# student cannot tell red from green at the stop line.
MIN_LIT_LAMP_PX = 3.0
_LAMP_STATES = np.array(list(LAMP_OFFSETS_M), dtype=np.int64)  # (3,) drawing order
_LAMP_DZ = np.array(list(LAMP_OFFSETS_M.values()))  # (3,) [m] above the head centre
_LAMP_LIT_RGB = np.array([LAMP_LIT[s] for s in LAMP_OFFSETS_M], dtype=np.float64)  # (3, 3)
_LAMP_DARK_RGB = np.array(LAMP_DARK, dtype=np.float64)


def camera_pose(snapshot: Snapshot, config: CameraConfig) -> tuple[FloatArray, float]:
    """Camera position (3,) [m] in the world and its yaw [rad]."""
    ego = snapshot.ego
    if ego is None:
        raise NoEgoError("the snapshot has no ego vehicle to mount the camera on")
    c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
    x = float(ego.position[0]) + config.mount_x_m * c
    y = float(ego.position[1]) + config.mount_x_m * s
    if config.mount_y_m:
        x, y = x - config.mount_y_m * s, y + config.mount_y_m * c
    yaw = float(ego.yaw_rad)
    if config.yaw_deg:
        yaw += math.radians(config.yaw_deg)
    return np.array([x, y, config.mount_z_m]), yaw


def world_to_camera_matrix(yaw: float, pitch: float = 0.0) -> FloatArray:
    """Rotation (3, 3) whose rows are the camera's right, down and forward axes in the
    world, for a camera turned ``yaw`` [rad] and tilted ``pitch`` [rad] (positive: up)."""
    c, s = math.cos(yaw), math.sin(yaw)
    if not pitch:
        return np.array([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])
    cp, sp = math.cos(pitch), math.sin(pitch)
    return np.array([[s, -c, 0.0], [sp * c, sp * s, -cp], [cp * c, cp * s, sp]])


def horizon_row(config: CameraConfig) -> float:
    """The output row [px] where the level horizon images (pitch up moves it down)."""
    row = config.principal_px[1]
    if config.pitch_deg:
        row += config.focal_px * math.tan(math.radians(config.pitch_deg))
    return row


def intrinsics(config: CameraConfig) -> FloatArray:
    """Pinhole matrix K (3, 3) of the output image."""
    f = config.focal_px
    cu, cv = config.principal_px
    return np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])


@functools.lru_cache(maxsize=8)
def _sky(config: CameraConfig) -> UInt8Array:
    n = config.output_px
    horizon = horizon_row(config)
    t = np.clip(np.arange(n) / max(horizon, 1.0), 0.0, 1.0)[:, None]
    rows = SKY_TOP * (1.0 - t) + SKY_HORIZON * t
    return np.ascontiguousarray(np.broadcast_to(rows[:, None, :], (n, n, 3))).astype(np.uint8)


def _warp_band(dst: UInt8Array, src: UInt8Array, ppm: float, origin: tuple[float, float],
               proj: FloatArray, rows: tuple[int, int]) -> None:
    """Warp a ground texture (pixels_per_m ``ppm``, top-left at ``origin``) into dst rows
    [r0, r1) given the world->image homography ``proj``."""
    r0, r1 = rows
    if r1 <= r0:
        return
    s = 1.0 / ppm
    a = np.array([[s, 0.0, origin[0] + 0.5 * s], [0.0, -s, origin[1] - 0.5 * s],
                  [0.0, 0.0, 1.0]])
    shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -r0], [0.0, 0.0, 1.0]])
    h = shift @ proj @ a
    border = tuple(int(v) for v in GROUND_RGB[GroundClass.TERRAIN])
    cv2.warpPerspective(src, h, (dst.shape[1], r1 - r0), dst=dst[r0:r1],
                        flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=border)


def _ground(img: UInt8Array, scene: StaticScene, cam: FloatArray, yaw: float,
            config: CameraConfig) -> None:
    """Far ground (beyond FAR_BAND_M) from the town raster (half resolution when that is
    still >= MIN_FAR_PPM), near ground from the 10 px/m tile around the camera."""
    ground = scene.ground
    pitch = math.radians(config.pitch_deg)
    rot = world_to_camera_matrix(yaw, pitch)
    proj = intrinsics(config) @ np.column_stack([rot[:, 0], rot[:, 1], -rot @ cam])
    n = config.output_px
    horizon = horizon_row(config)
    first = min(n, max(0, math.floor(horizon) + 1))
    if pitch:  # the row of the ground FAR_BAND_M ahead
        down = math.sin(pitch) * FAR_BAND_M + math.cos(pitch) * cam[2]
        ahead = max(math.cos(pitch) * FAR_BAND_M - math.sin(pitch) * cam[2], 1e-6)
        far_row = config.principal_px[1] + config.focal_px * down / ahead
    else:
        far_row = horizon + config.focal_px * cam[2] / FAR_BAND_M
    split = min(n, max(first, math.ceil(far_row)))
    if ground.pixels_per_m / 2.0 >= MIN_FAR_PPM:
        _warp_band(img, ground.rgb_half, ground.pixels_per_m / 2.0, ground.origin, proj,
                   (first, split))
    else:
        _warp_band(img, ground.rgb, ground.pixels_per_m, ground.origin, proj, (first, split))
    tile = near_tile(scene, cam[:2])
    _warp_band(img, tile.rgb, tile.pixels_per_m, tile.origin, proj, (split, n))


@dataclass(frozen=True, slots=True)
class _View:
    """The camera for culling (sensors.camera_kernels.sees): position cam (3,) [m], yaw
    [rad] and its cosine and sine, tan of the half horizontal field of view of the output,
    draw distance [m], focal length [output px]; a tilted camera (``level`` False) culls by
    distance only."""

    cam: FloatArray
    yaw: float
    cos_yaw: float
    sin_yaw: float
    tan_half: float
    draw_m: float
    focal_px: float
    level: bool = True

    @staticmethod
    def of(cam: FloatArray, yaw: float, config: CameraConfig) -> _View:
        cu = config.principal_px[0]
        half = max(cu + 0.5, config.output_px - 0.5 - cu) / config.focal_px
        return _View(cam, yaw, math.cos(yaw), math.sin(yaw), half, config.draw_distance_m,
                     config.focal_px, not config.pitch_deg)


def _box_faces(boxes: Boxes, view: _View) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Visible faces of boxes: quads (F, 4, 3), rgb (F, 3), key (F,) painter's depth (the
    object's nearest distance: a box group's parts stay together)."""
    return camera_kernels.box_faces(boxes.centre, boxes.yaw, boxes.size, boxes.z0, boxes.rgb,
                                    boxes.group, boxes.order, view.cam, view.cos_yaw,
                                    view.sin_yaw, view.tan_half, view.draw_m, view.level, SUN,
                                    AMBIENT, DIFFUSE)


def _wall_faces(walls: Walls, view: _View) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Visible wall pieces: quads (F, 4, 3), rgb (F, 3), key (F,)."""
    return camera_kernels.wall_faces(walls.p0, walls.p1, walls.height, walls.rgb, walls.mid,
                                     walls.normal, walls.half_len, view.cam, view.cos_yaw,
                                     view.sin_yaw, view.tan_half, view.draw_m, view.level, SUN,
                                     AMBIENT, DIFFUSE)


def _lamp_faces(scene: StaticScene, snapshot: Snapshot, view: _View
                ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Lamp squares on the front faces of signal heads that face the camera."""
    heads = scene.heads
    if len(heads.yaw) == 0:
        return np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0)
    return camera_kernels.lamp_faces(
        heads.position, heads.yaw, head_states(heads, snapshot.signal_state), view.cam,
        view.cos_yaw, view.sin_yaw, view.tan_half, view.draw_m, view.level, view.focal_px,
        _LAMP_STATES, _LAMP_DZ, _LAMP_LIT_RGB, _LAMP_DARK_RGB, LAMP_SIDE_M, MIN_LIT_LAMP_PX,
        HEAD_SIZE_M[0] / 2.0 + 0.01)


BRAKE_BIT = 8  # SUMO vehicle signal bit 3: brake light (Actors.signals)
BRAKE_RGB = (255, 35, 30)
BRAKE_LAMP_M = (0.3, 0.18)  # width, height of one rear lamp


def _brake_faces(actors: Actors, view: _View) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Lit rear lamps of braking vehicles whose rear faces the camera (two per vehicle),
    keyed just after the vehicle's own faces (same group depth as :func:`_box_faces`)."""
    if len(actors) == 0:
        return np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0)
    size = np.asarray(actors.size, dtype=np.float64)
    braking = ((np.asarray(actors.signals) & BRAKE_BIT) != 0) & \
        ~actors.of_kind(ActorKind.PEDESTRIAN) & np.all(size > 0.0, axis=1)
    quads, key = camera_kernels.brake_faces(
        np.asarray(actors.position, dtype=np.float64), np.asarray(actors.yaw_rad, np.float64),
        size, braking, view.cam, view.cos_yaw, view.sin_yaw, view.tan_half, view.draw_m,
        view.level, *BRAKE_LAMP_M)
    return quads, np.tile(np.array(BRAKE_RGB, float), (len(quads), 1)), key


def render_camera(snapshot: Snapshot, geometry: MapGeometry, config: CameraConfig) -> UInt8Array:
    """The front camera's centre crop: (output_px, output_px, 3) uint8 RGB.

    Raises :class:`sensors.errors.NoEgoError` when the snapshot has no ego."""
    cam, yaw = camera_pose(snapshot, config)
    scene = static_scene(geometry)
    img = _sky(config).copy()
    _ground(img, scene, cam, yaw, config)
    view = _View.of(cam, yaw, config)
    parts = [_box_faces(boxes, view) for boxes in (
        actor_boxes(snapshot.actors, True, cam[:2], config.draw_distance_m),
        scene.props_near(cam[:2], config.draw_distance_m), head_boxes(scene.heads))]
    parts += [_wall_faces(scene.walls_near(cam[:2], config.draw_distance_m), view),
              _lamp_faces(scene, snapshot, view), _brake_faces(snapshot.actors, view)]
    quads = np.concatenate([p[0] for p in parts])
    rgb = np.concatenate([p[1] for p in parts])
    key = np.concatenate([p[2] for p in parts])
    rot = world_to_camera_matrix(yaw, math.radians(config.pitch_deg))
    index, verts, starts = camera_kernels.project(
        quads, cam, rot, config.focal_px, *config.principal_px, config.near_m,
        config.output_px, SUB)
    if not len(index):
        return img
    order = np.argsort(-key[index], kind="stable")
    colours = np.clip(np.rint(rgb[index]), 0, 255).astype(np.int64).tolist()
    bounds = starts.tolist()
    for k in order.tolist():
        cv2.fillConvexPoly(img, verts[bounds[k]:bounds[k + 1]], colours[k], cv2.LINE_8, SHIFT)
    return img
