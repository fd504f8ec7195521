"""Evaluation orchestration: protocol + ground-truth reader + submission -> result dicts. Prints nothing.

One pass over the predictions scores them under one or several protocols of a dataset
(``protocols="all"``): each frame's prediction is read and validated once (in a bounded thread pool, so
memory stays flat however large the split), its stored target is read once (through the ground-truth cache,
:func:`occbench.datasets.cache.iter_targets_with_digests`, which also gives the target's SHA-256 digest:
the result's ``gt_digest`` records which ground truth was scored), and every protocol that lists the frame
adds the frame's 12x12 confusion matrix (:func:`occbench.metrics.confusion_matrix`) of
``protocol.prepare_gt(target)``.
Split-level scores are then derived from the summed matrix, as MonoScene's ``SSCMetrics`` does: counts are
summed over frames, ratios taken once.

Every problem of the submission (layout, coverage, each frame's array) is collected and raised together as
one :class:`SubmissionError`; no result is returned for an invalid submission.

Sharding: ``shard=(i, n)`` scores frames ``i::n`` of each protocol's frame list;
:func:`occbench.evaluation.merge.merge_results`
re-assembles the shards into the result an unsharded run gives, byte for byte (per-frame digests travel in
shard results as ``per_frame.frame_digests`` and ``per_frame.gt_frame_digests`` for that purpose).

The dataset, when not given, is guessed from the frame ids (:func:`occbench.evaluation.choose.guess_dataset`); a
guess says why, and a guessed dataset holding none of the submission's frames is one "pass --dataset" error. The
protocol is the one given, else the dataset's default (:func:`occbench.evaluation.choose.resolve_protocols`). What a
submission's ``submission.json``
declares (dataset, protocol, split) is checked against these, never used to choose them: the scoring rules
come from the person running the evaluation.
"""

from __future__ import annotations

import concurrent.futures as cf
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from occbench._version import __version__
from occbench.datasets import DatasetReader
from occbench.datasets.cache import iter_targets_with_digests
from occbench.digests import encode_digests, frame_digest, gt_digest, predictions_digest
from occbench.errors import DataError, SubmissionError, UsageError
from occbench.evaluation.breakdowns import BreakdownAccumulator
from occbench.evaluation.choose import DatasetChoice, guess_dataset, open_reader, resolve_protocols
from occbench.evaluation.diagnostics import AxisOrderCheck
from occbench.metrics import confusion_matrix, confusion_matrix_with_unknown
from occbench.protocols import Protocol, frame_list_hash
from occbench.result_schema import MAX_SHARD_COUNT, Result
from occbench.results import (
    SCHEMA_VERSION,
    encode_frame_confusions,
    scores_dict,
)
from occbench.submissions.checks import check_prediction, normalise_prediction
from occbench.submissions.hdf5 import close_hdf5_handles
from occbench.submissions.scan import open_submission
from occbench.submissions.submission import Submission, check_coverage

ProgressFn = Callable[[int, int], None]
T = TypeVar("T")
R = TypeVar("R")

#: AxisOrderCheck sees at most this many frames (it projects / compares whole grids)
AXIS_CHECK_FRAMES = 64


# ------------------------------------------------------------------------------------------ bounded pool


def ordered_map(fn: Callable[[T], R], items: Iterable[T], workers: int, window: int | None = None) -> Iterator[R]:
    """``map(fn, items)`` in order, on ``workers`` threads with at most ``window`` items in flight."""
    if workers <= 1:
        yield from map(fn, items)
        return
    window = window or 4 * workers
    with cf.ThreadPoolExecutor(max_workers=workers) as pool:
        pending: deque[cf.Future[R]] = deque()
        for item in items:
            pending.append(pool.submit(fn, item))
            if len(pending) >= window:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


# ---------------------------------------------------------------------------------------------- the pass


@dataclass
class _ProtocolRun:
    """Per-protocol state of one pass."""

    protocol: Protocol
    split: str
    full_ids: list[str]
    ids: list[str]  # this shard's frames, in order
    position: dict[str, int] = field(default_factory=dict)
    cms: np.ndarray | None = None
    digests: list[bytes] = field(default_factory=list)
    gt_digests: list[bytes] = field(default_factory=list)
    voxels_masked: int = 0
    breakdown: Any = None
    axis_check: Any = None
    axis_frames: int = 0


@dataclass
class _Loaded:
    frame_id: str
    pred: np.ndarray | None
    digest: bytes
    problems: list[str]


def load_prediction(sub: Submission, frame_id: str, grid: tuple[int, int, int]) -> tuple[np.ndarray | None,
                                                                                          bytes, list[str]]:
    source = sub.sources[frame_id]
    try:
        arr = sub.load_raw(frame_id, grid)  # the grid bounds what is read (header checked first)
    except SubmissionError as exc:
        return None, b"", exc.problems
    problems = check_prediction(arr, grid, source.describe())
    if problems:
        return None, b"", problems
    pred = normalise_prediction(arr)
    return pred, frame_digest(frame_id, pred), []


def _target_iterator(reader: DatasetReader, frame_ids: list[str]) -> Iterator[tuple[str, np.ndarray, bytes]]:
    """``(frame id, stored target, target digest)`` in order, through the ground-truth cache."""
    return iter_targets_with_digests(reader, frame_ids)


def evaluate(
    pred: str | Path | Submission,
    *,
    split: str,
    dataset: str | DatasetChoice | None = None,
    data_root: str | Path | None = None,
    protocols: str | Sequence[str] | None = None,
    partial: bool = False,
    workers: int = 1,
    shard: tuple[int, int] | None = None,
    progress: ProgressFn | None = None,
    breakdowns: bool = False,
    warn: Callable[[str], None] | None = None,
) -> list[Result]:
    """Score a submission; one result dict per protocol (schema: :mod:`occbench.results`).

    Args:
        pred: submission directory / HDF5 file, or an opened :class:`Submission`.
        split: split name or alias (``val`` is NYUv2's ``test``).
        dataset: registry name, or the :class:`DatasetChoice` of :func:`guess_dataset`; guessed from the
            submission when None. When the dataset was guessed and none of the predicted frames is in the
            split, the error says "pass --dataset" instead of listing every missing frame.
        data_root: ground-truth root; default: the dataset's environment variable.
        protocols: None (the dataset's default), ``"all"``, ``"a,b"`` or a list; the protocols the
            manifest declares must be among them.
        partial: score a root holding fewer frames than the protocol expects (result ``complete: false``);
            predictions for frames in none of the root's frame lists are then not scored, and ``warn`` is
            told how many (without ``partial`` they are errors).
        workers: threads reading predictions.
        shard: ``(index, count)``: score frames ``index::count`` of each frame list.
        progress: called as ``progress(done, total)`` after each frame.
        breakdowns: add ``result["breakdowns"]`` from :class:`occbench.evaluation.breakdowns.BreakdownAccumulator`.
        warn: called with one line per warning (the CLI prints ``warning: <line>``).

    Raises:
        SubmissionError: every problem of the submission, one line each.
        DataError: missing or incomplete ground truth.
        UsageError: unknown split, dataset or protocol, bad shard.
    """
    sub = pred if isinstance(pred, Submission) else open_submission(pred)
    choice = dataset if isinstance(dataset, DatasetChoice) else guess_dataset(sub, dataset)
    dataset = choice.name
    protos = resolve_protocols(dataset, protocols, sub)
    if shard is not None:
        index, count = shard
        if count < 1 or not 0 <= index < count:
            raise UsageError(f"shard {index}/{count}: need 0 <= index < count")
        if count > MAX_SHARD_COUNT:  # load_result refuses larger counts: never write a file it cannot read
            raise UsageError(f"shard {index}/{count}: at most {MAX_SHARD_COUNT} shards")
    for proto in protos:
        proto.resolve_split(split)  # unknown split -> UsageError before touching data
    check_manifest_split(sub, protos[0], split)
    reader, root = open_reader(dataset, data_root)
    runs = plan_runs(protos, split, reader, root, partial, shard,
                      lambda frames, name: refuse_wrong_guess(sub, choice, frames, name))
    grid: tuple[int, int, int] = tuple(protos[0].grid_shape)  # type: ignore[assignment]

    order: dict[str, None] = {}
    for run in runs:
        for fid in run.ids:
            order.setdefault(fid, None)
    union = list(order)
    all_full = set().union(*(set(r.full_ids) for r in runs))
    problems = list(sub.problems)
    problems.extend(check_coverage(sub, union, allowed_extra=all_full, ignore_extra=partial))
    present = [f for f in union if f in sub.sources]
    if partial and warn is not None:
        unlisted = sorted(set(sub.sources) - all_full)
        if unlisted:  # never silently: a typo'd id and a frame the partial root lacks look the same here
            shown = ", ".join(unlisted[:5]) + (", ..." if len(unlisted) > 5 else "")
            warn(f"{sub.root}: {len(unlisted)} predicted frame{'s' if len(unlisted) > 1 else ''} in no "
                 f"{runs[0].split} frame list of {root} {'were' if len(unlisted) > 1 else 'was'} not scored "
                 f"(--partial): {shown}")

    if breakdowns:
        for run in runs:
            run.breakdown = BreakdownAccumulator(run.protocol, reader)
    for run in runs:
        n = run.protocol.n_classes
        run.cms = np.zeros((len(run.ids), n, n), dtype=np.int64)
        run.position = {f: i for i, f in enumerate(run.ids)}
        run.digests = [b""] * len(run.ids)
        run.gt_digests = [b""] * len(run.ids)
        gs = run.protocol.grid_shape
        if gs[0] == gs[1]:
            run.axis_check = AxisOrderCheck(run.protocol)

    targets = _target_iterator(reader, present)

    def load(fid: str) -> _Loaded:
        p, d, probs = load_prediction(sub, fid, grid)
        return _Loaded(fid, p, d, probs)

    total = len(present)
    try:
        _score_all(ordered_map(load, present, workers), targets, runs, problems, reader, root, progress, total)
    finally:
        close_hdf5_handles()
    if problems:
        raise SubmissionError(problems)
    return [_build_result(run, dataset, shard) for run in runs]


def refuse_wrong_guess(sub: Submission, choice: DatasetChoice, split_frames: set[str], split: str) -> None:
    """A guessed dataset that holds none of the submission's frames: one line saying so, not one per frame."""
    if choice.guessed_because is None or not sub.sources or any(f in split_frames for f in sub.sources):
        return
    raise UsageError(f"{sub.root}: none of the {len(sub.sources)} predicted frames is in split {split} of "
                     f"dataset {choice.name}, which was guessed ({choice.guessed_because}); pass --dataset")


def _score_all(loaded: Iterator[_Loaded], targets: Iterator[tuple[str, np.ndarray, bytes]],
               runs: list[_ProtocolRun], problems: list[str], reader: DatasetReader, root: Path,
               progress: ProgressFn | None, total: int) -> None:
    """Consume the loaded frames in order: score valid ones, collect problems, report progress."""
    for done, item in enumerate(loaded, start=1):
        tid, target, target_digest = next(targets)
        if tid != item.frame_id:
            raise DataError(f"{root}: ground-truth cache returned frame {tid} for {item.frame_id}")
        if item.problems:
            problems.extend(item.problems)
        elif not problems:  # once the submission is known invalid, only validation continues
            _score_frame(runs, item, target, target_digest, reader)
        if progress is not None:
            progress(done, total)
    # run the iterator to its end: the cache publishes its entry after the last frame
    for tid, _, _ in targets:
        raise DataError(f"{root}: ground-truth cache returned an unrequested frame {tid}")


def check_manifest_split(sub: Submission, proto: Protocol, split: str) -> None:
    manifest_split = (sub.manifest or {}).get("split")
    if isinstance(manifest_split, str):
        try:
            wanted = proto.resolve_split(manifest_split).name
        except UsageError:
            wanted = manifest_split
        if wanted != proto.resolve_split(split).name:
            raise UsageError(f"{sub.root}: submission.json says split {manifest_split!r} but {split!r} was "
                             "requested")


def plan_runs(protos: list[Protocol], split: str, reader: DatasetReader, root: Path, partial: bool,
               shard: tuple[int, int] | None,
               check_guess: Callable[[set[str], str], None] | None = None) -> list[_ProtocolRun]:
    """One run per protocol: its frame list from the root (and this shard's part of it).

    ``check_guess(frames, split)`` runs once the lists are read, before their problems (counts) are raised,
    so a wrongly guessed dataset is reported as such rather than as a frame count.
    """
    runs: list[_ProtocolRun] = []
    problems: list[str] = []
    for proto in protos:
        spec = proto.resolve_split(split)
        try:
            full = list(reader.frame_ids(spec))
        except DataError as exc:
            problems.extend(exc.problems)
            continue
        if len(set(full)) != len(full):
            problems.append(f"{root}: the {proto.name} {spec.name} frame list names some frames twice")
        expected = spec.expected_frames
        if expected is not None and len(full) < expected and not partial:
            problems.append(f"{root}: holds {len(full)} of the {expected} {spec.name} frames protocol "
                            f"{proto.name} expects; pass --partial to score them anyway (result marked "
                            "incomplete)")
        elif expected is not None and len(full) > expected:
            problems.append(f"{root}: holds {len(full)} {spec.name} frames, more than the {expected} protocol "
                            f"{proto.name} expects")
        if not full:
            problems.append(f"{root}: no {spec.name} frames of protocol {proto.name} found")
        ids = full[shard[0]::shard[1]] if shard is not None else full
        runs.append(_ProtocolRun(protocol=proto, split=spec.name, full_ids=full, ids=ids))
    if check_guess is not None and runs:
        check_guess(set().union(*(set(r.full_ids) for r in runs)), runs[0].split)
    if problems:
        raise DataError(problems)
    return runs


def _score_frame(runs: list[_ProtocolRun], item: _Loaded, target: np.ndarray, target_digest: bytes,
                 reader: DatasetReader) -> None:
    assert item.pred is not None and target is not None  # noqa: S101 - internal invariant
    for run in runs:
        pos = run.position.get(item.frame_id)
        if pos is None:
            continue
        proto = run.protocol
        wants_gt = run.breakdown is not None or (run.axis_check is not None and run.axis_frames < AXIS_CHECK_FRAMES)
        try:
            if proto.gt_axes_transform is None and not wants_gt:
                # one kernel pass does prepare_gt's remap: for "as_empty" the predictions on unknown voxels
                # become the empty row (ISO: 255 -> 0), for "ignore" they are the masked voxels
                if target.shape != item.pred.shape:
                    raise DataError(f"{reader.target_origin(item.frame_id)}: target has shape {target.shape}, "
                                    f"expected {tuple(proto.grid_shape)} (protocol {proto.name})")
                cm, unknown = confusion_matrix_with_unknown(item.pred, target, n_classes=proto.n_classes,
                                                            ignore_id=proto.ignore_id)
                if proto.unknown_policy == "as_empty":
                    cm[proto.empty_id] += unknown
                else:
                    run.voxels_masked += int(unknown.sum())
                gt = None
            else:
                gt = proto.prepare_gt(target)
                if gt.shape != item.pred.shape:
                    raise DataError(f"{reader.target_origin(item.frame_id)}: target has shape {gt.shape} under "
                                    f"protocol {proto.name}, expected {tuple(proto.grid_shape)}")
                cm = confusion_matrix(item.pred, gt, n_classes=proto.n_classes, ignore_id=proto.ignore_id)
                run.voxels_masked += int(gt.size - cm.sum())
        except ValueError as exc:  # GT values outside the classes: the data, not the submission
            # named by its source file (the data, not the submission, is wrong)
            raise DataError(f"{reader.target_origin(item.frame_id)}: {exc}") from None
        assert run.cms is not None  # noqa: S101
        run.cms[pos] = cm
        run.digests[pos] = item.digest
        run.gt_digests[pos] = target_digest
        if gt is not None and run.breakdown is not None:
            run.breakdown.add(item.frame_id, item.pred, gt)
        if gt is not None and run.axis_check is not None and run.axis_frames < AXIS_CHECK_FRAMES:
            run.axis_check.add(item.pred, gt)
            run.axis_frames += 1


def _build_result(run: _ProtocolRun, dataset: str, shard: tuple[int, int] | None) -> Result:
    proto = run.protocol
    assert run.cms is not None  # noqa: S101
    cm = run.cms.sum(axis=0)
    expected = proto.splits[run.split].expected_frames
    n_expected = expected if expected is not None else len(run.full_ids)
    result: Result = {
        "schema_version": SCHEMA_VERSION,
        "occbench_version": __version__,
        "dataset": dataset,
        "split": run.split,
        "protocol": {**proto.summary(), "frames_hash": frame_list_hash(run.full_ids),
                     "fingerprint": proto.fingerprint(run.full_ids)},
        "complete": shard is None and len(run.full_ids) >= n_expected,
        "n_frames": len(run.ids),
        "n_frames_expected": n_expected,
        "shard": {"index": shard[0], "count": shard[1]} if shard is not None else None,
        **scores_dict(cm, proto.classes, empty_id=proto.empty_id, miou_classes=proto.miou_classes,
                      epsilon=proto.class_iou_epsilon),
        "voxels_scored": int(cm.sum()),
        "voxels_masked": run.voxels_masked,
        "predictions_digest": predictions_digest(run.digests),
        "gt_digest": gt_digest(run.gt_digests),
        "per_frame": {"frame_ids": list(run.ids), "scene_ids": [_scene_of(f) for f in run.ids],
                      "confusion": encode_frame_confusions(run.cms)},
        "checkpoint_selected_on_eval_split": proto.checkpoint_selected_on_eval_split,
    }
    if shard is not None:
        result["per_frame"]["frame_digests"] = encode_digests(run.digests)
        result["per_frame"]["gt_frame_digests"] = encode_digests(run.gt_digests)
    if run.breakdown is not None:
        result["breakdowns"] = run.breakdown.to_dict()
    if run.axis_check is not None:
        check = dict(run.axis_check.to_dict())
        check.setdefault("warning", run.axis_check.warning())
        result["axis_check"] = check
    return result


def _scene_of(frame_id: str) -> str:
    return frame_id.split("/", 1)[0] if "/" in frame_id else frame_id

