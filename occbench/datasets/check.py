"""``occbench data check``: verify a ground-truth root against a protocol, listing every problem.

Per split of the protocol: the frame count against ``expected_frames``, duplicate ids, each frame's
``target_1_4`` and ``target_1_16`` (readable, shape, dtype uint8, labels in the protocol's classes or its
ignore id), missing images or depth files, and the frames whose target has no occupied voxel (listed; they
are valid for the metric, which only sums counts, so they are not problems; ISO issue #10).

``--deep`` (:func:`deep_check`) also re-reads every frame that a ground-truth cache entry of this root holds
and compares its content digest with the one recorded when the entry was built: the cache trusts a source
whose size, mtime, inode and change time are unchanged, which a change below the file system can keep.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from occbench.datasets import dataset_info, open_dataset
from occbench.datasets.base import DatasetReader
from occbench.datasets.cache import verify_cache_sources
from occbench.errors import DataError, OccbenchError
from occbench.protocols import Protocol, SplitSpec, load_protocol


@dataclass
class SplitCheck:
    """Findings for one split."""

    name: str
    frames: int = 0
    expected: int | None = None
    label_counts: dict[int, int] = field(default_factory=dict)
    missing_images: list[str] = field(default_factory=list)
    missing_depth: list[str] = field(default_factory=list)
    empty_frames: list[str] = field(default_factory=list)
    bad_frames: int = 0


@dataclass
class DataCheckReport:
    """The outcome of :func:`check_dataset`: per-split findings and the list of problems."""

    dataset: str
    root: Path
    protocol: str
    splits: list[SplitCheck] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    #: the line of the ``--deep`` content check, when it ran
    deep_summary: str | None = None

    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems

    def lines(self) -> list[str]:
        """A human-readable report (the CLI prints it)."""
        out = [f"dataset {self.dataset} at {self.root}, protocol {self.protocol}"]
        for s in self.splits:
            exp = "" if s.expected is None else f" (expected {s.expected}{'' if s.frames == s.expected else ' MISMATCH'})"
            out.append(f"split {s.name}: {s.frames} frames{exp}, {s.bad_frames} unreadable or malformed")
            if s.label_counts:
                total = sum(s.label_counts.values())
                counts = ", ".join(f"{k}: {v / total:.2%}" for k, v in sorted(s.label_counts.items()))
                out.append(f"  label fractions: {counts}")
            out.append(f"  missing images: {len(s.missing_images)}, missing depth: {len(s.missing_depth)}")
            out.append(f"  frames with no occupied voxel: {len(s.empty_frames)}")
            out.extend(f"    {fid}" for fid in s.empty_frames)
        if self.deep_summary is not None:
            out.append(self.deep_summary)
        out.append("OK" if self.ok else f"{len(self.problems)} problem(s)")
        return out

    def raise_if_problems(self) -> None:
        """Raise :class:`DataError` with every problem found."""
        if self.problems:
            raise DataError(self.problems)


def _target_1_16(reader: DatasetReader, frame_id: str) -> np.ndarray | None:
    getter = getattr(reader, "load_target_1_16", None)
    return getter(frame_id) if getter is not None else None


def _media_path(reader: DatasetReader, attr: str, frame_id: str) -> Path | None:
    getter = getattr(reader, attr, None)
    return getter(frame_id) if getter is not None else None


def _missing(path: Path | None) -> bool:
    return path is None or not path.is_file() or path.stat().st_size == 0


def check_split(reader: DatasetReader, protocol: Protocol, split: SplitSpec, problems: list[str], *,
                media: bool = True, on_frame: Callable[[], None] | None = None) -> SplitCheck:
    """Check one split, appending problems to ``problems``; ``on_frame`` is called after each frame."""
    result = SplitCheck(split.name, expected=split.expected_frames)
    try:
        ids = reader.frame_ids(split)
    except OccbenchError as exc:
        problems.extend(f"split {split.name}: {p}" for p in exc.problems)
        return result
    result.frames = len(ids)
    if split.expected_frames is not None and len(ids) != split.expected_frames:
        problems.append(f"{reader.root}: split {split.name} has {len(ids)} frames, protocol {protocol.name} "
                        f"expects {split.expected_frames}")
    dups = [fid for fid, n in Counter(ids).items() if n > 1]
    if dups:
        problems.append(f"{reader.root}: split {split.name} lists {len(dups)} frame(s) more than once, e.g. {dups[0]}")
    valid = np.zeros(256, dtype=bool)
    valid[: protocol.n_classes] = True
    valid[protocol.ignore_id] = True
    hist = np.zeros(256, dtype=np.int64)
    grid = tuple(reader.stored_grid)
    for fid in ids:
        if on_frame is not None:
            on_frame()
        try:
            target = reader.load_target(fid)
            t16 = _target_1_16(reader, fid)
        except OccbenchError as exc:
            problems.extend(exc.problems)
            result.bad_frames += 1
            continue
        frame_problems: list[str] = []
        where = reader.target_origin(fid)  # the file, so that a message names what to look at
        if target.shape != grid:
            frame_problems.append(f"{where}: target_1_4 has shape {target.shape}, expected {grid}")
        if target.dtype != np.uint8:
            frame_problems.append(f"{where}: target_1_4 has dtype {target.dtype}, expected uint8")
        if not frame_problems:
            counts = np.bincount(target.reshape(-1), minlength=256)
            bad = np.flatnonzero((counts > 0) & ~valid)
            if bad.size:
                frame_problems.append(f"{where}: target_1_4 has labels outside the protocol's classes "
                                      f"0..{protocol.n_classes - 1} and {protocol.ignore_id}: "
                                      f"{', '.join(str(int(b)) for b in bad)}")
            else:
                hist += counts
                occupied = counts[1:protocol.n_classes].sum()
                if occupied == 0:
                    result.empty_frames.append(fid)
        if t16 is not None:
            t16_bad = np.flatnonzero((np.bincount(t16.reshape(-1), minlength=256) > 0) & ~valid)
            if t16_bad.size:
                frame_problems.append(f"{where}: target_1_16 has labels outside the protocol's classes: "
                                      f"{', '.join(str(int(b)) for b in t16_bad)}")
        if frame_problems:
            problems.extend(frame_problems)
            result.bad_frames += 1
        if media:
            image = _media_path(reader, "image_path", fid)
            if _missing(image):
                result.missing_images.append(fid)
                problems.append(f"frame {fid}: image missing ({image if image is not None else 'no _color.jpg'})")
            depth = _media_path(reader, "depth_path", fid)
            if _missing(depth):
                result.missing_depth.append(fid)
                problems.append(f"frame {fid}: depth missing ({depth if depth is not None else 'no depth png'})")
    result.label_counts = {int(k): int(hist[k]) for k in np.flatnonzero(hist)}
    return result


def check_dataset(dataset: str, root: str | Path, protocol: str | None = None, *,
                  media: bool = True, on_frame: Callable[[], None] | None = None) -> DataCheckReport:
    """Check every split of ``protocol`` (default: the dataset's default protocol) on ``root``.

    Args:
        media: also require each frame's image and depth file (not needed to score, needed by baselines).
        on_frame: called once per checked frame (the CLI's progress bar).

    Returns:
        The report; call :meth:`DataCheckReport.raise_if_problems` to turn problems into a DataError.
    """
    info = dataset_info(dataset)
    proto = load_protocol(protocol or info.default_protocol, allow_path=True)  # --protocol: the operator's
    root = Path(root)
    report = DataCheckReport(dataset, root, f"{proto.name} ({proto.id})")
    if proto.dataset != dataset and proto.name not in info.protocols:
        report.problems.append(f"protocol {proto.name} scores dataset {proto.dataset}, not {dataset}")
        return report
    if not root.is_dir():
        report.problems.append(f"{root}: data root does not exist or is not a directory")
        return report
    reader = open_dataset(dataset, root)
    for split in proto.splits.values():
        report.splits.append(check_split(reader, proto, split, report.problems, media=media, on_frame=on_frame))
    return report


def deep_check(report: DataCheckReport, dataset: str, root: str | Path, *, cache_dir: str | Path | None = None,
               on_frame: Callable[[], None] | None = None) -> DataCheckReport:
    """Add the content check of the ground-truth cache to ``report`` (:func:`occbench.datasets.cache.
    verify_cache_sources`): one problem per frame whose source content no longer matches its cache entry."""
    reader = open_dataset(dataset, Path(root))
    entries, frames, problems = verify_cache_sources(reader, cache_dir=cache_dir, on_frame=on_frame)
    report.problems.extend(problems)
    changed = len(problems)
    report.deep_summary = (f"deep check: {frames} frames of {entries} ground-truth cache entr"
                           f"{'y' if entries == 1 else 'ies'} re-read from the sources, {changed} changed"
                           + ("" if entries else " (no cache entry for this root yet: nothing to compare)"))
    return report


def dataset_summary(dataset: str, root: str | Path) -> list[str]:
    """``occbench data info``: the root, what layout it holds and, per protocol and split, the frames found."""
    info = dataset_info(dataset)
    root = Path(root)
    lines = [f"dataset {dataset}: reader {info.reader}, root {root}"]
    if not root.is_dir():
        raise DataError(f"{root}: data root does not exist or is not a directory")
    reader = open_dataset(dataset, root)
    lines.append(f"stored grid {tuple(reader.stored_grid)}, axis order {''.join(reader.stored_axis_order)}")
    for name in info.protocols:
        try:
            proto = load_protocol(name)
        except OccbenchError as exc:
            lines.append(f"protocol {name}: unavailable ({exc.problems[0]})")
            continue
        for split in proto.splits.values():
            head = f"protocol {proto.name} split {split.name}:"
            try:
                n = len(reader.frame_ids(split))
            except OccbenchError as exc:
                lines.append(f"{head} not available ({exc.problems[0]})")
                continue
            lines.append(f"{head} {n} frames (expected {split.expected_frames})")
    return lines


__all__ = ["DataCheckReport", "SplitCheck", "check_dataset", "check_split", "dataset_summary", "deep_check"]
