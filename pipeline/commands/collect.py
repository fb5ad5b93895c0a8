"""``python -m pipeline collect``: the expert drives routes and 2 Hz frames are recorded."""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from pipeline.commands import finite_float, out_dir, seed
from pipeline.rollout import RolloutConfig


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "collect", help="collect an expert dataset",
        description="Drive the privileged expert (or your own privileged agent, --agent) along "
        "routes through background traffic and "
        "scenario actors, recording camera, LiDAR BEV, measurements and waypoint labels at 2 Hz. "
        "Without --routes a small route set is generated per town. One route = one shard.",
    )
    p.add_argument("--town", nargs="+", default=None, metavar="TOWN",
                   help="town(s) to generate routes in (default Town05); with --routes, the "
                   "one town to drive the file's routes on instead of their own (as "
                   "evaluate --town)")
    p.add_argument("--routes", help="CARLA-format route XML to drive instead of generated routes")
    p.add_argument("--kind", nargs="+", default=["short"], choices=["tiny", "short", "long"],
                   help="route kinds to generate (default short)")
    p.add_argument("--count", type=int, default=4, help="routes per town and kind (default 4)")
    p.add_argument("--frames", type=int, default=None,
                   help="stop once the dataset holds this many frames")
    p.add_argument("--out", type=out_dir, default=Path("runs/collect"), help="dataset directory")
    p.add_argument("--seed", type=seed, default=0,
                   help="seed of the generated routes and of every route's simulation "
                   "(default 0; same seed, same dataset)")
    p.add_argument("--workers", type=int, default=1,
                   help="parallel simulations (processes, or Ray tasks in flight)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local: a process pool on this machine (default); ray: Ray tasks on "
                   "a cluster (pip install 'sumodrive[ray]'); the shards are the same")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="Ray cluster to join (e.g. 10.0.0.5:6379 or 'auto'); default: start a "
                   "local one with --workers CPUs. Shards come back to this machine's --out")
    p.add_argument("--vehicles", type=int, default=None,
                   help="background vehicles (default: the town's Leaderboard density)")
    p.add_argument("--pedestrians", type=int, default=40, help="walkers (default 40)")
    p.add_argument("--scenario-rate", type=finite_float, default=1.0,
                   help="scenario actors per km of route (default 1)")
    p.add_argument("--config", default="small", metavar="PRESET",
                   help="model preset (small, paper or a YAML path) whose sensor resolution "
                   "to record at (default small, train's default preset: 128 px camera and "
                   "BEV; paper: 256 px, the paper's)")
    p.add_argument("--image-px", type=int, default=None, help="camera crop size [px]")
    p.add_argument("--bev-px", type=int, default=None, help="LiDAR BEV size [px]")
    p.add_argument("--shift-views", type=finite_float, default=0.0, metavar="SHARE",
                   help="share of the frames where the expert drives (0-1) seen from a "
                        "viewpoint shifted up to 3 m sideways and turned up to 20 deg, "
                        "with labels leading back to the expert's path: recovery examples "
                        "for the student (default 0, the paper's data)")
    p.add_argument("--agent", default="expert",
                   help="the privileged agent that drives: 'expert' (default) or your own "
                        "class as MODULE:CLASS or FILE.py:CLASS with privileged = True "
                        "(see the README's 'Your own agent'); target point and command labels "
                        "are its target_point_world and command, else the route's")
    p.add_argument("--agent-config", default=None, metavar="FILE",
                   help="a file your agent class is built with: CLASS(FILE)")
    p.add_argument("--resume", action="store_true", help="continue a killed collection in --out")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from model.config import load_preset
    from pipeline.data.collect import CollectConfig, collect
    from pipeline.data.stats import dataset_stats

    sensors = load_preset(args.config).sensors
    image_px, bev_px = sensors.camera_px, sensors.bev_px
    towns = tuple(args.town or (() if args.routes else ("Town05",)))
    config = CollectConfig(
        towns=towns, kinds=tuple(args.kind), count=args.count,
        routes_file=args.routes, seed=args.seed, workers=args.workers,
        target_frames=args.frames,
        image_px=image_px if args.image_px is None else args.image_px,
        bev_px=bev_px if args.bev_px is None else args.bev_px, shift_views=args.shift_views,
        backend=args.backend, address=args.address, agent=args.agent,
        agent_config=args.agent_config,
        rollout=RolloutConfig(vehicles=args.vehicles, pedestrians=args.pedestrians,
                              scenario_rate_per_km=args.scenario_rate),
    )
    bars: list[tqdm] = []  # made at the first report, so no empty bar precedes an error

    def progress(done: int, total: int) -> None:
        if not bars:
            bars.append(tqdm(desc="collect", unit="route", total=total))
        bars[0].total, bars[0].n = total, done
        bars[0].refresh()

    try:
        collect(config, args.out, resume=args.resume, progress=progress)
    finally:
        for bar in bars:
            bar.close()
    stats = dataset_stats(args.out)
    shares = ", ".join(f"{k} {v:.1f}%" for k, v in stats["shares_pct"].items())
    print(f"{args.out}: {stats['images']} images from {stats['routes']} routes ({shares})")
    return 0
