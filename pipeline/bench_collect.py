"""``python -m pipeline bench collect``: recorded samples/s and real-time factor per worker."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from pipeline.collect import CollectConfig, collect
from pipeline.rollout import RolloutConfig


def run(args: argparse.Namespace) -> None:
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
    print("  (includes the one-off start: town geometry, sensor scene, first imports)")
