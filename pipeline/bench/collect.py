"""``python -m pipeline bench collect``: recorded samples/s and real-time factor per worker.

A worker pays a one-off start (imports, the town's geometry, the sensors' static scene)
before its first route and then collects route after route. The bench measures the two
apart: the start is done first and timed on its own, the collection of two short routes
after it, so the per-route rate is what a long collection sustains; the rate with the
start included is printed too.

The two routes are collected REPEATS times (the bench checks that each repetition records
the same routes and sample counts). On a shared machine a neighbour's load inflates CPU
time by up to ~10 % from one run to the next; the fastest repetition is what the code
itself costs (the least disturbed, as ``timeit`` and ``bench sim`` report), and the
median and range are printed beside it.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from pipeline.rollout import RolloutConfig

REPEATS = 3  # collections of the same two routes; the fastest counts


def _warm_up(town: str) -> None:
    """What a collection worker does once: imports (also those a route makes on first
    use: libsumo with the session, the expert, the planner, the sensor rig), town
    geometry, sensor scene, the net's road graph (so no repetition pays them)."""
    from networks.registry import load_geometry, town_net_path
    from networks.routing import planner  # noqa: F401
    from networks.routing.road_graph import road_graph
    from pipeline.data.collect import collect  # noqa: F401  (the collector's imports)
    from pipeline.evaluation import criteria, monitor  # noqa: F401
    from pipeline.expert import agent  # noqa: F401
    from sensors import rig  # noqa: F401
    from sensors.scene import static_scene
    from sumo_bridge import session  # noqa: F401

    static_scene(load_geometry(town))
    road_graph(town_net_path(town))  # parsed once per process, for routes and the expert


def run(args: argparse.Namespace) -> dict[str, float]:
    wall0, cpu0 = time.perf_counter(), time.process_time()
    _warm_up(args.town)
    start_wall, start_cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    from pipeline.data.collect import CollectConfig, collect

    config = CollectConfig(
        towns=(args.town,), kinds=("short",), count=2, seed=args.seed, workers=1,
        rollout=RolloutConfig(vehicles=args.vehicles),
    )
    runs: list[tuple[float, float]] = []  # (wall, cpu) [s] per repetition
    shards: list[tuple[str, int]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(REPEATS):
            started, cpu_started = time.perf_counter(), time.process_time()
            manifest = collect(config, Path(tmp) / f"bench{k}")
            runs.append((time.perf_counter() - started, time.process_time() - cpu_started))
            done = [(s["route_id"], s["frames"]) for s in manifest["shards"]]
            if shards and done != shards:
                raise SystemExit(f"error: repetition {k + 1} recorded {done}, not {shards}")
            shards = done
    frames = sum(n for _, n in shards)
    # Each recorded frame stands for 10 ticks of 0.05 s; the tail frames without 4 future
    # frames are driven but not kept, so count them as simulated time too.
    sim_s = (frames + 4 * len(shards)) * 0.5
    wall_s, cpu_s = min(runs, key=lambda run: run[1])
    rates = sorted(frames / cpu for _, cpu in runs)
    print(f"bench collect: {args.town}, {args.vehicles} background vehicles, "
          f"{len(shards)} short routes, 1 worker process, fastest of {REPEATS} collections "
          "(the same routes and sample counts each time)")
    print(f"  recorded samples: {frames} in {wall_s:.1f} s wall = {frames / wall_s:.1f} samples/s")
    print(f"  real-time factor: {sim_s / wall_s:.1f}x wall (target >= 25x, 50 samples/s)")
    print(f"  per core (CPU time, what a loaded machine does not distort): "
          f"{frames / cpu_s:.1f} samples/s, {sim_s / cpu_s:.1f}x real time; median of "
          f"{REPEATS} {statistics.median(rates):.1f}, range {rates[0]:.1f}-{rates[-1]:.1f}")
    print(f"  one-off worker start (imports, town geometry, sensor scene): {start_cpu:.1f} s "
          f"CPU ({start_wall:.1f} s wall), not in the figures above; with it, "
          f"{frames / (cpu_s + start_cpu):.1f} samples/s per core for these 2 routes")
    return {"samples_per_s": frames / wall_s, "samples_per_s_per_core": frames / cpu_s,
            "samples_per_s_per_core_median": statistics.median(rates),
            "rtf_wall": sim_s / wall_s, "rtf_per_core": sim_s / cpu_s,
            "worker_start_cpu_s": start_cpu}
