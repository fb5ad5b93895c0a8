"""``python -m pipeline replay``: a scored drive in sumo-gui, every actor where it was."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from pipeline.commands import seed
from pipeline.errors import PipelineError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay", help="open a scored drive in sumo-gui with every vehicle where it was",
        description="Open one run of a finished evaluation in sumo-gui: every vehicle and "
        "walker moved along SUMO's trace of the drive that was scored (OUT/sumo/KEY, as "
        "evaluate --export-sumo writes it; without one the run is driven again to make it, "
        "and checked against its record). The folder is self-contained: copy it anywhere and "
        "run its replay.py.")
    p.add_argument("out", type=Path, help="the evaluation's --out folder")
    p.add_argument("--route", required=True, metavar="ID", help="the route's id")
    p.add_argument("--seed", type=seed, default=None,
                   help="the simulation seed (default: the lowest one the route ran with)")
    p.add_argument("--headless", action="store_true",
                   help="replay in sumo without a window and report how far the replayed ego "
                        "lies from the trace (a check)")
    p.add_argument("--delay", type=int, default=100, help="sumo-gui delay per step [ms]")
    p.set_defaults(handler=_run)


def _record(out: Path, route: str, seed: int | None) -> dict:
    records = []
    for path in sorted((out / "records").glob("*.json")):
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError, RecursionError):
            continue
        if isinstance(record, dict):
            # the key names the run's scene folder: the record file's own name, never a
            # path a record's contents could point elsewhere with
            records.append(record | {"key": path.stem})
    if not records:
        raise PipelineError(f"{out} holds no evaluation records")
    mine = [r for r in records if r.get("route_id") == route]
    if not mine:
        ids = sorted({str(r.get("route_id")) for r in records})
        raise PipelineError(f"{out} has no route {route!r} (it has {', '.join(ids[:8])}"
                            f"{', ...' if len(ids) > 8 else ''})")
    if seed is not None:
        mine = [r for r in mine if r.get("seed") == seed]
        if not mine:
            raise PipelineError(f"route {route} did not run with seed {seed} in {out}")
    record = min(mine, key=lambda r: r.get("seed", 0))
    if record.get("status") != "ok":
        raise PipelineError(f"run {record['key']} did not drive ({record.get('status')}): "
                            "there is nothing to replay")
    return record


def _task(out: Path, record: dict):
    from pipeline.evaluation.batch import RUN_FILE, EvalTask, read_run_file
    from pipeline.rollout import RolloutConfig
    from pipeline.routes.leaderboard import load_specs

    path = out / RUN_FILE
    run = read_run_file(path)
    try:
        specs = load_specs(Path(run["routes"]), run.get("town"))
        index, seed = int(record["index"]), int(record["seed"])
        if not 0 <= index < len(specs):
            raise IndexError(f"route index {index} is not one of the {len(specs)} routes")
        rollout = RolloutConfig(**run["rollout"])
        return EvalTask(str(run["agent"]), specs[index], index, seed, str(out), rollout,
                        False, True, run.get("agent_config"))
    except (KeyError, TypeError, IndexError, AttributeError) as exc:
        raise PipelineError(f"{path} or run {record.get('key')}'s record does not say how "
                            f"the run was driven ({type(exc).__name__}: {exc})") from None


def _run(args: argparse.Namespace) -> int:
    from pipeline.evaluation.batch import redrive
    from pipeline.evaluation.replay import SCENE_FILE, SCRIPT_FILE

    record = _record(args.out, args.route, args.seed)
    scene = args.out / "sumo" / record["key"]
    if not (scene / SCENE_FILE).is_file():
        print(f"{args.out} has no sumo-gui scene of {record['key']}: driving it again")
        if not redrive([_task(args.out, record)], args.out, video=False, export=True):
            raise PipelineError(f"run {record['key']} driven again differs from its record "
                                f"(see above); its scene is {scene}.redrive")
    command = [sys.executable, str(scene / SCRIPT_FILE)]
    command += ["--headless", "--check"] if args.headless else ["--delay", str(args.delay)]
    env = dict(os.environ)  # sumo and sumo-gui lie beside this Python in a virtual env
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    print(f"replaying {scene}")
    return subprocess.run(command, env=env).returncode
