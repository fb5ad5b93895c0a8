"""Closed-loop validation of training checkpoints: the :data:`model.train.Validator` that
``train --validate-every`` hands to training, so that training never imports evaluation."""

from __future__ import annotations

import math
from pathlib import Path

from model.train import TrainConfig, Validator
from pipeline.evaluation.batch import evaluate_routes


def closed_loop_validator(cfg: TrainConfig) -> Validator:
    """validate(checkpoint, out) -> {val_ds, val_rc, val_is}: the checkpoint driven on
    ``cfg.val_routes`` with ``cfg.val_seeds``. FileNotFoundError now, before any training,
    when the route file is missing."""
    routes = Path(str(cfg.val_routes))
    if not routes.is_file():
        raise FileNotFoundError(f"validation routes {routes} not found")

    def validate(checkpoint: Path, out: Path) -> dict[str, float]:
        summary = evaluate_routes(str(checkpoint), routes, out=out, seeds=cfg.val_seeds,
                                  workers=cfg.val_workers, batch=cfg.val_batch,
                                  town=cfg.val_town,
                                  progress=cfg.progress)
        return {"val_ds": float(summary["driving_score"]),
                "val_rc": float(summary.get("route_completion", math.nan)),
                "val_is": float(summary.get("infraction_score", math.nan))}

    return validate
