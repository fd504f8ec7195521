"""Writing a submission: :class:`SubmissionWriter` (frame by frame, each ``<frame_id>.npy`` as uint8, written
atomically; the manifest last) and :func:`write_submission` (a dict of arrays). Every array is checked as the
evaluator checks it, and every frame id so that the reader reads the same id back.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from occbench.errors import SubmissionError, printable
from occbench.io.outputs import atomic_write_bytes, atomic_write_text
from occbench.submissions.checks import check_prediction, normalise_prediction
from occbench.submissions.sources import MANIFEST_FILE, frame_id_problem


def _check_frame_id(frame_id: str) -> None:
    problem = frame_id_problem(frame_id)
    if problem is not None:
        raise SubmissionError(f"frame id {printable(repr(frame_id))}: {problem}")


class SubmissionWriter:
    """Writes a submission directory frame by frame: ``<out_dir>/<frame_id>.npy`` as uint8, each atomically.

    Used by the baselines: ``with SubmissionWriter(out, manifest={...}) as w: w.add(fid, pred)``. The manifest
    is written (atomically) when the writer is closed, so a directory with a manifest is a finished one.

    Args:
        out_dir: the submission directory (created).
        manifest: fields of ``submission.json`` (dataset, protocol, split, method, ...), or None.
        grid_shape: when given, every array must have this shape.
        n_classes: class ids must lie in ``0..n_classes-1``.
    """

    def __init__(self, out_dir: str | Path, manifest: Mapping[str, Any] | None = None, *,
                 grid_shape: tuple[int, int, int] | None = None, n_classes: int = 12) -> None:
        self.out_dir = Path(out_dir)
        self.manifest = dict(manifest) if manifest is not None else None
        self.grid_shape = grid_shape
        self.n_classes = n_classes
        self.frame_ids: list[str] = []
        self.out_dir.mkdir(parents=True, exist_ok=True)

    def add(self, frame_id: str, pred: np.ndarray) -> Path:
        """Validate and write one frame; returns the file written."""
        import io

        _check_frame_id(frame_id)
        arr = np.asarray(pred)
        where = f"frame {frame_id}"
        problems = check_prediction(arr, self.grid_shape or tuple(arr.shape), where, n_classes=self.n_classes)
        if problems:
            raise SubmissionError(problems)
        buf = io.BytesIO()
        np.save(buf, normalise_prediction(arr), allow_pickle=False)
        path = self.out_dir / f"{frame_id}.npy"
        atomic_write_bytes(path, buf.getvalue())
        self.frame_ids.append(frame_id)
        return path

    def close(self) -> None:
        """Write the manifest (if any)."""
        if self.manifest is not None:
            atomic_write_text(self.out_dir / MANIFEST_FILE, json.dumps(self.manifest, indent=2, sort_keys=True)
                              + "\n")

    def __enter__(self) -> SubmissionWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()


def write_submission(out_dir: str | Path, predictions: Mapping[str, np.ndarray],
                     manifest: Mapping[str, Any] | None = None, *,
                     grid_shape: tuple[int, int, int] | None = None) -> Path:
    """Write ``{frame_id: array}`` as a submission directory (uint8 ``.npy`` per frame); returns ``out_dir``."""
    with SubmissionWriter(out_dir, manifest, grid_shape=grid_shape) as writer:
        for frame_id, pred in predictions.items():
            writer.add(frame_id, pred)
    return Path(out_dir)
