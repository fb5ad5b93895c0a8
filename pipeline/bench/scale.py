"""``python -m pipeline bench scale``: collect throughput with 1 and 2 workers per backend.

The same few short routes (cut to ``--seconds`` of simulation in all) are collected with
the local backend (1 worker = in this process, 2 = a process pool) and, when Ray is
installed, on a local Ray cluster of 2 CPUs (started once; its start-up is reported apart,
not charged to the runs). Scaling efficiency = throughput(2) / (2 x throughput(1)); on a
machine with fewer than 2 free cores it cannot reach 1.

Read the figures with their one-off costs in mind: every fresh worker process pays about
5 s once per town (imports, the camera's static scene and ground raster, the road graph)
before its first route. The 1-worker local run drives in this already warm process; the
pool's workers start cold in every run; Ray's workers stay alive between the two ray runs.
Short benchmark routes make these costs dominate; long collections amortise them.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

from pipeline.data.collect import CollectConfig, collect, make_jobs
from pipeline.rollout import RolloutConfig

SCALE_ROUTES = 4  # 4 routes keep 2 workers busy twice
ROUTE_SHARE = 0.5  # each route drives this share of --seconds (default 30 -> 15 s a route)
WARMUP_S = 2.0  # a first tiny route in this process: imports, town geometry, caches
SCALE_PEDESTRIANS = 10
WORKER_COUNTS = (1, 2)


@dataclass(frozen=True, slots=True)
class ScaleRun:
    """One measurement: ``routes`` routes, ``samples`` recorded frames in ``wall_s`` [s]."""

    backend: str
    workers: int
    routes: int
    samples: int
    wall_s: float

    @property
    def routes_per_min(self) -> float:
        return 60.0 * self.routes / self.wall_s

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.wall_s


def scaling_efficiency(one: ScaleRun, two: ScaleRun) -> float:
    """Throughput with ``two.workers`` over ``two.workers`` times that with one worker."""
    return two.samples_per_s / (two.workers * one.samples_per_s)


def _config(args: argparse.Namespace, routes_file: str | None, backend: str,
            workers: int, route_s: float) -> CollectConfig:
    rollout = RolloutConfig(vehicles=args.vehicles, pedestrians=SCALE_PEDESTRIANS,
                            max_time_s=route_s)
    return CollectConfig(towns=(args.town,), count=SCALE_ROUTES, routes_file=routes_file,
                         seed=args.seed, workers=workers, backend=backend, rollout=rollout)


def _measure(config: CollectConfig, root: Path) -> ScaleRun:
    out = root / f"{config.backend}-{config.workers}"
    started = time.perf_counter()
    manifest = collect(config, out)
    wall_s = time.perf_counter() - started
    samples = sum(s["frames"] for s in manifest["shards"])
    return ScaleRun(config.backend, config.workers, manifest["routes_total"], samples, wall_s)


def _start_ray(workers: int) -> float:
    """Start the local cluster every ray run shares; returns its start-up time [s]."""
    from pipeline.backends import FORWARDED_ENV, WORKER_THREADS_ENV, import_ray

    ray = import_ray()
    env = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ} | WORKER_THREADS_ENV
    started = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, _node_ip_address="127.0.0.1",
             runtime_env={"env_vars": env}, log_to_driver=False, configure_logging=False)
    return time.perf_counter() - started


def _report(runs: list[ScaleRun]) -> None:
    for run in runs:
        print(f"  {run.backend:5s} {run.workers} worker(s): {run.routes} routes, "
              f"{run.samples} samples in {run.wall_s:5.1f} s = {run.routes_per_min:5.1f} "
              f"routes/min, {run.samples_per_s:5.1f} samples/s")
    for backend in dict.fromkeys(r.backend for r in runs):
        one, two = (next(r for r in runs if r.backend == backend and r.workers == w)
                    for w in WORKER_COUNTS)
        print(f"  {backend}: scaling efficiency 1 -> 2 workers "
              f"{100 * scaling_efficiency(one, two):.0f}%")


def run(args: argparse.Namespace) -> dict[str, float]:
    backends = ["local"]
    has_ray = importlib.util.find_spec("ray") is not None
    if has_ray:
        backends.append("ray")
    route_s = args.seconds * ROUTE_SHARE
    print(f"bench scale: {args.town}, {SCALE_ROUTES} short routes x {route_s:.1f} s "
          f"simulated, {args.vehicles} background vehicles, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}")
    if not has_ray:
        print("  (ray not installed: pip install 'sumodrive[ray]' to measure it too)")
    runs: list[ScaleRun] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        make_jobs(_config(args, None, "local", 1, route_s), root)  # routes, once, untimed
        routes_file = str(root / "routes.xml")
        warmup = replace(_config(args, routes_file, "local", 1, WARMUP_S), target_frames=1)
        collect(warmup, root / "warmup")
        for workers in WORKER_COUNTS:
            runs.append(_measure(_config(args, routes_file, "local", workers, route_s), root))
        if has_ray:
            print(f"  ray local cluster start-up: {_start_ray(max(WORKER_COUNTS)):.1f} s")
            try:
                for workers in WORKER_COUNTS:
                    config = _config(args, routes_file, "ray", workers, route_s)
                    runs.append(_measure(config, root))
            finally:
                import ray

                ray.shutdown()
    _report(runs)
    print("  (fresh workers pay ~5 s start-up each; 1 local worker runs in this warm process)")
    return {f"{r.backend}_{r.workers}_workers_samples_per_s": r.samples_per_s for r in runs}
