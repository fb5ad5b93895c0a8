"""``torchrun -m pipeline train`` with 2 gloo processes on CPU gives the loss curve of one
process with the same global batch (BatchNorm statistics and dropout masks are per
process, so the match is close, not exact)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from model.run_files import read_metrics_csv
from model.synthetic import write_synthetic_dataset
from tests.test_train import TINY_PRESET


def _train(argv_prefix: list[str], data: Path, preset: Path, out: Path
           ) -> tuple[list[dict], str]:
    args = [*argv_prefix, "pipeline", "train", "--data", str(data), "--config", str(preset),
            "--epochs", "3", "--batch-size", "16", "--lr", "1e-4", "--out", str(out),
            "--no-progress"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return read_metrics_csv(out / "metrics.csv"), proc.stdout


@pytest.mark.skipif(sys.platform != "linux", reason="gloo multi-process test on Linux")
def test_two_processes_follow_the_single_process_loss_curve(tmp_path: Path) -> None:
    preset = tmp_path / "tiny.yaml"
    preset.write_text(TINY_PRESET)
    data = write_synthetic_dataset(tmp_path / "train", shards=2, frames=32, camera_px=64,
                                   bev_px=64, seed=0)
    one, _ = _train([sys.executable, "-m"], data, preset, tmp_path / "one")
    two, said = _train([sys.executable, "-m", "torch.distributed.run", "--standalone",
                  "--nproc-per-node", "2", "-m"], data, preset, tmp_path / "two")
    assert len(one) == len(two) == 3
    for a, b in zip(one, two, strict=True):
        assert math.isclose(a["train_loss"], b["train_loss"], rel_tol=0.02), (a, b)
    assert two[-1]["train_loss"] < two[0]["train_loss"]
    assert (tmp_path / "two" / "checkpoints" / "epoch_003.pt").is_file()
    assert said.count("trained 3 epochs") == 1  # rank 0 reports, not every rank
