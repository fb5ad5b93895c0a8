"""The project's speed measurements; each prints its figures beside the target it is
measured against."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import sys

from pipeline.commands import finite_float, seed

BENCHMARKS = {
    "sim": ("sumo_bridge.bench", "simulation steps/s through the bridge vs bare libsumo"),
    "sensors": ("pipeline.bench.sensors", "ms per camera frame and LiDAR sweep + histogram"),
    "collect": ("pipeline.bench.collect", "recorded samples/s and real-time factor"),
    "evaluate": ("pipeline.bench.evaluate", "real-time factor of expert evaluation"),
    "train": ("model.bench", "training samples/s and inference ms per preset"),
    "scale": ("pipeline.bench.scale", "throughput with 1 and 2 workers per backend"),
}


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("bench", help="measure speed", description=__doc__)
    parser.add_argument("what", choices=sorted(BENCHMARKS), help=", ".join(
        f"{k}: {v[1]}" for k, v in BENCHMARKS.items()))
    parser.add_argument("--town", default="Town05", help="town to measure in (default Town05)")
    parser.add_argument("--seconds", type=finite_float, default=30.0,
                        help="simulated seconds per measurement (default 30)")
    parser.add_argument("--vehicles", type=int, default=120,
                        help="background vehicles (default 120, the Leaderboard's Town05)")
    parser.add_argument("--seed", type=seed, default=0,
                        help="simulation and route seed (default 0)")
    parser.add_argument("--agent", choices=["expert", "learned"], default="expert",
                        help="bench evaluate: the expert, or an untrained 'small' TransFuser "
                        "student beside it (its real-time factor and the time to validate "
                        "one checkpoint)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object of the named figures on stdout (the "
                        "table goes to stderr), to track them across machines")
    parser.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    if args.seconds <= 0:
        raise ValueError(f"--seconds must be positive, got {args.seconds:g}")
    module_name, _ = BENCHMARKS[args.what]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        raise SystemExit(f"error: benchmark '{args.what}' is not built yet") from None
    if not args.json:
        module.run(args)
        return 0
    with contextlib.redirect_stdout(sys.stderr):
        figures = module.run(args)
    print(json.dumps({"bench": args.what, "cpus": os.cpu_count(),
                      "load_average": round(os.getloadavg()[0], 2), **figures}))
    return 0
