"""``run-baseline`` machinery shared by the torch baselines: data, presets, overrides, train, predict, score.

A torch baseline is a :class:`TorchBaseline` (it fulfils :class:`occbench.runs.api.BaselineSpec`):
a name, a dict of :class:`Preset` factories, and ``build_model(preset, grid_shape, extra) -> nn.Module``
(the model follows :class:`occbench_baselines.common.trainer.SSCModel`). Everything else is here:

1. data: ``--data-root`` / the dataset's environment variable, or for a synthetic dataset
   ``occbench.synth.default_root`` (generated on first use); the protocol is the dataset's default one;
2. frames: the protocol's ``train`` split minus empty frames (reported), then a seeded subset of
   ``--train-fraction`` of its scenes (``--fraction-unit frame``: of its frames, scene-stratified;
   :func:`select_fraction`); the eval split is ``val`` (NYUv2: ``test``);
3. train (resuming from ``<out>/checkpoints/last.ckpt``) or load ``--weights`` strictly;
4. predict the eval split into ``<out>/predictions`` (``occbench.submissions.writer.SubmissionWriter``);
5. score it with ``occbench.evaluation.score`` and write ``<out>/results.json`` (the result schema), with the run
   settings under ``extra``.

Generic overrides: ``--set model.FIELD=V``, ``--set data.FIELD=V``, ``--set train.FIELD=V`` change a field
of the preset's model / data / train config (parsed after the field's current type: ``160x120`` or
``1,2,3`` for tuples, ``none`` for None); keys without a dot are the baseline's own ``options``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from occbench.runs.api import ExtraOption, RunOptions, check_overrides
from occbench.datasets import dataset_info, open_dataset, resolve_root
from occbench.errors import DataError, UsageError
from occbench.io.outputs import replace_dir
from occbench.protocols import Protocol
from occbench.protocols import load_protocol
from occbench.runs.threads import CpuSampler, ThreadGovernor
from occbench_baselines.common.ranks import default_ranks, rank_thread_sampler, under_launcher

GENERIC_PREFIXES = ("model", "data", "train")


@dataclass(frozen=True)
class Preset:
    """One named configuration: model, data and training settings.

    ``eval_batch_size`` is the inference batch.
    """

    name: str
    model: Any
    data: Any
    train: Any
    eval_batch_size: int = 1


def parse_value(text: str, current: Any, where: str) -> Any:
    """Parse ``text`` to the type of ``current`` (bool, int, float, str, Path, tuple, None)."""
    low = text.strip().lower()
    try:
        if low in ("none", "null"):
            return None
        if isinstance(current, bool):
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
        if isinstance(current, tuple):
            parts = [p for p in text.replace("x", ",").split(",") if p.strip()]
            if not current:  # an empty default says nothing about the element type: numbers if they parse
                return tuple(_guess(p.strip()) for p in parts)
            elem = current[0]
            return tuple(type(elem)(p) for p in parts) if isinstance(elem, (int, float)) else tuple(parts)
        if current is None:
            return _guess(text)
        if isinstance(current, Path):
            return Path(text)
        return text
    except ValueError:
        raise UsageError(f"--set {where}={text}: cannot parse as {type(current).__name__}") from None


def _guess(text: str) -> Any:
    """A value for a field whose default is None: int, float, a path (has ``/`` or a suffix), else text."""
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return Path(text) if "/" in text or Path(text).suffix else text


def apply_overrides(preset: Preset, overrides: Mapping[str, str]) -> Preset:
    """The preset with every dotted ``--set`` override applied (unknown fields refused, all listed)."""
    parts = {"model": preset.model, "data": preset.data, "train": preset.train}
    problems = []
    top: dict[str, Any] = {}
    for key, text in overrides.items():
        prefix, _, name = key.partition(".")
        if not name:
            continue
        if prefix == "preset" and name == "eval_batch_size":
            top[name] = parse_value(text, preset.eval_batch_size, key)
            continue
        obj = parts.get(prefix)
        if obj is None or name not in {f.name for f in fields(obj)}:
            known = ", ".join(f"{prefix}.{f.name}" for f in fields(obj)) if obj is not None else "model., data., train."
            problems.append(f"--set {key}: unknown setting (known: {known})")
            continue
        parts[prefix] = replace(obj, **{name: parse_value(text, getattr(obj, name), key)})
    if problems:
        raise UsageError(problems)
    return replace(preset, model=parts["model"], data=parts["data"], train=parts["train"], **top)


def settings_dict(preset: Preset) -> dict[str, Any]:
    """Plain-JSON view of a preset (paths as strings)."""
    def plain(obj: Any) -> Any:
        d = dataclasses.asdict(obj)
        return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    return {"name": preset.name, "model": plain(preset.model), "data": plain(preset.data),
            "train": plain(preset.train), "eval_batch_size": preset.eval_batch_size}


def open_data(dataset: str, data_root: Path | None) -> tuple[Any, Path, Protocol]:
    """The reader, root and default protocol of ``dataset`` (synthetic data generated on first use)."""
    info = dataset_info(dataset)
    root = resolve_root(dataset, data_root)  # a synthetic dataset's default data, generated on first use
    if root is None:
        raise UsageError(f"dataset {dataset!r}: give --data-root or set {info.root_env}")
    if not Path(root).exists():
        raise DataError(f"{root}: data root of {dataset!r} does not exist")
    return open_dataset(dataset, root), Path(root), load_protocol(info.default_protocol)


def find_empty_frames(reader: Any, frame_ids: list[str], cache_dir: Path | None) -> list[str]:
    """Frames with no occupied voxel: the reader's ``empty_frames`` when it has one, else read the targets."""
    method = getattr(reader, "empty_frames", None)
    if callable(method):
        return list(method(frame_ids, cache_dir=cache_dir))
    if isinstance(method, (set, frozenset, list, tuple)):
        return [f for f in frame_ids if f in method]
    from occbench_baselines.common.pipeline import frame_is_empty

    return [f for f in frame_ids if frame_is_empty(np.asarray(reader.load_target(f)))]


def training_data_digest(reader: Any, all_train: list[str], chosen: list[str], cache_dir: Path | None) -> str:
    """``sha256:<hex>`` over the stored targets of the ``chosen`` training frames, in order: the identity of the
    data a checkpoint was trained on (same frame ids at another root, or regenerated in place, differ here).

    The per-frame digests come from the ground-truth cache entry of ``all_train`` (built by
    :func:`find_empty_frames` just before), so this reads no target again.
    """
    from occbench.datasets.cache import target_digests
    from occbench.digests import gt_digest

    by_frame = dict(zip(all_train, target_digests(reader, all_train, cache_dir=cache_dir), strict=True))
    return gt_digest([by_frame[f] for f in chosen])


#: how ``--train-fraction`` draws its subset (``RunOptions.fraction_unit``; :func:`select_fraction`)
FRACTION_UNITS: tuple[str, ...] = ("scene", "frame")


def select_fraction(frame_ids: list[str], fraction: float, seed: int, scene_of: Callable[[str], str],
                    unit: str = "scene") -> list[str]:
    """A deterministic ``fraction`` of the training frames, in the original order.

    ``unit="scene"`` (what ``--train-fraction`` uses by default): the scenes (rooms) are shuffled with
    ``seed`` and the first ``max(1, round(fraction * S))`` of the S scenes are kept with all their frames.
    A fraction of the data is then a fraction of the rooms, as a data set grows by scanning more rooms;
    frames of one room are strongly correlated (the reason :mod:`occbench.stats` resamples scenes), so a
    subset with one frame from every room is almost as informative as all of them.
    ``unit="frame"``: scenes and the frames within each scene are shuffled with ``seed``; frames are taken
    round-robin over the scenes (one per scene per round) until ``max(1, round(fraction * n))`` are chosen,
    so every scene contributes before any contributes twice. For one seed, a smaller fraction's subset is
    part of every larger one's, in both units.

    Raises:
        UsageError: an unknown ``unit``.
    """
    if unit not in FRACTION_UNITS:
        raise UsageError(f"--fraction-unit {unit}: must be one of {', '.join(FRACTION_UNITS)}")
    if fraction >= 1.0:
        return list(frame_ids)
    rng = np.random.default_rng(seed)
    scenes: dict[str, list[str]] = {}
    for f in frame_ids:
        scenes.setdefault(scene_of(f), []).append(f)
    names = sorted(scenes)
    rng.shuffle(names)
    if unit == "scene":
        kept = set(names[:max(1, round(fraction * len(names)))])
        return [f for f in frame_ids if scene_of(f) in kept]
    k = max(1, round(fraction * len(frame_ids)))
    pools = [list(rng.permutation(scenes[n])) for n in names]
    chosen: set[str] = set()
    rnd = 0
    while len(chosen) < k:
        for pool in pools:
            if rnd < len(pool) and len(chosen) < k:
                chosen.add(pool[rnd])
        rnd += 1
    return [f for f in frame_ids if f in chosen]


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


#: the lock file of a run folder (:func:`run_folder_lock`)
RUN_LOCK_FILE = ".run-baseline.lock"

#: where predictions are written before they replace ``<out>/predictions`` (:func:`run_torch_baseline`)
PARTIAL_PREDICTIONS = ".predictions.partial"


@contextlib.contextmanager
def run_folder_lock(out_dir: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``<out_dir>/.run-baseline.lock`` for the run (released when the process
    ends, also when it is killed), so two runs never write one folder at once, and, once held, prepare the
    folder (:func:`prepare_run_folder`).

    Raises:
        UsageError: another process holds it, or :func:`prepare_run_folder` refuses the folder.
    """
    created = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / RUN_LOCK_FILE, "a+b") as lock:
        try:
            fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UsageError(f"{out_dir}: another run-baseline is writing this folder now; wait for it to end "
                             "or give another --out") from None
        try:
            prepare_run_folder(out_dir)
            yield
        except BaseException:
            if created and [p.name for p in out_dir.iterdir()] == [RUN_LOCK_FILE]:
                # refused before it wrote anything (bad options): leave no folder behind
                (out_dir / RUN_LOCK_FILE).unlink()
                out_dir.rmdir()
            raise
        finally:
            fcntl.flock(lock.fileno(), fcntl.LOCK_UN)


def prepare_run_folder(out_dir: Path) -> None:
    """Before a run writes ``out_dir`` (its lock held, :func:`run_folder_lock`): refuse a ``predictions/`` that
    holds anything but predictions (a run replaces that folder whole, :func:`publish_predictions`), and remove
    the temporary files a killed run left (``.predictions.partial``, half-written checkpoints and result).

    Raises:
        UsageError: ``predictions`` is not a folder of ``.npy`` predictions and a ``submission.json``.
    """
    pred_dir = out_dir / "predictions"
    if os.path.lexists(pred_dir):
        if pred_dir.is_symlink() or not pred_dir.is_dir():
            raise UsageError(f"{pred_dir}: not a folder of predictions; a run replaces it whole: move it or "
                             "give another --out")
        foreign = [Path(folder, name) for folder, dirs, files in os.walk(pred_dir)  # links are not followed
                   for name in [*files, *(d for d in dirs if os.path.islink(os.path.join(folder, d)))]
                   if not _is_prediction_file(Path(folder, name))]
        if foreign:
            raise UsageError(f"{pred_dir}: holds {len(foreign)} file(s) that are not predictions (e.g. "
                             f"{foreign[0].relative_to(pred_dir)}); a run replaces this folder whole: move "
                             "them or give another --out")
    if (out_dir / PARTIAL_PREDICTIONS).exists():
        shutil.rmtree(out_dir / PARTIAL_PREDICTIONS)
    for leftover in [*out_dir.glob(".results.json.*.tmp"), *(out_dir / "checkpoints").glob(".*.ckpt.*.tmp")]:
        leftover.unlink(missing_ok=True)


def _is_prediction_file(path: Path) -> bool:
    """What a run's ``predictions/`` holds: ``.npy`` frames, the manifest, a temporary file of an atomic write."""
    if path.is_symlink():
        return False
    return path.suffix == ".npy" or path.name == "submission.json" or (path.name.startswith(".")
                                                                       and path.suffix == ".tmp")


def publish_predictions(out_dir: Path) -> Path:
    """Put the finished ``<out_dir>/.predictions.partial`` in place of ``<out_dir>/predictions`` (swapped in one
    step, :func:`occbench.io.outputs.replace_dir`; the previous predictions are deleted) and remove the
    ``results.json`` that scored the previous ones; returns the predictions folder."""
    pred_dir = out_dir / "predictions"
    (out_dir / "results.json").unlink(missing_ok=True)
    if replace_dir(out_dir / PARTIAL_PREDICTIONS, pred_dir):
        shutil.rmtree(out_dir / PARTIAL_PREDICTIONS)
    return pred_dir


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
    import torch

    from occbench.stats import add_confidence_intervals
    from occbench.evaluation.score import evaluate
    from occbench.results import write_result
    from occbench.submissions.writer import SubmissionWriter
    from occbench_baselines.common import trainer as T
    from occbench_baselines.common.data import SSCDataset, hash_seed

    t_start = time.perf_counter()
    sampler = CpuSampler()  # the load of the other processes is measured over the setup below
    options.validate()
    check_overrides(spec, options.overrides)
    preset = apply_overrides(spec.preset(options.preset, options.dataset), options.overrides)
    extra = {k: v for k, v in options.overrides.items() if "." not in k}
    if options.epochs is not None:  # --epochs asks for an epoch budget, replacing a preset's fixed steps
        preset = replace(preset, train=replace(preset.train, epochs=options.epochs, steps=None))
    if not under_launcher():
        if options.device != "cpu":
            if options.ranks not in (None, 1):
                raise UsageError(f"--ranks {options.ranks}: for CPU runs; on GPUs start the ranks with torchrun")
        else:
            world = default_ranks(preset.train.batch_size, preset.train.micro_batch, options.ranks)
            if world > 1:
                # the synthetic default is generated here, once, before the ranks start
                reader, _, protocol = open_data(options.dataset, options.data_root)
                if options.ranks is None:
                    world = _ranks_for_frames(world, preset, options, reader, protocol)
            if world > 1:
                return _run_in_ranks(spec, options, world, show_progress)
    out_dir = options.output_dir(spec.name)
    dist_info = T.init_distributed(options.device)
    device = T.resolve_device(options.device, dist_info)
    share = 1
    if dist_info.world > 1 and device.type == "cpu":
        # the sibling ranks on this machine are the run's own load, and they split the free cores
        sampler, share = rank_thread_sampler()
    torch.manual_seed(hash_seed(options.seed, 1))

    reader, root, protocol = open_data(options.dataset, options.data_root)
    cache_dir = Path(root) / ".occbench-cache" if _writable(root) else out_dir / "cache"
    train_split = protocol.resolve_split("train")
    eval_split_name = protocol.evaluation_split
    eval_split = protocol.resolve_split(eval_split_name)
    data_cfg = preset.data
    if protocol.unknown_policy == "as_empty" and not data_cfg.unknown_as_empty and "data.unknown_as_empty" \
            not in options.overrides:
        data_cfg = replace(data_cfg, unknown_as_empty=True)  # ISO trains Occ-ScanNet with 255 -> 0
    preset = replace(preset, data=data_cfg)
    grid = tuple(reader.stored_grid)
    model = spec.build_model(preset, grid, extra).to(device)  # type: ignore[arg-type]

    def to_eval_grid(pred: np.ndarray) -> np.ndarray:
        """A stored-grid prediction in the protocol's evaluation grid (its ``gt_axes_transform``)."""
        if protocol.gt_axes_transform is not None:
            pred = np.transpose(pred, protocol.gt_axes_transform)
        return np.ascontiguousarray(pred)

    settings = {"baseline": spec.name, "preset": settings_dict(preset), "dataset": options.dataset,
                "train_fraction": options.train_fraction, "fraction_unit": options.fraction_unit,
                "seed": options.seed, "extra": extra,
                "weights": str(options.weights) if options.weights else None}
    report: dict[str, Any] = {}
    # intra-op threads from the cores actually free, re-evaluated during the run (occbench.runs.threads)
    governor = ThreadGovernor(apply=torch.set_num_threads, requested=options.threads, env=os.environ,
                              sampler=sampler, wait_policy=os.environ.get("OMP_WAIT_POLICY"), share=share)
    governor.start()
    t_train = time.perf_counter()
    if options.weights is not None:
        info = T.load_weights(model, Path(options.weights), spec.weights_key_map)
        report["weights"] = str(options.weights)
        report["checkpoint"] = {"layout": info.layout, **info.metadata}  # e.g. Lightning's epoch, global_step
    elif preset.train.steps is not None or preset.train.epochs > 0:
        # a part that must start from pretrained weights (ISO's official prior) refuses to train without them
        untrained = getattr(model, "untrained_parts", None)
        problems = untrained() if callable(untrained) else []
        if problems:
            raise UsageError(problems)
        all_train = reader.frame_ids(train_split)
        empty = find_empty_frames(reader, all_train, cache_dir)
        empty_set = set(empty)
        usable = [f for f in all_train if f not in empty_set]
        chosen = select_fraction(usable, options.train_fraction, options.seed, reader.scene_of,
                                 options.fraction_unit)
        if not chosen:
            raise DataError(f"{root}: no non-empty training frame in split {train_split.name!r}")
        train_ds = SSCDataset(reader, chosen, preset.data, train=True, cache_dir=cache_dir, seed=options.seed)
        meta = {"config_hash": T.config_hash({**settings, "frames": chosen}), "settings": _jsonable(settings),
                "data_digest": training_data_digest(reader, all_train, chosen, cache_dir)}
        validator = None
        if preset.train.validate_every:
            val_ds = SSCDataset(reader, reader.frame_ids(eval_split), replace(preset.data, with_cp=False),
                                train=False, cache_dir=cache_dir, seed=options.seed)

            def validator(m: Any) -> float:
                return T.validation_miou(m, val_ds, protocol, device=device, batch_size=preset.eval_batch_size,
                                         dist_info=dist_info)
        rep = T.train(model, train_ds, preset.train, out_dir, device=device, seed=options.seed,
                      dist_info=dist_info, meta=meta, show_progress=show_progress, validator=validator,
                      on_step=governor.tick)
        best = out_dir / "checkpoints" / "best.ckpt"
        if rep.validation and best.is_file():
            # as the official ModelCheckpoint(monitor="val/mIoU"): predict with the best validated epoch
            T.load_weights(model, best)
            report["predicted_with"] = {"checkpoint": "best.ckpt", **T.load_checkpoint(best)["position"]}
        report.update({"epochs": rep.epochs, "steps": rep.steps, "resumed_from_step": rep.resumed_from_step,
                       "final_losses": rep.final_losses, "n_train_frames": rep.n_train_frames,
                       "n_train_frames_available": len(all_train),
                       "n_train_frames_expected": train_split.expected_frames, "empty_frames_skipped": len(empty),
                       "empty_frame_ids": empty[:20], "validation": rep.validation, "budget": rep.budget})
    else:
        report["note"] = "epochs = 0 and no --weights: an untrained model was evaluated"
    train_s = time.perf_counter() - t_train

    eval_ids = reader.frame_ids(eval_split)
    eval_data = replace(preset.data, with_cp=False)  # the relation matrix is only used by the loss
    eval_ds = SSCDataset(reader, eval_ids, eval_data, train=False, cache_dir=cache_dir, seed=options.seed)
    pred_dir = out_dir / "predictions"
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

    T.predict(model, eval_ds, device=device, batch_size=preset.eval_batch_size, dist_info=dist_info,
              show_progress=show_progress, sink=sink, on_batch=governor.tick)
    if dist_info.world > 1:
        import torch.distributed as dist

        dist.barrier()
    writer.close()
    pred_s = time.perf_counter() - t_pred
    if not dist_info.is_main:
        return {}
    publish_predictions(out_dir)
    results = evaluate(pred_dir, split=eval_split.name, dataset=options.dataset, data_root=root,
                       protocols=protocol.name, partial=True)
    result = results[0]
    # scene-level intervals, as `occbench eval --ci` (defaults: 10,000 resamples, seed 0); a scene bootstrap
    # needs two scenes at least (a one-frame NYUv2 test set has one)
    if len(set(result["per_frame"]["scene_ids"])) >= 2:
        add_confidence_intervals(result)
    result["extra"] = _jsonable({"run": settings, "training": report, "data_root": str(root),
                                 "device": str(device), "world_size": dist_info.world,
                                 "ranks_started_by": ("run-baseline" if os.environ.get("OCCBENCH_RANKS_SPAWNED")
                                                      else "torchrun" if dist_info.world > 1 else None),
                                 "threads": governor.summary(),
                                 "timings_s": {"train": round(train_s, 1), "predict": round(pred_s, 1),
                                               "total": round(time.perf_counter() - t_start, 1)}})
    write_result(result, out_dir / "results.json")
    return result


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
    from occbench.results import load_result
    from occbench_baselines.common.ranks import spawn_ranks

    spawn_ranks(_run_rank, world, (spec.name, options, show_progress))
    return load_result(options.output_dir(spec.name) / "results.json")


def _run_rank(name: str, options: RunOptions, show_progress: bool) -> None:
    """One rank of :func:`_run_in_ranks` (a spawned process): the baseline by its registered name, the run."""
    from occbench.runs.api import load_baseline

    spec = load_baseline(name)
    if not isinstance(spec, TorchBaseline):
        raise UsageError(f"baseline {name!r} does not run in ranks")
    run_torch_baseline(spec, options, show_progress=show_progress and os.environ.get("RANK") == "0")


def _writable(path: Path) -> bool:
    import os

    return os.access(path, os.W_OK)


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
