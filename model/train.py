"""Training TransFuser by imitation: L1 on the 4 x 2 waypoints, AdamW (lr 1e-4, weight
decay 0.01, the paper), one checkpoint per epoch, offline validation loss per epoch and
optional closed-loop validation every N epochs through a :data:`Validator` the caller hands
in (``python -m pipeline train`` passes
:func:`pipeline.evaluation.validation.closed_loop_validator`; training never imports
evaluation).

Reproducible on CPU: the initial weights come from ``seed``; each epoch's shuffling and
dropout come from generators seeded by (seed, epoch), so ``resume`` after epoch k replays
epochs k+1.. exactly as an uninterrupted run does.

RUN layout: config.yaml (resolved settings), metrics.csv, loss.png, last.pt (resumable:
model + optimizer + history), checkpoints/epoch_NNN.pt (model + metrics, for the agent).
"""

from __future__ import annotations

import ctypes
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from torch.utils.data import DataLoader
from tqdm import tqdm

from model.checkpoint import load_checkpoint, load_weights, save_checkpoint
from model.config import (  # noqa: F401  (CHECKPOINT_DIR re-exported)
    CHECKPOINT_DIR,
    LEARNING_RATE,
    STANDING_KEEP,
    WEIGHT_DECAY,
    ModelConfig,
    load_preset,
)
from model.dataset import DrivingDataset
from model.distributed import (
    DistContext,
    GlobalBatchSampler,
    backward_global_mean,
    barrier,
    init_from_env,
    loader_order,
    shutdown,
    unwrap,
    wrap_model,
)
from model.errors import CheckpointError, ModelError
from model.resume import changed_setting
from model.run_files import write_loss_plot, write_metrics_csv
from model.transfuser import build_model
from networks.files import OutputLock, refuse_foreign_folder

log = logging.getLogger(__name__)

LAST_NAME = "last.pt"
# settings that must agree between a run and its --resume
RESUME_KEYS = ("data", "preset", "batch_size", "seed", "lr", "weight_decay", "standing_keep",
               "init")
# what runs written before a setting existed used
RESUME_DEFAULTS = {"standing_keep": 1.0, "init": None}


Validator = Callable[[Path, Path], dict[str, float]]
"""``validate(checkpoint, out_dir) -> {"val_ds", "val_rc", "val_is"}``: closed-loop validation
of one checkpoint, its files written under ``out_dir``."""


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """What to train. ``preset``: preset name or YAML path; ``threads``: torch intra-op
    threads (0 = torch's default, all cores; 1 by default because on a busy shared CPU
    extra threads wait for each other: measured 20-30 samples/s with 1 thread vs 2 with 2
    threads on this 2-core machine at load 8; runs are bit-identical for one thread count);
    ``validate_every``: epochs between closed-loop validations on ``val_routes`` (0 = never);
    ``standing_keep``: share of standing training frames kept (the validation set keeps
    all, so its loss measures the real frame mix); ``init``: a checkpoint whose weights the
    network starts from instead of random ones (fine-tuning, for example on a larger
    dataset): the optimizer starts fresh and epochs count from 1."""

    data: str
    out: str
    preset: str = "small"
    val_data: str | None = None
    epochs: int = 50
    batch_size: int = 16
    seed: int = 0
    workers: int = 1  # data loader processes: the next batches load on another core
    threads: int = 1
    lr: float = LEARNING_RATE
    weight_decay: float = WEIGHT_DECAY
    standing_keep: float = STANDING_KEEP
    resume: bool = False
    init: str | None = None
    validate_every: int = 0
    val_routes: str | None = None
    val_seeds: tuple[int, ...] = (0,)
    val_workers: int = 1
    val_batch: int = 8  # routes each validation worker drives side by side (lockstep)
    val_town: str | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.workers < 0 or self.threads < 0:
            raise ValueError("epochs and batch size must be >= 1, workers and threads >= 0")
        if self.lr <= 0 or self.weight_decay < 0:
            raise ValueError("lr must be > 0 and weight decay >= 0")
        if not 0.0 <= self.standing_keep <= 1.0:
            raise ValueError("standing-keep must be in [0, 1]")
        if self.validate_every < 0:
            raise ValueError("validate-every must be >= 0")
        if self.val_workers < 1 or self.val_batch < 1:
            raise ValueError("val-workers and val-batch must be >= 1")
        if self.validate_every and not self.val_routes:
            raise ValueError("--validate-every needs --val-routes F.xml")

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["val_seeds"] = list(self.val_seeds)
        return out


@dataclass(frozen=True, slots=True)
class Trainer:
    """What one training run holds: the settings, network, optimizer and data."""

    cfg: TrainConfig
    model_cfg: ModelConfig
    model: torch.nn.Module  # TransFuser, or DistributedDataParallel around it
    optimizer: torch.optim.Optimizer
    train_set: DrivingDataset
    val_set: DrivingDataset | None


def epoch_seed(seed: int, epoch: int) -> int:
    """Seed of epoch ``epoch``'s shuffling and dropout, independent of where a run resumed."""
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


def l1_waypoint_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute error over (B, 4, 2) waypoints [m]."""
    return (pred - target).abs().mean()


def make_trainer(cfg: TrainConfig) -> Trainer:
    model_cfg = load_preset(cfg.preset)
    train_set = DrivingDataset(cfg.data, model_cfg.sensors, standing_keep=cfg.standing_keep)
    val_set = DrivingDataset(cfg.val_data, model_cfg.sensors) if cfg.val_data else None
    torch.manual_seed(cfg.seed)
    # channels-last: oneDNN's faster convolutions, forward and backward. Small preset, 2
    # threads, medians of 3 on this 2-core machine: batch 16 108 -> 128 (channels-last) ->
    # 119-128; batch 32 131 -> 142 samples/s. See make_optimizer for AdamW.
    model = build_model(model_cfg).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    optimizer = make_optimizer(model, cfg.lr, cfg.weight_decay)
    return Trainer(cfg, model_cfg, model, optimizer, train_set, val_set)


# glibc's mallopt parameters, and its largest mmap threshold on 64-bit platforms
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD_MAX_B = 32 * 2 ** 20


def keep_freed_memory() -> None:
    """Let this process's allocator keep what a training step frees for the next step.

    By default glibc serves each block over its adaptive mmap threshold with fresh pages
    and gives the free top of its heap back to the system once it exceeds twice that
    threshold. A training step allocates and frees its activations (a ``small`` step at
    batch 32: the stem's maps alone are 8 MB each), so every step faulted its pages in
    again: 2400-2900 page faults a step, 420-460 with the memory kept, and 350 -> 331 ms
    of CPU a step (medians of 5 runs interleaved; 373 -> 328 in 3 more; one thread, this
    machine). The process's resident memory then stays at its peak, which every step
    reaches anyway. Elsewhere than glibc (no ``mallopt``) this does nothing."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX_B)
    mallopt(M_TRIM_THRESHOLD, 2 ** 31 - 1)


def make_optimizer(model: torch.nn.Module, lr: float, weight_decay: float
                   ) -> torch.optim.Optimizer:
    """AdamW over every parameter as one fused kernel: a ``small`` step's update of its 210
    tensors takes 4.0 ms against 11.2 for ``foreach`` and 16.9 one tensor at a time (2
    threads, this 2-core machine). A run resumed from an older last.pt keeps the way it
    was saved with (the optimizer's state carries it)."""
    return torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay, fused=True)


def train(cfg: TrainConfig, validate: Validator | None = None) -> list[dict[str, Any]]:
    """Run training; returns the per-epoch metrics (also in RUN/metrics.csv). Under
    ``torchrun`` each process trains on its share of every global batch of
    ``cfg.batch_size`` (DistributedDataParallel, model.distributed) and rank 0 alone writes
    the run's files and calls ``validate`` (needed when ``cfg.validate_every`` > 0)."""
    if cfg.validate_every and validate is None:
        raise ModelError("validate_every > 0 needs a closed-loop validator "
                         "(pipeline.evaluation.validation.closed_loop_validator)")
    torch.use_deterministic_algorithms(True)
    keep_freed_memory()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    ctx = init_from_env()
    try:
        rows = _train(cfg, ctx, validate)
        barrier(ctx)  # every rank done before any leaves (see shutdown)
        return rows
    finally:
        shutdown(ctx)


def _train(cfg: TrainConfig, ctx: DistContext,
           validate: Validator | None) -> list[dict[str, Any]]:
    run = Path(cfg.out)
    if run.exists() and not run.is_dir():
        raise ModelError(f"--out {run} is a file, not a run folder")
    if not ctx.is_main:  # rank 0 alone writes the run, so it alone holds the folder
        return _train_run(cfg, ctx, None)
    with OutputLock(run, "training"):
        refuse_foreign_folder(run, _is_training_run, "training run")
        return _train_run(cfg, ctx, validate)


def _is_training_run(folder: Path) -> bool:
    """Whether a training run wrote ``folder``: its last checkpoint, or the config.yaml a
    run writes before its first epoch."""
    if (folder / LAST_NAME).exists():
        return True
    try:
        config = yaml.safe_load((folder / "config.yaml").read_text())
    except (OSError, ValueError, yaml.YAMLError):
        return False
    return isinstance(config, dict) and {"data", "model", "processes"} <= set(config)


def _train_run(cfg: TrainConfig, ctx: DistContext,
               validate: Validator | None) -> list[dict[str, Any]]:
    evaluate = validate if cfg.validate_every and ctx.is_main else None
    trainer = make_trainer(cfg)
    run = Path(cfg.out)
    history = _resume(trainer, run) if cfg.resume else []
    if not cfg.resume and (run / LAST_NAME).exists():
        raise ModelError(f"{run} already holds a run; pass --resume or choose another --out")
    if cfg.init and not cfg.resume:
        _init_weights(trainer, Path(cfg.init))
    trainer = dataclasses.replace(trainer, model=wrap_model(trainer.model, ctx))
    if ctx.is_main:
        print(f"training set {cfg.data}: {trainer.train_set.describe()}", flush=True)
        run.mkdir(parents=True, exist_ok=True)
        (run / "config.yaml").write_text(yaml.safe_dump(
            {**cfg.to_dict(), "model": trainer.model_cfg.to_dict(),
             "processes": ctx.world_size}, sort_keys=False))
    for epoch in range(len(history) + 1, cfg.epochs + 1):
        started = time.perf_counter()
        row: dict[str, Any] = {"epoch": epoch, "train_loss": train_epoch(trainer, epoch, ctx)}
        row["val_loss"] = validation_loss(trainer) if trainer.val_set else math.nan
        row["seconds"] = round(time.perf_counter() - started, 3)
        history.append(row)
        if ctx.is_main:
            _write_epoch(trainer, run, history, evaluate)
        barrier(ctx)
    return history


def _write_epoch(trainer: Trainer, run: Path, history: list[dict[str, Any]],
                 evaluate: Validator | None) -> None:
    """Checkpoint, optional closed-loop validation, last.pt, metrics.csv and loss.png."""
    cfg, row = trainer.cfg, history[-1]
    epoch = row["epoch"]
    checkpoint = run / CHECKPOINT_DIR / f"epoch_{epoch:03d}.pt"
    save_checkpoint(checkpoint, _model_payload(trainer, epoch, history))
    if evaluate is not None and (epoch % cfg.validate_every == 0 or epoch == cfg.epochs):
        row.update(evaluate(checkpoint, run / "closed_loop" / f"epoch_{epoch:03d}"))
    save_checkpoint(run / LAST_NAME, {
        **_model_payload(trainer, epoch, history),
        "optimizer": trainer.optimizer.state_dict(), "train_config": cfg.to_dict()})
    write_metrics_csv(run / "metrics.csv", history)
    write_loss_plot(run / "loss.png", history)
    log.info("epoch %d: %s", epoch, row)


def train_epoch(trainer: Trainer, epoch: int, ctx: DistContext | None = None) -> float:
    """One pass over the training set; returns the sample-weighted mean L1 loss [m]."""
    cfg, model = trainer.cfg, trainer.model
    ctx = ctx or DistContext()
    seed = epoch_seed(cfg.seed, epoch)
    torch.manual_seed(seed)  # dropout
    if ctx.distributed:  # this rank's share of each global batch, in one global order
        sampler = GlobalBatchSampler(loader_order(len(trainer.train_set), seed),
                                     cfg.batch_size, ctx)
        loader = DataLoader(trainer.train_set, batch_sampler=sampler, num_workers=cfg.workers)
        global_sizes = sampler.global_sizes()
    else:
        loader = DataLoader(
            trainer.train_set, batch_size=cfg.batch_size, shuffle=True,
            num_workers=cfg.workers, generator=torch.Generator().manual_seed(seed),
            drop_last=False)
        global_sizes = None
    model.train()
    total, count = 0.0, 0
    bar = tqdm(loader, desc=f"epoch {epoch}/{cfg.epochs}",
               disable=not cfg.progress or not ctx.is_main, leave=False)
    for step, batch in enumerate(bar):
        loss = l1_waypoint_loss(_forward(model, batch), batch["waypoints"])
        trainer.optimizer.zero_grad(set_to_none=True)
        local_n = len(batch["waypoints"])
        global_n = global_sizes[step] if global_sizes else local_n
        step_loss = backward_global_mean(loss, local_n, global_n, ctx)
        trainer.optimizer.step()
        total, count = total + step_loss * global_n, count + global_n
        bar.set_postfix(loss=f"{total / count:.3f}")
    return total / max(count, 1)


@torch.no_grad()
def validation_loss(trainer: Trainer) -> float:
    """Mean L1 waypoint loss [m] on the offline validation set, in eval mode."""
    assert trainer.val_set is not None
    loader = DataLoader(trainer.val_set, batch_size=trainer.cfg.batch_size,
                        num_workers=trainer.cfg.workers)
    trainer.model.eval()
    total, count = 0.0, 0
    for batch in loader:
        loss = l1_waypoint_loss(_forward(trainer.model, batch), batch["waypoints"])
        size = len(batch["waypoints"])
        total, count = total + loss.item() * size, count + size
    return total / max(count, 1)


def _forward(model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    image, lidar = (batch[k].contiguous(memory_format=torch.channels_last)
                    for k in ("image", "lidar"))
    return model(image, lidar, batch["target_point"], batch["speed"])


def _model_payload(trainer: Trainer, epoch: int, history: Sequence[dict]) -> dict[str, Any]:
    return {"model_config": trainer.model_cfg.to_dict(),
            "model": unwrap(trainer.model).state_dict(),
            "epoch": epoch, "metrics": [dict(r) for r in history]}


def _load_preset_weights(trainer: Trainer, data: dict[str, Any], path: Path,
                         what: str) -> None:
    """Load a checkpoint's weights into the network; its model config must be the preset's
    (``what`` opens the error: "cannot resume RUN", "cannot start from CHECKPOINT")."""
    if data["model_config"] != trainer.model_cfg.to_dict():
        raise CheckpointError(f"{what}: its model config differs from preset "
                              f"{trainer.cfg.preset!r}")
    load_weights(trainer.model, data["model"], path)


def _init_weights(trainer: Trainer, checkpoint: Path) -> None:
    """Start the network from ``checkpoint``'s weights (``--init``)."""
    _load_preset_weights(trainer, load_checkpoint(checkpoint), checkpoint,
                         f"cannot start from {checkpoint}")


def _resume(trainer: Trainer, run: Path) -> list[dict[str, Any]]:
    """Restore model, optimizer and history from RUN/last.pt; checks settings agree."""
    data = load_checkpoint(run / LAST_NAME)
    for key, kind in (("train_config", dict), ("optimizer", dict), ("metrics", list)):
        if not isinstance(data.get(key, kind()), kind):
            raise CheckpointError(f"cannot resume {run}: {LAST_NAME}'s {key} is a "
                                  f"{type(data[key]).__name__}, not a {kind.__name__}")
    if not all(isinstance(row, dict) for row in data.get("metrics", [])):
        raise CheckpointError(f"cannot resume {run}: {LAST_NAME}'s metrics are not rows")
    changed = changed_setting(data.get("train_config", {}),
                              {key: getattr(trainer.cfg, key) for key in RESUME_KEYS},
                              defaults=RESUME_DEFAULTS, paths=("data",))
    if changed is not None:
        key, before, now = changed
        raise CheckpointError(f"cannot resume {run}: {key} was {before!r}, now {now!r}")
    _load_preset_weights(trainer, data, run / LAST_NAME, f"cannot resume {run}")
    try:
        trainer.optimizer.load_state_dict(data["optimizer"])
    except (KeyError, ValueError, TypeError, AttributeError) as exc:
        raise CheckpointError(f"cannot resume {run}: bad optimizer state: {exc}") from None
    history = [dict(r) for r in data.get("metrics", [])]
    if len(history) != data["epoch"]:
        raise CheckpointError(f"cannot resume {run}: history does not match epoch {data['epoch']}")
    return history
