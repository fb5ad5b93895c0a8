"""``python -m pipeline study``: the paper's experiment grid and its report."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.commands import finite_float, out_dir


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "study", help="run the paper's studies and write a report",
        description="Collect three training sets (Tab. 1 proportions), train each (the middle "
        "one under two seeds), validate and test every few epochs on the paper's validation "
        "sets (Tab. 2) and a Town05 test set, and write DIR/report.md with Fig. 4/5, Tab. 1-5, "
        "bootstrap intervals, significance tests and the seed-variance split. Resumable: "
        "rerun the same command to continue.",
    )
    p.add_argument("action", nargs="?", default="run", choices=["run", "advise"],
                   help="run (default): run or resume the study; advise DIR: the validation "
                        "design (route kind, routes, seeds) with the best expected rank "
                        "correlation with the test within --budget-cpu-min, from a finished "
                        "study's frontier.csv")
    p.add_argument("dir", nargs="?", type=Path, default=None,
                   help="the finished study's folder (advise)")
    p.add_argument("--budget-cpu-min", type=finite_float, default=None, metavar="X",
                   help="advise: CPU-minutes of validation you can spend per checkpoint")
    p.add_argument("--scale", default="smoke", choices=["smoke", "cpu", "paper"],
                   help="smoke: minutes (CI); cpu: about 3 h on 2 cores (resumable); paper: "
                        "the paper's sizes")
    p.add_argument("--config", type=Path, help="YAML overriding fields of the scale preset")
    p.add_argument("--out", type=out_dir, default=Path("runs/study"),
                   help="output directory (default runs/study)")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel simulations (default: the scale's)")
    p.add_argument("--batch", type=int, default=None, metavar="N",
                   help="routes each evaluation worker drives side by side with a checkpoint, "
                   "its network run once for all (default: the scale's, 8)")
    p.add_argument("--agent", default=None, metavar="SPEC",
                   help="the privileged teacher that collects the data and drives the expert "
                        "row: 'expert' (default) or your own class, MODULE:CLASS or "
                        "FILE.py:CLASS with privileged = True (see the README's 'Your own "
                        "agent')")
    p.add_argument("--agent-config", default=None, metavar="FILE",
                   help="a file the teacher class is built with: CLASS(FILE)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="where collection and evaluation run (default: local processes)")
    p.add_argument("--address", default=None, help="Ray cluster address (--backend ray)")
    p.set_defaults(handler=_run)


def _advise(args: argparse.Namespace) -> int:

    from pipeline.errors import PipelineError
    from pipeline.study.frontier import FRONTIER_FILE, advise, read_frontier

    if args.dir is None or args.budget_cpu_min is None:
        raise PipelineError("study advise needs the study's folder and --budget-cpu-min X")
    if not args.budget_cpu_min > 0:
        raise PipelineError(f"--budget-cpu-min must be positive, got {args.budget_cpu_min:g}")
    path = args.dir / FRONTIER_FILE
    if not path.is_file():
        raise PipelineError(f"{args.dir} has no {FRONTIER_FILE}: run the study (to its report) "
                            "first")
    table = read_frontier(path)
    best = advise(table, args.budget_cpu_min)
    if best is None:
        cheapest = table.cpu_minutes.min()
        raise PipelineError(f"no validation design costs {args.budget_cpu_min:g} CPU-minutes "
                            f"per checkpoint or less; the cheapest costs {cheapest:.2f}")
    print(f"{int(best.routes)} {best.kind} route(s) x {int(best.seeds)} seed(s): expected "
          f"Spearman with the test {best.spearman:.2f} (90% of draws "
          f"{best.spearman_p05:.2f}..{best.spearman_p95:.2f}), {best.cpu_minutes:.2f} "
          f"CPU-minutes per checkpoint (from {int(best.checkpoints)} checkpoints of {args.dir})")
    return 0


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    if args.action == "advise":
        return _advise(args)

    from pipeline.study.run import load_study_config, run_study

    config = load_study_config(args.scale, args.config)
    if args.agent is not None or args.agent_config is not None:
        from pipeline.data.collect import check_collector

        config = replace(config, teacher=args.agent or config.teacher,
                         teacher_config=args.agent_config)
        check_collector(config.teacher, config.teacher_config)
    config = replace(config, backend=args.backend, address=args.address,
                     workers=config.workers if args.workers is None else args.workers,
                     eval_batch=config.eval_batch if args.batch is None else args.batch)
    report = run_study(config, args.out, progress=lambda msg: print(f"[study] {msg}", flush=True))
    print(f"wrote {report}")
    return 0
