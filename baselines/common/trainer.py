"""Generic training, checkpointing, resuming, inference and DDP for the occupancy baselines.

A model plugs in by fulfilling :class:`SSCModel` (MonoScene and ISO do):
``forward(batch) -> dict[str, Tensor]``, ``losses(outputs, batch, training=...) -> dict[str, Tensor]`` with a
``total`` entry (what is optimised; the other entries are logged), ``predict(outputs) -> (B, *grid) uint8``
and ``param_groups(lr) -> list[dict]`` (ISO gives its DepthNet lr x 0.05).

Schedule (``configure_optimizers`` of ``monoscene/models/monoscene.py`` and ``iso/models/iso.py``): AdamW(lr, wd) over
``param_groups``, MultiStepLR(milestones, gamma) stepped per epoch. Budget (:func:`plan_budget`): either ``epochs``
passes over the data (the paper presets), or, with ``TrainConfig.steps`` set, a fixed number of optimisation steps
whatever the number of frames (the cpu presets: a data-scaling study compares fractions at equal compute), with the lr
multiplied by ``gamma`` at the fractions ``decay_at`` of the budget (stepped per step). Reproducibility: the data
order of epoch e is ``randperm(n, seed(seed, e))`` and the augmentation of a frame a function of (seed, e, index), so
a resumed run replays exactly what the uninterrupted run would have done: ``checkpoints/last.ckpt`` holds the model,
optimiser, scheduler and the position (epoch, batches done), written atomically every ``checkpoint_every`` steps, at
each epoch end (after that epoch's validation, whose history it records, so a resumed run keeps ``best.ckpt`` the best
of the whole run) and where a fixed-step budget ends mid-epoch. On a CPU this is bit-exact with one intra-op thread
only (parallel reductions reorder float sums).

Batch (:func:`occbench_baselines.common.distributed.batch_plan`): ``batch_size`` is the total batch of a step
over all ranks, as in the official configs (4 = 2 GPUs x 2), split evenly over the ranks; a rank's share runs
as one forward pass (the release), as ``accumulate`` passes with their gradients summed (where the share does
not fit the GPU), or as the cpu-ranks recipe's micro-batches. Frames come from a ``torch.utils.data.DataLoader``
(:mod:`.loader`: workers, pinned memory on CUDA, each frame's augmentation a function of (seed, epoch, index), so
the number of workers never changes a result).

Distributed (``torchrun``, or the CPU ranks ``run-baseline`` starts itself, :mod:`.ranks`): each rank trains on
``perm[rank::world]`` (equal lengths), gradients are averaged by DDP, BatchNorm is synchronised on GPUs with
every layer's own forward kept (:func:`occbench_baselines.common.sync_bn.convert_sync_batchnorm`: timm's
BatchNorm + SiLU layers stay whole) unless the recipe has micro-batches (``TrainConfig.micro_batch``:
statistics per micro-batch, running statistics averaged by :class:`MicroBatchNormStats`, so a step computes the
same for any number of ranks); prediction and validation shard the frames ``frame_ids[rank::world]`` with no
padding duplicates; validation sums the int64 confusion matrices of
:class:`occbench.integrations.torchmetrics.SSCMetric` over ranks. :func:`setup_training` and :func:`train_step`
are the setup and the step ``benchmarks/bench_iso_gpu.py`` times.
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn

from occbench.errors import RunError, UsageError
from occbench_baselines.common.checkpoint_io import load_checkpoint, save_checkpoint
from occbench_baselines.common.data import SSCDataset, to_device
from occbench_baselines.common.distributed import (
    BatchPlan,
    DistInfo,
    batch_plan,
    buffer_sync_kwargs,
    mean_over_ranks,
    rank_batches,
    unwrap,
)
from occbench_baselines.common.loader import (
    LoaderSettings,
    StepSampler,
    checked,
    close_loader,
    epoch_order,
    make_loader,
)
from occbench_baselines.common.sync_bn import convert_sync_batchnorm


class SSCModel(Protocol):
    """The contract between a model and the trainer (see the module docstring)."""

    def __call__(self, batch: dict) -> dict[str, torch.Tensor]: ...

    def losses(self, outputs: dict[str, torch.Tensor], batch: dict, *, training: bool = True) -> dict[str, torch.Tensor]: ...

    def predict(self, outputs: dict[str, torch.Tensor]) -> torch.Tensor: ...

    def param_groups(self, lr: float) -> list[dict]: ...


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (paper: AdamW 1e-4 / 1e-4, x0.1 at epoch 20 of 30, batch 4).

    ``batch_size`` is the total over all ranks (the official 4: 2 per GPU on 2 GPUs), which the world size must
    divide; ``accumulate`` cuts each rank's share into that many forward passes whose gradients add up to the
    step's (for a share that does not fit a GPU: ``batch_size=4, accumulate=2`` on one GPU runs passes of 2);
    ``num_workers`` is the DataLoader's worker processes per rank (None: 3 on CUDA as the official runs, on CPU
    the cores the compute threads leave free, :func:`occbench_baselines.common.loader.loader_settings`);
    ``matmul_precision`` is ``torch.set_float32_matmul_precision`` on CUDA (the paper presets: ``high``, as
    ISO's ``train_iso.py`` sets it and MonoScene's torch 1.7 did by default; None = torch's default; never set
    on CPU); ``checkpoint_every`` 0 = only at epoch ends;
    ``max_steps`` stops early (tests); ``grad_clip`` None = no clipping; ``validate_every`` N > 0 scores the
    validation set every N epochs and keeps ``best.ckpt`` by mIoU (the official ``ModelCheckpoint``), 0 = never.
    ``steps`` (None = off) is a fixed budget of optimisation steps: ``epochs`` and ``milestones`` are then
    unused, the epochs follow from the data size (:func:`plan_budget`) and the lr is multiplied by ``gamma``
    at each fraction in ``decay_at`` of the budget. ``micro_batch`` (None = off) cuts each rank's batch into
    forward passes of that many frames, each with its own BatchNorm statistics and loss, gradients averaged
    (:func:`micro_batches`); the cpu-ranks presets use 1, so a step is the same computation whether one process
    or ``batch_size`` processes do it.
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
    num_workers: int | None = None
    validate_every: int = 0
    steps: int | None = None
    decay_at: tuple[float, ...] = ()
    micro_batch: int | None = None
    accumulate: int = 1
    matmul_precision: str | None = None


def micro_batches(frames: Sequence[int], micro_batch: int | None) -> list[list[int]]:
    """One rank's batch cut into forward passes of ``micro_batch`` frames (None: one pass of all of them).

    With micro-batches, BatchNorm statistics and the loss are those of each micro-batch, and the step's gradient
    is their mean: ``g = (1/M) sum_m grad L_m`` over the M micro-batches of all ranks. That is what a run of M
    ranks with one micro-batch each computes under DDP without SyncBatchNorm, so the recipe does not depend on how
    many processes share the work (only the float order of the sums does).

    Raises:
        UsageError: ``micro_batch`` < 1 or not a divisor of the batch.
    """
    frames = list(frames)
    if micro_batch is None:
        return [frames]
    if micro_batch < 1 or len(frames) % micro_batch:
        raise UsageError(f"--set train.micro_batch={micro_batch}: must be a positive divisor of the per-rank "
                         f"batch of {len(frames)} frames")
    return [frames[i:i + micro_batch] for i in range(0, len(frames), micro_batch)]


@dataclass(frozen=True)
class Budget:
    """How long a run trains (recorded in the result's ``extra.training.budget``).

    ``rule`` is ``fixed-steps`` (``TrainConfig.steps``: the same number of optimisation steps for every
    training-set size) or ``epochs`` (``epochs`` passes over the data); ``lr_milestones`` are in
    ``milestone_unit`` (``step`` or ``epoch``), the unit the scheduler is stepped in.
    """

    rule: str
    steps: int
    epochs: int
    steps_per_epoch: int
    lr_milestones: tuple[int, ...]
    milestone_unit: str

    def as_dict(self) -> dict[str, Any]:
        return {"rule": self.rule, "steps": self.steps, "epochs": self.epochs,
                "steps_per_epoch": self.steps_per_epoch, "lr_milestones": list(self.lr_milestones),
                "milestone_unit": self.milestone_unit}


def train_batch_plan(config: TrainConfig, world: int) -> BatchPlan:
    """The :class:`~occbench_baselines.common.distributed.BatchPlan` of ``config`` on ``world`` ranks (raises the
    one-line :class:`UsageError` of an uneven split)."""
    return batch_plan(config.batch_size, world, accumulate=config.accumulate, micro_batch=config.micro_batch)


def plan_budget(config: TrainConfig, n_frames: int, world: int = 1) -> Budget:
    """The budget of a run on ``n_frames`` training frames (see :class:`Budget`).

    ``steps_per_epoch`` = the batches of one rank (:func:`rank_batches`, last incomplete batch dropped).
    Fixed steps: ``steps = TrainConfig.steps``, ``epochs = ceil(steps / steps_per_epoch)``, milestones
    ``round(f * steps)`` for ``f`` in ``decay_at`` (0 < f < 1). Epochs: ``steps = epochs * steps_per_epoch``,
    milestones = ``TrainConfig.milestones``. ``max_steps`` caps ``steps`` in both.

    Raises:
        UsageError: no frame, or a non-positive ``steps``.
    """
    if n_frames < 1:
        raise UsageError("no training frame: nothing to train on")
    plan = train_batch_plan(config, world)  # refuses an uneven split now
    per_epoch = len(rank_batches(range(n_frames), config.batch_size, DistInfo(rank=0, world=world)))
    if per_epoch < 1:
        raise UsageError(f"{n_frames} training frames give no batch on each of {world} ranks "
                         f"(give --ranks {max(1, min(world, n_frames))} or fewer)")
    micro_batches(range(plan.per_rank), config.micro_batch)  # refuses a non-divisor now
    cap = config.max_steps
    if config.steps is not None:
        if config.steps < 1:
            raise UsageError(f"--set train.steps={config.steps}: the step budget must be a positive integer")
        steps = config.steps if cap is None else min(config.steps, cap)
        milestones = tuple(sorted({round(f * config.steps) for f in config.decay_at if 0.0 < f < 1.0}))
        return Budget("fixed-steps", steps, math.ceil(steps / per_epoch), per_epoch, milestones, "step")
    steps = config.epochs * per_epoch if cap is None else min(config.epochs * per_epoch, cap)
    return Budget("epochs", steps, config.epochs, per_epoch, tuple(config.milestones), "epoch")


def holds_nonfinite(tensors: dict[str, Any]) -> bool:
    """Whether any floating-point tensor among the values of ``tensors`` holds NaN or infinity."""
    return any(isinstance(t, torch.Tensor) and t.is_floating_point() and not bool(torch.isfinite(t).all())
               for t in tensors.values())


def diverged_message(epoch: int, step: int, terms: dict[str, torch.Tensor] | None, out_dir: Path) -> str:
    """The one line of a run whose loss (or the outputs it is computed from) became NaN or infinite: where,
    each loss term when there are any, and what to change.

    ``epoch`` and ``step`` count from 0 (steps done before this one); the line counts from 1, as the progress
    bar. Rerunning into an ``out_dir`` that holds a checkpoint would resume from it and replay the same steps,
    so the line points at the settings instead.
    """
    values = (", ".join(f"{k} {float(v):.4g}" for k, v in terms.items()) if terms is not None
              else "the network's outputs hold NaN or infinity")
    resume = (f" ({out_dir} would resume from its checkpoint and replay the same steps)"
              if (out_dir / "checkpoints" / "last.ckpt").is_file() else "")
    return (f"training diverged: non-finite loss at step {step + 1} (epoch {epoch + 1}; {values}); nothing "
            f"was predicted or scored; try a lower learning rate (--set train.lr=...) or gradient clipping "
            f"(--set train.grad_clip=1.0) into a new --out{resume}")


class MicroBatchNormStats:
    """BatchNorm running statistics of a step of micro-batches, independent of how ranks share the step.

    Each micro-batch's forward pass would move the running mean and variance once (momentum m), so M passes in
    one process would apply M updates in a row, while M ranks of one pass each would apply one update per rank
    and keep rank 0's (DDP's ``broadcast_buffers``). Instead every pass starts from the statistics before the
    step, and the step ends with their mean: ``r' = (1 - m) r + m * mean_k(s_k)`` over the step's M
    micro-batches of all ranks (a mean over ranks by all-reduce; every rank holds the same number of passes),
    and ``num_batches_tracked`` advances by one per step.
    """

    def __init__(self, model: nn.Module, world: int) -> None:
        self.world = world
        self.modules = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)
                        and m.track_running_stats and m.running_mean is not None]
        self._start: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self._sums: list[tuple[torch.Tensor, torch.Tensor]] = []
        self._passes = 0

    def begin_step(self) -> None:
        self._start = [(m.running_mean.clone(), m.running_var.clone(), m.num_batches_tracked.clone())
                       for m in self.modules]
        self._sums = [(torch.zeros_like(mean), torch.zeros_like(var)) for mean, var, _ in self._start]
        self._passes = 0

    def after_pass(self) -> None:
        """Add this pass's updated statistics to the step's sum and restore the step's starting point."""
        for m, (mean, var, count), (sum_mean, sum_var) in zip(self.modules, self._start, self._sums, strict=True):
            sum_mean += m.running_mean
            sum_var += m.running_var
            m.running_mean.copy_(mean)
            m.running_var.copy_(var)
            m.num_batches_tracked.copy_(count)
        self._passes += 1

    def end_step(self) -> None:
        if not self.modules:
            return
        flat = torch.cat([torch.cat([a.flatten(), b.flatten()]) for a, b in self._sums]) / self._passes
        if self.world > 1:
            import torch.distributed as dist

            dist.all_reduce(flat)
            flat /= self.world
        offset = 0
        for m, (_, _, count) in zip(self.modules, self._start, strict=True):
            for buf in (m.running_mean, m.running_var):
                buf.copy_(flat[offset:offset + buf.numel()].view_as(buf))
                offset += buf.numel()
            m.num_batches_tracked.copy_(count + 1)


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
    budget: dict[str, Any] = field(default_factory=dict)
    batch: dict[str, Any] = field(default_factory=dict)
    sync_batchnorm: bool = False


@dataclass
class TrainingSetup:
    """Everything a training step uses (:func:`setup_training`).

    ``model`` is what the forward calls (DistributedDataParallel on several ranks), ``base`` the model inside it;
    ``bn_stats`` averages the running statistics of a step of several passes (None: one pass, as released).
    """

    model: nn.Module
    base: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: Any
    plan: BatchPlan
    bn_stats: MicroBatchNormStats | None
    sync_batchnorm: bool
    device: torch.device
    dist_info: DistInfo
    config: TrainConfig


def wants_sync_batchnorm(device: torch.device, config: TrainConfig, world: int) -> bool:
    """BatchNorm over the whole batch of all ranks (the official ``sync_batchnorm``) on several CUDA ranks, unless
    the recipe asks for per-micro-batch statistics; gloo (CPU) has no SyncBatchNorm, there each rank normalises
    its own frames."""
    return device.type == "cuda" and world > 1 and config.micro_batch is None


def setup_training(model: nn.Module, config: TrainConfig, *, device: torch.device, dist_info: DistInfo,
                   milestones: Sequence[int] = (), sync_batchnorm: bool | None = None) -> TrainingSetup:
    """The trainer's setup of ``model`` on this rank (the one place that makes it; the benchmarks use it too).

    In order: ``config.matmul_precision`` on CUDA (nothing else global is set: no cudnn benchmark); the batch
    plan (:func:`train_batch_plan`); SyncBatchNorm that keeps every layer's forward when several CUDA ranks
    train without micro-batches (``sync_batchnorm`` overrides the choice; the official ``sync_batchnorm``);
    AdamW(lr, wd) over ``param_groups(lr)`` and MultiStepLR(``milestones``, gamma); DistributedDataParallel
    (``find_unused_parameters`` as the release) when ``world`` > 1.
    """
    if device.type == "cuda" and config.matmul_precision is not None:
        torch.set_float32_matmul_precision(config.matmul_precision)
    plan = train_batch_plan(config, dist_info.world)
    base = unwrap(model)
    if sync_batchnorm is None:
        sync_batchnorm = wants_sync_batchnorm(device, config, dist_info.world)
    if sync_batchnorm:
        base = convert_sync_batchnorm(base)
    optimizer = torch.optim.AdamW(base.param_groups(config.lr), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=list(milestones), gamma=config.gamma)
    wrapped = base
    if dist_info.world > 1:
        wrapped = nn.parallel.DistributedDataParallel(
            base, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True,
            # micro-batches: MicroBatchNormStats averages the buffers instead of rank 0's copy each forward
            **buffer_sync_kwargs(config.micro_batch is None))
    # the step's running statistics, the same for any split of it into ranks or passes (None: one pass per step)
    several = config.micro_batch is not None or plan.passes > 1
    bn_stats = MicroBatchNormStats(base, dist_info.world) if several else None
    return TrainingSetup(wrapped, base, optimizer, scheduler, plan, bn_stats, bool(sync_batchnorm), device,
                         dist_info, config)


def train_step(setup: TrainingSetup, passes: Sequence[dict], *, epoch: int = 0, step: int = 0,
               out_dir: Path = Path(".")) -> dict[str, float]:
    """One optimisation step over this rank's forward ``passes`` (collated batches): zero the gradients; per
    pass forward, losses and backward of ``total`` (of ``total / M`` for M passes, so the gradient is their
    mean; DDP all-reduces once, at the last pass); the running statistics of several passes averaged
    (:class:`MicroBatchNormStats`); gradient clipping when set; the optimiser step. Returns this rank's logged
    loss terms (the mean over its passes). The scheduler is stepped by the caller (per step or per epoch).

    Raises:
        RunError: a non-finite loss, or outputs / weights holding NaN or infinity (:func:`diverged_message`,
            naming ``epoch`` and ``step``, counted from 0).
    """
    model, base, config = setup.model, setup.base, setup.config
    setup.optimizer.zero_grad(set_to_none=True)
    logged: dict[str, float] = {}
    if setup.bn_stats is not None:
        setup.bn_stats.begin_step()
    n = len(passes)
    for c, batch in enumerate(passes):
        batch = to_device(batch, setup.device)
        # DDP all-reduces the gradients once per step, at the last pass's backward
        defer_sync = c + 1 < n and isinstance(model, nn.parallel.DistributedDataParallel)
        with model.no_sync() if defer_sync else contextlib.nullcontext():
            outputs: dict[str, torch.Tensor] = {}
            try:
                outputs = model(batch)
                terms = base.losses(outputs, batch, training=True)
            except RuntimeError as exc:  # e.g. binary_cross_entropy refuses NaN probabilities
                if holds_nonfinite(outputs) or holds_nonfinite(dict(base.named_parameters())):
                    raise RunError(diverged_message(epoch, step, None, out_dir)) from exc
                raise
            loss = terms["total"]
            if not torch.isfinite(loss):
                raise RunError(diverged_message(epoch, step, terms, out_dir))
            # one pass: the loss as it is (bit-exact with the official step); M passes: their mean
            (loss if n == 1 else loss / n).backward()
        if setup.bn_stats is not None:
            setup.bn_stats.after_pass()
        for k, v in terms.items():
            logged[k] = logged.get(k, 0.0) + float(v.detach()) / n
    if setup.bn_stats is not None:
        setup.bn_stats.end_step()
    if config.grad_clip:
        torch.nn.utils.clip_grad_norm_(base.parameters(), config.grad_clip)
    setup.optimizer.step()
    return logged


def train(model: nn.Module, dataset: SSCDataset, config: TrainConfig, out_dir: Path, *, device: torch.device,
          seed: int, dist_info: DistInfo, meta: dict[str, Any], show_progress: bool = True,
          validator: Callable[[nn.Module], float] | None = None, on_step: Callable[[], None] | None = None,
          loader: LoaderSettings | None = None) -> TrainReport:
    """Train ``model`` on ``dataset`` (see the module docstring); resumes from ``out_dir/checkpoints/last.ckpt``.

    ``meta`` (the run settings) is stored in every checkpoint; a checkpoint whose ``meta["config_hash"]``
    differs from this run's, or whose ``meta["data_digest"]`` (the training ground truth, where both record
    one) does, is refused rather than silently resumed. ``validator(model) -> mIoU`` (same value
    on every rank) runs every ``validate_every`` epochs. ``on_step()`` is called after every optimisation
    step (the runner's thread governor re-evaluates the thread count there). ``loader``: the DataLoader's
    workers and pinning (None: in this process). The length of the run is :func:`plan_budget`; a run whose
    checkpoint already holds the whole budget trains no further.
    """
    ckpt_path = out_dir / "checkpoints" / "last.ckpt"
    budget = plan_budget(config, len(dataset), dist_info.world)
    per_step = budget.milestone_unit == "step"
    setup = setup_training(model, config, device=device, dist_info=dist_info, milestones=budget.lr_milestones)
    base, optimizer, scheduler = setup.base, setup.optimizer, setup.scheduler
    model = setup.model
    position = {"epoch": 0, "batch": 0, "step": 0}
    resumed_from = 0
    if ckpt_path.is_file():
        blob = load_checkpoint(ckpt_path)
        if blob.get("meta", {}).get("config_hash") != meta.get("config_hash"):
            raise UsageError(f"{ckpt_path}: a checkpoint of different settings is in the way; "
                             f"use another --out or delete it")
        trained_on, data_now = blob.get("meta", {}).get("data_digest"), meta.get("data_digest")
        if trained_on is not None and data_now is not None and trained_on != data_now:
            raise UsageError(f"{ckpt_path}: a checkpoint trained on other data (the ground truth of its training "
                             f"frames differs) is in the way; use another --out or delete it")
        base.load_state_dict(blob["state_dict"], strict=True)
        if "optimizer" in blob:
            optimizer.load_state_dict(blob["optimizer"])
        if "scheduler" in blob:
            scheduler.load_state_dict(blob["scheduler"])
        position = {k: int(v) for k, v in blob["position"].items()}
        resumed_from = position["step"]
        # the validations before the interruption: best.ckpt stays the best of the whole run, not of its rest
        recorded = blob.get("meta", {}).get("validation", [])
        history_before = [{"epoch": int(v["epoch"]), "miou": float(v["miou"])} for v in recorded]
    else:
        history_before = []
    last_losses: dict[str, float] = {}
    history: list[dict[str, float]] = history_before
    best = max((v["miou"] for v in history), default=-1.0)
    step = position["step"]
    done = step >= budget.steps
    sampler = StepSampler(len(dataset), setup.plan, seed, dist_info)
    frames = make_loader(dataset, sampler, loader or LoaderSettings(0, False, "default"), seed)
    # one bar over the whole budget (one line, also when a small fraction of the data makes many short epochs)
    bar = progress(None, budget.steps, f"epoch {position['epoch'] + 1}/{budget.epochs}",
                   show_progress and dist_info.is_main and not done)
    bar.update(min(step, budget.steps))
    try:  # the bar is cleared also when training stops on an error, so its message starts a line
        for epoch in range(position["epoch"], budget.epochs):
            if done:
                break
            set_epoch = getattr(dataset, "set_epoch", None)
            if callable(set_epoch):  # a dataset without ``item(index, epoch)`` reads its epoch from here
                set_epoch(epoch)
            start = position["batch"] if epoch == position["epoch"] else 0
            sampler.set_epoch(epoch, start)
            steps_of_epoch = sampler.epoch_batches(epoch)
            model.train()
            bar.set_description(f"epoch {epoch + 1}/{budget.epochs}", refresh=False)
            mid_epoch = False
            batches = checked(frames)
            for b in range(start, len(steps_of_epoch)):
                passes = [next(batches) for _ in steps_of_epoch[b]]
                logged = train_step(setup, passes, epoch=epoch, step=step, out_dir=out_dir)
                step += 1
                if per_step:
                    scheduler.step()
                last_losses = mean_over_ranks(logged, device, dist_info)
                bar.set_postfix(loss=f"{last_losses['total']:.3f}", refresh=False)
                bar.update(1)
                if on_step is not None:
                    on_step()
                done = step >= budget.steps
                mid_epoch = done and b + 1 < len(steps_of_epoch)
                if dist_info.is_main and ((config.checkpoint_every and step % config.checkpoint_every == 0)
                                          or (mid_epoch and per_step)):
                    # a fixed-step budget can end mid-epoch: keep that end too, so a rerun does not train again
                    save_checkpoint(ckpt_path, base, optimizer, scheduler,
                                    {"epoch": epoch, "batch": b + 1, "step": step}, {**meta, "validation": history})
                if mid_epoch:
                    break
            batches.close()
            if mid_epoch:
                break
            if not per_step:
                scheduler.step()
            # validate before the epoch's checkpoint, which records the validations so far: a run resumed from it
            # knows the best mIoU before the interruption (a kill during validation replays the epoch)
            if validator is not None and config.validate_every and (epoch + 1) % config.validate_every == 0:
                miou = validator(model)
                history.append({"epoch": epoch + 1, "miou": miou})
                if dist_info.is_main and miou > best:
                    best = miou
                    save_checkpoint(ckpt_path.with_name("best.ckpt"), base, None, None,
                                    {"epoch": epoch + 1, "batch": 0, "step": step}, {**meta, "val_miou": miou})
            if dist_info.is_main:
                save_checkpoint(ckpt_path, base, optimizer, scheduler, {"epoch": epoch + 1, "batch": 0, "step": step},
                                {**meta, "validation": history})
    finally:
        bar.close()
        close_loader(frames)
    if dist_info.world > 1:
        import torch.distributed as dist

        dist.barrier()
    return TrainReport(epochs=budget.epochs, steps=step, resumed_from_step=resumed_from,
                       final_losses=last_losses, n_train_frames=len(dataset), validation=history,
                       budget=budget.as_dict(), batch=setup.plan.as_dict(), sync_batchnorm=setup.sync_batchnorm)


def config_hash(settings: dict[str, Any]) -> str:
    """A short hash of the run settings that determine the training trajectory."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:16]


__all__ = [
    "Budget", "SSCModel", "TrainConfig", "TrainReport", "TrainingSetup", "config_hash", "convert_sync_batchnorm",
    "epoch_order", "plan_budget", "setup_training", "train", "train_batch_plan", "train_step",
    "wants_sync_batchnorm",
]
