"""Choosing a checkpoint of a training run: by closed-loop validation driving score (the
paper's recommendation, Tab. 4), by offline validation loss, or the last epoch."""

from __future__ import annotations

import math
from pathlib import Path

from model.config import CHECKPOINT_DIR, SELECTION_CRITERIA
from model.errors import CheckpointError, ModelError
from model.run_files import read_metrics_csv

CRITERIA = SELECTION_CRITERIA


def select_checkpoint(run: Path | str, by: str) -> Path:
    """Path of the chosen RUN/checkpoints/epoch_NNN.pt. Ties go to the earlier epoch."""
    run = Path(run)
    if by not in CRITERIA:
        raise ValueError(f"--by must be one of {CRITERIA}, not {by!r}")
    metrics = run / "metrics.csv"
    if not metrics.is_file():
        raise ModelError(f"{run} is not a training run: no metrics.csv")
    rows = read_metrics_csv(metrics)
    if not rows:
        raise ModelError(f"{metrics} has no epochs yet")
    if by == "last":
        epoch = int(rows[-1]["epoch"])
    else:
        column, sign = ("val_ds", -1.0) if by == "val-ds" else ("val_loss", 1.0)
        scored = [(sign * r[column], int(r["epoch"])) for r in rows
                  if not math.isnan(r.get(column, math.nan))]
        if not scored:
            how = "--validate-every N --val-routes F.xml" if by == "val-ds" else "--val-data DIR"
            raise ModelError(f"{run} recorded no {column}; train with {how}")
        epoch = min(scored)[1]
    path = run / CHECKPOINT_DIR / f"epoch_{epoch:03d}.pt"
    if not path.is_file():
        raise CheckpointError(f"{run}: the chosen checkpoint {path.name} is missing")
    return path
