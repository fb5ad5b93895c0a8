"""``python -m pipeline bench train``: training samples/s and inference ms per step for
every model preset on this machine's CPU (synthetic tensors at the preset's resolution).

Training step = forward + L1 loss + backward + AdamW step on a batch; inference step =
one forward pass at batch 1 in eval mode without gradients (what the agent runs every
second tick). Timed after one warm-up step, with 1 intra-op thread and with torch's
default; on a shared, busy CPU extra threads can be much slower than one (they wait for
each other), which is why evaluation agents run single-threaded.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass

import torch

from model.config import ModelConfig, load_preset, preset_names
from model.train import LEARNING_RATE, WEIGHT_DECAY, l1_waypoint_loss
from model.transfuser import TransFuser, build_model, count_parameters

TRAIN_BATCH = {"paper": 4, "small": 16}  # batch per preset; other presets use 8
TRAIN_STEPS = {"paper": 2, "small": 6}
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
    infer_ms: float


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


def bench_preset(name: str, seed: int = 0) -> BenchResult:
    cfg = load_preset(name)
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = build_model(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=LEARNING_RATE, weight_decay=WEIGHT_DECAY)
    size, steps = TRAIN_BATCH.get(name, 8), TRAIN_STEPS.get(name, 3)
    batch = _batch(cfg, size, gen)
    model.train()
    for step in range(steps + 1):
        if step == 1:
            started = time.perf_counter()
        loss = l1_waypoint_loss(_forward(model, batch), batch["waypoints"])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    train_rate = size * steps / (time.perf_counter() - started)
    model.eval()
    one = _batch(cfg, 1, gen)
    n = INFER_STEPS.get(name, 10)
    with torch.no_grad():
        _forward(model, one)
        started = time.perf_counter()
        for _ in range(n):
            _forward(model, one)
    infer_ms = 1000.0 * (time.perf_counter() - started) / n
    threads = torch.get_num_threads()
    return BenchResult(name, threads, count_parameters(model), size, train_rate, infer_ms)


def run(args: argparse.Namespace) -> dict[str, float]:
    default_threads = torch.get_num_threads()
    figures: dict[str, float] = {}
    print(f"model bench on CPU, torch {torch.__version__}, {os.cpu_count()} cores")
    print(f"{'preset':<8} {'input px':>9} {'params':>11} {'threads':>8} {'batch':>6} "
          f"{'train samples/s':>16} {'infer ms/step':>14}")
    for name in preset_names():
        px = load_preset(name).sensors.camera_px
        for threads in sorted({1, default_threads}):
            torch.set_num_threads(threads)
            r = bench_preset(name, seed=getattr(args, "seed", 0))
            print(f"{r.preset:<8} {px:>9} {r.params:>11,} {r.threads:>8} {r.batch:>6} "
                  f"{r.train_samples_per_s:>16.1f} {r.infer_ms:>14.1f}", flush=True)
            suffix = "" if threads == default_threads else f"_{threads}_thread"
            figures[f"{name}_samples_per_s{suffix}"] = r.train_samples_per_s
            figures[f"{name}_infer_ms{suffix}"] = r.infer_ms
    torch.set_num_threads(default_threads)
    print(f"(the paper trained at ~{PAPER_SAMPLES_PER_S:.0f} samples/s on a GPU; the agent "
          f"runs the network every 2nd tick, 10 Hz of simulated time)")
    return figures
