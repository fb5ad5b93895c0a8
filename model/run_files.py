"""Files of a training run that people read: metrics.csv and loss.png."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from model.errors import ModelError
from networks.files import atomic_write_text

COLUMNS = ("epoch", "train_loss", "val_loss", "val_ds", "val_rc", "val_is", "seconds")


def write_metrics_csv(path: Path, history: Sequence[dict[str, Any]]) -> None:
    """One row per epoch; empty cells where a value was not measured (atomic write)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, extrasaction="ignore")
    writer.writeheader()
    for row in history:
        writer.writerow({k: _cell(row.get(k)) for k in COLUMNS})
    atomic_write_text(path, buffer.getvalue())


def read_metrics_csv(path: Path) -> list[dict[str, float]]:
    """Rows of metrics.csv as floats (NaN for empty cells), an epoch in each, whole numbers;
    ModelError naming the file and line otherwise."""
    rows = []
    with open(path, newline="") as handle:
        for number, row in enumerate(csv.DictReader(handle), start=2):
            if None in row or "epoch" not in row:  # cells beyond the header, or no epoch
                raise ModelError(f"{path}: line {number} does not fit the header (train "
                                 f"writes {', '.join(COLUMNS)})")
            try:
                values = {k: float(v) if v not in ("", None) else math.nan
                          for k, v in row.items()}
            except ValueError as exc:
                raise ModelError(f"{path}: line {number}: {exc}") from None
            epoch = values["epoch"]
            if not math.isfinite(epoch) or epoch != int(epoch) or epoch < 1:
                raise ModelError(f"{path}: line {number}: epoch {row['epoch']!r} is not a "
                                 "whole number >= 1")
            rows.append(values)
    return rows


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def write_loss_plot(path: Path, history: Sequence[dict[str, Any]]) -> None:
    """Train and validation L1 loss per epoch; closed-loop DS on a second axis if any."""
    from networks.render import save_figure

    save_figure(loss_figure(history), path)


def loss_figure(history: Sequence[dict[str, Any]]) -> Any:
    """The figure of :func:`write_loss_plot`. Both axes start at 0 and the DS axis spans its
    whole 0-100 range, so a change of a point or two does not look like a leap."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    epochs = [r["epoch"] for r in history]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    ax.plot(epochs, [r["train_loss"] for r in history], "o-", label="train L1")
    val = [r.get("val_loss", math.nan) for r in history]
    if any(not math.isnan(v) for v in val):
        ax.plot(epochs, val, "s-", label="val L1")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("epoch")
    ax.set_ylabel("L1 waypoint loss [m]")
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    ds = [(r["epoch"], r["val_ds"]) for r in history if not math.isnan(r.get("val_ds", math.nan))]
    if ds:
        ax2 = ax.twinx()
        ax2.plot(*zip(*ds, strict=True), "d--", color="tab:green", label="val DS")
        ax2.set_ylabel("closed-loop driving score")
        ax2.set_ylim(0.0, 100.0)
        more = ax2.get_legend_handles_labels()
        handles, labels = handles + more[0], labels + more[1]
    ax.set_ylim(bottom=0.0)
    # below the axes: inside them it covered the curves (the DS axis shares the space)
    ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.16),
              ncol=len(labels), frameon=False)
    ax.set_title("TransFuser training")
    fig.tight_layout()
    return fig
