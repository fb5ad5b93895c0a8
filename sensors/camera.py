"""Synthetic front RGB camera: a pinhole rendering of a snapshot, TransFuser's centre crop.

How it draws (all in numpy + cv2, no GPU):

1. Sky above the horizon; the flat ground below it is one ``cv2.warpPerspective`` of the
   town's pre-rasterised ground texture (a plane maps to the image by a homography), the
   far band from a half-resolution copy to reduce aliasing.
2. Solid things are quads: box faces (vehicles, pedestrians, props, signal heads) and
   building wall pieces. Back faces and faces beyond the draw distance are culled,
   faces crossing the near plane are clipped, the rest projected at once.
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
from sensors.config import CameraConfig
from sensors.errors import NoEgoError
from sensors.raster import GROUND_RGB, GroundClass
from sensors.scene import (
    HEAD_SIZE_M,
    Boxes,
    StaticScene,
    Walls,
    actor_boxes,
    box_corners,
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
# Box faces as corner indices of :func:`sensors.scene.box_corners`.
BOX_FACES = np.array([[1, 2, 6, 5], [0, 3, 7, 4], [2, 3, 7, 6], [0, 1, 5, 4],
                      [4, 5, 6, 7], [0, 1, 2, 3]])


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
    """The camera for culling: position cam (3,) [m], yaw [rad], tan of the half
    horizontal field of view of the output, draw distance [m], focal length [output px];
    a tilted camera (``level`` False) culls by distance only."""

    cam: FloatArray
    yaw: float
    tan_half: float
    draw_m: float
    focal_px: float
    level: bool = True

    @staticmethod
    def of(cam: FloatArray, yaw: float, config: CameraConfig) -> _View:
        cu = config.principal_px[0]
        half = max(cu + 0.5, config.output_px - 0.5 - cu) / config.focal_px
        return _View(cam, yaw, half, config.draw_distance_m, config.focal_px,
                     not config.pitch_deg)

    def sees(self, centre: FloatArray, radius: FloatArray) -> npt.NDArray[np.bool_]:
        """Which objects (centres (N, 2), bounding radii (N,) [m]) may be in view."""
        rel = centre - self.cam[:2]
        if not self.level:
            return np.hypot(rel[:, 0], rel[:, 1]) < self.draw_m + radius
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        z = rel[:, 0] * c + rel[:, 1] * s
        x = rel[:, 0] * s - rel[:, 1] * c
        return ((z > -radius) & (np.abs(x) <= self.tan_half * z + radius * (1.0 + self.tan_half))
                & (np.hypot(rel[:, 0], rel[:, 1]) < self.draw_m + radius))


def _shade(rgb: FloatArray, normal: FloatArray) -> FloatArray:
    """Lambert shading of colours (..., 3) by unit normals (..., 3)."""
    lum = AMBIENT + DIFFUSE * np.clip(normal @ SUN, 0.0, 1.0)
    return rgb * lum[..., None]


def _box_faces(boxes: Boxes, view: _View):
    """Visible faces of boxes: quads (F, 4, 3), rgb (F, 3), key (F,) painter's depth."""
    cam = view.cam
    near = view.sees(boxes.centre, np.hypot(boxes.size[:, 0], boxes.size[:, 1]) / 2.0)
    if not np.any(near):
        return np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0)
    b = boxes.take(near)
    corners = box_corners(b)
    c, s = np.cos(b.yaw), np.sin(b.yaw)
    normals = np.zeros((len(c), 6, 3))  # front, back, left, right, top, bottom
    normals[:, 0, 0], normals[:, 0, 1] = c, s
    normals[:, 1, 0], normals[:, 1, 1] = -c, -s
    normals[:, 2, 0], normals[:, 2, 1] = -s, c
    normals[:, 3, 0], normals[:, 3, 1] = s, -c
    normals[:, 4, 2], normals[:, 5, 2] = 1.0, -1.0
    quads = corners[:, BOX_FACES]  # (N, 6, 4, 3)
    centres = quads.mean(axis=2)
    box, face = np.nonzero(np.einsum("nfk,nfk->nf", normals, cam - centres) > 1e-9)
    rgb = _shade(b.rgb[box], normals[box, face])  # visible faces only
    dist = np.hypot(*(b.centre - cam[:2]).T)
    group_dist = np.full(int(b.group.max()) + 1, np.inf)
    np.minimum.at(group_dist, b.group, dist)  # one depth per object: its parts stay together
    key = (group_dist[b.group] - 1e-3 * b.order)[box]
    return quads[box, face], rgb, key


def _upright_quads(a: FloatArray, b: FloatArray, lo: FloatArray | float,
                   hi: FloatArray | float) -> FloatArray:
    """Vertical rectangles (N, 4, 3) [m] with corners (a, lo), (b, lo), (b, hi), (a, hi):
    a, b (N, 2) ground points, lo, hi (N,) or scalar heights; one allocation."""
    q = np.empty((len(a), 4, 3))
    q[:, 0, :2] = a
    q[:, 1, :2] = b
    q[:, 2, :2] = b
    q[:, 3, :2] = a
    q[:, 0:2, 2] = np.asarray(lo, dtype=np.float64).reshape(-1, 1)
    q[:, 2:4, 2] = np.asarray(hi, dtype=np.float64).reshape(-1, 1)
    return q


def _wall_faces(walls: Walls, view: _View):
    """Visible wall pieces: quads (F, 4, 3), rgb (F, 3), key (F,)."""
    cam = view.cam
    mid, normal = walls.mid, walls.normal
    to_cam = cam[:2] - mid
    keep = view.sees(mid, walls.half_len) & \
        (to_cam[:, 0] * normal[:, 0] + to_cam[:, 1] * normal[:, 1] > 1e-9)
    seen = walls.take(keep)
    rel = to_cam.take(np.flatnonzero(keep), axis=0)
    dist = np.hypot(rel[:, 0], rel[:, 1])
    quads = _upright_quads(seen.p0, seen.p1, 0.0, seen.height)
    n3 = np.zeros((len(seen.height), 3))
    n3[:, :2] = seen.normal
    return quads, _shade(seen.rgb, n3), dist


def _lamp_faces(scene: StaticScene, snapshot: Snapshot, view: _View):
    """Lamp squares on the front faces of signal heads that face the camera."""
    cam = view.cam
    heads = scene.heads
    if len(heads.yaw) == 0:
        return np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0)
    facing = np.stack([np.cos(heads.yaw), np.sin(heads.yaw)], 1)
    to_cam = cam[:2] - heads.position[:, :2]
    dist = np.linalg.norm(to_cam, axis=1)
    keep = view.sees(heads.position[:, :2], np.ones(len(dist))) & \
        (np.einsum("nk,nk->n", facing, to_cam) > 0.0)
    if not np.any(keep):
        return np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0)
    states = head_states(heads, snapshot.signal_state)[keep]
    pos, fwd, dist = heads.position[keep], facing[keep], dist[keep]
    k = len(dist)
    lit = (states[None, :] == _LAMP_STATES[:, None]).reshape(-1)  # lamp-major (3 * K,)
    glow = np.maximum(LAMP_SIDE_M, MIN_LIT_LAMP_PX * dist / view.focal_px)
    half = np.where(lit, np.tile(glow, 3), LAMP_SIDE_M) / 2.0  # (3 * K,) [m]
    dirs = np.tile(np.stack([-fwd[:, 1], fwd[:, 0]], 1), (3, 1)) * half[:, None]
    front = np.tile(pos[:, :2] + fwd * (HEAD_SIZE_M[0] / 2.0 + 0.01), (3, 1))
    z = (pos[:, 2][None, :] + _LAMP_DZ[:, None]).reshape(-1)
    quads = _upright_quads(front - dirs, front + dirs, z - half, z + half)
    rgb = np.where(lit[:, None], np.repeat(_LAMP_LIT_RGB, k, axis=0),
                   np.array(LAMP_DARK, float))
    # After the head box (its key is the centre distance); a lit lamp after the dark ones,
    # so its glow is not cut by its neighbours.
    key = np.tile(dist, 3) - np.where(lit, 0.6, 0.5)
    return quads, rgb, key


BRAKE_BIT = 8  # SUMO vehicle signal bit 3: brake light (Actors.signals)
BRAKE_RGB = (255, 35, 30)
BRAKE_LAMP_M = (0.3, 0.18)  # width, height of one rear lamp


def _brake_faces(actors: Actors, view: _View):
    """Lit rear lamps of braking vehicles whose rear faces the camera (two per vehicle),
    keyed just after the vehicle's own faces (same group depth as :func:`_box_faces`)."""
    empty = np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0)
    if len(actors) == 0:
        return empty
    size = np.asarray(actors.size, dtype=np.float64)
    braking = ((np.asarray(actors.signals) & BRAKE_BIT) != 0) & \
        ~actors.of_kind(ActorKind.PEDESTRIAN) & np.all(size > 0.0, axis=1)
    idx = np.flatnonzero(braking)
    idx = idx[view.sees(actors.position[idx], np.hypot(size[idx, 0], size[idx, 1]) / 2.0)]
    if len(idx) == 0:
        return empty
    pos, yaw, (length, width, height) = actors.position[idx], actors.yaw_rad[idx], size[idx].T
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], 1)
    left = np.stack([-fwd[:, 1], fwd[:, 0]], 1)
    rear = pos - fwd * (length / 2.0 + 0.02)[:, None]
    show = np.einsum("nk,nk->n", view.cam[:2] - rear, -fwd) > 0.0
    cabin = pos - fwd * (0.08 * length)[:, None]  # as sensors.scene.actor_boxes
    key = np.minimum(np.hypot(*(pos - view.cam[:2]).T), np.hypot(*(cabin - view.cam[:2]).T))
    zc = 0.55 * height * 0.7
    hw, hh = BRAKE_LAMP_M[0] / 2.0, BRAKE_LAMP_M[1] / 2.0
    offset = np.concatenate([width / 2.0 - 0.1 - hw, -(width / 2.0 - 0.1 - hw)])  # L, R
    rear2, left2 = np.tile(rear, (2, 1)), np.tile(left, (2, 1))
    c = rear2 + left2 * offset[:, None]
    zc2 = np.tile(zc, 2)
    q = _upright_quads(c - left2 * hw, c + left2 * hw, zc2 - hh, zc2 + hh)[np.tile(show, 2)]
    k = np.tile(key - 2e-3, 2)[np.tile(show, 2)]
    return q, np.tile(np.array(BRAKE_RGB, float), (len(q), 1)), k


def _clip_near(poly: FloatArray, near: float) -> FloatArray:
    """Sutherland-Hodgman clip of a camera-frame polygon (K, 3) to z >= near."""
    out = []
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        if a[2] >= near:
            out.append(a)
        if (a[2] >= near) != (b[2] >= near):
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


def _project(quads: FloatArray, cam: FloatArray, yaw: float, config: CameraConfig
             ) -> tuple[npt.NDArray[np.int64], list[npt.NDArray[np.int32]]]:
    """Quads (F, 4, 3) world -> face indices (P,) and their int32 fixed-point pixel
    polygons (P entries, (K, 2) each) of the faces that reach the image; faces crossing
    the near plane are clipped."""
    pc = (quads - cam) @ world_to_camera_matrix(yaw, math.radians(config.pitch_deg)).T
    f = config.focal_px
    cu, cv = config.principal_px
    near = config.near_m
    front = np.all(pc[..., 2] >= near, axis=1)
    partly = ~front & np.any(pc[..., 2] >= near, axis=1)
    z = np.where(front[:, None], pc[..., 2], 1.0)
    uv = np.stack([cu + f * pc[..., 0] / z, cv + f * pc[..., 1] / z], axis=-1)
    n = config.output_px
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    inside = front & np.all(hi >= -1.0, axis=1) & np.all(lo <= n, axis=1)
    fixed = np.rint(np.clip(uv, -4 * n, 5 * n) * SUB).astype(np.int32)
    index = np.flatnonzero(inside)
    polys = list(fixed[index])  # (4, 2) views
    extra = []
    for i in np.flatnonzero(partly):
        clipped = _clip_near(pc[i], near)
        if len(clipped) >= 3:
            p = np.stack([cu + f * clipped[:, 0] / clipped[:, 2],
                          cv + f * clipped[:, 1] / clipped[:, 2]], axis=1)
            polys.append(np.rint(np.clip(p, -4 * n, 5 * n) * SUB).astype(np.int32))
            extra.append(int(i))
    return np.concatenate([index, np.array(extra, dtype=np.int64)]), polys


def render_camera(snapshot: Snapshot, geometry: MapGeometry, config: CameraConfig) -> UInt8Array:
    """The front camera's centre crop: (output_px, output_px, 3) uint8 RGB.

    Raises :class:`sensors.errors.NoEgoError` when the snapshot has no ego."""
    cam, yaw = camera_pose(snapshot, config)
    scene = static_scene(geometry)
    img = _sky(config).copy()
    _ground(img, scene, cam, yaw, config)
    view = _View.of(cam, yaw, config)
    props = scene.props_near(cam[:2], config.draw_distance_m)
    props = props.take(view.sees(props.centre, np.hypot(props.size[:, 0], props.size[:, 1])))
    boxes = Boxes.concat([actor_boxes(snapshot.actors, True, cam[:2], config.draw_distance_m),
                          props, head_boxes(scene.heads)])
    parts = [_box_faces(boxes, view),
             _wall_faces(scene.walls_near(cam[:2], config.draw_distance_m), view),
             _lamp_faces(scene, snapshot, view), _brake_faces(snapshot.actors, view)]
    quads = np.concatenate([p[0] for p in parts])
    rgb = np.concatenate([p[1] for p in parts])
    key = np.concatenate([p[2] for p in parts])
    index, polys = _project(quads, cam, yaw, config)
    if not polys:
        return img
    order = np.argsort(-key[index], kind="stable")
    colours = np.clip(np.rint(rgb[index]), 0, 255).astype(np.int64).tolist()
    for k in order.tolist():
        cv2.fillConvexPoly(img, polys[k], colours[k], cv2.LINE_8, SHIFT)
    return img
