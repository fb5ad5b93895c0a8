"""``python -m pipeline bench collect``: recorded samples/s and real-time factor per worker.

A worker pays a one-off start (imports, the town's geometry, the sensors' static scene)
before its first route and then collects route after route. The bench measures the two
apart: the start is done first and timed on its own, the collection of two short routes
after it, so the per-route rate is what a long collection sustains; the rate with the
start included is printed too.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from pipeline.rollout import RolloutConfig


def _warm_up(town: str) -> None:
    """What a collection worker does once: imports (also those a route makes on first
    use: libsumo with the session, the expert, the planner, the sensor rig), town
    geometry, sensor scene."""
    from networks.registry import load_geometry
    from pipeline import criteria, expert, planner, route_monitor  # noqa: F401
    from pipeline.collect import collect  # noqa: F401  (the collector's imports)
    from sensors import rig  # noqa: F401
    from sensors.scene import static_scene
    from sumo_bridge import session  # noqa: F401

    static_scene(load_geometry(town))


def run(args: argparse.Namespace) -> None:
    wall0, cpu0 = time.perf_counter(), time.process_time()
    _warm_up(args.town)
    start_wall, start_cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    from pipeline.collect import CollectConfig, collect

    config = CollectConfig(
        towns=(args.town,), kinds=("short",), count=2, seed=args.seed, workers=1,
        rollout=RolloutConfig(vehicles=args.vehicles),
    )
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench"
        started, cpu_started = time.perf_counter(), time.process_time()
        manifest = collect(config, out)
        wall_s = time.perf_counter() - started
        cpu_s = time.process_time() - cpu_started
    frames = sum(s["frames"] for s in manifest["shards"])
    # Each recorded frame stands for 10 ticks of 0.05 s; the tail frames without 4 future
    # frames are driven but not kept, so count them as simulated time too.
    sim_s = (frames + 4 * len(manifest["shards"])) * 0.5
    print(f"bench collect: {args.town}, {args.vehicles} background vehicles, "
          f"{len(manifest['shards'])} short routes, 1 worker process")
    print(f"  recorded samples: {frames} in {wall_s:.1f} s wall = {frames / wall_s:.1f} samples/s")
    print(f"  real-time factor: {sim_s / wall_s:.1f}x wall (target >= 25x, 50 samples/s)")
    print(f"  per core (CPU time, what a loaded machine does not distort): "
          f"{frames / cpu_s:.1f} samples/s, {sim_s / cpu_s:.1f}x real time")
    print(f"  one-off worker start (imports, town geometry, sensor scene): {start_cpu:.1f} s "
          f"CPU ({start_wall:.1f} s wall), not in the figures above; with it, "
          f"{frames / (cpu_s + start_cpu):.1f} samples/s per core for these 2 routes")
