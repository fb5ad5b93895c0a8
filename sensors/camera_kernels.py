"""The camera's per-face loops, compiled by numba: the visible faces of boxes, and quads
projected into the fixed-point pixel polygons that ``cv2.fillConvexPoly`` draws.

:func:`sensors.camera.render_camera` used to do this in numpy, a few dozen operations
on arrays of a few hundred faces per frame, most of a frame's time spent starting them.
These loops do the same arithmetic per face in the same order, and the frames are the
same to the bit (checked on 900 frames of three recorded routes). Where numpy's matrix
products fuse a multiply and an add (other BLAS builds), a sum of products here could
differ in its last bit, which moves a fixed-point vertex by a sixteenth of a pixel at
most; a frame is the same for the same inputs on a machine either way.

Compiled once per machine (``cache=True`` keeps the machine code beside the source);
no threads.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Box faces as corner indices of sensors.scene.box_corners: front, back, left, right,
# top, bottom; corners 0..3 at the base, counter-clockwise from rear-right, 4..7 above.
BOX_FACES = np.array([[1, 2, 6, 5], [0, 3, 7, 4], [2, 3, 7, 6], [0, 1, 5, 4],
                      [4, 5, 6, 7], [0, 1, 2, 3]])
_CORNER_X = np.array([-1.0, 1.0, 1.0, -1.0])  # base corners in half lengths, half widths
_CORNER_Y = np.array([-1.0, -1.0, 1.0, 1.0])
FACING_EPS = 1e-9  # a face is seen when the camera is this far in front of its plane
MAX_CLIPPED = 5  # a quad cut by the near plane has at most 5 corners

_jit = njit(cache=True, nogil=True, error_model="numpy")


@_jit
def sees(rel_x: float, rel_y: float, radius: float, cos_yaw: float, sin_yaw: float,
         tan_half: float, draw_m: float, level: bool) -> bool:
    """Whether an object (centre at (rel_x, rel_y) [m] from the camera, bounding radius
    [m]) may be in view of a camera with that yaw, tan of its half field of view and draw
    distance; a tilted camera (``level`` False) culls by distance only."""
    if not level:
        return math.hypot(rel_x, rel_y) < draw_m + radius
    z = rel_x * cos_yaw + rel_y * sin_yaw
    x = rel_x * sin_yaw - rel_y * cos_yaw
    return (z > -radius and abs(x) <= tan_half * z + radius * (1.0 + tan_half)
            and math.hypot(rel_x, rel_y) < draw_m + radius)


@_jit
def box_faces(centre, yaw, size, z0, rgb, group, order, cam, cos_yaw, sin_yaw, tan_half,
              draw_m, level, sun, ambient, diffuse):
    """The faces of boxes (centre (N, 2), yaw (N,), size (N, 3), base z0 (N,), rgb (N, 3),
    painter's group and order in it (N,)) that the camera at ``cam`` (3,) may see and
    faces: quads (F, 4, 3) [m], Lambert-shaded rgb (F, 3) under ``sun`` and a painter's key
    (F,): the group's nearest distance, its later boxes a millimetre nearer."""
    m = len(yaw)
    seen = np.empty(m, np.bool_)
    dist = np.empty(m)
    groups = 0
    for b in range(m):
        rel_x, rel_y = centre[b, 0] - cam[0], centre[b, 1] - cam[1]
        seen[b] = sees(rel_x, rel_y, math.hypot(size[b, 0], size[b, 1]) / 2.0, cos_yaw,
                       sin_yaw, tan_half, draw_m, level)
        dist[b] = math.hypot(rel_x, rel_y)
        groups = max(groups, group[b] + 1)
    group_dist = np.full(groups, np.inf)  # one depth per object: its parts stay together
    for b in range(m):
        if seen[b] and dist[b] < group_dist[group[b]]:
            group_dist[group[b]] = dist[b]
    quads = np.empty((6 * m, 4, 3))
    colours = np.empty((6 * m, 3))
    keys = np.empty(6 * m)
    corners = np.empty((8, 3))
    normals = np.zeros((6, 3))
    normals[4, 2], normals[5, 2] = 1.0, -1.0
    n = 0
    for b in range(m):
        if not seen[b]:
            continue
        c, s = math.cos(yaw[b]), math.sin(yaw[b])
        hl, hw = size[b, 0] / 2.0, size[b, 1] / 2.0
        for k in range(4):
            lx, ly = _CORNER_X[k] * hl, _CORNER_Y[k] * hw
            x = centre[b, 0] + lx * c - ly * s
            y = centre[b, 1] + lx * s + ly * c
            corners[k, 0], corners[k, 1], corners[k, 2] = x, y, z0[b]
            corners[k + 4, 0], corners[k + 4, 1] = x, y
            corners[k + 4, 2] = z0[b] + size[b, 2]
        normals[0, 0], normals[0, 1] = c, s
        normals[1, 0], normals[1, 1] = -c, -s
        normals[2, 0], normals[2, 1] = -s, c
        normals[3, 0], normals[3, 1] = s, -c
        for f in range(6):
            facing = 0.0
            for axis in range(3):
                mid = ((corners[BOX_FACES[f, 0], axis] + corners[BOX_FACES[f, 1], axis])
                       + corners[BOX_FACES[f, 2], axis]) + corners[BOX_FACES[f, 3], axis]
                facing += normals[f, axis] * (cam[axis] - mid / 4.0)
            if not facing > FACING_EPS:
                continue
            for j in range(4):
                for axis in range(3):
                    quads[n, j, axis] = corners[BOX_FACES[f, j], axis]
            light = (normals[f, 0] * sun[0] + normals[f, 1] * sun[1]) + normals[f, 2] * sun[2]
            lum = ambient + diffuse * min(max(light, 0.0), 1.0)
            for channel in range(3):
                colours[n, channel] = rgb[b, channel] * lum
            keys[n] = group_dist[group[b]] - 1e-3 * order[b]
            n += 1
    return quads[:n], colours[:n], keys[:n]


@_jit
def _pixel(value: float, n_px: int, sub: float) -> np.int32:
    """An image coordinate [px] as the fixed-point number fillConvexPoly takes, clipped
    to a few images' width around this one."""
    return np.int32(np.rint(min(max(value, -4.0 * n_px), 5.0 * n_px) * sub))


@_jit
def project(quads, cam, rot, focal, cu, cv, near, n_px, sub):
    """Quads (F, 4, 3) world -> which faces reach the image, index (P,), and their pixel
    polygons: vertices (V, 2) int32 fixed point (``sub`` per pixel), polygon k being rows
    starts[k]:starts[k + 1]. The faces wholly in front of the near plane that touch the
    image come first, then those crossing it, clipped to it (Sutherland-Hodgman) in the
    camera frame (x right, y down, z forward; ``rot`` the world-to-camera rotation)."""
    f_count = len(quads)
    pc = np.empty((f_count, 4, 3))
    for i in range(f_count):
        for j in range(4):
            d0, d1, d2 = quads[i, j, 0] - cam[0], quads[i, j, 1] - cam[1], quads[i, j, 2] - cam[2]
            for r in range(3):
                pc[i, j, r] = (d0 * rot[r, 0] + d1 * rot[r, 1]) + d2 * rot[r, 2]
    index = np.empty(f_count, np.int64)
    verts = np.empty((MAX_CLIPPED * f_count, 2), np.int32)
    starts = np.empty(f_count + 1, np.int64)
    starts[0] = 0
    p = v = 0
    for i in range(f_count):  # wholly in front of the near plane and touching the image
        front = True
        for j in range(4):
            front = front and pc[i, j, 2] >= near
        if not front:
            continue
        touches = True
        for axis in range(2):
            lo, hi = np.inf, -np.inf
            for j in range(4):
                value = (cu if axis == 0 else cv) + focal * pc[i, j, axis] / pc[i, j, 2]
                lo, hi = min(lo, value), max(hi, value)
            touches = touches and hi >= -1.0 and lo <= n_px
        if not touches:
            continue
        for j in range(4):
            verts[v, 0] = _pixel(cu + focal * pc[i, j, 0] / pc[i, j, 2], n_px, sub)
            verts[v, 1] = _pixel(cv + focal * pc[i, j, 1] / pc[i, j, 2], n_px, sub)
            v += 1
        index[p] = i
        p += 1
        starts[p] = v
    clipped = np.empty((MAX_CLIPPED, 3))
    for i in range(f_count):  # crossing the near plane
        ahead = 0
        for j in range(4):
            ahead += pc[i, j, 2] >= near
        if ahead == 0 or ahead == 4:
            continue
        k = 0
        for j in range(4):
            nxt = (j + 1) % 4
            a_in, b_in = pc[i, j, 2] >= near, pc[i, nxt, 2] >= near
            if a_in:
                for axis in range(3):
                    clipped[k, axis] = pc[i, j, axis]
                k += 1
            if a_in != b_in:
                t = (near - pc[i, j, 2]) / (pc[i, nxt, 2] - pc[i, j, 2])
                for axis in range(3):
                    clipped[k, axis] = pc[i, j, axis] + t * (pc[i, nxt, axis] - pc[i, j, axis])
                k += 1
        if k < 3:
            continue
        for j in range(k):
            verts[v, 0] = _pixel(cu + focal * clipped[j, 0] / clipped[j, 2], n_px, sub)
            verts[v, 1] = _pixel(cv + focal * clipped[j, 1] / clipped[j, 2], n_px, sub)
            v += 1
        index[p] = i
        p += 1
        starts[p] = v
    return index[:p], verts[:v], starts[:p + 1]


@_jit
def _upright(quads, n, ax, ay, bx, by, lo, hi) -> None:
    """quads[n]: the vertical rectangle with corners (a, lo), (b, lo), (b, hi), (a, hi)."""
    quads[n, 0, 0], quads[n, 0, 1], quads[n, 0, 2] = ax, ay, lo
    quads[n, 1, 0], quads[n, 1, 1], quads[n, 1, 2] = bx, by, lo
    quads[n, 2, 0], quads[n, 2, 1], quads[n, 2, 2] = bx, by, hi
    quads[n, 3, 0], quads[n, 3, 1], quads[n, 3, 2] = ax, ay, hi


@_jit
def wall_faces(p0, p1, height, rgb, mid, normal, half_len, cam, cos_yaw, sin_yaw, tan_half,
               draw_m, level, sun, ambient, diffuse):
    """The wall pieces (p0 to p1 (S, 2), height (S,), rgb (S, 3), midpoints, outward normals
    and half lengths) that face the camera at ``cam`` (3,) and may be in view: quads
    (F, 4, 3), Lambert-shaded rgb (F, 3), key (F,) the distance to the midpoint."""
    m = len(height)
    quads = np.empty((m, 4, 3))
    colours = np.empty((m, 3))
    keys = np.empty(m)
    n = 0
    for w in range(m):
        to_x, to_y = cam[0] - mid[w, 0], cam[1] - mid[w, 1]
        if not (sees(mid[w, 0] - cam[0], mid[w, 1] - cam[1], half_len[w], cos_yaw, sin_yaw,
                     tan_half, draw_m, level)
                and to_x * normal[w, 0] + to_y * normal[w, 1] > FACING_EPS):
            continue
        _upright(quads, n, p0[w, 0], p0[w, 1], p1[w, 0], p1[w, 1], 0.0, height[w])
        # the normal's z is 0; its product is kept so that the sum is numpy's normal @ sun
        light = (normal[w, 0] * sun[0] + normal[w, 1] * sun[1]) + 0.0 * sun[2]
        lum = ambient + diffuse * min(max(light, 0.0), 1.0)
        for channel in range(3):
            colours[n, channel] = rgb[w, channel] * lum
        keys[n] = math.hypot(to_x, to_y)
        n += 1
    return quads[:n], colours[:n], keys[:n]


@_jit
def lamp_faces(position, head_yaw, states, cam, cos_yaw, sin_yaw, tan_half, draw_m, level,
               focal, lamp_states, lamp_dz, lit_rgb, dark_rgb, side_m, min_lit_px, ahead_m):
    """The lamps (squares of ``side_m``, three per head, ``lamp_dz`` (3,) above its centre,
    ``ahead_m`` in front of it) of the signal heads (centre (K, 3), the yaw their lamps
    face (K,), LightState (K,)) that face the camera and may be in view, lamp by lamp: a
    lit one (the head's state is the lamp's) at least ``min_lit_px`` across, in its
    colour; quads (F, 4, 3), rgb (F, 3), key (F,) just nearer than the head's box, a lit
    lamp after the dark ones so that its glow is not cut by its neighbours."""
    k = len(head_yaw)
    kept = np.empty(k, np.int64)
    dist = np.empty(k)
    facing = np.empty((k, 2))  # the unit vector the kept heads' lamps face
    n_kept = 0
    for h in range(k):
        fx, fy = math.cos(head_yaw[h]), math.sin(head_yaw[h])
        to_x, to_y = cam[0] - position[h, 0], cam[1] - position[h, 1]
        if not (sees(position[h, 0] - cam[0], position[h, 1] - cam[1], 1.0, cos_yaw, sin_yaw,
                     tan_half, draw_m, level) and fx * to_x + fy * to_y > 0.0):
            continue
        kept[n_kept] = h
        dist[n_kept] = math.sqrt(to_x * to_x + to_y * to_y)
        facing[n_kept, 0], facing[n_kept, 1] = fx, fy
        n_kept += 1
    lamps = len(lamp_states)
    quads = np.empty((lamps * n_kept, 4, 3))
    colours = np.empty((lamps * n_kept, 3))
    keys = np.empty(lamps * n_kept)
    n = 0
    for lamp in range(lamps):
        for j in range(n_kept):
            h = kept[j]
            fx, fy = facing[j, 0], facing[j, 1]
            lit = states[h] == lamp_states[lamp]
            half = (max(side_m, min_lit_px * dist[j] / focal) if lit else side_m) / 2.0
            dir_x, dir_y = -fy * half, fx * half
            front_x, front_y = position[h, 0] + fx * ahead_m, position[h, 1] + fy * ahead_m
            z = position[h, 2] + lamp_dz[lamp]
            _upright(quads, n, front_x - dir_x, front_y - dir_y, front_x + dir_x,
                     front_y + dir_y, z - half, z + half)
            for channel in range(3):
                colours[n, channel] = lit_rgb[lamp, channel] if lit else dark_rgb[channel]
            keys[n] = dist[j] - (0.6 if lit else 0.5)
            n += 1
    return quads, colours, keys


@_jit
def brake_faces(position, yaw, size, braking, cam, cos_yaw, sin_yaw, tan_half, draw_m, level,
                lamp_w, lamp_h):
    """The two lit rear lamps (``lamp_w`` x ``lamp_h`` [m]) of each ``braking`` (N,) vehicle
    (centre (N, 2), yaw (N,), size (N, 3)) whose rear faces the camera and that may be in
    view, all left lamps first: quads (F, 4, 3), key (F,) just after the vehicle's own
    faces (the nearer of its centre and its cabin, as sensors.scene.actor_boxes)."""
    shown = np.empty(len(yaw), np.int64)
    keys = np.empty(len(yaw))
    rear = np.empty((len(yaw), 4))  # the shown vehicles' rear centre (x, y) and heading
    n_shown = 0
    for i in range(len(yaw)):
        if not (braking[i] and sees(position[i, 0] - cam[0], position[i, 1] - cam[1],
                                    math.hypot(size[i, 0], size[i, 1]) / 2.0, cos_yaw,
                                    sin_yaw, tan_half, draw_m, level)):
            continue
        fx, fy = math.cos(yaw[i]), math.sin(yaw[i])
        rear_x = position[i, 0] - fx * (size[i, 0] / 2.0 + 0.02)
        rear_y = position[i, 1] - fy * (size[i, 0] / 2.0 + 0.02)
        if not (cam[0] - rear_x) * -fx + (cam[1] - rear_y) * -fy > 0.0:
            continue
        cabin_x = position[i, 0] - fx * (0.08 * size[i, 0])
        cabin_y = position[i, 1] - fy * (0.08 * size[i, 0])
        keys[n_shown] = min(math.hypot(position[i, 0] - cam[0], position[i, 1] - cam[1]),
                            math.hypot(cabin_x - cam[0], cabin_y - cam[1])) - 2e-3
        shown[n_shown] = i
        rear[n_shown, 0], rear[n_shown, 1], rear[n_shown, 2], rear[n_shown, 3] = (
            rear_x, rear_y, fx, fy)
        n_shown += 1
    quads = np.empty((2 * n_shown, 4, 3))
    hw, hh = lamp_w / 2.0, lamp_h / 2.0
    n = 0
    for side in (1.0, -1.0):  # left, right
        for j in range(n_shown):
            i = shown[j]
            rear_x, rear_y, left_x, left_y = rear[j, 0], rear[j, 1], -rear[j, 3], rear[j, 2]
            offset = side * (size[i, 1] / 2.0 - 0.1 - hw)
            c_x, c_y = rear_x + left_x * offset, rear_y + left_y * offset
            zc = 0.55 * size[i, 2] * 0.7
            _upright(quads, n, c_x - left_x * hw, c_y - left_y * hw, c_x + left_x * hw,
                     c_y + left_y * hw, zc - hh, zc + hh)
            n += 1
    return quads, np.concatenate((keys[:n_shown], keys[:n_shown]))


def warm_up() -> None:
    """Compile (or load from the cache) every loop for the argument types the camera
    passes (box arrays writable, as the actors' and props', or read-only, as the signal
    heads'), so that a process that forks workers spares each of them the compile."""
    boxes = (np.zeros((1, 2)), np.zeros(1), np.ones((1, 3)), np.zeros(1), np.zeros((1, 3)),
             np.zeros(1, np.int64), np.zeros(1, np.int64))
    frozen = tuple(a.copy() for a in boxes)
    for a in frozen:
        a.flags.writeable = False
    cam, sun = np.array([-5.0, 0.0, 1.5]), np.array([0.0, 0.0, 1.0])
    for centre, yaw, size, z0, rgb, group, order in (boxes, frozen):
        quads = box_faces(centre, yaw, size, z0, rgb, group, order, cam, 1.0, 0.0, 1.0, 50.0,
                          True, sun, 0.5, 0.5)[0]
    project(quads, cam, np.eye(3), 100.0, 64.0, 64.0, 0.1, 128, 16.0)
    xy = np.zeros((1, 2))
    wall_faces(xy, xy + 1.0, np.ones(1), np.zeros((1, 3)), xy, xy + 1.0, np.ones(1), cam, 1.0,
               0.0, 1.0, 50.0, True, sun, 0.5, 0.5)
    lamp_faces(np.zeros((1, 3)), np.zeros(1), np.zeros(1, np.int64), cam, 1.0, 0.0, 1.0, 50.0,
               True, 100.0, np.zeros(3, np.int64), np.zeros(3), np.zeros((3, 3)), np.zeros(3),
               0.24, 3.0, 0.2)
    brake_faces(np.zeros((1, 2)), np.zeros(1), np.ones((1, 3)), np.ones(1, np.bool_), cam, 1.0,
                0.0, 1.0, 50.0, True, 0.3, 0.18)
