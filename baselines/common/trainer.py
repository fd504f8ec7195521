"""Generic training, checkpointing, resuming, inference and DDP for the occupancy baselines.

A model plugs in by fulfilling :class:`SSCModel` (MonoScene and ISO do):
``forward(batch) -> dict[str, Tensor]``, ``losses(outputs, batch, training=...) -> dict[str, Tensor]`` with a
``total`` entry (what is optimised; the other entries are logged), ``predict(outputs) -> (B, *grid) uint8``
and ``param_groups(lr) -> list[dict]`` (ISO gives its DepthNet lr x 0.05).

Schedule (models.md §6): AdamW(lr, wd) over ``param_groups``, MultiStepLR(milestones, gamma) stepped per
epoch. Reproducibility: the data order of epoch e is ``randperm(n, seed(seed, e))`` and the augmentation of
a frame a function of (seed, e, index), so a resumed run replays exactly what the uninterrupted run would
have done: ``checkpoints/last.ckpt`` holds the model, optimiser, scheduler and the position
(epoch, batches done), written atomically every ``checkpoint_every`` steps and at each epoch end.

Distributed (``torchrun``): each rank trains on ``perm[rank::world]`` (equal lengths), gradients are
averaged by DDP, BatchNorm is synchronised; evaluation shards the frames ``frame_ids[rank::world]`` with
no padding duplicates and merges by all-reducing the int64 per-frame confusion matrices.
"""

from __future__ import annotations

import io
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from occbench.errors import UsageError
from occbench.io_utils import atomic_write_bytes
from occbench_baselines.common.data import SSCDataset, collate, hash_seed, to_device


class SSCModel(Protocol):
    """The contract between a model and the trainer (see the module docstring)."""

    def __call__(self, batch: dict) -> dict[str, torch.Tensor]: ...

    def losses(self, outputs: dict[str, torch.Tensor], batch: dict, *, training: bool = True) -> dict[str, torch.Tensor]: ...

    def predict(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor: ...

    def param_groups(self, lr: float) -> list[dict]: ...


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (paper: AdamW 1e-4 / 1e-4, x0.1 at epoch 20 of 30, batch 4).

    ``batch_size`` is the total over all ranks; ``checkpoint_every`` 0 = only at epoch ends;
    ``max_steps`` stops early (tests); ``grad_clip`` None = no clipping; ``validate_every`` N > 0 scores the
    validation set every N epochs and keeps ``best.ckpt`` by mIoU (the official ``ModelCheckpoint``), 0 = never.
    """

    epochs: int = 30
    batch_size: int = 4
    lr: float = 1e-4
    weight_decay: float = 1e-4
    milestones: tuple[int, ...] = (20,)
    gamma: float = 0.1
    checkpoint_every: int = 0
    max_steps: int | None = None
    grad_clip: float | None = None
    num_workers: int = 0
    validate_every: int = 0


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


def epoch_order(n: int, seed: int, epoch: int) -> list[int]:
    """The data order of one epoch: a seeded permutation of ``range(n)``."""
    gen = torch.Generator().manual_seed(hash_seed(seed, 7919, epoch))
    return torch.randperm(n, generator=gen).tolist()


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


def save_checkpoint(path: Path, model: nn.Module, optimizer: torch.optim.Optimizer | None,
                    scheduler: Any, position: dict[str, int], meta: dict[str, Any]) -> None:
    """Write a Lightning-style checkpoint (``state_dict`` + training state) atomically.

    Everything stored is a tensor or a plain container, so it loads with ``torch.load(weights_only=True)``.
    """
    blob: dict[str, Any] = {"state_dict": unwrap(model).state_dict(), "position": dict(position),
                            "meta": meta, "rng_cpu": torch.get_rng_state()}
    if optimizer is not None:
        blob["optimizer"] = optimizer.state_dict()
    if scheduler is not None:
        blob["scheduler"] = scheduler.state_dict()
    buf = io.BytesIO()
    torch.save(blob, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint safely (``weights_only=True``: tensors and plain containers only).

    Raises:
        UsageError: unreadable, or without a ``state_dict`` (one line naming the file).
    """
    try:
        blob = torch.load(Path(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a bad file
        raise UsageError(f"{path}: not a loadable checkpoint ({type(exc).__name__}: {str(exc)[:200]})") from None
    if not isinstance(blob, dict) or "state_dict" not in blob:
        raise UsageError(f"{path}: not a checkpoint with a 'state_dict' entry")
    return blob


def load_weights(model: nn.Module, path: Path, key_map: Callable[[str], str] | None = None) -> None:
    """Load ``path``'s ``state_dict`` strictly into ``model`` (every key and shape must match).

    Raises:
        UsageError: listing missing keys, unexpected keys and shape mismatches (first few of each).
    """
    state = load_checkpoint(path)["state_dict"]
    if key_map is not None:
        state = {key_map(k): v for k, v in state.items()}
    own = unwrap(model).state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
              for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    problems = []
    if missing:
        problems.append(f"{path}: {len(missing)} model keys missing from the checkpoint, e.g. {missing[:3]}")
    if unexpected:
        problems.append(f"{path}: {len(unexpected)} unexpected checkpoint keys, e.g. {unexpected[:3]}")
    if shapes:
        problems.append(f"{path}: {len(shapes)} shape mismatches, e.g. {shapes[:2]} (wrong --preset?)")
    if problems:
        raise UsageError(problems)
    unwrap(model).load_state_dict(state, strict=True)


def unwrap(model: nn.Module) -> nn.Module:
    """The module inside a DistributedDataParallel wrapper."""
    return model.module if hasattr(model, "module") else model


def progress(iterable: Any, total: int, desc: str, enabled: bool) -> Any:
    """A tqdm bar on stderr (disabled on non-main ranks or when asked)."""
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, file=sys.stderr, disable=not enabled, leave=False,
                dynamic_ncols=True)


@dataclass
class TrainReport:
    """What a training run did (recorded in the result's ``extra``)."""

    epochs: int
    steps: int
    resumed_from_step: int
    final_losses: dict[str, float]
    n_train_frames: int
    validation: list[dict[str, float]]


def train(model: nn.Module, dataset: SSCDataset, config: TrainConfig, out_dir: Path, *, device: torch.device,
          seed: int, dist_info: DistInfo, meta: dict[str, Any], show_progress: bool = True,
          validator: Callable[[nn.Module], float] | None = None) -> TrainReport:
    """Train ``model`` on ``dataset`` (see the module docstring); resumes from ``out_dir/checkpoints/last.ckpt``.

    ``meta`` (the run settings) is stored in every checkpoint; a checkpoint whose ``meta["config_hash"]``
    differs from this run's is refused rather than silently resumed. ``validator(model) -> mIoU`` (same value
    on every rank) runs every ``validate_every`` epochs.
    """
    ckpt_path = out_dir / "checkpoints" / "last.ckpt"
    base = unwrap(model)
    optimizer = torch.optim.AdamW(base.param_groups(config.lr), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=list(config.milestones),
                                                     gamma=config.gamma)
    position = {"epoch": 0, "batch": 0, "step": 0}
    resumed_from = 0
    if ckpt_path.is_file():
        blob = load_checkpoint(ckpt_path)
        if blob.get("meta", {}).get("config_hash") != meta.get("config_hash"):
            raise UsageError(f"{ckpt_path}: a checkpoint of different settings is in the way; "
                             f"use another --out or delete it")
        base.load_state_dict(blob["state_dict"], strict=True)
        if "optimizer" in blob:
            optimizer.load_state_dict(blob["optimizer"])
        if "scheduler" in blob:
            scheduler.load_state_dict(blob["scheduler"])
        position = {k: int(v) for k, v in blob["position"].items()}
        resumed_from = position["step"]
    if dist_info.world > 1:
        model = nn.SyncBatchNorm.convert_sync_batchnorm(base) if device.type == "cuda" else base
        model = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True)
    last_losses: dict[str, float] = {}
    history: list[dict[str, float]] = []
    best = -1.0
    step = position["step"]
    done = False
    for epoch in range(position["epoch"], config.epochs):
        dataset.set_epoch(epoch)
        batches = rank_batches(epoch_order(len(dataset), seed, epoch), config.batch_size, dist_info)
        start = position["batch"] if epoch == position["epoch"] else 0
        model.train()
        bar = progress(range(start, len(batches)), len(batches) - start, f"epoch {epoch + 1}/{config.epochs}",
                       show_progress and dist_info.is_main)
        for b in bar:
            batch = to_device(collate([dataset[i] for i in batches[b]]), device)
            outputs = model(batch)
            terms = base.losses(outputs, batch, training=True)
            loss = terms["total"]
            if not torch.isfinite(loss):
                raise FloatingPointError(f"non-finite loss at epoch {epoch}, step {step}: "
                                         f"{ {k: float(v) for k, v in terms.items()} }")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip:
                torch.nn.utils.clip_grad_norm_(base.parameters(), config.grad_clip)
            optimizer.step()
            step += 1
            last_losses = {k: float(v.detach()) for k, v in terms.items()}
            bar.set_postfix(loss=f"{last_losses['total']:.3f}")
            if config.checkpoint_every and step % config.checkpoint_every == 0 and dist_info.is_main:
                save_checkpoint(ckpt_path, base, optimizer, scheduler,
                                {"epoch": epoch, "batch": b + 1, "step": step}, meta)
            if config.max_steps is not None and step >= config.max_steps:
                done = True
                break
        bar.close()
        if done:
            break
        scheduler.step()
        if dist_info.is_main:
            save_checkpoint(ckpt_path, base, optimizer, scheduler, {"epoch": epoch + 1, "batch": 0, "step": step},
                            meta)
        if validator is not None and config.validate_every and (epoch + 1) % config.validate_every == 0:
            miou = validator(model)
            history.append({"epoch": epoch + 1, "miou": miou})
            if dist_info.is_main and miou > best:
                best = miou
                save_checkpoint(ckpt_path.with_name("best.ckpt"), base, None, None,
                                {"epoch": epoch + 1, "batch": 0, "step": step}, {**meta, "val_miou": miou})
    if dist_info.world > 1:
        import torch.distributed as dist

        dist.barrier()
    return TrainReport(epochs=config.epochs, steps=step, resumed_from_step=resumed_from,
                       final_losses=last_losses, n_train_frames=len(dataset), validation=history)


@torch.no_grad()
def predict(model: nn.Module, dataset: SSCDataset, *, device: torch.device, batch_size: int,
            dist_info: DistInfo, show_progress: bool = True,
            sink: Callable[[str, np.ndarray], None] | None = None) -> dict[str, np.ndarray]:
    """Predictions (stored grid, uint8) of this rank's shard ``range(rank, n, world)`` of ``dataset``.

    With ``sink``, each prediction is handed to ``sink(frame_id, pred)`` and not kept in memory.
    """
    base = unwrap(model)
    base.eval()
    mine = list(range(dist_info.rank, len(dataset), dist_info.world))
    out: dict[str, np.ndarray] = {}
    n_batches = math.ceil(len(mine) / max(1, batch_size))
    for bi in progress(range(n_batches), n_batches, "predict", show_progress and dist_info.is_main):
        idx = mine[bi * batch_size:(bi + 1) * batch_size]
        batch = to_device(collate([dataset[i] for i in idx]), device)
        pred = base.predict(base(batch)).cpu().numpy()
        for fid, p in zip(batch["frame_id"], pred, strict=True):
            if sink is not None:
                sink(fid, p)
            else:
                out[fid] = p
    return out


def validation_miou(model: nn.Module, dataset: SSCDataset, prepare_gt: Callable[[np.ndarray], np.ndarray],
                    to_eval_grid: Callable[[np.ndarray], np.ndarray], *, device: torch.device, batch_size: int,
                    dist_info: DistInfo, **score_kwargs: Any) -> float:
    """mIoU of ``dataset`` with occbench's metric: per-rank int64 confusion, all-reduced, then scored.

    ``prepare_gt`` is the protocol's stored -> evaluation transform, ``to_eval_grid`` maps a stored-grid
    prediction into it (both as :class:`occbench.protocol.Protocol` defines them).
    """
    from occbench.metrics import confusion_matrix, scores_from_confusion

    cm = np.zeros((12, 12), dtype=np.int64)

    def add(frame_id: str, pred: np.ndarray) -> None:
        nonlocal cm
        gt = prepare_gt(np.asarray(dataset.reader.load_target(frame_id)))
        cm += confusion_matrix(to_eval_grid(pred), gt)

    predict(model, dataset, device=device, batch_size=batch_size, dist_info=dist_info, show_progress=False, sink=add)
    unwrap(model).train()
    return scores_from_confusion(all_reduce_sum(cm, dist_info, device), **score_kwargs).miou


def all_reduce_sum(array: np.ndarray, dist_info: DistInfo, device: torch.device) -> np.ndarray:
    """Sum an int64 array over ranks (identity when not distributed). Used for confusion matrices."""
    if dist_info.world <= 1:
        return array
    import torch.distributed as dist

    t = torch.from_numpy(np.ascontiguousarray(array, dtype=np.int64)).to(device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t.cpu().numpy()


def config_hash(settings: dict[str, Any]) -> str:
    """A short hash of the run settings that determine the training trajectory."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:16]


__all__ = ["DistInfo", "SSCModel", "TrainConfig", "TrainReport", "all_reduce_sum", "config_hash",
           "epoch_order", "init_distributed", "load_checkpoint", "load_weights", "predict", "rank_batches",
           "resolve_device", "save_checkpoint", "train", "unwrap", "validation_miou"]
