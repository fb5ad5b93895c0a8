"""``python -m pipeline study``: the paper's experiment grid and its report."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "study", help="run the paper's studies and write a report",
        description="Collect three training sets (Tab. 1 proportions), train each (the middle "
        "one under two seeds), validate and test every few epochs on the paper's validation "
        "sets (Tab. 2) and a Town05 test set, and write DIR/report.md with Fig. 4/5, Tab. 1-5, "
        "bootstrap intervals, significance tests and the seed-variance split. Resumable: "
        "rerun the same command to continue.",
    )
    p.add_argument("--scale", default="smoke", choices=["smoke", "cpu", "paper"],
                   help="smoke: minutes (CI); cpu: ~2 h on 2 cores; paper: the paper's sizes")
    p.add_argument("--config", type=Path, help="YAML overriding fields of the scale preset")
    p.add_argument("--out", type=Path, default=Path("runs/study"),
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


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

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
