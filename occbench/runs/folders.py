"""The run folder (``--out``) of ``occbench run-baseline``: one run at a time (an ``flock``,
:func:`run_folder_lock`), a ``predictions/`` that a run replaces whole once its predictions are complete
(:func:`publish_predictions`, from ``.predictions.partial``), and the leftovers of a killed run removed.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from occbench.errors import UsageError
from occbench.io.outputs import replace_dir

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
