"""Training: the loss falls, checkpoints round-trip with weights_only, --resume equals an
uninterrupted run, selection, and one-line CLI errors for bad checkpoints."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from model.checkpoint import load_model
from model.config import STANDING_KEEP, load_preset
from model.dataset import DrivingDataset
from model.errors import CheckpointError, ModelError
from model.run_files import loss_figure, read_metrics_csv
from model.select import select_checkpoint
from model.synthetic import write_synthetic_dataset
from model.train import TrainConfig, train
from sensors.shards import load_shard

REPO = Path(__file__).resolve().parents[1]
TINY_PRESET = """\
sensors: {camera_px: 64, bev_px: 64}
image_stage_layers: [1, 1, 1, 1]
lidar_stage_layers: [1, 1, 1, 1]
width: 0.125
anchors: 2
n_layer: 1
head_dims: [32, 32]
"""


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("train")
    (root / "tiny.yaml").write_text(TINY_PRESET)
    return {
        "preset": root / "tiny.yaml",
        "train": write_synthetic_dataset(root / "train", shards=3, frames=32, camera_px=64,
                                         bev_px=64, seed=0),
        "val": write_synthetic_dataset(root / "val", shards=1, frames=48, camera_px=64,
                                       bev_px=64, seed=1),
        "root": root,
    }


def _config(data: dict[str, Path], out: Path, epochs: int, **kw: object) -> TrainConfig:
    kw = {"preset": str(data["preset"]), **kw}
    return TrainConfig(data=str(data["train"]), val_data=str(data["val"]), out=str(out),
                       epochs=epochs, batch_size=16, lr=2e-3,
                       progress=False, **kw)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def run(data: dict[str, Path]) -> tuple[Path, list[dict]]:
    out = data["root"] / "run"
    return out, train(_config(data, out, epochs=6))


def test_loss_decreases_below_constant_predictor(data: dict[str, Path], run) -> None:
    """The best epoch beats the best input-blind predictor (the per-coordinate median
    label) on held-out data by a wide margin, so the net uses its inputs."""
    _, history = run
    assert history[-1]["train_loss"] < 0.5 * history[0]["train_loss"]
    labels = load_shard(data["val"], "00000_Synthetic_0.npz")["waypoints"]
    median = np.median(labels, axis=0)
    constant_l1 = float(np.abs(labels - median).mean())
    assert min(r["val_loss"] for r in history) < 0.6 * constant_l1


def test_run_files(run) -> None:
    out, history = run
    rows = read_metrics_csv(out / "metrics.csv")
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert rows[-1]["train_loss"] == pytest.approx(history[-1]["train_loss"], rel=1e-5)
    assert math.isnan(rows[-1]["val_ds"])
    assert (out / "loss.png").stat().st_size > 5000
    assert "preset:" in (out / "config.yaml").read_text()


def test_checkpoint_round_trip_weights_only(data: dict[str, Path], run) -> None:
    out, history = run
    path = out / "checkpoints" / "epoch_006.pt"
    raw = torch.load(path, map_location="cpu", weights_only=True)
    assert raw["epoch"] == 6 and raw["model_config"]["anchors"] == 2
    model, _ = load_model(path)
    assert set(model.state_dict()) == set(raw["model"])
    # the restored net reproduces the recorded validation loss
    batch = next(iter(torch.utils.data.DataLoader(
        DrivingDataset(data["val"], load_preset(data["preset"]).sensors), batch_size=48)))
    with torch.no_grad():
        pred = model(batch["image"], batch["lidar"], batch["target_point"], batch["speed"])
    val = float((pred - batch["waypoints"]).abs().mean())
    assert val == pytest.approx(history[-1]["val_loss"], rel=1e-5)


def test_resume_equals_uninterrupted(data: dict[str, Path], tmp_path: Path) -> None:
    full = train(_config(data, tmp_path / "full", epochs=3))
    train(_config(data, tmp_path / "split", epochs=2))
    resumed = train(_config(data, tmp_path / "split", epochs=3, resume=True))
    assert [r["train_loss"] for r in resumed] == [r["train_loss"] for r in full]
    a = torch.load(tmp_path / "full" / "last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "split" / "last.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_loader_processes_change_nothing(data: dict[str, Path], tmp_path: Path) -> None:
    """The batches (order, contents) are the same read in the training process or in a
    loader process, so the weights are too."""
    runs = {w: train(_config(data, tmp_path / f"w{w}", epochs=2, workers=w)) for w in (0, 1)}
    assert [r["train_loss"] for r in runs[0]] == [r["train_loss"] for r in runs[1]]
    a = torch.load(tmp_path / "w0" / "last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "w1" / "last.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_refuses_other_settings(data: dict[str, Path], run) -> None:
    out, _ = run
    with pytest.raises(CheckpointError, match="seed"):
        train(_config(data, out, epochs=7, resume=True, seed=5))
    with pytest.raises(CheckpointError, match="standing_keep"):
        train(_config(data, out, epochs=7, resume=True, standing_keep=0.5))
    with pytest.raises(ModelError, match="already holds a run"):
        train(_config(data, out, epochs=7))


def test_init_starts_from_a_checkpoints_weights(data: dict[str, Path], run,
                                                tmp_path: Path) -> None:
    out, history = run
    tuned = train(_config(data, tmp_path / "tuned", epochs=1,
                          init=str(out / "checkpoints" / "epoch_006.pt")))
    # the first epoch from the trained weights starts where the 6-epoch run ended, far
    # below a first epoch from random weights
    assert tuned[0]["train_loss"] < 0.5 * (history[0]["train_loss"] + history[5]["train_loss"])
    other = tmp_path / "other.yaml"
    other.write_text(TINY_PRESET.replace("n_layer: 1", "n_layer: 2"))
    with pytest.raises(CheckpointError, match="model config differs"):
        train(_config(data, tmp_path / "bad", epochs=1, preset=str(other),
                      init=str(out / "checkpoints" / "epoch_006.pt")))


def test_select(run) -> None:
    out, history = run
    best = min(range(len(history)), key=lambda i: (history[i]["val_loss"], i)) + 1
    assert select_checkpoint(out, "val-loss").name == f"epoch_{best:03d}.pt"
    assert select_checkpoint(out, "last").name == "epoch_006.pt"
    with pytest.raises(ModelError, match="val_ds"):
        select_checkpoint(out, "val-ds")


def test_loss_plot_driving_score_axis_spans_0_to_100() -> None:
    rows = [{"epoch": e, "train_loss": 1.0 / e, "val_loss": 1.2 / e, "val_ds": ds}
            for e, ds in ((1, math.nan), (2, 35.4), (3, 35.7))]
    fig = loss_figure(rows)
    loss_axis, ds_axis = fig.axes
    assert ds_axis.get_ylim() == (0.0, 100.0)  # 35.4 -> 35.7 must not fill the plot
    assert loss_axis.get_ylim()[0] == 0.0


def test_select_by_driving_score(tmp_path: Path) -> None:
    (tmp_path / "checkpoints").mkdir()
    for epoch in (1, 2, 3):
        (tmp_path / "checkpoints" / f"epoch_{epoch:03d}.pt").write_bytes(b"x")
    (tmp_path / "metrics.csv").write_text(
        "epoch,train_loss,val_loss,val_ds,val_rc,val_is,seconds\n"
        "1,1.0,0.9,,,,1\n2,0.8,0.7,42.5,60,70,1\n3,0.7,0.6,30.0,50,60,1\n")
    assert select_checkpoint(tmp_path, "val-ds").name == "epoch_002.pt"
    assert select_checkpoint(tmp_path, "val-loss").name == "epoch_003.pt"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def test_train_cli_says_what_it_trains_on(data: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "cli-run"
    done = _cli("train", "--data", str(data["train"]), "--config", str(data["preset"]),
                "--epochs", "1", "--batch-size", "32", "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    first, last = lines[0], lines[-1]
    shards = [load_shard(data["train"], f"0000{i}_Synthetic_{i}.npz") for i in range(3)]
    speed = np.concatenate([s["speed"] for s in shards])
    reach = np.concatenate([np.linalg.norm(s["waypoints"][:, -1], axis=-1) for s in shards])
    standing, startups = int(((speed < 0.1) & (reach < 0.5)).sum()), int(
        ((speed < 0.1) & (reach >= 0.5)).sum())
    kept = len(range(0, standing, round(1 / STANDING_KEEP)))  # every 5th standing frame
    assert first == (f"training set {data['train']}: {96 - standing + kept} samples from 96 "
                     f"frames: {kept} of {standing} standing frames kept, {startups} "
                     "start-ups (still, then moving off within 2 s)")
    assert last.startswith("trained 1 epochs") and (out / "checkpoints").is_dir()


def test_corrupt_checkpoint_cli_one_line(data: dict[str, Path], tmp_path: Path) -> None:
    run_dir = tmp_path / "broken"
    run_dir.mkdir()
    (run_dir / "last.pt").write_bytes(b"not a checkpoint at all")
    result = _cli("train", "--data", str(data["train"]), "--config", str(data["preset"]),
                  "--out", str(run_dir), "--epochs", "2", "--resume", "--no-progress")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "corrupt" in lines[0] and "last.pt" in lines[0]


def test_dataset_resolution_mismatch_cli_one_line(data: dict[str, Path], tmp_path: Path) -> None:
    result = _cli("train", "--data", str(data["train"]), "--config", "small",
                  "--out", str(tmp_path / "r"), "--epochs", "1", "--no-progress")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.count("\n") == 1 and "expects 128x128" in result.stderr


def test_closed_loop_settings_fail_early(data: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--val-routes"):
        _config(data, tmp_path / "a", epochs=1, validate_every=1)
    from pipeline.evaluation.validation import closed_loop_validator

    cfg = _config(data, tmp_path / "b", epochs=1, validate_every=1,
                  val_routes=str(tmp_path / "none.xml"))
    with pytest.raises(FileNotFoundError, match="validation routes"):
        closed_loop_validator(cfg)
    with pytest.raises(ModelError, match="closed-loop validator"):
        train(cfg)  # training alone cannot validate: evaluation is handed in
    assert not (tmp_path / "b").exists()  # failed before training anything


_ALLOCATING_STEPS = """
import resource, sys
import numpy as np
from model.train import keep_freed_memory
if sys.argv[1] == "keep":
    keep_freed_memory()
def step():  # twelve 8 MB maps, as a training step's activations, then freed
    maps = [np.ones(1_000_000) for _ in range(12)]
    return sum(float(m[0]) for m in maps)
for _ in range(5):
    step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    step()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    return int(subprocess.run([sys.executable, "-c", _ALLOCATING_STEPS, mode],
                              capture_output=True, text=True, check=True, cwd=REPO).stdout)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")
def test_training_keeps_freed_memory_for_the_next_step() -> None:
    """A step's freed activations serve the next step: no fresh pages faulted in. By
    default glibc hands the heap's free top back to the system and faults it in again,
    ~6 K faults a step here, in most address-space layouts (in some it keeps them)."""
    assert max(_faults("default") for _ in range(3)) > 10_000  # the pattern does
    assert _faults("keep") < 1_000
