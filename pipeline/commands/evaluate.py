"""``python -m pipeline evaluate``: closed-loop Leaderboard evaluation of an agent."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from pipeline.commands import finite_float, out_dir, seed

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "evaluate", help="drive an agent on routes and score it (Leaderboard 1.0 metrics)",
        description="Drive the expert or a trained checkpoint on every route of a route file "
        "for every seed, headless in a process pool. Writes OUT/records/*.json (one per route "
        "and seed; a rerun resumes), OUT/routes/*.png (driven path with infractions), "
        "OUT/summary.json, OUT/summary.csv, OUT/routes.csv, and prints the paper's Tab. 5 row "
        "(DS, RC, IS in %, failures and infractions per km; mean +- std over seeds). Every "
        "route run counts: a failed one scores DS 0 and RC 0. Infractions per km are pooled "
        "(all events / all km driven, as Leaderboard 2.x; Leaderboard 1.0 sums per-route "
        "rates). A rerun resumes and drives again the runs whose worker died or whose "
        "simulation failed.")
    parser.add_argument("--rescore", action="store_true",
                        help="score the finished evaluation in --out again from its records "
                        "with today's scoring rules, without driving (--agent and --routes "
                        "are not needed)")
    parser.add_argument("--agent",
                        help="'expert', 'baseline:constant-throttle' (straight ahead at a "
                             "fixed throttle, a floor for learned agents), the path of a "
                             "training checkpoint (.pt), your own agent class as "
                             "MODULE:CLASS or FILE.py:CLASS, or a CARLA Leaderboard 1.0 "
                             "agent as leaderboard:FILE.py[:CLASS] (see the README's 'Your "
                             "own agent')")
    parser.add_argument("--agent-config", default=None, metavar="FILE",
                        help="a file your agent class is built with: CLASS(FILE); a "
                             "Leaderboard agent's path_to_conf_file")
    parser.add_argument("--routes", type=Path, help="route file (CARLA XML)")
    parser.add_argument("--town", default=None,
                        help="run every route on this town instead of the one the file names "
                        "(e.g. a CARLA map imported under another name)")
    parser.add_argument("--seeds", type=seed, nargs="+", default=[0],
                        help="simulation seeds; each route runs once per seed (default 0)")
    parser.add_argument("--workers", type=int, default=1,
                        help="parallel simulations, one process each (default 1)")
    parser.add_argument("--batch", type=int, default=None, metavar="N",
                        help="a checkpoint agent drives N routes side by side in each "
                        "worker and runs its network once for all of them (default 8; 1: "
                        "one route per worker); the results are the same for any N")
    parser.add_argument("--out", required=True, type=out_dir, help="output directory")
    parser.add_argument("--vehicles", type=int, default=None,
                        help="background vehicles (default: the town's Leaderboard density)")
    parser.add_argument("--pedestrians", type=int, default=40, help="walkers (default 40)")
    parser.add_argument("--scenario-rate", type=finite_float, default=None,
                        help="scenario actors per km of route (default: the rollout's)")
    parser.add_argument("--scenarios", type=Path, default=None, metavar="FILE.json",
                        help="a Leaderboard 1.0 scenario file: its trigger points on each "
                             "route place the scenario actors (instead of --scenario-rate); "
                             "each record lists the triggers met and what they became")
    parser.add_argument("--video", action="store_true",
                        help="also write OUT/videos/*.mp4 of camera + top-down view")
    parser.add_argument("--export-sumo", action="store_true",
                        help="also write OUT/sumo/*/scene.sumocfg to open in sumo-gui")
    parser.add_argument("--backend", choices=["local", "ray"], default="local",
                        help="where the routes run: a local process pool (default) or Ray")
    parser.add_argument("--address", default=None,
                        help="Ray cluster address (with --backend ray; default: a local one)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(handler=_run)


def _blocked_text(what: dict | None) -> str:
    if not what:
        return "the agent stood still for 180 s (it names no hazard)"
    if not what.get("kind"):
        return "the agent stood still for 180 s with nothing ahead that it waited for"
    return (f"waited for {what['kind']} {what['id']} {what['distance_m']:.1f} m ahead "
            "for 180 s")


def _scenario_fields(args: argparse.Namespace) -> tuple[str, str | None]:
    """RolloutConfig fields of --scenarios: the file, checked now, and with --town the town
    the route file names (whose entries an imported CARLA town reads)."""
    from pipeline.leaderboard.scenarios import load_scenarios
    from pipeline.routes.leaderboard import read_route_xml

    if args.scenario_rate is not None:
        raise ValueError("give --scenarios or --scenario-rate, not both")
    path = args.scenarios.resolve()
    towns = load_scenarios(str(path))
    named = None
    if args.town is not None and args.routes is not None and args.routes.is_file():
        file_towns = sorted({r.town for r in read_route_xml(args.routes)})
        if len(file_towns) > 1:
            raise ValueError(f"--scenarios with --town needs routes of one town; "
                             f"{args.routes} names {', '.join(file_towns)}")
        named = file_towns[0] if file_towns else None
    town = named or args.town
    if town is not None and town not in towns:
        log.warning("%s has no scenarios for %s (it has %s)", args.scenarios, town,
                    ", ".join(sorted(towns)) or "none")
    return str(path), named


FAILURE_KINDS = (  # how a failed run is scored, by what its record holds
    ("none", "that did not drive, each counted as DS 0"),
    ("crashed", "whose agent crashed mid-drive, as far as it got"),
    ("after", "whose agent failed once its drive was over, scored on the whole drive"))


def failure_breakdown(rows: list[dict]) -> str:
    """" (N failed: ...)" for the summary's per-route rows, the failed runs counted by how
    they are scored ("" when none failed): no drive (no end_reason), a crash mid-drive, or
    a failure after a whole drive (the agent's destroy)."""
    from pipeline.evaluation.batch import END_AGENT_CRASHED

    counts = dict.fromkeys((kind for kind, _ in FAILURE_KINDS), 0)
    for row in rows:
        if row["status"] != "ok":
            end = row.get("end_reason")
            counts["none" if end is None else "crashed" if end == END_AGENT_CRASHED
                   else "after"] += 1
    if not any(counts.values()):
        return ""
    return (f" ({sum(counts.values())} failed: "
            + "; ".join(f"{counts[kind]} {text}" for kind, text in FAILURE_KINDS if counts[kind])
            + ")")


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from pipeline.evaluation.batch import evaluate_routes, rescore
    from pipeline.rollout import RolloutConfig

    if args.rescore:
        summary = rescore(args.out)
    else:
        if args.agent is None or args.routes is None:
            raise ValueError("evaluate needs --agent and --routes (or --rescore with --out)")
        rollout = RolloutConfig(vehicles=args.vehicles, pedestrians=args.pedestrians)
        if args.scenario_rate is not None:
            rollout = replace(rollout, scenario_rate_per_km=args.scenario_rate)
        if args.scenarios is not None:
            scenario_file, scenario_town = _scenario_fields(args)
            rollout = replace(rollout, scenario_file=scenario_file, scenario_town=scenario_town)
        summary = evaluate_routes(
            args.agent, args.routes, out=args.out, agent_config=args.agent_config,
            seeds=tuple(args.seeds),
            workers=args.workers, town=args.town, video=args.video,
            export_sumo=args.export_sumo, rollout_config=rollout,
            progress=not args.no_progress, backend=args.backend, address=args.address,
            **({} if args.batch is None else {"batch": args.batch}))
    print(summary["table"])
    failed = summary["routes_failed"]
    print(f"{summary['routes_ok']} of {summary['routes_total']} route runs ended without a "
          f"failure{failure_breakdown(summary['routes'])}, {summary['km_driven']:.2f} km "
          f"driven per seed; summary: {args.out / 'summary.json'}")
    for row in failed:
        print(f"  failed {row['key']}: {row['status']}: {row['error']}")
    for row in summary["routes"]:
        if row.get("end_reason") == "agent_blocked":
            print(f"  blocked {row['key']}: {_blocked_text(row.get('blocked_by'))}")
    from networks.routing.road_graph import OFFROAD_M

    far = sorted({(row["route_id"], row["keypoint_offroad_m"]) for row in summary["routes"]
                  if (row.get("keypoint_offroad_m") or 0.0) > OFFROAD_M})
    for warning in sorted({row["detour"] for row in summary["routes"] if row.get("detour")}):
        print(f"  warning: {warning}", file=sys.stderr)
    for route_id, dist in far:
        print(f"  warning: route {route_id}: a keypoint lay {dist:.1f} m from the lane it was "
              f"snapped to, as CARLA snaps (routes validate and collect refuse more than "
              f"{OFFROAD_M:g} m)", file=sys.stderr)
    return 0
