"""``python -m pipeline bench train``: training samples/s and inference ms per step for
every model preset on this machine's CPU (synthetic tensors at the preset's resolution).

Training step = forward + L1 loss + backward + AdamW step on a batch, channels-last as
``train`` runs it, at the batch size the ``cpu`` study trains with (32; 4 for the paper
preset) and, for ``small``, also at ``train``'s default 16; inference step = one forward
of the driving graph (model.inference: FORWARD_ROWS rows, ONNX Runtime) in eval mode,
reported per forward and per row (what a route costs when the rows are full, see
pipeline.evaluation.lockstep). Timed after one warm-up step, with 1 intra-op thread and
with torch's default; on a shared, busy CPU extra threads can be much slower than one
(they wait for each other), which is why evaluation agents run single-threaded.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from dataclasses import dataclass

import numpy as np
import torch

from model.agents import NetInput
from model.config import ModelConfig, load_preset, preset_names
from model.inference import FORWARD_ROWS, WaypointNet
from model.train import (
    LEARNING_RATE,
    WEIGHT_DECAY,
    keep_freed_memory,
    l1_waypoint_loss,
    make_optimizer,
)
from model.transfuser import TransFuser, build_model, count_parameters

TRAIN_BATCH = {"paper": 4, "small": 32}  # batch per preset; other presets use 8
SMALL_DEFAULT_BATCH = 16  # train's --batch-size default, measured for small too
TRAIN_STEPS = {"paper": 2, "small": 10}
TRAIN_REPEATS = {"small": 3}  # timed runs of TRAIN_STEPS steps; the median counts
INFER_STEPS = {"paper": 5, "small": 30}
PAPER_SAMPLES_PER_S = 160_000 / 3600.0  # the paper: ~1 h per epoch on 160K samples (GPU)


@dataclass(frozen=True, slots=True)
class BenchResult:
    """One preset's figures: parameters, training samples/s, inference ms/step (batch 1)."""

    preset: str
    threads: int
    params: int
    batch: int
    train_samples_per_s: float
    infer_ms: float  # one FORWARD_ROWS-row forward of the driving graph
    runtime: str | None  # what ran the driving graph (model.inference.WaypointNet.runtime)


def _batch(cfg: ModelConfig, size: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    cam, bev = cfg.sensors.camera_px, cfg.sensors.bev_px
    return {
        "image": torch.randn(size, 3, cam, cam, generator=gen),
        "lidar": torch.rand(size, cfg.lidar_channels, bev, bev, generator=gen),
        "target_point": torch.randn(size, 2, generator=gen) * 10.0,
        "speed": torch.rand(size, generator=gen) * 8.0,
        "waypoints": torch.randn(size, cfg.num_waypoints, 2, generator=gen),
    }


def _forward(model: TransFuser, b: dict[str, torch.Tensor]) -> torch.Tensor:
    return model(b["image"], b["lidar"], b["target_point"], b["speed"])


def bench_preset(name: str, seed: int = 0, batch_size: int | None = None) -> BenchResult:
    cfg = load_preset(name)
    keep_freed_memory()  # as model.train
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = build_model(cfg).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    opt = make_optimizer(model, LEARNING_RATE, WEIGHT_DECAY)  # as model.train
    size, steps = batch_size or TRAIN_BATCH.get(name, 8), TRAIN_STEPS.get(name, 3)
    batch = _batch(cfg, size, gen)
    for key in ("image", "lidar"):
        batch[key] = batch[key].contiguous(memory_format=torch.channels_last)
    model.train()

    def step() -> None:
        loss = l1_waypoint_loss(_forward(model, batch), batch["waypoints"])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()  # warm-up
    rates = []
    for _ in range(TRAIN_REPEATS.get(name, 1)):
        started = time.perf_counter()
        for _ in range(steps):
            step()
        rates.append(size * steps / (time.perf_counter() - started))
    train_rate = statistics.median(rates)
    net = WaypointNet(model)
    rng = np.random.default_rng(seed)
    res = cfg.sensors
    rows = [NetInput(rng.integers(0, 256, (res.camera_px, res.camera_px, 3), dtype=np.uint8),
                     rng.random((cfg.lidar_channels, res.bev_px, res.bev_px), dtype=np.float32),
                     rng.normal(0.0, 10.0, 2), 5.0) for _ in range(FORWARD_ROWS)]
    n = INFER_STEPS.get(name, 10)
    net.predict(rows)  # builds the graph
    started = time.perf_counter()
    for _ in range(n):
        net.predict(rows)
    infer_ms = 1000.0 * (time.perf_counter() - started) / n
    threads = torch.get_num_threads()
    return BenchResult(name, threads, count_parameters(model), size, train_rate, infer_ms,
                       net.runtime)


def run(args: argparse.Namespace) -> dict[str, float]:
    default_threads = torch.get_num_threads()
    figures: dict[str, float] = {}
    runtimes: set[str] = set()
    print(f"model bench on CPU, torch {torch.__version__}, {os.cpu_count()} cores")
    print(f"{'preset':<8} {'input px':>9} {'params':>11} {'threads':>8} {'batch':>6} "
          f"{'train samples/s':>16} {'infer ms/forward':>17} {'ms/row':>7}")
    for name in preset_names():
        px = load_preset(name).sensors.camera_px
        sizes = [None, SMALL_DEFAULT_BATCH] if name == "small" else [None]
        for threads in sorted({1, default_threads}):
            torch.set_num_threads(threads)
            for size in sizes:
                r = bench_preset(name, seed=getattr(args, "seed", 0), batch_size=size)
                print(f"{r.preset:<8} {px:>9} {r.params:>11,} {r.threads:>8} {r.batch:>6} "
                      f"{r.train_samples_per_s:>16.1f} {r.infer_ms:>17.1f} "
                      f"{r.infer_ms / FORWARD_ROWS:>7.2f}", flush=True)
                suffix = ("" if threads == default_threads else f"_{threads}_thread") + (
                    "" if size is None else f"_batch{size}")
                figures[f"{name}_samples_per_s{suffix}"] = r.train_samples_per_s
                figures[f"{name}_infer_ms_per_row{suffix}"] = r.infer_ms / FORWARD_ROWS
                runtimes.add(str(r.runtime))
    torch.set_num_threads(default_threads)
    print(f"(the paper trained at ~{PAPER_SAMPLES_PER_S:.0f} samples/s on a GPU; the agent "
          f"runs the network every 2nd tick, 10 Hz of simulated time; the driving graph ran on "
          f"{', '.join(sorted(runtimes))})")
    return figures
