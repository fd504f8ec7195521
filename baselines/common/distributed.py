"""Processes of a run: :class:`DistInfo` (rank, world), the device check (:func:`check_device`, before any
process group), the process group under ``torchrun`` (NCCL on CUDA, gloo on CPU) or the self-started CPU ranks,
the device of each rank, how a step's frames split over ranks and forward passes (:func:`batch_plan`,
:func:`rank_batches`, :func:`pass_chunks`), and the mean of the losses over the ranks.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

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


def launcher_world() -> tuple[int, int]:
    """``(WORLD_SIZE, LOCAL_RANK)`` as the launcher (``torchrun`` or :mod:`.ranks`) set them; ``(1, 0)`` without one.
    Known before any process group exists, so every check that depends on the world runs first."""
    return int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("LOCAL_RANK", "0"))


def check_device(device: str, world: int, local_rank: int) -> None:
    """Refuse a device this machine cannot give, before any process group is set up (an NCCL group on a machine
    without CUDA fails with a raw NCCL error; ``cuda:7`` on a 2-GPU machine only when the first tensor moves).

    ``device`` is ``cpu``, ``cuda`` or ``cuda:N``. Under a launcher (``world`` > 1) each rank uses GPU
    ``LOCAL_RANK``, so an explicit index is refused and ``LOCAL_RANK`` must be a GPU of this machine.

    Raises:
        UsageError: one line naming the device and what the machine has.
    """
    match = re.fullmatch(r"cuda(?::(\d+))?", device)
    if device == "cpu":
        return
    if match is None:
        raise UsageError(f"--device must be cpu or cuda (cuda:N for GPU N), got {device!r}")
    if not torch.cuda.is_available():
        raise UsageError(f"--device {device}: no CUDA device is available (use --device cpu)")
    count = torch.cuda.device_count()
    index = None if match.group(1) is None else int(match.group(1))
    if world > 1:
        if index is not None:
            raise UsageError(f"--device {device}: under torchrun each rank uses GPU LOCAL_RANK; give --device cuda")
        if local_rank >= count:
            raise UsageError(f"--device cuda: rank {local_rank} of this machine has no GPU (the machine has {count}); "
                             f"start at most {count} processes per machine (torchrun --nproc_per_node {count})")
    elif index is not None and index >= count:
        raise UsageError(f"--device {device}: this machine has {count} GPU{'s' if count != 1 else ''} "
                         f"(cuda:0{f' to cuda:{count - 1}' if count > 1 else ''})")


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


@dataclass(frozen=True)
class BatchPlan:
    """How one optimisation step's frames are shared (recorded in the result's ``extra.training.batch``).

    ``total`` = ``train.batch_size``, the batch of a step over all ranks as in the official configs (4);
    ``per_rank`` = total / world; each rank runs ``passes`` forward passes of ``per_pass`` frames: one pass
    (the release), gradient accumulation (``train.accumulate`` passes; BatchNorm over each pass, synchronised
    over the GPUs), or the cpu-ranks recipe's micro-batches (``train.micro_batch`` frames per pass).
    """

    total: int
    world: int
    per_rank: int
    passes: int
    per_pass: int
    accumulate: int = 1
    micro_batch: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"total": self.total, "world": self.world, "per_rank": self.per_rank, "passes": self.passes,
                "per_pass": self.per_pass, "accumulate": self.accumulate, "micro_batch": self.micro_batch}


def batch_plan(total: int, world: int, *, accumulate: int = 1, micro_batch: int | None = None) -> BatchPlan:
    """The :class:`BatchPlan` of a total batch on ``world`` ranks.

    Raises:
        UsageError: a total the world size does not divide (one line naming both numbers; checked before any
            process group is set up), an ``accumulate`` that does not divide the per-rank batch, or both
            ``accumulate`` and ``micro_batch``.
    """
    if total < 1:
        raise UsageError(f"--set train.batch_size={total}: must be a positive integer")
    if total % world:
        fits = ", ".join(str(n) for n in range(1, total + 1) if total % n == 0)
        raise UsageError(f"train.batch_size={total} (the total batch over all ranks) does not split evenly over "
                         f"{world} ranks: start {fits} ranks, or give a total that {world} divides")
    per_rank = total // world
    if accumulate < 1:
        raise UsageError(f"--set train.accumulate={accumulate}: must be a positive integer")
    if accumulate > 1 and micro_batch is not None:
        raise UsageError(f"--set train.accumulate={accumulate} and train.micro_batch={micro_batch} both cut a step "
                         f"into forward passes: give one of them")
    if per_rank % accumulate:
        raise UsageError(f"--set train.accumulate={accumulate}: does not divide the per-rank batch of {per_rank} "
                         f"frames (train.batch_size={total} over {world} rank{'s' if world > 1 else ''})")
    if micro_batch is not None:
        if micro_batch < 1 or per_rank % micro_batch:
            raise UsageError(f"--set train.micro_batch={micro_batch}: must be a positive divisor of the per-rank "
                             f"batch of {per_rank} frames")
        return BatchPlan(total, world, per_rank, per_rank // micro_batch, micro_batch, 1, micro_batch)
    return BatchPlan(total, world, per_rank, accumulate, per_rank // accumulate, accumulate, None)


def pass_chunks(frames: Sequence[int], plan: BatchPlan) -> list[list[int]]:
    """One rank's batch of a step cut into its forward passes of ``plan.per_pass`` frames (one pass when the
    plan has one; a batch shorter than ``per_rank``, the only batch of a tiny training set, into as many whole
    passes as it holds).

    Raises:
        UsageError: a short batch that does not cut into whole passes.
    """
    frames = list(frames)
    if plan.passes == 1:
        return [frames]
    size = plan.per_pass
    if len(frames) % size:
        what = (f"train.micro_batch={plan.micro_batch}" if plan.micro_batch is not None
                else f"train.accumulate={plan.accumulate}")
        raise UsageError(f"--set {what}: must be a positive divisor of the per-rank batch of {len(frames)} frames")
    return [frames[i:i + size] for i in range(0, len(frames), size)]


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
    "BatchPlan", "DistInfo", "batch_plan", "check_device", "init_distributed", "launcher_world", "pass_chunks",
    "rank_batches", "resolve_device", "unwrap",
]
