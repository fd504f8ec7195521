"""``occbench validate``: every check of :func:`occbench.evaluation.score.evaluate` (layout, manifest, coverage of
a split when one is given, each frame's array), without scoring; one line per problem.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from occbench.errors import SubmissionError
from occbench.evaluation.choose import DatasetChoice, guess_dataset, open_reader, resolve_protocols
from occbench.evaluation.score import (
    ProgressFn,
    check_manifest_split,
    load_prediction,
    ordered_map,
    plan_runs,
    refuse_wrong_guess,
)
from occbench.submissions.hdf5 import close_hdf5_handles
from occbench.submissions.scan import open_submission
from occbench.submissions.submission import Submission, check_coverage


def validate(
    pred: str | Path | Submission,
    *,
    split: str | None = None,
    dataset: str | DatasetChoice | None = None,
    data_root: str | Path | None = None,
    protocols: str | Sequence[str] | None = None,
    workers: int = 1,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Check a submission without scoring it; returns a summary ``{dataset, grid_shape, n_frames, coverage}``.

    Without ``split`` only the layout and every array are checked (against the dataset's grid); with it,
    the frames are also checked against the split's frame list in the ground-truth root.

    Raises:
        SubmissionError: every problem, one line each (and the errors of :func:`evaluate` for the data).
    """
    sub = pred if isinstance(pred, Submission) else open_submission(pred)
    choice = dataset if isinstance(dataset, DatasetChoice) else guess_dataset(sub, dataset)
    dataset = choice.name
    protos = resolve_protocols(dataset, protocols, sub)
    grid: tuple[int, int, int] = tuple(protos[0].grid_shape)  # type: ignore[assignment]
    problems = list(sub.problems)
    frames = sub.frame_ids()
    coverage = "not checked (no split given)"
    if split is not None:
        for proto in protos:
            proto.resolve_split(split)
        check_manifest_split(sub, protos[0], split)
        reader, root = open_reader(dataset, data_root)
        runs = plan_runs(protos, split, reader, root, partial=True, shard=None,
                          check_guess=lambda frames, name: refuse_wrong_guess(sub, choice, frames, name))
        expected: dict[str, None] = {}
        for run in runs:
            for fid in run.full_ids:
                expected.setdefault(fid, None)
        problems.extend(check_coverage(sub, list(expected)))
        frames = [f for f in expected if f in sub.sources]
        coverage = f"{len(frames)} of {len(expected)} frames of split {runs[0].split}"

    def check(fid: str) -> list[str]:
        return load_prediction(sub, fid, grid)[2]

    try:
        for done, probs in enumerate(ordered_map(check, frames, workers), start=1):
            problems.extend(probs)
            if progress is not None:
                progress(done, len(frames))
    finally:
        close_hdf5_handles()
    if problems:
        raise SubmissionError(problems)
    return {"dataset": dataset, "grid_shape": list(grid), "n_frames": len(frames), "coverage": coverage}
