"""The non-learned floor: each voxel's most frequent training label (torch-free).

``occbench run-baseline prior`` counts, for every voxel position of the stored grid, how often each class
occurs at that position over the training frames (after the protocol's unknown policy: 255 -> 0 under
``as_empty``; 255 not counted under ``ignore``), predicts the arg-max class everywhere (ties -> the lower
id; a position never observed -> empty) for every eval frame, and scores that like any submission. It
ignores the image, so any learned model should beat it.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from occbench import data_identity
from occbench.errors import DataError, UsageError
from occbench.runs import (
    PARTIAL_PREDICTIONS,
    ExtraOption,
    RunOptions,
    SubmissionWriter,
    check_overrides,
    find_empty_frames,
    open_data,
    score_run,
    select_fraction,
)


def voxel_mode(targets: Any, grid: tuple[int, int, int], *, unknown_as_empty: bool,
               n_classes: int = 12) -> np.ndarray:
    """Per-voxel most frequent label over ``targets`` (an iterable of stored uint8 grids), uint8 ``grid``.

    Counts are (n_classes, N) int32 accumulated with one ``bincount`` per frame; 255 is either read as
    empty or skipped. Ties go to the lower class id (``argmax``); unseen positions are empty (0).
    """
    n = int(np.prod(grid))
    counts = np.zeros(n_classes * n, dtype=np.int64)
    positions = np.arange(n, dtype=np.int64)
    for target in targets:
        t = np.asarray(target, dtype=np.uint8).reshape(-1)
        if t.size != n:
            raise DataError(f"a training target has {t.size} voxels, expected {n} ({grid})")
        if unknown_as_empty:
            t = np.where(t == 255, 0, t)
            lab, pos = t.astype(np.int64), positions
        else:
            keep = t != 255
            lab, pos = t[keep].astype(np.int64), positions[keep]
        counts += np.bincount(lab * n + pos, minlength=n_classes * n)
    return counts.reshape(n_classes, n).argmax(axis=0).astype(np.uint8).reshape(grid)


@dataclass
class PriorBaseline:
    """The ``prior`` entry point (fulfils :class:`occbench.runs.api.BaselineSpec`)."""

    name: str = "prior"
    description: str = "non-learned floor: per-voxel most frequent training label"
    presets: tuple[str, ...] = ("cpu", "paper")
    options: Mapping[str, ExtraOption] = field(default_factory=dict)
    requires_torch: bool = False

    def run(self, options: RunOptions) -> dict[str, Any]:
        """Count, predict, score; writes ``<out>/predictions`` (replaced whole once complete) and
        ``<out>/results.json``, holding the run folder's lock (as the torch baselines)."""
        from occbench.runs import run_folder_lock

        with run_folder_lock(options.output_dir(self.name)):
            return self._run(options)

    def _run(self, options: RunOptions) -> dict[str, Any]:
        t0 = time.perf_counter()
        options.validate()
        check_overrides(self, options.overrides)
        if options.weights is not None:
            raise UsageError("the prior baseline has no weights (--weights is not accepted)")
        out_dir = options.output_dir(self.name)
        reader, root, protocol = open_data(options.dataset, options.data_root, options.protocol)
        train_ids = reader.frame_ids(protocol.resolve_split("train"))
        empty = set(find_empty_frames(reader, train_ids, None))
        usable = [f for f in train_ids if f not in empty]
        chosen = select_fraction(usable, options.train_fraction, options.seed, reader.scene_of,
                                 getattr(options, "fraction_unit", "scene"))
        grid = tuple(reader.stored_grid)
        mode = voxel_mode((reader.load_target(f) for f in chosen), grid,  # type: ignore[arg-type]
                          unknown_as_empty=protocol.unknown_policy == "as_empty")
        pred = np.transpose(mode, protocol.gt_axes_transform) if protocol.gt_axes_transform else mode
        eval_split = protocol.resolve_split(protocol.evaluation_split)
        partial_dir = out_dir / PARTIAL_PREDICTIONS  # what a killed run left there: gone (run_folder_lock)
        manifest = {"dataset": options.dataset, "split": eval_split.name, "method": self.name,
                    "protocol": protocol.name}
        with SubmissionWriter(partial_dir, manifest, grid_shape=tuple(protocol.grid_shape)) as writer:  # type: ignore[arg-type]
            for fid in reader.frame_ids(eval_split):
                writer.add(fid, np.ascontiguousarray(pred))

        def extra() -> dict[str, Any]:
            return {"run": {"baseline": self.name, "dataset": options.dataset, "seed": options.seed,
                            "train_fraction": options.train_fraction,
                            "fraction_unit": getattr(options, "fraction_unit", "scene")},
                    "training": {"n_train_frames": len(chosen), "n_train_frames_available": len(train_ids),
                                 "n_train_frames_expected": protocol.resolve_split("train").expected_frames,
                                 "empty_frames_skipped": len(empty)},
                    "data": data_identity(root), "timings_s": {"total": round(time.perf_counter() - t0, 1)}}

        return score_run(out_dir, dataset=options.dataset, split=eval_split.name, data_root=root, protocol=protocol,
                         extra=extra)


SPEC = PriorBaseline()

__all__ = ["SPEC", "PriorBaseline", "voxel_mode"]
