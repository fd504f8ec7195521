"""Evaluation orchestration: protocol + ground-truth reader + submission -> result dicts. Prints nothing.

One pass over the predictions scores them under one or several protocols of a dataset
(``protocols="all"``): each frame's prediction is read and validated once (in a bounded thread pool, so
memory stays flat however large the split), its stored target is read once (through the ground-truth cache,
:func:`occbench.datasets.cache.iter_targets_with_digests`, which also gives the target's SHA-256 digest:
the result's ``gt_digest`` records which ground truth was scored), and every protocol that lists the frame
adds the frame's 12x12 confusion matrix (:func:`occbench.metrics.confusion_matrix`) of
``protocol.prepare_gt(target)``.
Split-level scores are then derived from the summed matrix, as MonoScene's ``SSCMetrics`` does
(protocols.md §2.6): counts are summed over frames, ratios taken once.

Every problem of the submission (layout, coverage, each frame's array) is collected and raised together as
one :class:`SubmissionError`; no result is returned for an invalid submission.

Sharding: ``shard=(i, n)`` scores frames ``i::n`` of each protocol's frame list; :func:`merge_results`
re-assembles the shards into the result an unsharded run gives, byte for byte (per-frame digests travel in
shard results as ``per_frame.frame_digests`` and ``per_frame.gt_frame_digests`` for that purpose).

The dataset, when not given, is guessed from the frame ids (:func:`guess_dataset`); a guess says why, and a
guessed dataset holding none of the submission's frames is one "pass --dataset" error. The protocol is the
one given, else the dataset's default (:func:`resolve_protocols`). What a submission's ``submission.json``
declares (dataset, protocol, split) is checked against these, never used to choose them: the scoring rules
come from the person running the evaluation.
"""

from __future__ import annotations

import concurrent.futures as cf
import itertools
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from occbench import __version__
from occbench.datasets import DatasetReader, dataset_info, list_datasets, open_dataset, resolve_root
from occbench.errors import DataError, OccbenchError, ResultError, SubmissionError, UsageError, printable
from occbench.metrics import confusion_matrix, confusion_matrix_with_unknown
from occbench.protocol import Protocol, frame_list_hash, load_protocol
from occbench.result_schema import MAX_SHARD_COUNT, result_schema_problems
from occbench.results import (
    SCHEMA_VERSION,
    decode_digests,
    decode_frame_confusions,
    encode_digests,
    encode_frame_confusions,
    gt_digest,
    scores_dict,
    verify_result,
)
from occbench.submissions.scan import (
    MANIFEST_FILE,
    Submission,
    check_coverage,
    close_hdf5_handles,
    check_prediction,
    frame_digest,
    normalise_prediction,
    open_submission,
    predictions_digest,
)

ProgressFn = Callable[[int, int], None]
T = TypeVar("T")
R = TypeVar("R")

#: AxisOrderCheck sees at most this many frames (it projects / compares whole grids)
AXIS_CHECK_FRAMES = 64


# ------------------------------------------------------------------------------------ dataset inference


@dataclass(frozen=True)
class DatasetChoice:
    """The dataset a submission is scored against and, when it was guessed, why (:func:`guess_dataset`)."""

    name: str
    #: None when the dataset was given (``--dataset``); else the reason of the guess
    guessed_because: str | None = None

    def note(self) -> str | None:
        """The line the CLI prints first when the dataset was guessed, else None."""
        if self.guessed_because is None:
            return None
        return f"dataset {self.name} (guessed: {self.guessed_because}; pass --dataset to choose another)"


def infer_dataset(sub: Submission, dataset: str | None = None) -> str:
    """The dataset a submission is for (:func:`guess_dataset`), by name."""
    return guess_dataset(sub, dataset).name


def _root_variable_set(name: str) -> bool:
    return bool(os.environ.get(dataset_info(name).root_env))


def _default_data_exists(name: str) -> bool:
    """True for a synthetic dataset whose generated default data is already there (never generates)."""
    info = dataset_info(name)
    if not info.synthetic:
        return False
    try:
        from occbench.synth import default_root

        default_root(name, generate=False)
    except OccbenchError:
        return False
    return True


def guess_dataset(sub: Submission, dataset: str | None = None) -> DatasetChoice:
    """The dataset a submission is scored against: ``dataset`` if given, else a guess from its frames.

    Frame ids ``NYU0003_0000`` fit datasets with the NYUv2 grid (60, 36, 60); ``scene0000_00/00000`` fit the
    Occ-ScanNet grid (60, 60, 36). When several registered datasets fit, the guess goes by what is there,
    in this order: (1) the datasets whose root variable (``OCCBENCH_OCCSCANNET_ROOT`` ...) is set; (2) the
    synthetic datasets whose generated default data exists. The first of these tiers that is not empty
    must hold exactly one dataset: a real dataset whose variable is set therefore always wins over the
    synthetic default, and two set variables are ambiguous. Guessing never generates data.

    The manifest's ``dataset`` never chooses (the person running the evaluation does): it is checked
    against the dataset given or guessed (:func:`check_declared_dataset`).

    Raises:
        UsageError: unknown dataset, a manifest declaring another dataset, or no / several fitting datasets.
    """
    if dataset is not None:
        dataset_info(dataset)  # unknown -> UsageError with suggestions
        check_declared_dataset(sub, dataset, "--dataset")
        return DatasetChoice(dataset)
    choice = _guess_from_frames(sub)
    check_declared_dataset(sub, choice.name, "guessed from the frame ids")
    return choice


def declared_where(sub: Submission) -> str:
    """The manifest named in messages: ``<dir>/submission.json`` or ``<file.h5>:@submission.json``."""
    return sub.manifest_where or str(Path(sub.root) / MANIFEST_FILE)


def check_declared_dataset(sub: Submission, dataset: str, source: str) -> None:
    """Refuse a manifest whose ``dataset`` is not ``dataset`` (which came from ``source``: ``--dataset`` or
    the guess), with the hint to pass ``--dataset`` when the declared one is wanted."""
    declared = (sub.manifest or {}).get("dataset")
    if isinstance(declared, str) and declared != dataset:
        shown = printable(declared)[:80]
        raise UsageError(f"{declared_where(sub)}: declares dataset {shown!r} but this evaluation uses {dataset!r} "
                         f"({source}); pass --dataset {shown} to score against the dataset it declares")


def _guess_from_frames(sub: Submission) -> DatasetChoice:
    """The dataset the frame ids fit (:func:`guess_dataset`)."""
    ids = list(sub.sources)
    if not ids:
        raise SubmissionError(f"{sub.root}: no prediction files found")
    with_scene = sum("/" in f for f in ids)
    if 0 < with_scene < len(ids):
        raise UsageError(f"{sub.root}: some frame ids have a scene folder and some do not; cannot tell the "
                         "dataset (pass --dataset)")
    grid = (60, 60, 36) if with_scene else (60, 36, 60)
    style = "scene/frame" if with_scene else "NYUv2-style"
    ids_like = "scene/frame ids (scene0000_00/00000)" if with_scene else "NYUv2-style ids (NYU0003_0000)"
    candidates = []
    for name in list_datasets():
        info = dataset_info(name)
        try:
            proto = load_protocol(info.default_protocol)
        except OccbenchError:
            continue
        if tuple(proto.grid_shape) == grid:
            candidates.append(name)
    fits = ", ".join(candidates) if candidates else "none"
    if len(candidates) == 1:
        return DatasetChoice(candidates[0], f"the only registered dataset for {ids_like}")
    if candidates:
        with_variable = [c for c in candidates if _root_variable_set(c)]
        if len(with_variable) == 1:
            name = with_variable[0]
            return DatasetChoice(name, f"{ids_like} fit {fits}; only {dataset_info(name).root_env} is set")
        if not with_variable:
            generated = [c for c in candidates if _default_data_exists(c)]
            if len(generated) == 1:
                return DatasetChoice(generated[0], f"{ids_like} fit {fits}; no root variable is set and "
                                                   f"only {generated[0]} has data here (its generated default)")
        else:
            fits += f" (root variables set: {', '.join(dataset_info(c).root_env for c in with_variable)})"
    declared = (sub.manifest or {}).get("dataset")
    hint = f" (submission.json declares {printable(declared)[:80]!r})" if isinstance(declared, str) else ""
    raise UsageError(f"{sub.root}: cannot tell the dataset from {style} frame ids (datasets that fit: "
                     f"{fits}); pass --dataset{hint}")


def resolve_protocols(dataset: str, protocols: str | Sequence[str] | None,
                      submission: Submission | None = None) -> list[Protocol]:
    """The protocols to score with: the dataset's default, ``"all"``, a comma list, or names/paths.

    ``protocols`` comes from the person running the command and may name protocol files. The submission's
    manifest never chooses: the protocols it declares (``protocol``: registered names only) must be among
    those used (:func:`check_declared_protocols`).

    Raises:
        UsageError: unknown protocol, one for another dataset, or a manifest declaring a protocol not used.
    """
    info = dataset_info(dataset)
    if protocols is None:
        names: list[str] = [info.default_protocol]
    elif isinstance(protocols, str):
        names = list(info.protocols) if protocols == "all" else [p.strip() for p in protocols.split(",") if p.strip()]
    else:
        names = list(protocols)
    out: list[Protocol] = []
    for name in names:
        proto = load_protocol(name, allow_path=True)
        if proto.dataset != dataset:
            raise UsageError(f"protocol {proto.name!r} scores dataset {proto.dataset!r}, not {dataset!r}")
        if proto.name not in {p.name for p in out}:
            out.append(proto)
    grids = {tuple(p.grid_shape) for p in out}
    if len(grids) > 1:
        raise UsageError(f"protocols {', '.join(p.name for p in out)} expect different grids; score them apart")
    if submission is not None:
        check_declared_protocols(submission, dataset, out,
                                 "--protocol" if protocols is not None else f"the default of dataset {dataset}")
    return out


def check_declared_protocols(sub: Submission, dataset: str, used: Sequence[Protocol], source: str) -> None:
    """Refuse a manifest declaring a protocol (``protocol``: a name, an id, a comma list, a list or ``all``)
    that this evaluation does not use (``used`` came from ``source``: ``--protocol`` or the dataset's
    default). Scoring under more protocols than declared (``--protocol all``) is fine; a declared protocol
    left out means submitter and operator disagree about the rules, which is refused rather than resolved
    either way (the operator passes the declared one, or the submitter fixes the manifest)."""
    value = (sub.manifest or {}).get("protocol")
    if value is None:
        return
    parts = value if isinstance(value, list) else [p.strip() for p in str(value).split(",") if p.strip()]
    declared: list[str] = []
    for part in parts:
        if part == "all":
            declared.extend(load_protocol(n, allow_path=True).name for n in dataset_info(dataset).protocols)
        else:
            declared.append(load_protocol(str(part)).name)  # registered only (checked when the manifest was read)
    used_names = [p.name for p in used]
    if all(name in used_names for name in declared):
        return
    shown = printable(",".join(str(p) for p in parts))[:120]
    uses = ", ".join(repr(n) for n in used_names)
    raise UsageError(f"{declared_where(sub)}: declares protocol {shown!r} but this evaluation uses {uses} "
                     f"({source}); pass --protocol {shown} to score under the protocol it declares")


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


def _load_prediction(sub: Submission, frame_id: str, grid: tuple[int, int, int]) -> tuple[np.ndarray | None,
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
    from occbench.datasets.cache import iter_targets_with_digests

    return iter_targets_with_digests(reader, frame_ids)


def _open_reader(dataset: str, data_root: str | Path | None) -> tuple[DatasetReader, Path]:
    root = resolve_root(dataset, data_root)
    if root is None:
        env = dataset_info(dataset).root_env
        raise DataError(f"no ground-truth root for dataset {dataset!r}: pass --data-root or set {env}")
    if not root.exists():
        raise DataError(f"{root}: ground-truth root not found")
    if not root.is_dir():
        raise DataError(f"{root}: ground-truth root is not a directory")
    return open_dataset(dataset, root), root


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
) -> list[dict[str, Any]]:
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
    _check_manifest_split(sub, protos[0], split)
    reader, root = _open_reader(dataset, data_root)
    runs = _plan_runs(protos, split, reader, root, partial, shard,
                      lambda frames, name: _refuse_wrong_guess(sub, choice, frames, name))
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
        try:
            from occbench.evaluation.breakdowns import BreakdownAccumulator
        except ImportError:
            raise UsageError("breakdowns are unavailable (occbench.evaluation.breakdowns is not installed)") from None
        for run in runs:
            run.breakdown = BreakdownAccumulator(run.protocol, reader)
    try:
        from occbench.stats import AxisOrderCheck
    except ImportError:
        AxisOrderCheck = None  # noqa: N806 - optional hook class
    for run in runs:
        n = run.protocol.n_classes
        run.cms = np.zeros((len(run.ids), n, n), dtype=np.int64)
        run.position = {f: i for i, f in enumerate(run.ids)}
        run.digests = [b""] * len(run.ids)
        run.gt_digests = [b""] * len(run.ids)
        gs = run.protocol.grid_shape
        if AxisOrderCheck is not None and gs[0] == gs[1]:
            run.axis_check = AxisOrderCheck(run.protocol)

    targets = _target_iterator(reader, present)

    def load(fid: str) -> _Loaded:
        p, d, probs = _load_prediction(sub, fid, grid)
        return _Loaded(fid, p, d, probs)

    total = len(present)
    try:
        _score_all(ordered_map(load, present, workers), targets, runs, problems, reader, root, progress, total)
    finally:
        close_hdf5_handles()
    if problems:
        raise SubmissionError(problems)
    return [_build_result(run, dataset, shard) for run in runs]


def _refuse_wrong_guess(sub: Submission, choice: DatasetChoice, split_frames: set[str], split: str) -> None:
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


def _check_manifest_split(sub: Submission, proto: Protocol, split: str) -> None:
    manifest_split = (sub.manifest or {}).get("split")
    if isinstance(manifest_split, str):
        try:
            wanted = proto.resolve_split(manifest_split).name
        except UsageError:
            wanted = manifest_split
        if wanted != proto.resolve_split(split).name:
            raise UsageError(f"{sub.root}: submission.json says split {manifest_split!r} but {split!r} was "
                             "requested")


def _plan_runs(protos: list[Protocol], split: str, reader: DatasetReader, root: Path, partial: bool,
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


def _build_result(run: _ProtocolRun, dataset: str, shard: tuple[int, int] | None) -> dict[str, Any]:
    proto = run.protocol
    assert run.cms is not None  # noqa: S101
    cm = run.cms.sum(axis=0)
    expected = proto.splits[run.split].expected_frames
    n_expected = expected if expected is not None else len(run.full_ids)
    result: dict[str, Any] = {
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


def add_confidence_intervals(result: dict[str, Any], *, n_resamples: int = 10000, seed: int = 0,
                             level: float = 0.95) -> dict[str, Any]:
    """Add ``result["ci"]`` from :func:`occbench.stats.bootstrap_ci` over the stored per-frame matrices.

    Raises:
        UsageError: the statistics module is unavailable.
    """
    try:
        from occbench.stats import bootstrap_ci
    except ImportError:
        raise UsageError("confidence intervals are unavailable (occbench.stats is not installed)") from None
    per_frame = result["per_frame"]
    cms = decode_frame_confusions(per_frame["confusion"], len(per_frame["frame_ids"]))
    result["ci"] = bootstrap_ci(cms, per_frame["scene_ids"], n_resamples=n_resamples, seed=seed, level=level)
    return result


# ------------------------------------------------------------------------------------------------- merge


#: top-level fields a shard must carry for merge_results (eval writes them all)
_MERGED_FIELDS = ("dataset", "split", "n_frames_expected", "checkpoint_selected_on_eval_split", "voxels_masked",
                  "per_class_iou", "per_frame")
#: missing shard indices named in merge's message
_MISSING_SHOWN = 10


def merge_results(results: Sequence[dict[str, Any]], origins: Sequence[str] | None = None) -> dict[str, Any]:
    """Merge the shard results of one evaluation into the result an unsharded run gives.

    Checks: all are shards of the same count, of the same dataset, split, protocol and fingerprint; every
    shard index appears exactly once; frames are disjoint and each shard holds frames ``index::count`` of
    the frame list; each shard's ``gt_digest`` follows from its per-frame ground-truth digests. Matrices
    are summed and every number re-derived, the digests combined in frame order. (Shards cover disjoint
    frames, so whether they were scored against the same ground truth can only be told against the data:
    :func:`ground_truth_problems`, which ``occbench merge`` runs when the data are there.)

    Raises:
        ResultError: one line per inconsistency.
    """
    origins = list(origins) if origins is not None else [f"<result {i}>" for i in range(len(results))]
    if not results:
        raise ResultError("nothing to merge")
    problems: list[str] = []
    for res, origin in zip(results, origins, strict=True):
        malformed = result_schema_problems(res, origin)
        if malformed:  # the checks below read these fields
            problems.extend(malformed)
            continue
        if not res.get("shard"):
            problems.append(f"{origin}: not a shard result (no shard field)")
        absent = [key for key in _MERGED_FIELDS if res.get(key) is None]
        if absent:
            problems.append(f"{origin}: {', '.join(absent)} missing; re-run the shard with this occbench")
        per_frame = res.get("per_frame") or {}
        if per_frame and "scene_ids" not in per_frame:
            problems.append(f"{origin}: per_frame.scene_ids missing; re-run the shard with this occbench")
        if per_frame and "frame_digests" not in per_frame:
            problems.append(f"{origin}: per_frame.frame_digests missing; re-run the shard with this occbench")
        elif per_frame and "gt_frame_digests" not in per_frame:
            problems.append(f"{origin}: no ground-truth digests (a schema-{res.get('schema_version')} shard); "
                            "re-run the shard with this occbench")
        problems.extend(verify_result(res, origin))
        if isinstance(res.get("protocol"), dict) and res["protocol"].get("registered") is False:
            # its scoring rules came from a protocol file merge has not been given: never re-derive the
            # scores under other (MonoScene's) constants
            problems.append(f"{origin}: scored under an unregistered protocol file "
                            f"({res['protocol'].get('name')!r}); merge takes shards of registered protocols only")
    if problems:
        raise ResultError(problems)
    first, first_origin = results[0], origins[0]
    # count and index are integers with 0 <= index < count <= MAX_SHARD_COUNT (result_schema_problems)
    count = first["shard"]["count"]
    by_index: dict[int, tuple[dict[str, Any], str]] = {}
    for res, origin in zip(results, origins, strict=True):
        for key in ("dataset", "split", "n_frames_expected", "checkpoint_selected_on_eval_split", "protocol"):
            if res.get(key) != first.get(key):
                problems.append(f"{origin}: {key} {res.get(key)!r} differs from {first_origin} ({first.get(key)!r})")
        if res["shard"]["count"] != count:
            problems.append(f"{origin}: shard count {res['shard']['count']} differs from {first_origin} ({count})")
            continue
        index = res["shard"]["index"]
        if index in by_index:
            problems.append(f"{origin}: shard {index}/{count} given twice (also {by_index[index][1]})")
        by_index[index] = (res, origin)
    if len(by_index) < count:
        # named from a lazy walk of range(count): a large declared count allocates nothing
        shown = list(itertools.islice((i for i in range(count) if i not in by_index), _MISSING_SHOWN))
        more = count - len(by_index) - len(shown)
        problems.append(f"shards {', '.join(f'{i}/{count}' for i in shown)}"
                        f"{f' and {more} more' if more else ''} missing")
    if problems:
        raise ResultError(problems)
    shards = [by_index[i] for i in range(count)]
    seen: dict[str, str] = {}
    for res, origin in shards:
        for fid in res["per_frame"]["frame_ids"]:
            if fid in seen:
                problems.append(f"{origin}: frame {fid} also in {seen[fid]}")
            seen[fid] = origin
    n_total = sum(len(r["per_frame"]["frame_ids"]) for r, _ in shards)
    for index, (res, origin) in enumerate(shards):
        want = len(range(index, n_total, count))
        if len(res["per_frame"]["frame_ids"]) != want:
            problems.append(f"{origin}: shard {index}/{count} holds {len(res['per_frame']['frame_ids'])} frames, "
                            f"expected {want} of {n_total}")
    if problems:
        raise ResultError(problems)
    frame_ids: list[str] = [""] * n_total
    scene_ids: list[str] = [""] * n_total
    n_classes = len(first["confusion_matrix"])
    cms = np.zeros((n_total, n_classes, n_classes), dtype=np.int64)
    digests: list[bytes] = [b""] * n_total
    gt_digests: list[bytes] = [b""] * n_total
    for index, (res, origin) in enumerate(shards):
        pf = res["per_frame"]
        n = len(pf["frame_ids"])
        shard_cms = decode_frame_confusions(pf["confusion"], n, n_classes)
        try:
            raw = decode_digests(pf["frame_digests"], n)
        except ResultError as exc:
            raise ResultError(f"{origin}: per_frame.frame_digests: {exc.problems[0]}") from None
        raw_gt = decode_digests(pf["gt_frame_digests"], n)  # checked by verify_result above
        for j in range(n):
            k = index + j * count
            frame_ids[k] = pf["frame_ids"][j]
            scene_ids[k] = pf["scene_ids"][j]
            cms[k] = shard_cms[j]
            digests[k] = raw[j]
            gt_digests[k] = raw_gt[j]
    if frame_list_hash(frame_ids) != first["protocol"]["frames_hash"]:
        raise ResultError(f"{first_origin}: the merged frames do not form the frame list the shards were cut "
                          "from (frames_hash differs)")
    proto = load_protocol_for_result(first)
    cm = cms.sum(axis=0)
    merged: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "occbench_version": __version__,
        "dataset": first["dataset"],
        "split": first["split"],
        "protocol": first["protocol"],
        "complete": n_total >= int(first["n_frames_expected"]),
        "n_frames": n_total,
        "n_frames_expected": first["n_frames_expected"],
        "shard": None,
        **scores_dict(cm, proto["classes"], empty_id=proto["empty_id"],
                      miou_classes=proto["miou_classes"], epsilon=proto["epsilon"]),
        "voxels_scored": int(cm.sum()),
        "voxels_masked": sum(r["voxels_masked"] for r, _ in shards),
        "predictions_digest": predictions_digest(digests),
        "gt_digest": gt_digest(gt_digests),
        "per_frame": {"frame_ids": frame_ids, "scene_ids": scene_ids, "confusion": encode_frame_confusions(cms)},
        "checkpoint_selected_on_eval_split": first["checkpoint_selected_on_eval_split"],
    }
    with_breakdowns = [("breakdowns" in r) for r, _ in shards]
    if all(with_breakdowns):
        from occbench.evaluation.breakdowns import merge_breakdowns
        from occbench.protocol import load_protocol

        merged["breakdowns"] = merge_breakdowns([r["breakdowns"] for r, _ in shards],
                                                load_protocol(first["protocol"]["name"]),
                                                [o for _, o in shards])
    elif any(with_breakdowns):
        raise ResultError("some shards carry breakdowns and some do not; run every shard with --breakdowns "
                          "or none")
    return merged


def ground_truth_problems(result: dict[str, Any], origin: str, data_root: str | Path) -> list[str]:
    """Whether a result was scored against the ground truth at ``data_root`` as it is now (empty list: yes).

    Recomputes the per-frame target digests of the result's frames (through the ground-truth cache, so a
    warm check costs a read of the packed targets) and compares them with the result's ``gt_digest`` (for a
    shard, frame by frame, naming the frames that differ). A result without a digest (schema 1) is one
    problem line.
    """
    from occbench.datasets.cache import target_digests

    recorded = result.get("gt_digest")
    if not isinstance(recorded, str):
        return [f"{origin}: carries no ground-truth digest (schema {result.get('schema_version')}); "
                "re-evaluate it with this occbench"]
    frame_ids = list((result.get("per_frame") or {}).get("frame_ids") or [])
    root = Path(data_root)
    reader, _ = _open_reader(str(result.get("dataset")), root)
    try:
        current = target_digests(reader, frame_ids)
    except DataError as exc:
        return [f"{origin}: its frames cannot be read from the ground truth at {root} ({exc.problems[0]})"]
    if gt_digest(current) == recorded:
        return []
    differing: list[str] = []
    blob = (result.get("per_frame") or {}).get("gt_frame_digests")
    if isinstance(blob, str):
        try:
            per_frame = decode_digests(blob, len(frame_ids))
            differing = [f for f, a, b in zip(frame_ids, per_frame, current, strict=True) if a != b]
        except ResultError:
            differing = []
    where = (f" (frames {', '.join(differing[:5])}{', ...' if len(differing) > 5 else ''})" if differing else "")
    return [f"{origin}: scored against other ground truth than the data at {root} now holds: gt_digest differs"
            f"{where}; re-evaluate it"]


def load_protocol_for_result(result: dict[str, Any]) -> dict[str, Any]:
    """Scoring constants of a result's protocol: the shipped protocol with the same id and semantics hash,
    else MonoScene's (class-id order of the canonical names, empty 0, mIoU over 1..11, eps 1e-5).

    A result read back from JSON has its ``per_class_iou`` keys sorted, so the class order cannot come from it.
    """
    from occbench.labels import CLASS_NAMES
    from occbench.protocol import list_protocols

    for proto in map(load_protocol, list_protocols()):
        if proto.id == result["protocol"]["id"] and proto.semantics_hash() == result["protocol"]["semantics_hash"]:
            return {"classes": proto.classes, "empty_id": proto.empty_id, "miou_classes": proto.miou_classes,
                    "epsilon": proto.class_iou_epsilon}
    names = set(result["per_class_iou"])
    if names != set(CLASS_NAMES):
        raise ResultError(f"protocol {result['protocol']['id']!r} is not shipped and its classes are not the "
                          "canonical 12; cannot re-derive its scores")
    return {"classes": CLASS_NAMES, "empty_id": 0, "miou_classes": tuple(range(1, 12)), "epsilon": 1e-5}


# -------------------------------------------------------------------------------------------- validation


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
        _check_manifest_split(sub, protos[0], split)
        reader, root = _open_reader(dataset, data_root)
        runs = _plan_runs(protos, split, reader, root, partial=True, shard=None,
                          check_guess=lambda frames, name: _refuse_wrong_guess(sub, choice, frames, name))
        expected: dict[str, None] = {}
        for run in runs:
            for fid in run.full_ids:
                expected.setdefault(fid, None)
        problems.extend(check_coverage(sub, list(expected)))
        frames = [f for f in expected if f in sub.sources]
        coverage = f"{len(frames)} of {len(expected)} frames of split {runs[0].split}"

    def check(fid: str) -> list[str]:
        return _load_prediction(sub, fid, grid)[2]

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
