"""``python -m pipeline select RUN --by val-ds|val-loss|last``: print a chosen checkpoint."""

from __future__ import annotations

import argparse

from model.config import SELECTION_CRITERIA as CRITERIA


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "select", help="choose a checkpoint of a training run",
        description="Print the path of the checkpoint of RUN chosen by closed-loop validation "
        "driving score (val-ds, highest), offline validation loss (val-loss, lowest) or the "
        "last epoch (last). Ties go to the earlier epoch.",
    )
    parser.add_argument("run", help="training run directory")
    parser.add_argument("--by", choices=CRITERIA, default="val-ds", help="default val-ds")
    parser.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> int:
    from model.select import select_checkpoint

    print(select_checkpoint(args.run, args.by))
    return 0
