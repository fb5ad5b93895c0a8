"""Command-line shell of the pipeline. Each subcommand lives in its own module under
``pipeline/commands/`` exposing ``register(subparsers)``; handlers stay thin and call
library functions. Errors a user can cause become one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

COMMAND_MODULES = (
    "routes", "collect", "dataset", "evaluate", "replay", "train", "select", "study", "render",
    "bench",
)


def build_parser(prog: str = "python -m pipeline") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog,
        description="sumodrive: collect expert data, train TransFuser and evaluate it "
        "closed-loop on SUMO towns with CARLA Leaderboard metrics.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"pipeline.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"pipeline.commands.{name}":
                raise
            continue  # not built yet
        module.register(sub)
    return parser


def main(argv: list[str] | None = None, prog: str = "python -m pipeline") -> int:
    from networks.errors import SumodriveError, one_line

    args = build_parser(prog).parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.handler(args) or 0)
    except (SumodriveError, ValueError, OSError) as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def main_entry() -> None:
    """The ``sumodrive`` console script: ``python -m pipeline`` under another name."""
    raise SystemExit(main(prog="sumodrive"))
