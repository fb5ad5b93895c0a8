"""model.distributed: 2 gloo processes under torchrun train like 1 process, same global batch.

This file is also the torchrun worker: ``python -m torch.distributed.run ... test_ddp.py OUT``
runs ``_train`` on every rank and rank 0 writes the per-step losses to OUT.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from torch.utils.data import DataLoader, TensorDataset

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

SAMPLES = 37  # with GLOBAL_BATCH 8: batches of 8, 8, 8, 8 and 5 (shared 3 + 2 on 2 ranks)
GLOBAL_BATCH = 8
EPOCHS = 3
SEED = 11


def _data() -> TensorDataset:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(SAMPLES, 6, generator=g)
    y = torch.randn(SAMPLES, 4, 2, generator=g)
    return TensorDataset(x, y)


def _model() -> nn.Module:
    torch.manual_seed(SEED)
    return nn.Sequential(nn.Linear(6, 32), nn.ReLU(), nn.Linear(32, 8), nn.Unflatten(1, (4, 2)))


def _l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return (pred - target).abs().mean()


def _epoch_seed(epoch: int) -> int:
    return SEED * 1000 + epoch


def _train_single() -> tuple[list[float], nn.Module]:
    """The single-process loop of model/train.py: shuffled loader seeded per epoch."""
    model, data = _model(), _data()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-2, weight_decay=0.01)
    losses = []
    for epoch in range(EPOCHS):
        loader = DataLoader(data, batch_size=GLOBAL_BATCH, shuffle=True,
                            generator=torch.Generator().manual_seed(_epoch_seed(epoch)))
        for x, y in loader:
            loss = _l1(model(x), y)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
    return losses, model


def _train(ctx: DistContext) -> tuple[list[float], nn.Module]:
    """The same loop on ``ctx``'s share of every global batch."""
    data = _data()
    model = wrap_model(_model(), ctx)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-2, weight_decay=0.01)
    losses = []
    for epoch in range(EPOCHS):
        sampler = GlobalBatchSampler(loader_order(len(data), _epoch_seed(epoch)),
                                     GLOBAL_BATCH, ctx)
        loader = DataLoader(data, batch_sampler=sampler)
        for (x, y), global_n in zip(loader, sampler.global_sizes(), strict=True):
            loss = _l1(model(x), y)
            optimizer.zero_grad(set_to_none=True)
            losses.append(backward_global_mean(loss, len(x), global_n, ctx))
            optimizer.step()
    return losses, unwrap(model)


@pytest.mark.parametrize("loader_workers", [0, 2])
def test_loader_order_is_the_shuffled_loaders_order(loader_workers: int) -> None:
    data = TensorDataset(torch.arange(23))
    loader = DataLoader(data, batch_size=5, shuffle=True, num_workers=loader_workers,
                        generator=torch.Generator().manual_seed(4))
    seen = [int(i) for (batch,) in loader for i in batch]
    assert loader_order(23, 4) == seen
    assert sorted(seen) == list(range(23)) and seen != list(range(23))


def test_ranks_share_each_global_batch_exactly_once() -> None:
    order = list(range(100, 111))  # 11 samples, global batch 4: 4, 4, 3
    ranks = [list(GlobalBatchSampler(order, 4, DistContext(r, 2, r, "gloo"))) for r in (0, 1)]
    assert ranks[0] == [[100, 101], [104, 105], [108, 109]]
    assert ranks[1] == [[102, 103], [106, 107], [110]]
    assert GlobalBatchSampler(order, 4, DistContext(0, 2, 0, "gloo")).global_sizes() == [4, 4, 3]


def test_last_batch_too_small_for_the_ranks_is_refused() -> None:
    with pytest.raises(ValueError, match="last batch holds 1 samples"):
        GlobalBatchSampler(list(range(9)), 4, DistContext(0, 2, 0, "gloo"))


def test_without_torchrun_one_process_and_the_plain_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    ctx = init_from_env()
    assert ctx == DistContext() and ctx.is_main and not ctx.distributed
    losses, _ = _train(ctx)
    assert losses == _train_single()[0]  # bit for bit: the same batches, weight 1


def test_two_gloo_processes_give_the_single_process_loss_curve(tmp_path: Path) -> None:
    out = tmp_path / "ddp.json"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
           "2", __file__, str(out)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(out.read_text())
    single, single_model = _train_single()
    assert result["world_size"] == 2
    assert len(result["losses"]) == len(single) == EPOCHS * 5
    np.testing.assert_allclose(result["losses"], single, rtol=1e-5, atol=1e-6)
    assert single[-1] < 0.8 * single[0]  # it learned: a curve worth comparing
    # both ranks ended with the same weights, those of the single process
    assert result["weights_equal_across_ranks"]
    single_weights = torch.cat([p.detach().reshape(-1) for p in single_model.parameters()])
    np.testing.assert_allclose(result["weights"], single_weights.numpy(), rtol=1e-4, atol=1e-5)


def _worker(out: Path) -> None:
    torch.set_num_threads(1)
    ctx = init_from_env("gloo")
    losses, model = _train(ctx)
    barrier(ctx)
    flat = torch.cat([p.detach().reshape(-1) for p in model.parameters()])
    gathered = [torch.empty_like(flat) for _ in range(ctx.world_size)]
    torch.distributed.all_gather(gathered, flat)
    if ctx.is_main:
        same = all(torch.equal(gathered[0], g) for g in gathered)
        out.write_text(json.dumps({"world_size": ctx.world_size, "losses": losses,
                                   "weights_equal_across_ranks": same,
                                   "weights": flat.tolist()}))
    barrier(ctx)
    shutdown(ctx)


if __name__ == "__main__":
    _worker(Path(sys.argv[1]))
