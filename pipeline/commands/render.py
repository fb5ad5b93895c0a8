"""``python -m pipeline render``: drive a route with traffic and write what the sensors see.

The ego is the project's expert (pipeline/expert/agent.py: lane-following along the planned
route through model/controller.py's WaypointController, braking for vehicles, walkers
and red lights) on a route the route generator draws for the seed. Every recorded frame
(2 Hz) gives a camera PNG, a LiDAR BEV PNG and a top-down PNG; a contact sheet sums up.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from networks.files import refuse_foreign_folder
from pipeline.commands import finite_float, out_dir, seed
from sensors.config import TopDownConfig
from sensors.errors import RenderError
from sensors.render import RenderObserver
from sensors.rig import SensorRig
from sumo_bridge.snapshot import SIM_STEP_S


def _route(town: str, seed: int, kind: str):
    from networks.errors import RouteError
    from networks.routing.planner import plan_route
    from pipeline.routes.generate import generate_routes

    for k in (kind, "short", "tiny"):
        for spec in generate_routes(town, k, 3, seed):
            try:
                return plan_route(spec)
            except RouteError:
                continue
    raise RenderError(f"{town}: no drivable route found for seed {seed}")


def render(args: argparse.Namespace) -> int:
    from pipeline.expert.agent import ExpertAgent
    from pipeline.rollout import RolloutConfig, run_route

    if args.seconds <= 0:
        raise ValueError(f"--seconds must be positive, got {args.seconds}")
    out = Path(args.out)
    refuse_foreign_folder(out, _is_render, "render")
    route = _route(args.town, args.seed, args.route_kind)
    rig = SensorRig(args.image_px, args.bev_px)
    topdown = TopDownConfig(pixels=args.image_px, pixels_per_m=4.0 * args.image_px / 256)
    ticks = int(round(args.seconds / SIM_STEP_S))
    config = RolloutConfig(vehicles=args.vehicles, pedestrians=args.pedestrians,
                           scenario_rate_per_km=0.0, max_time_s=args.seconds)  # checks first
    with tqdm(total=ticks, desc=f"render {args.town}", unit="tick") as bar:
        observer = RenderObserver(out, rig, topdown, np.random.default_rng([args.seed, 3]), bar)
        result = run_route(route, ExpertAgent(), args.seed, config, [observer])
    sheet = observer.write_contact_sheet()
    resolved = {"args": {k: v for k, v in vars(args).items() if k != "handler"},
                "route_id": route.spec.route_id, "end_reason": result.end_reason,
                "frames": len(observer.frames),
                "camera": dataclasses.asdict(rig.camera_config),
                "lidar": dataclasses.asdict(rig.lidar_config),
                "bev": dataclasses.asdict(rig.bev_config), "topdown": dataclasses.asdict(topdown)}
    (out / "config.json").write_text(json.dumps(resolved, indent=2))
    print(f"{len(observer.frames)} frames of route {route.spec.route_id} "
          f"({result.end_reason}) -> {out}; contact sheet {sheet}")
    return 0


RENDER_ENTRIES = frozenset({"camera", "lidar", "topdown", "config.json", "contact_sheet.png"})


def _is_render(folder: Path) -> bool:
    """Whether an earlier render wrote ``folder``: only what a render writes is in it, and
    its config.json, if there is one, is a render's."""
    if not {p.name for p in folder.iterdir()} - {".sumodrive.lock"} <= RENDER_ENTRIES:
        return False
    try:
        config = json.loads((folder / "config.json").read_text())
    except FileNotFoundError:
        return True  # a render that stopped before its last file
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(config, dict) and {"route_id", "topdown"} <= set(config)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="drive a route and write camera / LiDAR / top-down PNGs",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--town", default="Town03", help="town name (built-in or imported)")
    p.add_argument("--seed", type=seed, default=1, help="simulation and route seed")
    p.add_argument("--seconds", type=finite_float, default=20.0, help="simulated seconds to drive")
    p.add_argument("--out", required=True, type=out_dir, help="output directory (created)")
    p.add_argument("--vehicles", type=int, default=None,
                   help="background vehicles (default: the town's Leaderboard density)")
    p.add_argument("--pedestrians", type=int, default=60, help="walkers in the town")
    p.add_argument("--image-px", type=int, default=256, help="camera output side [px]")
    p.add_argument("--bev-px", type=int, default=256, help="LiDAR BEV side [px]")
    p.add_argument("--route-kind", choices=("tiny", "short", "long"), default="long",
                   help="kind of generated route to drive (default long)")
    p.set_defaults(handler=render)
