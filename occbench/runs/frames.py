"""The data of a run: the dataset's reader, root and default protocol (:func:`open_data`; synthetic data generated
on first use), the training frames (empty frames skipped, :func:`find_empty_frames`; a seeded fraction of the
scenes or frames, :func:`select_fraction`), and the digest of the ground truth a checkpoint was trained on
(:func:`training_data_digest`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from occbench.datasets import dataset_info, open_dataset, resolve_root
from occbench.datasets.cache import target_digests
from occbench.digests import gt_digest
from occbench.errors import DataError, UsageError
from occbench.protocols import Protocol, load_protocol


def run_protocol(dataset: str, protocol: str | None) -> Protocol:
    """The protocol a run trains and scores under: ``protocol`` (``--protocol``: a registered protocol of
    ``dataset``, e.g. ``occscannet-mini``, or a protocol file given on the command line), else the dataset's
    default.

    Raises:
        UsageError: an unknown protocol, one of another dataset, or more than one.
    """
    from occbench.evaluation.choose import resolve_protocols

    if protocol is None:
        return load_protocol(dataset_info(dataset).default_protocol)
    if protocol == "all" or "," in protocol:
        raise UsageError(f"--protocol {protocol}: a run trains and scores under one protocol; give one name")
    return resolve_protocols(dataset, protocol)[0]


def open_data(dataset: str, data_root: Path | None, protocol: str | None = None) -> tuple[Any, Path, Protocol]:
    """The reader, root and protocol (``protocol``, else the dataset's default: :func:`run_protocol`) of
    ``dataset`` (synthetic data generated on first use)."""
    info = dataset_info(dataset)
    chosen = run_protocol(dataset, protocol)  # a bad --protocol fails before any data is generated
    root = resolve_root(dataset, data_root)  # a synthetic dataset's default data, generated on first use
    if root is None:
        raise UsageError(f"dataset {dataset!r}: give --data-root or set {info.root_env}")
    if not Path(root).exists():
        raise DataError(f"{root}: data root of {dataset!r} does not exist")
    return open_dataset(dataset, root), Path(root), chosen


def find_empty_frames(reader: Any, frame_ids: list[str], cache_dir: Path | None) -> list[str]:
    """Frames with no occupied voxel: the reader's ``empty_frames`` when it has one, else read the targets."""
    method = getattr(reader, "empty_frames", None)
    if callable(method):
        return list(method(frame_ids, cache_dir=cache_dir))
    if isinstance(method, (set, frozenset, list, tuple)):
        return [f for f in frame_ids if f in method]
    return [f for f in frame_ids if frame_is_empty(np.asarray(reader.load_target(f)))]


def training_data_digest(reader: Any, all_train: list[str], chosen: list[str], cache_dir: Path | None) -> str:
    """``sha256:<hex>`` over the stored targets of the ``chosen`` training frames, in order: the identity of the
    data a checkpoint was trained on (same frame ids at another root, or regenerated in place, differ here).

    The per-frame digests come from the ground-truth cache entry of ``all_train`` (built by
    :func:`find_empty_frames` just before), so this reads no target again.
    """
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


def frame_is_empty(target: np.ndarray) -> bool:
    """True when no voxel is occupied (every label is 0 or 255): such frames are skipped in training."""
    return not bool(((target != 0) & (target != 255)).any())
