"""``run-baseline`` machinery shared by the torch baselines: data, presets, overrides, train, predict, score.

A torch baseline is a :class:`TorchBaseline` (it fulfils :class:`occbench.runs.api.BaselineSpec`):
a name, a dict of :class:`Preset` factories, and ``build_model(preset, grid_shape, extra) -> nn.Module``
(the model follows :class:`occbench_baselines.common.trainer.SSCModel`). Everything else is here:

1. data: ``--data-root`` / the dataset's environment variable, or for a synthetic dataset
   ``occbench.synth.default_root`` (generated on first use); the protocol is ``--protocol`` (any protocol of the
   dataset: its splits are trained on and scored, e.g. ``occscannet-mini``) or the dataset's default one;
2. frames: the protocol's ``train`` split minus empty frames (reported), then a seeded subset of
   ``--train-fraction`` of its scenes (``--fraction-unit frame``: of its frames, scene-stratified;
   :func:`select_fraction`); the eval split is the protocol's ``val`` (NYUv2: ``test``);
3. train (resuming from ``<out>/checkpoints/last.ckpt``) or load ``--weights`` strictly;
4. predict the eval split into ``<out>/predictions`` (``occbench.submissions.writer.SubmissionWriter``);
5. score it with ``occbench.evaluation.score`` and write ``<out>/results.json`` (the result schema), with the run
   settings under ``extra``.

Generic overrides: ``--set model.FIELD=V``, ``--set data.FIELD=V``, ``--set train.FIELD=V`` change a field
of the preset's model / data / train config (parsed after the field's current type: ``160x120`` or
``1,2,3`` for tuples, ``none`` for None); keys without a dot are the baseline's own ``options``.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from occbench import Protocol, data_identity, load_result
from occbench.errors import DataError, OccbenchError, UsageError
from occbench.runs import (
    PARTIAL_PREDICTIONS,
    CpuSampler,
    ExtraOption,
    RankStopped,
    RunOptions,
    SubmissionWriter,
    ThreadGovernor,
    check_overrides,
    find_empty_frames,
    load_baseline,
    open_data,
    run_folder_lock,
    score_run,
    select_fraction,
    training_data_digest,
)
from occbench.runs.cache import (
    DEFAULT_MAX_BYTES,
    CachePlan,
    derived_cache_dir,
    frame_key,
    frame_key_of,
    prune,
)
from occbench.runs.cache import entries as cache_entries
from occbench_baselines.common.pipeline import FrameCache
from occbench_baselines.common.presets import GENERIC_PREFIXES, Preset, apply_overrides, settings_dict
from occbench_baselines.common.ranks import default_ranks, rank_thread_sampler, spawn_ranks, under_launcher


class TorchBaseline:
    """A torch baseline for ``occbench run-baseline`` (fulfils :class:`occbench.runs.api.BaselineSpec`).

    Args:
        name, description: as shown by the CLI.
        presets: preset name -> ``factory(dataset_name) -> Preset`` (the first is the default).
        build_model: ``(preset, grid_shape, extra_options) -> nn.Module`` following ``SSCModel``.
        extra_options: the baseline's own ``--set`` keys (no dot).
        weights_key_map: maps checkpoint keys to model keys when loading ``--weights`` (None = identity).
    """

    requires_torch = True

    def __init__(self, name: str, description: str, presets: Mapping[str, Callable[[str], Preset]],
                 build_model: Callable[[Preset, tuple[int, int, int], dict[str, str]], Any],
                 extra_options: Mapping[str, ExtraOption] | None = None,
                 weights_key_map: Callable[[str], str] | None = None) -> None:
        self.name = name
        self.description = description
        self._presets = dict(presets)
        self.presets = tuple(self._presets)
        self.build_model = build_model
        self.extra_options = dict(extra_options or {})
        self.weights_key_map = weights_key_map

    @property
    def options(self) -> dict[str, ExtraOption]:
        """The baseline's own keys plus every generic ``model.* / data.* / train.*`` field of the default preset."""
        out = dict(self.extra_options)
        preset = self.preset(self.presets[0], "synth-occscannet")
        for prefix in GENERIC_PREFIXES:
            for f in fields(getattr(preset, prefix)):
                out[f"{prefix}.{f.name}"] = ExtraOption(f"{prefix} setting {f.name}",
                                                        str(getattr(getattr(preset, prefix), f.name)))
        out["preset.eval_batch_size"] = ExtraOption("inference batch size", str(preset.eval_batch_size))
        return out

    def preset(self, name: str, dataset: str) -> Preset:
        """The preset ``name`` for ``dataset``."""
        if name not in self._presets:
            raise UsageError(f"unknown preset {name!r} for {self.name}; known: {', '.join(self.presets)}")
        return self._presets[name](dataset)

    def run(self, options: RunOptions) -> dict[str, Any]:
        """See :func:`run_torch_baseline`."""
        return run_torch_baseline(self, options)

    def cache_plan(self, options: RunOptions) -> CachePlan | None:
        """What the run of ``options`` will add to the derived-tensor cache (None with ``--no-cache``), for the
        CLI to announce before it starts (:meth:`occbench.runs.cache.CachePlan.notice`). Opens the data (the
        synthetic default is generated here on first use) and encodes one frame's entry at the run's settings."""
        if options.no_cache:
            return None
        preset = resolved_preset(self, options)
        reader, _, protocol = open_data(options.dataset, options.data_root, options.protocol)
        return cache_plan(preset, options, reader, protocol)


def run_torch_baseline(spec: TorchBaseline, options: RunOptions, *, show_progress: bool = True) -> dict[str, Any]:
    """Run a torch baseline end to end (module docstring) and return its result dict.

    The run folder is locked for the run (:func:`run_folder_lock`; inside ranks the process that started
    them holds it; ``torchrun`` ranks take no lock).
    """
    if under_launcher():
        return _run_torch_baseline(spec, options, show_progress=show_progress)
    with run_folder_lock(options.output_dir(spec.name)):
        return _run_torch_baseline(spec, options, show_progress=show_progress)


def _run_torch_baseline(spec: TorchBaseline, options: RunOptions, *, show_progress: bool) -> dict[str, Any]:
    from occbench_baselines.common.distributed import init_distributed
    from occbench_baselines.common.failures import FailureWatch

    t_start = time.perf_counter()
    sampler = CpuSampler()  # the load of the other processes is measured over the setup below
    preset = resolved_preset(spec, options)
    extra = {k: v for k, v in options.overrides.items() if "." not in k}
    _checks_before_process_group(options, preset)
    if not under_launcher():
        if options.device != "cpu":
            if options.ranks not in (None, 1):
                raise UsageError(f"--ranks {options.ranks}: for CPU runs; on GPUs start the ranks with torchrun")
        else:
            world = default_ranks(preset.train.batch_size, preset.train.micro_batch, options.ranks)
            if world > 1:
                # the synthetic default is generated here, once, before the ranks start
                reader, _, protocol = open_data(options.dataset, options.data_root, options.protocol)
                if options.ranks is None:
                    world = _ranks_for_frames(world, preset, options, reader, protocol)
            if world > 1:
                return _run_in_ranks(spec, options, world, show_progress)
    dist_info = init_distributed(options.device)
    # one rank's failure ends the run on every rank, printed once (occbench_baselines.common.failures)
    with FailureWatch(dist_info):
        return _run_process(spec, options, preset, extra, dist_info, sampler, t_start, show_progress)


def _run_process(spec: TorchBaseline, options: RunOptions, preset: Preset, extra: dict[str, str], dist_info: Any,
                 sampler: CpuSampler, t_start: float, show_progress: bool) -> dict[str, Any]:
    """What one process of the run does once it has joined the run's process group (if any): data, model,
    train or load weights, predict its shard, and on rank 0 score (the module docstring's steps 1-5)."""
    import torch

    from occbench_baselines.common import trainer as T
    from occbench_baselines.common.checkpoint_io import load_checkpoint, load_weights
    from occbench_baselines.common.data import SSCDataset, hash_seed
    from occbench_baselines.common.distributed import resolve_device
    from occbench_baselines.common.inference import eval_loader, predict, validation_miou
    from occbench_baselines.common.loader import close_loader, loader_settings

    out_dir = options.output_dir(spec.name)
    device = resolve_device(options.device, dist_info)
    share = 1
    if dist_info.world > 1 and device.type == "cpu":
        # the sibling ranks on this machine are the run's own load, and they split the free cores
        sampler, share = rank_thread_sampler()
    torch.manual_seed(hash_seed(options.seed, 1))

    reader, root, protocol = open_data(options.dataset, options.data_root, options.protocol)
    # derived tensors in <cache>/derived under a size bound (never the data root); the packed ground truth in
    # <cache>/gt, shared with occbench eval (<cache> = --cache-dir or occbench's cache root)
    gt_cache = options.cache_dir
    frames_cache = None if options.no_cache else FrameCache(derived_cache_dir(options.cache_dir),
                                                            options.cache_max or DEFAULT_MAX_BYTES)
    if frames_cache is not None and dist_info.is_main:
        # room for what this run will write: the least recently used entries of other frames go first
        plan = cache_plan(preset, options, reader, protocol)
        prune(frames_cache.root, max(0, frames_cache.max_bytes - plan.new_bytes), keep=plan.frame_keys)
    train_split = protocol.resolve_split("train")
    eval_split_name = protocol.evaluation_split
    eval_split = protocol.resolve_split(eval_split_name)
    data_cfg = preset.data
    if protocol.unknown_policy == "as_empty" and not data_cfg.unknown_as_empty and "data.unknown_as_empty" \
            not in options.overrides:
        data_cfg = replace(data_cfg, unknown_as_empty=True)  # ISO trains Occ-ScanNet with 255 -> 0
    preset = replace(preset, data=data_cfg)
    grid = tuple(reader.stored_grid)
    build = preset
    if options.weights is not None and getattr(preset.model, "encoder_weights", None) not in (None, "none"):
        # --weights replaces every weight: the encoder's pretrained ones would be fetched or read for nothing
        build = replace(preset, model=replace(preset.model, encoder_weights="none"))
    model = spec.build_model(build, grid, extra).to(device)  # type: ignore[arg-type]

    def to_eval_grid(pred: np.ndarray) -> np.ndarray:
        """A stored-grid prediction in the protocol's evaluation grid (its ``gt_axes_transform``)."""
        if protocol.gt_axes_transform is not None:
            pred = np.transpose(pred, protocol.gt_axes_transform)
        return np.ascontiguousarray(pred)

    settings = {"baseline": spec.name, "preset": settings_dict(preset), "dataset": options.dataset,
                "protocol": protocol.name,
                "train_fraction": options.train_fraction, "fraction_unit": options.fraction_unit,
                "seed": options.seed, "extra": extra,
                "weights": str(options.weights) if options.weights else None}
    report: dict[str, Any] = {}
    # intra-op threads from the cores actually free, re-evaluated during the run (occbench.runs.threads)
    governor = ThreadGovernor(apply=torch.set_num_threads, requested=options.threads, env=os.environ,
                              sampler=sampler, wait_policy=os.environ.get("OMP_WAIT_POLICY"), share=share)
    governor.start()
    # DataLoader workers: the official 3 per GPU, on CPU the cores the compute threads leave free
    loader = loader_settings(preset.train.num_workers, device, cores=governor.cores,
                             others_busy=governor.initial.others_busy if governor.initial else None,
                             threads=governor.threads, share=share)
    t_train = time.perf_counter()
    if options.weights is not None:
        info = load_weights(model, Path(options.weights), spec.weights_key_map)
        report["weights"] = str(options.weights)
        report["checkpoint"] = {"layout": info.layout, **info.metadata}  # e.g. Lightning's epoch, global_step
    elif preset.train.steps is not None or preset.train.epochs > 0:
        # a part that must start from pretrained weights (ISO's official prior) refuses to train without them
        untrained = getattr(model, "untrained_parts", None)
        problems = untrained() if callable(untrained) else []
        if problems:
            raise UsageError(problems)
        all_train = reader.frame_ids(train_split)
        empty = find_empty_frames(reader, all_train, gt_cache)
        empty_set = set(empty)
        usable = [f for f in all_train if f not in empty_set]
        chosen = select_fraction(usable, options.train_fraction, options.seed, reader.scene_of,
                                 options.fraction_unit)
        if not chosen:
            raise DataError(f"{root}: no non-empty training frame in split {train_split.name!r}")
        train_ds = SSCDataset(reader, chosen, preset.data, train=True, cache_dir=frames_cache, seed=options.seed)
        meta = {"config_hash": T.config_hash({**settings, "frames": chosen}), "settings": _jsonable(settings),
                "data_digest": training_data_digest(reader, all_train, chosen, gt_cache)}
        validator = None
        val_frames = None
        if preset.train.validate_every:
            val_ds = SSCDataset(reader, reader.frame_ids(eval_split), replace(preset.data, with_cp=False),
                                train=False, cache_dir=frames_cache, seed=options.seed, with_stored_target=True)
            # one loader for every epoch's validation: its workers start once
            val_frames = eval_loader(val_ds, batch_size=preset.eval_batch_size, dist_info=dist_info, loader=loader,
                                     seed=options.seed)

            def validator(m: Any) -> float:
                return validation_miou(m, val_ds, protocol, device=device, batch_size=preset.eval_batch_size,
                                       dist_info=dist_info, frames=val_frames)
        try:
            rep = T.train(model, train_ds, preset.train, out_dir, device=device, seed=options.seed,
                          dist_info=dist_info, meta=meta, show_progress=show_progress, validator=validator,
                          on_step=governor.tick, loader=loader)
        finally:
            close_loader(val_frames)
        best = out_dir / "checkpoints" / "best.ckpt"
        if rep.validation and best.is_file():
            # as the official ModelCheckpoint(monitor="val/mIoU"): predict with the best validated epoch
            load_weights(model, best)
            report["predicted_with"] = {"checkpoint": "best.ckpt", **load_checkpoint(best)["position"]}
        report.update({"epochs": rep.epochs, "steps": rep.steps, "resumed_from_step": rep.resumed_from_step,
                       "final_losses": rep.final_losses, "n_train_frames": rep.n_train_frames,
                       "n_train_frames_available": len(all_train),
                       "n_train_frames_expected": train_split.expected_frames, "empty_frames_skipped": len(empty),
                       "empty_frame_ids": empty[:20], "validation": rep.validation, "budget": rep.budget,
                       "batch": rep.batch, "sync_batchnorm": rep.sync_batchnorm})
        encoder_init = getattr(model, "encoder_init", None)
        if callable(encoder_init):  # random / timm (with its tag) / a file (with its digest)
            report["encoder_init"] = encoder_init()
    else:
        report["note"] = "epochs = 0 and no --weights: an untrained model was evaluated"
    train_s = time.perf_counter() - t_train

    eval_ids = reader.frame_ids(eval_split)
    eval_data = replace(preset.data, with_cp=False)  # the relation matrix is only used by the loss
    eval_ds = SSCDataset(reader, eval_ids, eval_data, train=False, cache_dir=frames_cache, seed=options.seed)
    # predictions go to a fresh folder that replaces predictions/ only once complete: an interrupted rerun
    # never leaves the old manifest over a mix of old and new frames, nor old frames the new run lacks
    partial_dir = out_dir / PARTIAL_PREDICTIONS
    if dist_info.is_main and partial_dir.exists():
        shutil.rmtree(partial_dir)
    if dist_info.world > 1:
        import torch.distributed as dist

        dist.barrier()
    t_pred = time.perf_counter()
    manifest = {"dataset": options.dataset, "split": eval_split.name, "method": spec.name,
                "protocol": protocol.name}
    writer = SubmissionWriter(partial_dir, manifest if dist_info.is_main else None,
                              grid_shape=tuple(protocol.grid_shape))  # type: ignore[arg-type]

    def sink(frame_id: str, pred: np.ndarray) -> None:
        writer.add(frame_id, to_eval_grid(pred))

    predict(model, eval_ds, device=device, batch_size=preset.eval_batch_size, dist_info=dist_info,
            show_progress=show_progress, sink=sink, on_batch=governor.tick, loader=loader, seed=options.seed)
    if dist_info.world > 1:
        import torch.distributed as dist

        dist.barrier()
    writer.close()
    pred_s = time.perf_counter() - t_pred
    if not dist_info.is_main:
        return {}

    def extra() -> dict[str, Any]:
        return _jsonable({"run": settings, "training": report, "data": data_identity(root),
                          "device": str(device), "world_size": dist_info.world,
                          "ranks_started_by": ("run-baseline" if os.environ.get("OCCBENCH_RANKS_SPAWNED")
                                               else "torchrun" if dist_info.world > 1 else None),
                          "threads": governor.summary(), "loader": loader.as_dict(),
                          "timings_s": {"train": round(train_s, 1), "predict": round(pred_s, 1),
                                        "total": round(time.perf_counter() - t_start, 1)}})

    return score_run(out_dir, dataset=options.dataset, split=eval_split.name, data_root=root, protocol=protocol,
                     extra=extra)


def resolved_preset(spec: TorchBaseline, options: RunOptions) -> Preset:
    """The preset a run of ``options`` uses: options checked (every problem at once), the baseline's own keys
    checked, the ``--set`` overrides applied, and ``--epochs`` (an epoch budget, replacing a preset's fixed
    steps)."""
    options.validate()
    check_overrides(spec, options.overrides)
    preset = apply_overrides(spec.preset(options.preset, options.dataset), options.overrides)
    if options.epochs is not None:
        preset = replace(preset, train=replace(preset.train, epochs=options.epochs, steps=None))
    return preset


def _run_frames(options: RunOptions, preset: Preset, reader: Any, protocol: Protocol) -> tuple[list[str], list[str]]:
    """(training frames, evaluation frames) the run will read, as far as is known before it starts (the
    training frames before empty ones are skipped: an estimate)."""
    train: list[str] = []
    if _trains(options, preset):
        train = select_fraction(reader.frame_ids(protocol.resolve_split("train")), options.train_fraction,
                                options.seed, reader.scene_of, options.fraction_unit)
    return train, reader.frame_ids(protocol.resolve_split(protocol.evaluation_split))


def cache_plan(preset: Preset, options: RunOptions, reader: Any, protocol: Protocol) -> CachePlan:
    """The :class:`occbench.runs.cache.CachePlan` of a run: its frames without an entry yet, times the size of
    one entry at its settings (the training entry, with the CRP relation matrix when the preset computes it,
    for training frames; the evaluation entry, without it, for the others), measured on its first frame."""
    from occbench_baselines.common.pipeline import compute_frame_tensors

    root = derived_cache_dir(options.cache_dir)
    max_bytes = options.cache_max or DEFAULT_MAX_BYTES
    train, evaluation = _run_frames(options, preset, reader, protocol)
    keys = frozenset(frame_key_of(f) for f in (*train, *evaluation))
    found = cache_entries(root)
    present = {frame_key(e.path.name) for e in found}
    new_train = [f for f in train if frame_key_of(f) not in present]
    new_eval = [f for f in evaluation if frame_key_of(f) not in present]
    current = sum(e.size for e in found)
    if not new_train and not new_eval:
        return CachePlan(root, 0, 0, current, max_bytes, keys)
    frame = reader.load_frame((new_train or new_eval)[0], with_image=False)
    cfg = preset.data

    def entry_bytes(with_cp: bool) -> int:
        tensors = compute_frame_tensors(frame.cam_pose, frame.cam_k, frame.voxel_origin, np.asarray(frame.target),
                                        frame.target_1_16 if with_cp else None, reader.stored_axis_order,
                                        cfg.image_size, frustum_size=cfg.frustum_size, with_cp=with_cp)
        return len(FrameCache.encode(tensors))

    sizes = {False: entry_bytes(False)}
    if new_train and cfg.with_cp and frame.target_1_16 is not None:
        sizes[True] = entry_bytes(True)
    total = len(new_train) * sizes.get(True, sizes[False]) + len(new_eval) * sizes[False]
    n_new = len(new_train) + len(new_eval)
    return CachePlan(root, n_new, round(total / n_new), current, max_bytes, keys)


def _trains(options: RunOptions, preset: Preset) -> bool:
    """Whether the run trains (no ``--weights``, a budget of steps or epochs)."""
    return options.weights is None and (preset.train.steps is not None or preset.train.epochs > 0)


def _checks_before_process_group(options: RunOptions, preset: Preset) -> None:
    """What fails alike on every rank, checked before any process group is set up (an NCCL group on a machine
    without CUDA, or a batch the ranks cannot share, would otherwise fail late or hang): the device
    (:func:`~occbench_baselines.common.distributed.check_device`), the split of the total batch over the
    launcher's ``WORLD_SIZE`` (:func:`~occbench_baselines.common.trainer.train_batch_plan`) and, for a run that
    trains, the encoder's weights (:func:`~occbench_baselines.common.unet2d.encoder_weights_problem`: a preset
    that leaves them open, the paper presets, trains only once ``timm``, a file or ``none`` is chosen). Under a
    launcher only rank 0 reports the problem; the other ranks stop without a word
    (:class:`occbench.runs.RankStopped`).
    """
    from occbench_baselines.common import trainer as T
    from occbench_baselines.common.distributed import check_device, launcher_world
    from occbench_baselines.common.unet2d import encoder_weights_problem

    world, local_rank = launcher_world()
    try:
        check_device(options.device, world, local_rank)
        if _trains(options, preset):
            T.train_batch_plan(preset.train, world)
            if hasattr(preset.model, "encoder_weights"):
                problem = encoder_weights_problem(preset.model.encoder_weights, f"--preset {options.preset}")
                if problem:
                    raise UsageError(problem)
    except OccbenchError as exc:
        if world > 1 and int(os.environ.get("RANK", "0")) != 0:
            raise RankStopped(exc.exit_status, rank=0) from None
        raise


def _ranks_for_frames(world: int, preset: Preset, options: RunOptions, reader: Any, protocol: Protocol) -> int:
    """The default rank count, lowered for a training set smaller than one step: the largest count that still
    divides the batch and leaves every rank a frame (a tiny data set trains in fewer ranks instead of failing)."""
    if options.weights is not None or (preset.train.steps is None and preset.train.epochs <= 0):
        return world
    frames = select_fraction(reader.frame_ids(protocol.resolve_split("train")), options.train_fraction,
                             options.seed, reader.scene_of, options.fraction_unit)
    if len(frames) >= world:
        return world
    fits = [n for n in range(1, world + 1) if world % n == 0 and n <= max(1, len(frames))]
    return max(fits)


def _run_in_ranks(spec: TorchBaseline, options: RunOptions, world: int, show_progress: bool) -> dict[str, Any]:
    """The run in ``world`` CPU ranks (:mod:`occbench_baselines.common.ranks`); rank 0 writes ``results.json``,
    which is returned as the run's result."""
    spawn_ranks(_run_rank, world, (spec.name, options, show_progress))
    return load_result(options.output_dir(spec.name) / "results.json")


def _run_rank(name: str, options: RunOptions, show_progress: bool) -> None:
    """One rank of :func:`_run_in_ranks` (a spawned process): the baseline by its registered name, the run."""
    spec = load_baseline(name)
    if not isinstance(spec, TorchBaseline):
        raise UsageError(f"baseline {name!r} does not run in ranks")
    run_torch_baseline(spec, options, show_progress=show_progress and os.environ.get("RANK") == "0")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, (np.integer, np.floating)):
        return obj.item()
    return obj
