"""Processes of a run: :class:`DistInfo` (rank, world), the process group under ``torchrun`` (NCCL on CUDA, gloo
on CPU) or the self-started CPU ranks, the device of each rank, each rank's share of a step's frames
(:func:`rank_batches`), and the mean of the losses over the ranks.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from occbench.errors import UsageError


@dataclass
class DistInfo:
    """This process's place in a ``torchrun`` job (rank 0 of 1 when not distributed)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str) -> DistInfo:
    """Join the ``torchrun`` process group when ``WORLD_SIZE`` > 1 (nccl on CUDA, gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device.startswith("cuda"):
        torch.cuda.set_device(local)
    return DistInfo(rank=dist.get_rank(), world=dist.get_world_size(), local_rank=local)


def resolve_device(device: str, dist_info: DistInfo) -> torch.device:
    """``cuda`` -> this rank's GPU; refuses ``cuda`` without one (one-line UsageError)."""
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device is available (use --device cpu)")
        return torch.device("cuda", dist_info.local_rank if dist_info.world > 1 else
                            (int(device.split(":")[1]) if ":" in device else 0))
    return torch.device("cpu")


def rank_batches(order: Sequence[int], batch_size: int, dist_info: DistInfo) -> list[list[int]]:
    """The batches of this rank: ``order[rank::world]`` cut to equal lengths, in batches of
    ``batch_size // world`` with the last incomplete batch dropped (``drop_last``, as the official loader)
    unless it would leave no batch at all."""
    per_rank = max(1, batch_size // dist_info.world)
    n_each = len(order) // dist_info.world
    mine = list(order[dist_info.rank::dist_info.world])[:n_each]
    n_full = len(mine) // per_rank
    if n_full == 0:
        return [mine] if mine else []
    return [mine[i * per_rank:(i + 1) * per_rank] for i in range(n_full)]


def unwrap(model: nn.Module) -> nn.Module:
    """The module inside a DistributedDataParallel wrapper."""
    return model.module if hasattr(model, "module") else model


def mean_over_ranks(values: dict[str, float], device: torch.device, dist_info: DistInfo) -> dict[str, float]:
    """``values`` (a step's logged loss terms, each rank's over its own frames) averaged over the ranks, so the
    progress bar and ``final_losses`` describe the whole step: one small all-reduce, after the gradients'.
    Every rank has the same keys (one model and one data configuration)."""
    if dist_info.world == 1:
        return values
    import torch.distributed as dist

    keys = sorted(values)
    total = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=device)
    dist.all_reduce(total)
    return {k: float(v) / dist_info.world for k, v in zip(keys, total.tolist(), strict=True)}


def buffer_sync_kwargs(sync: bool) -> dict[str, bool]:
    """DDP's per-forward buffer broadcast switch: ``forward_sync_buffers`` where torch has it (it deprecates
    ``broadcast_buffers``, and still syncs once at start, harmless here: every rank builds the same model),
    ``broadcast_buffers`` before."""
    import inspect

    params = inspect.signature(nn.parallel.DistributedDataParallel.__init__).parameters
    return {"forward_sync_buffers" if "forward_sync_buffers" in params else "broadcast_buffers": sync}


__all__ = [
    "DistInfo", "init_distributed", "rank_batches", "resolve_device", "unwrap",
]
