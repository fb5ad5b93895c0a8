"""Inspect a collected dataset: its size and manoeuvre shares, or a strip of one route's
frames (camera over LiDAR BEV, with the waypoint labels drawn)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sensors.errors import DatasetError


def bev_pixels(points_ego: np.ndarray, pixels: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) of ego-frame points (N, 2) [m] in a BEV of ``pixels``, by the sensors'
    own cell convention (sensors.bev: row 0 = far edge, col 0 = left edge)."""
    from dataclasses import replace

    from sensors.config import BevConfig

    cfg = replace(BevConfig(), pixels=pixels)
    rows = (cfg.origin_x_m + cfg.ahead_m - points_ego[:, 0]) * cfg.rows_per_m
    cols = (cfg.side_m - points_ego[:, 1]) * cfg.cols_per_m
    return rows, cols


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="inspect a dataset", description=__doc__)
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    stats = dsub.add_parser("stats", help="#images, #routes, maneuver shares (paper Tab. 1)",
                            description="One row per dataset: #images, #routes, the "
                            "manoeuvre shares of the frames (paper Tab. 1), standing and "
                            "start-up frames, towns.")
    stats.add_argument("dirs", nargs="+", type=Path, metavar="DIR",
                       help="dataset directories (collect --out)")
    stats.set_defaults(handler=_stats)
    show = dsub.add_parser("show", help="a strip of frames of one route with waypoints drawn",
                           description="A PNG strip of evenly spaced frames of one route: "
                           "camera on top, LiDAR BEV below with the 4 waypoint labels.")
    show.add_argument("dir", type=Path, metavar="DIR", help="dataset directory (collect --out)")
    show.add_argument("--route", required=True, help="route id (see dataset stats / manifest)")
    show.add_argument("--frames", type=int, default=6, help="frames in the strip (default 6)")
    show.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
    show.set_defaults(handler=_show)
    verify = dsub.add_parser("verify", help="check every shard against the manifest",
                             description="Reads every shard the manifest lists and checks "
                             "it against the SHA-256 the manifest keeps (datasets written "
                             "before that: every zip member against its CRC). Names each "
                             "shard that is missing or corrupt; exit 1 if any.")
    verify.add_argument("dirs", nargs="+", type=Path, metavar="DIR",
                        help="dataset directories (collect --out)")
    verify.set_defaults(handler=_verify)


def _verify(args: argparse.Namespace) -> int:
    from sensors.shards import read_manifest, verify_dataset

    bad = 0
    for root in args.dirs:
        problems = verify_dataset(root)
        for problem in problems:
            print(f"{root}: {problem}")
        shards = sum(1 for s in read_manifest(root)["shards"] if s.get("frames"))
        print(f"{root}: {shards - len(problems)} of {shards} shards intact")
        bad += len(problems)
    return 1 if bad else 0


def _stats(args: argparse.Namespace) -> int:
    from pipeline.data.stats import dataset_stats

    stats = [(root, dataset_stats(root)) for root in args.dirs]  # every error before output
    print(f"{'dataset':<32} {'#images':>8} {'#routes':>8} {'follow':>7} {'straight':>8} "
          f"{'left':>6} {'right':>6} {'standing':>8} {'start-ups':>9}  towns")
    for root, s in stats:
        sh = s["shares_pct"]
        print(f"{str(root):<32} {s['images']:>8} {s['routes']:>8} {sh['follow lane']:>6.1f}% "
              f"{sh['straight']:>7.1f}% {sh['left']:>5.1f}% {sh['right']:>5.1f}% "
              f"{s['standing']:>8} {s['startups']:>9}  {','.join(s['towns'])}")
    print("standing: the expert is still and stays for 2 s (train --standing-keep thins "
          "them); start-ups: still, then moving off (always trained on)")
    return 0


def _show(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from networks.render import image_path, save_figure
    from sensors.shards import load_shard, read_manifest

    if args.frames < 1:
        raise DatasetError(f"--frames must be >= 1, got {args.frames}")
    args.output = image_path(args.output)
    manifest = read_manifest(args.dir)
    entry = next((s for s in manifest["shards"] if s["route_id"] == args.route), None)
    if entry is None:
        known = ", ".join(s["route_id"] for s in manifest["shards"][:10])
        raise DatasetError(f"no route {args.route!r} in {args.dir} (routes: {known})")
    shard = load_shard(args.dir, entry["file"], sha256=entry.get("sha256"))
    n = len(shard["camera"])
    picks = np.linspace(0, n - 1, min(args.frames, n)).round().astype(int)
    fig, axes = plt.subplots(2, len(picks), figsize=(2.6 * len(picks), 5.6), squeeze=False)
    for col, i in enumerate(picks):
        axes[0, col].imshow(shard["camera"][i])
        title = f"frame {i}  {shard['speed'][i]:.1f} m/s"
        if "view_offset" in shard and shard["view_offset"][i].any():
            side, turn = shard["view_offset"][i]
            title += f"\nview shifted {side:+.1f} m, {np.degrees(turn):+.0f} deg"
        axes[0, col].set_title(title, fontsize=8)
        bev = shard["lidar_bev"][i].astype(np.float32) / 5.0
        h, w = bev.shape[1:]
        rgb = np.stack([bev[1], bev[0], np.zeros_like(bev[0])], axis=-1)
        axes[1, col].imshow(np.clip(rgb * 1.5, 0, 1))
        rows, cols = bev_pixels(shard["waypoints"][i], h)
        axes[1, col].plot(cols, rows, "o-", color="cyan", ms=3)
        rows, cols = bev_pixels(shard["target_point"][i][None], h)
        axes[1, col].plot(cols, rows, "x", color="magenta")
        axes[1, col].set_xlim(-0.5, w - 0.5)
        axes[1, col].set_ylim(h - 0.5, -0.5)
        for ax in axes[:, col]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"{args.dir} route {args.route} ({entry['town']}): camera, LiDAR BEV "
                 "(green low, red high) with waypoints (cyan) and target point (magenta)",
                 fontsize=9)
    fig.tight_layout()
    save_figure(fig, args.output, 100)
    print(f"wrote {args.output}")
    return 0
