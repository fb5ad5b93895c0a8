"""Data-parallel training with torch DistributedDataParallel, started by torchrun.

``torchrun --nproc-per-node N ...`` starts N processes and sets RANK, WORLD_SIZE,
LOCAL_RANK, MASTER_ADDR and MASTER_PORT; ``init_from_env`` joins them into one process
group (NCCL on GPUs, gloo on CPU). Without torchrun it returns a one-process context and
every helper here is a no-op, so one training loop serves both.

Same loss curve as one process with the same global batch B:

- ``loader_order`` is the sample order the single-process loader visits
  (``DataLoader(shuffle=True, generator=torch.Generator().manual_seed(seed))``);
  ``GlobalBatchSampler`` cuts it into the same global batches of B and gives each rank a
  contiguous share (sizes differ by at most one, also in a short last batch);
- DDP averages gradients over ranks; ``backward_global_mean`` first weights each rank's
  mean loss by ``local_n * world / global_n`` so that average equals the gradient of the
  mean over the whole global batch, and returns that global mean loss for logging.

Not equal by construction: BatchNorm statistics (per rank, over its share; use
``torch.nn.SyncBatchNorm.convert_sync_batchnorm`` on GPUs; torch has no CPU SyncBatchNorm)
and dropout masks (each rank draws its own). With neither (or in eval mode) the curves
agree to float rounding.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import timedelta

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Sampler, TensorDataset

TORCHRUN_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
# How long a rank waits at a collective for the others: rank 0 alone runs validation and
# closed-loop evaluation between epochs, which takes far longer than torch's 30 min default.
COLLECTIVE_TIMEOUT_S = 6 * 3600.0


@dataclass(frozen=True, slots=True)
class DistContext:
    """Where this process sits: ``rank`` of ``world_size`` (0 of 1 without torchrun);
    ``backend`` "gloo"/"nccl", or None when not distributed."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def distributed(self) -> bool:
        return self.backend is not None

    @property
    def is_main(self) -> bool:
        """True on the one process that logs, writes checkpoints and metrics."""
        return self.rank == 0

    @property
    def device(self) -> torch.device:
        return torch.device(f"cuda:{self.local_rank}" if self.backend == "nccl" else "cpu")


def env_rank() -> int:
    """This process's rank as torchrun set it (0 without torchrun), without joining
    anything; :func:`init_from_env` takes its rank from here."""
    return int(os.environ.get("RANK", "0")) if int(os.environ.get("WORLD_SIZE", "1")) > 1 else 0


def init_from_env(backend: str | None = None,
                  timeout_s: float = COLLECTIVE_TIMEOUT_S) -> DistContext:
    """Join the process group torchrun describes in the environment; one-process context
    when WORLD_SIZE is unset or 1. ``backend`` None = nccl with CUDA, else gloo."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return DistContext()
    missing = [k for k in (*TORCHRUN_ENV, "MASTER_ADDR", "MASTER_PORT") if k not in os.environ]
    if missing:
        raise ValueError(f"WORLD_SIZE={world} but {', '.join(missing)} unset: start with torchrun")
    backend = backend or ("nccl" if torch.cuda.is_available() else "gloo")
    ctx = DistContext(env_rank(), world, int(os.environ["LOCAL_RANK"]), backend)
    if backend == "nccl":
        torch.cuda.set_device(ctx.local_rank)
    if not dist.is_initialized():
        dist.init_process_group(backend, rank=ctx.rank, world_size=world,
                                timeout=timedelta(seconds=timeout_s))
    return ctx


def barrier(ctx: DistContext) -> None:
    """Wait until every rank gets here (e.g. after rank 0 wrote a checkpoint)."""
    if ctx.distributed:
        dist.barrier()


def shutdown(ctx: DistContext) -> None:
    """Leave the process group (after the last collective call). On success call
    :func:`barrier` first: a rank that tears gloo down while a peer still talks to it can
    abort ("terminate called without an active exception", seen once in CI's two-process
    test). Not here, because a rank leaving on an error must not wait for peers that
    never come."""
    if ctx.distributed and dist.is_initialized():
        dist.destroy_process_group()


def loader_order(n: int, seed: int) -> list[int]:
    """The order in which ``DataLoader(dataset_of_n, shuffle=True,
    generator=torch.Generator().manual_seed(seed))`` visits samples: taken from such a
    loader over the indices themselves, so it follows torch's sampler exactly."""
    if n == 0:
        return []
    loader = DataLoader(TensorDataset(torch.arange(n)), batch_size=n, shuffle=True,
                        generator=torch.Generator().manual_seed(seed))
    return [int(i) for (batch,) in loader for i in batch]


class GlobalBatchSampler(Sampler[list[int]]):
    """Batch sampler: this rank's share of each global batch of ``global_batch`` samples
    taken in ``order`` (the last batch may be short, as with ``drop_last=False``)."""

    def __init__(self, order: Sequence[int], global_batch: int, ctx: DistContext) -> None:
        if global_batch < ctx.world_size:
            raise ValueError(f"global batch {global_batch} < {ctx.world_size} processes")
        tail = len(order) % global_batch
        if 0 < tail < ctx.world_size:
            raise ValueError(
                f"the last batch holds {tail} samples, fewer than the {ctx.world_size} "
                f"processes; choose a global batch size that leaves 0 or >= {ctx.world_size}")
        self.order, self.global_batch, self.ctx = list(order), global_batch, ctx

    def __len__(self) -> int:
        return -(-len(self.order) // self.global_batch)

    def __iter__(self) -> Iterator[list[int]]:
        for start in range(0, len(self.order), self.global_batch):
            batch = np.asarray(self.order[start:start + self.global_batch])
            yield np.array_split(batch, self.ctx.world_size)[self.ctx.rank].tolist()

    def global_sizes(self) -> list[int]:
        """Samples per global batch (the ``global_n`` of each step)."""
        n, b = len(self.order), self.global_batch
        return [min(b, n - start) for start in range(0, n, b)]


def wrap_model(model: nn.Module, ctx: DistContext) -> nn.Module:
    """DDP around ``model`` (moved to ``ctx.device``; rank 0's weights broadcast to all);
    the model itself when not distributed."""
    model = model.to(ctx.device)
    if not ctx.distributed:
        return model
    device_ids = [ctx.local_rank] if ctx.backend == "nccl" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=device_ids)


def unwrap(model: nn.Module) -> nn.Module:
    """The bare model inside DDP (for ``state_dict`` in checkpoints)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def backward_global_mean(loss: torch.Tensor, local_n: int, global_n: int,
                         ctx: DistContext) -> float:
    """Backpropagate this rank's mean ``loss`` over ``local_n`` samples so that DDP's
    gradient average equals the gradient of the mean over all ``global_n`` samples of the
    step; returns that global mean loss (the same on every rank)."""
    weight = local_n * ctx.world_size / global_n
    (loss * weight).backward()
    if not ctx.distributed:
        return float(loss.detach())
    total = (loss.detach() * local_n).to(torch.float64).reshape(1)
    dist.all_reduce(total)
    return float(total.item()) / global_n
