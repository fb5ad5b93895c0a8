"""Subcommands of ``python -m pipeline``, one module each, and the argument types they
share."""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def out_dir(text: str) -> Path:
    """An ``--out`` folder argument: any path but the empty one (which would mean the
    current directory, where a run's files would mix with whatever is there)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path is no output folder")
    return Path(text)


def finite_float(text: str) -> float:
    """A number argument: finite (nan and inf would reach the simulator or the optimizer)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


MAX_SEED = 2 ** 31 - 1  # SUMO's --seed is a C int


def seed(text: str) -> int:
    """A seed argument: a whole number 0..MAX_SEED (SUMO's seed is a 32-bit int)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"seed {value} outside 0..{MAX_SEED}")
    return value
