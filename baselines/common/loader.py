"""The ``torch.utils.data.DataLoader`` of training, validation and prediction.

Official setup (MonoScene's ``monoscene/data/NYU/nyu_dm.py``, ``num_workers_per_gpu: 3`` in
``monoscene/config/monoscene.yaml``; ISO's configs set 0, which changes no sample, only speed): a DataLoader per GPU
process with 3 workers per GPU, ``drop_last`` and shuffling in training, pinned memory under Lightning on CUDA. Here:

* **which frames**: the batch sampler (:class:`StepSampler`) yields this rank's share of each step, exactly the
  split the trainer always used (``rank_batches(epoch_order(n, seed, epoch), ...)``: ``perm[rank::world]``, equal
  lengths, the last incomplete batch dropped) cut into the step's forward passes (micro-batches or gradient
  accumulation, :func:`occbench_baselines.common.distributed.pass_chunks`); evaluation shards
  ``range(rank, n, world)`` in batches of the eval batch size (:func:`eval_batches`);
* **randomness per sample**: every index travels with its epoch, and the dataset draws a frame's augmentation
  from (seed, epoch, index) alone (``SSCDataset.item``), never from a process-wide stream. Worker processes
  therefore produce the same batches as the training process would, whatever their number, and a resumed run
  the same as an uninterrupted one. The DataLoader's own base seed comes from a seeded generator, so iterating
  it leaves the global torch stream untouched;
* **workers** (:func:`loader_settings`): ``train.num_workers`` when set, else 3 per GPU on CUDA (the official
  count), and on CPU the cores the compute threads leave free
  (:func:`occbench.runs.threads.cpu_loader_workers`); persistent over epochs; ``pin_memory`` on CUDA, so the
  trainer's ``non_blocking`` copies overlap;
* **errors**: a frame's :class:`occbench.errors.OccbenchError` raised in a worker comes back as the same class
  with the same lines (torch's own re-raise would fold the worker's traceback into the message).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import torch

import occbench.errors as occbench_errors
from occbench.errors import OccbenchError, UsageError
from occbench.runs import cpu_loader_workers
from occbench_baselines.common.data import collate, hash_seed
from occbench_baselines.common.distributed import BatchPlan, DistInfo, pass_chunks, rank_batches

#: DataLoader workers per GPU process of the official runs (MonoScene ``num_workers_per_gpu: 3``)
OFFICIAL_WORKERS_PER_GPU = 3


@dataclass(frozen=True)
class LoaderSettings:
    """How a run loads its frames (recorded in the result's ``extra.loader``).

    ``source``: ``train.num_workers`` (explicit), ``official`` (3 per GPU) or ``threads`` (CPU: the cores left
    free by the compute threads).
    """

    workers: int
    pin_memory: bool
    source: str

    @property
    def persistent(self) -> bool:
        """Workers live for the whole run (started once, not every epoch)."""
        return self.workers > 0

    def as_dict(self) -> dict[str, Any]:
        return {"workers": self.workers, "pin_memory": self.pin_memory, "persistent_workers": self.persistent,
                "source": self.source}


def loader_settings(requested: int | None, device: torch.device, *, cores: int, others_busy: float | None,
                    threads: int, share: int = 1) -> LoaderSettings:
    """The loader of a run on ``device`` (see the module docstring).

    Raises:
        UsageError: a negative ``train.num_workers``.
    """
    cuda = device.type == "cuda"
    if requested is not None:
        if requested < 0:
            raise UsageError(f"--set train.num_workers={requested}: must be >= 0 (0 loads in the training process)")
        return LoaderSettings(int(requested), cuda, "train.num_workers")
    if cuda:
        return LoaderSettings(OFFICIAL_WORKERS_PER_GPU, True, "official")
    return LoaderSettings(cpu_loader_workers(cores, others_busy, threads, share), False, "threads")


@dataclass(frozen=True)
class ItemFailure:
    """A frame that failed in a worker: the error's class name and its lines (picklable, re-raised as it was)."""

    error: str
    problems: tuple[str, ...]

    def reraise(self) -> None:
        cls = getattr(occbench_errors, self.error, None)
        if not (isinstance(cls, type) and issubclass(cls, OccbenchError)):
            cls = OccbenchError
        raise cls(list(self.problems))


class EpochItems(torch.utils.data.Dataset):
    """``dataset`` indexed by ``(epoch, index)``: the epoch travels with each index to the worker processes,
    which hold their own copy of the dataset. Uses ``dataset.item(index, epoch)`` where the dataset has it (the
    augmentation is a function of both), else ``dataset[index]``."""

    def __init__(self, dataset: Any) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]) -> Any:
        epoch, index = key
        try:
            item = getattr(self.dataset, "item", None)
            return item(index, epoch) if callable(item) else self.dataset[index]
        except OccbenchError as exc:
            return ItemFailure(type(exc).__name__, tuple(exc.problems))


def collate_items(items: list[Any]) -> Any:
    """:func:`occbench_baselines.common.data.collate`, or the first :class:`ItemFailure` among the items."""
    for item in items:
        if isinstance(item, ItemFailure):
            return item
    return collate(items)


def epoch_order(n: int, seed: int, epoch: int) -> list[int]:
    """The data order of one epoch: a seeded permutation of ``range(n)``."""
    gen = torch.Generator().manual_seed(hash_seed(seed, 7919, epoch))
    return torch.randperm(n, generator=gen).tolist()


class StepSampler(torch.utils.data.Sampler):
    """A batch sampler: this rank's forward passes of one epoch, from batch ``start`` on (:meth:`set_epoch`),
    each a list of ``(epoch, index)``; :meth:`epoch_batches` gives the steps they make up."""

    def __init__(self, n_frames: int, plan: BatchPlan, seed: int, dist_info: DistInfo) -> None:
        self.n_frames, self.plan, self.seed, self.dist_info = n_frames, plan, seed, dist_info
        self.epoch, self.start = 0, 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        """Yield epoch ``epoch`` from its batch ``start`` (a resumed run's position) on."""
        self.epoch, self.start = epoch, start

    def epoch_batches(self, epoch: int) -> list[list[list[int]]]:
        """The steps of ``epoch`` on this rank, each as its list of forward passes (lists of frame indices)."""
        batches = rank_batches(epoch_order(self.n_frames, self.seed, epoch), self.plan.total, self.dist_info)
        return [pass_chunks(batch, self.plan) for batch in batches]

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        for passes in self.epoch_batches(self.epoch)[self.start:]:
            for chunk in passes:
                yield [(self.epoch, i) for i in chunk]

    def __len__(self) -> int:
        return sum(len(p) for p in self.epoch_batches(self.epoch)[self.start:])


def eval_batches(n_frames: int, batch_size: int, dist_info: DistInfo) -> list[list[tuple[int, int]]]:
    """This rank's evaluation shard ``range(rank, n, world)`` (no padding duplicates) in batches of ``batch_size``
    (the last one may be short), as ``(epoch 0, index)`` keys (no augmentation outside training)."""
    mine = list(range(dist_info.rank, n_frames, dist_info.world))
    step = max(1, batch_size)
    return [[(0, i) for i in mine[s:s + step]] for s in range(0, len(mine), step)]


def make_loader(dataset: Any, batches: Iterable[list[tuple[int, int]]], settings: LoaderSettings,
                seed: int) -> torch.utils.data.DataLoader:
    """A DataLoader over ``dataset`` yielding the collated ``batches`` (a :class:`StepSampler` or a list).

    Batches that failed come back as :class:`ItemFailure` (:func:`checked`).
    """
    workers = settings.workers
    return torch.utils.data.DataLoader(
        EpochItems(dataset), batch_sampler=batches, num_workers=workers, collate_fn=collate_items,
        pin_memory=settings.pin_memory, persistent_workers=workers > 0, prefetch_factor=2 if workers else None,
        # the loader's base seed (its workers' torch seeds) from the run's seed, not from the global stream,
        # which the model's initialisation and any stochastic layer draw from
        generator=torch.Generator().manual_seed(hash_seed(seed, 4099)))


def checked(batches: Iterable[Any]) -> Iterator[dict]:
    """The loader's batches, raising the error of a frame that failed (:class:`ItemFailure`)."""
    for batch in batches:
        if isinstance(batch, ItemFailure):
            batch.reraise()
        yield batch


def close_loader(loader: torch.utils.data.DataLoader | None) -> None:
    """Stop a loader's persistent workers now (they would otherwise live until the loader is collected)."""
    iterator = getattr(loader, "_iterator", None)
    shutdown = getattr(iterator, "_shutdown_workers", None)
    if callable(shutdown):
        shutdown()
    if loader is not None:
        loader._iterator = None


__all__ = ["OFFICIAL_WORKERS_PER_GPU", "EpochItems", "ItemFailure", "LoaderSettings", "StepSampler", "checked",
           "close_loader", "collate_items", "epoch_order", "eval_batches", "loader_settings", "make_loader"]
