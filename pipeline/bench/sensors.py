"""``python -m pipeline bench sensors``: ms per camera frame and per LiDAR sweep + BEV.

Scene: real snapshots of ``--town`` (default Town05) with ``--vehicles`` background
vehicles, recorded every 0.5 s while the expert drives a generated route for
``--seconds``; walkers are added on the sidewalks around the ego until at least
BUSY_PEDESTRIANS stand within BUSY_RADIUS_M (the issue's busy scene). Without the bridge
or the town, a constructed busy grid town (sensors/synthetic.py). Each snapshot is
rendered REPEATS times and its fastest CPU time kept (the machine is shared: CPU time and
the minimum exclude other processes); the figures are medians over snapshots, one core.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import time
from collections.abc import Callable

import numpy as np
from tqdm import tqdm

from networks.geometry import MapGeometry
from sensors import camera as cam_mod
from sensors import lidar as lidar_mod
from sensors.bev import bev_window_rad, lidar_bev, moving_reach_m
from sensors.config import BevConfig, CameraConfig, LidarConfig
from sensors.raster import GroundClass
from sensors.scene import build_static_scene, static_scene
from sensors.synthetic import PED_SIZE, busy_snapshot, grid_town
from sumo_bridge.snapshot import EGO_TICK_MOTION_M, ActorKind, Actors, Snapshot

BUSY_PEDESTRIANS = 20  # issue 3: 20+ pedestrians near the ego
BUSY_RADIUS_M = 40.0
REPEATS = 5
TARGET_MS = 4.0  # issue 3: camera + LiDAR together <= 4 ms on one core


class _Collector:
    """Tick observer keeping every 10th snapshot."""

    def __init__(self) -> None:
        self.snapshots: list[Snapshot] = []
        self.geometry: MapGeometry | None = None

    def on_start(self, route, geometry, first) -> None:
        self.geometry = geometry

    def on_tick(self, snapshot, control) -> None:
        if snapshot.tick % 10 == 0 and snapshot.ego is not None:
            self.snapshots.append(snapshot)


def _real_scene(args: argparse.Namespace) -> tuple[MapGeometry, list[Snapshot], str]:
    from pipeline.commands.render import _route
    from pipeline.expert.agent import ExpertAgent
    from pipeline.rollout import RolloutConfig, run_route

    route = _route(args.town, args.seed, "long")
    collector = _Collector()
    config = RolloutConfig(vehicles=args.vehicles, pedestrians=BUSY_PEDESTRIANS * 3,
                           scenario_rate_per_km=0.0, max_time_s=args.seconds)
    run_route(route, ExpertAgent(), args.seed, config, [collector])
    assert collector.geometry is not None
    where = f"{args.town} (SUMO, route {route.spec.route_id})"
    return collector.geometry, collector.snapshots, where


def _add_walkers(snap: Snapshot, geometry: MapGeometry, rng: np.random.Generator) -> Snapshot:
    """Add walkers on sidewalk cells within BUSY_RADIUS_M of the ego up to BUSY_PEDESTRIANS."""
    a, ego = snap.actors, snap.ego
    assert ego is not None
    near = np.hypot(*(a.position - ego.position).T) < BUSY_RADIUS_M
    missing = BUSY_PEDESTRIANS - int(np.sum(near & a.of_kind(ActorKind.PEDESTRIAN)))
    if missing <= 0:
        return snap
    cand = ego.position + rng.uniform(-BUSY_RADIUS_M, BUSY_RADIUS_M, (missing * 400, 2))
    ground = static_scene(geometry).ground
    inside = np.hypot(*(cand - ego.position).T) < BUSY_RADIUS_M - 1.0
    cand = cand[inside & (ground.classes_at(cand) == GroundClass.SIDEWALK)][:missing]
    n = len(cand)
    ids = a.ids + tuple(f"bench.walker{i}" for i in range(n))
    actors = Actors(ids=ids, kind=np.concatenate([a.kind, np.full(n, ActorKind.PEDESTRIAN)]),
                    position=np.concatenate([a.position, cand]),
                    yaw_rad=np.concatenate([a.yaw_rad, rng.uniform(-np.pi, np.pi, n)]),
                    speed_mps=np.concatenate([a.speed_mps, np.zeros(n)]),
                    size=np.concatenate([a.size, np.tile(PED_SIZE, (n, 1))]),
                    lane_ids=a.lane_ids + ("",) * n,
                    signals=np.concatenate([a.signals, np.zeros(n, np.int64)]))
    return Snapshot(snap.tick, snap.time_s, ego, actors, snap.signal_state)


def _best_ms(fn: Callable[[], object]) -> float:
    """Fastest of REPEATS runs in CPU time of this thread [ms] (time.thread_time: what one
    core spends, not counting time the shared machine gives to other processes)."""
    best = np.inf
    for _ in range(REPEATS):
        t = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t)
    return best * 1e3


def _stages(snap: Snapshot, geometry: MapGeometry, cc: CameraConfig, lc: LidarConfig) -> dict:
    """Fastest ms of the main stages on one snapshot: where the time goes."""
    scene = static_scene(geometry)
    c, yaw = cam_mod.camera_pose(snap, cc)
    img = cam_mod._sky(cc).copy()
    view = cam_mod._View.of(c, yaw, cc)
    rays = lidar_mod._rays(snap, lc, 0)
    image = lidar_mod._ground(rays, geometry)
    return {
        "camera ground warp": _best_ms(lambda: cam_mod._ground(img, scene, c, yaw, cc)),
        "camera walls cull": _best_ms(lambda: cam_mod._wall_faces(scene.walls, view)),
        "lidar ground": _best_ms(lambda: lidar_mod._ground(rays, geometry)),
        "lidar walls": _best_ms(lambda: lidar_mod._walls(rays, geometry, image.copy())),
    }


def run(args: argparse.Namespace) -> dict[str, float]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        geometry, snaps, where = _real_scene(args)
    except (ImportError, ValueError, OSError) as exc:  # no bridge or no town: constructed scene
        print(f"(no SUMO scene: {exc}; using the constructed grid town)")
        geometry = grid_town(blocks=6)
        snaps = [busy_snapshot(geometry, seed=args.seed + i, vehicles=args.vehicles,
                               pedestrians=BUSY_PEDESTRIANS + 5, ego_lane=i) for i in range(20)]
        where = "constructed 6x6 grid town"
    t = time.perf_counter()
    build_static_scene(geometry)
    build_s = time.perf_counter() - t
    rng = np.random.default_rng(args.seed)
    snaps = [_add_walkers(s, geometry, rng) for s in snaps]
    cc, lc, bc = CameraConfig(), LidarConfig(), BevConfig()
    static_scene(geometry)
    cam_ms, lid_ms, window_ms = [], [], []
    window = bev_window_rad(bc, lc)
    reach = moving_reach_m(bc, lc, EGO_TICK_MOTION_M)
    for i, s in enumerate(tqdm(snaps, desc="sensors", unit="snapshot")):
        def camera(s: Snapshot = s) -> object:
            return cam_mod.render_camera(s, geometry, cc)

        def lidar(s: Snapshot = s, i: int = i, w: float | None = None,
                  reach: float | None = None) -> object:
            return lidar_bev(lidar_mod.lidar_sweep(s, geometry, lc, rng, phase=i,
                                                   window_rad=w, reach_m=reach), bc)

        cam_ms.append(_best_ms(camera))
        lid_ms.append(_best_ms(lidar))
        window_ms.append(_best_ms(functools.partial(lidar, w=window, reach=reach)))
    _report(where, snaps, geometry, build_s, np.array(cam_ms), np.array(lid_ms),
            _stages(snaps[len(snaps) // 2], geometry, cc, lc))
    figures = {"camera_ms": float(np.median(cam_ms)), "lidar_bev_ms": float(np.median(lid_ms)),
               "together_ms": float(np.median(np.array(cam_ms) + np.array(lid_ms)))}
    if window is not None:
        figures["lidar_bev_window_ms"] = float(np.median(window_ms))
        print(f"LiDAR half sweep cast only within {math.degrees(window):.0f} deg of ahead "
              f"and {reach:.0f} m of the sensor (all the BEV can use, at this pose or the "
              f"next; what evaluation casts): median "
              f"{np.median(window_ms):.2f} ms")
    return figures


def _report(where: str, snaps: list[Snapshot], geometry: MapGeometry, build_s: float,
            cam: np.ndarray, lid: np.ndarray, stages: dict) -> None:
    vehicles = [int(np.sum(~s.actors.of_kind(ActorKind.PEDESTRIAN))) for s in snaps]
    peds = [int(np.sum(s.actors.of_kind(ActorKind.PEDESTRIAN) & (np.hypot(
        *(s.actors.position - s.ego.position).T) < BUSY_RADIUS_M))) for s in snaps if s.ego]
    total = np.median(cam + lid)
    print(f"scene: {where}; {len(snaps)} snapshots; vehicles in town {min(vehicles)}-"
          f"{max(vehicles)}; pedestrians within {BUSY_RADIUS_M:.0f} m of the ego: "
          f"median {int(np.median(peds))}")
    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} CPUs, load average {load:.1f} while measuring "
          "(CPU times inflate when other processes share the cores)")
    print(f"map: {len(geometry.buildings)} buildings, {len(geometry.props)} props, "
          f"{len(geometry.lanes)} lanes; static scene build (once per town) {build_s:.2f} s")
    print(f"camera 256x256 (crop of 400x300, 100 deg): median {np.median(cam):.2f} ms, "
          f"p90 {np.percentile(cam, 90):.2f} ms")
    print(f"LiDAR half sweep ({LidarConfig().columns_per_revolution // 2} x 64 rays) + BEV "
          f"256x256: median {np.median(lid):.2f} ms, p90 {np.percentile(lid, 90):.2f} ms")
    verdict = "meets" if total <= TARGET_MS else "misses"
    print(f"together: {total:.2f} ms per tick = {1e3 / total:.0f} frames/s on one core "
          f"({verdict} the {TARGET_MS:.0f} ms target; CARLA + TransFuser: 5-10 frames/s)")
    print("stages (ms): " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    print("bound: the per-face and per-object work runs in compiled loops; what is left is "
          "the camera's ground warp (two cv2 calls), one cv2.fillConvexPoly per visible face "
          "(~150) and the actors' boxes, and the LiDAR's dropout draws and point assembly in "
          "numpy over ~30 000 rays")
