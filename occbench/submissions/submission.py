""":class:`Submission`: a scanned submission (frame id -> where its array is stored, the manifest, the layout
problems), loading one validated frame, and the coverage of a split (:func:`check_coverage`: missing, unknown
and duplicated frames).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from occbench.errors import SubmissionError
from occbench.submissions.arrays import load_array
from occbench.submissions.checks import check_prediction, normalise_prediction
from occbench.submissions.sources import ARRAY_SUFFIXES, MAX_LISTED_FRAMES, FrameSource, frame_id_of


@dataclass
class Submission:
    """A scanned submission: frame id -> source, the manifest, and structural problems found while scanning.

    Build it with :func:`open_submission` (which raises at once when the manifest is unusable: without it
    the dataset, split and protocol are unknown). ``problems`` holds what is wrong with the layout (duplicates,
    symlinks leaving the submission, directories where files belong, unexpected files, a bad manifest,
    refused HDF5 links and storage); per-array problems are found when frames are loaded. ``warnings``
    holds what was ignored but should be said (dotfiles); the CLI prints them as ``warning:`` lines.
    """

    root: Path
    sources: dict[str, FrameSource]
    manifest: dict[str, Any] | None
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    #: frames present but refused while scanning (a FIFO, a symlink loop, an HDF5 external link ...): their
    #: problem is listed already, so coverage does not call them missing as well
    refused: set[str] = field(default_factory=set)
    #: why each refused frame was refused (its problem line), for commands that ask for one frame
    refusal_reasons: dict[str, str] = field(default_factory=dict)
    #: where the manifest was read (``<dir>/submission.json`` or ``<file.h5>:@submission.json``), for messages
    manifest_where: str | None = None

    def frame_ids(self) -> list[str]:
        """Frame ids present, sorted."""
        return sorted(self.sources)

    def load_raw(self, frame_id: str, grid_shape: tuple[int, ...] | None = None) -> np.ndarray:
        """The stored array of one frame, unvalidated (:class:`SubmissionError` if unreadable).

        With ``grid_shape`` the declared shape and dtype are checked against the grid before the body is
        read (:func:`load_array`).
        """
        return load_array(self.sources[frame_id], grid_shape)

    def load(self, frame_id: str, grid_shape: tuple[int, ...], n_classes: int = 12) -> np.ndarray:
        """The prediction of one frame as a C-contiguous uint8 array, validated.

        Raises:
            SubmissionError: unreadable file or any problem found by :func:`check_prediction`.
        """
        source = self.sources[frame_id]
        arr = load_array(source, grid_shape)
        problems = check_prediction(arr, grid_shape, source.describe(), n_classes=n_classes)
        if problems:
            raise SubmissionError(problems)
        return normalise_prediction(arr)


def refuse(sub: Submission, rel: str) -> None:
    """Note the frame a refused entry would have been (its reason: the problem just appended)."""
    if os.path.splitext(rel)[1].lower() in ARRAY_SUFFIXES:
        refuse_frame(sub, frame_id_of(rel))


def refuse_frame(sub: Submission, frame_id: str) -> None:
    """Mark ``frame_id`` refused; called right after its problem was appended, which is kept as the reason."""
    sub.refused.add(frame_id)
    if sub.problems:
        sub.refusal_reasons.setdefault(frame_id, sub.problems[-1])


def add_source(sub: Submission, source: FrameSource) -> None:
    previous = sub.sources.get(source.frame_id)
    if previous is not None:
        sub.problems.append(f"frame {source.frame_id} given twice: {previous.describe()} and {source.describe()}")
        return
    sub.sources[source.frame_id] = source


def check_coverage(sub: Submission, expected: list[str], *, allowed_extra: set[str] | None = None,
                   ignore_extra: bool = False) -> list[str]:
    """Missing and unknown frames of ``sub`` against the ``expected`` frame ids.

    Args:
        expected: the frames that must have a prediction.
        allowed_extra: further frame ids that may be present without being scored (the rest of the split
            when evaluating one shard).
        ignore_extra: do not report frames outside ``expected`` (``--partial``).
    """
    problems: list[str] = []
    present = set(sub.sources)
    missing = [f for f in expected if f not in present and f not in sub.refused]
    problems.extend(_listed(missing, "missing frame", lambda f: f"{sub.root}: missing frame {f} "
                                                                 f"(no {f}.npy / .npz / .pkl)"))
    if not ignore_extra:
        known = set(expected) | (allowed_extra or set())
        extra = sorted(present - known)
        problems.extend(_listed(extra, "unknown frame", lambda f: f"{sub.sources[f].describe()}: unknown extra "
                                                                   f"frame {f} (not in the split)"))
    return problems


def _listed(frames: list[str], what: str, line: Any) -> list[str]:
    out = [line(f) for f in frames[:MAX_LISTED_FRAMES]]
    if len(frames) > MAX_LISTED_FRAMES:
        out.append(f"... and {len(frames) - MAX_LISTED_FRAMES} more {what}s ({len(frames)} in all)")
    return out
