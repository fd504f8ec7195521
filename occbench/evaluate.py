"""Evaluation orchestration: protocol + ground-truth reader + submission -> result dicts. Prints nothing.

One pass over the predictions scores them under one or several protocols of a dataset
(``protocols="all"``): each frame's prediction is read and validated once (in a bounded thread pool, so
memory stays flat however large the split), its stored target is read once (through the ground-truth cache
when :mod:`occbench.datasets.cache` is available), and every protocol that lists the frame adds the frame's
12x12 confusion matrix (:func:`occbench.metrics.confusion_matrix`) of ``protocol.prepare_gt(target)``.
Split-level scores are then derived from the summed matrix, as MonoScene's ``SSCMetrics`` does
(protocols.md §2.6): counts are summed over frames, ratios taken once.

Every problem of the submission (layout, coverage, each frame's array) is collected and raised together as
one :class:`SubmissionError`; no result is returned for an invalid submission.

Sharding: ``shard=(i, n)`` scores frames ``i::n`` of each protocol's frame list; :func:`merge_results`
re-assembles the shards into the result an unsharded run gives, byte for byte (per-frame digests travel in
shard results as ``per_frame.frame_digests`` for that purpose).
"""

from __future__ import annotations

import base64
import concurrent.futures as cf
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from occbench import __version__
from occbench.datasets import DatasetReader, dataset_info, list_datasets, open_dataset, resolve_root
from occbench.errors import DataError, OccbenchError, ResultError, SubmissionError, UsageError
from occbench.metrics import confusion_matrix, confusion_matrix_with_unknown
from occbench.protocol import Protocol, frame_list_hash, load_protocol
from occbench.results import SCHEMA_VERSION, decode_frame_confusions, encode_frame_confusions, scores_dict
from occbench.results import verify_result
from occbench.submission import (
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


def infer_dataset(sub: Submission, dataset: str | None = None) -> str:
    """The dataset a submission is for: ``dataset`` if given, else the manifest's, else from its frames.

    Frame ids ``NYU0003_0000`` fit datasets with the NYUv2 grid (60, 36, 60); ``scene0000_00/00000`` fit the
    Occ-ScanNet grid (60, 60, 36). When several registered datasets fit, the one whose ground-truth root is
    configured wins; otherwise the choice is ambiguous.

    Raises:
        UsageError: unknown dataset, manifest conflict, or no / several fitting datasets.
    """
    manifest_ds = (sub.manifest or {}).get("dataset")
    if dataset is not None:
        dataset_info(dataset)  # unknown -> UsageError with suggestions
        if isinstance(manifest_ds, str) and manifest_ds != dataset:
            raise UsageError(f"{sub.root}: submission.json says dataset {manifest_ds!r} but {dataset!r} was "
                             "requested")
        return dataset
    if isinstance(manifest_ds, str):
        dataset_info(manifest_ds)
        return manifest_ds
    ids = list(sub.sources)
    if not ids:
        raise SubmissionError(f"{sub.root}: no prediction files found")
    with_scene = sum("/" in f for f in ids)
    if 0 < with_scene < len(ids):
        raise UsageError(f"{sub.root}: some frame ids have a scene folder and some do not; cannot tell the "
                         "dataset (pass --dataset)")
    grid = (60, 60, 36) if with_scene else (60, 36, 60)
    candidates = []
    for name in list_datasets():
        info = dataset_info(name)
        try:
            proto = load_protocol(info.default_protocol)
        except OccbenchError:
            continue
        if tuple(proto.grid_shape) == grid:
            candidates.append(name)
    if len(candidates) > 1:
        # a root counts only if it is configured or already there: guessing must never generate data
        configured = [c for c in candidates if resolve_root(c, None, generate=False) is not None]
        if len(configured) == 1:
            return configured[0]
    if len(candidates) != 1:
        style = "scene/frame" if with_scene else "NYUv2-style"
        fits = ", ".join(candidates) if candidates else "none"
        raise UsageError(f"{sub.root}: cannot tell the dataset from {style} frame ids (datasets that fit: "
                         f"{fits}); pass --dataset or put \"dataset\" in submission.json")
    return candidates[0]


def resolve_protocols(dataset: str, protocols: str | Sequence[str] | None,
                      manifest: dict[str, Any] | None = None) -> list[Protocol]:
    """The protocols to score with: the dataset's default, ``"all"``, a comma list, or names/paths.

    Raises:
        UsageError: unknown protocol, or one for another dataset.
    """
    info = dataset_info(dataset)
    if protocols is None and manifest and manifest.get("protocol") is not None:
        protocols = manifest["protocol"]
    if protocols is None:
        names: list[str] = [info.default_protocol]
    elif isinstance(protocols, str):
        names = list(info.protocols) if protocols == "all" else [p.strip() for p in protocols.split(",") if p.strip()]
    else:
        names = list(protocols)
    out: list[Protocol] = []
    for name in names:
        proto = load_protocol(name)
        if proto.dataset != dataset:
            raise UsageError(f"protocol {proto.name!r} scores dataset {proto.dataset!r}, not {dataset!r}")
        if proto.name not in {p.name for p in out}:
            out.append(proto)
    grids = {tuple(p.grid_shape) for p in out}
    if len(grids) > 1:
        raise UsageError(f"protocols {', '.join(p.name for p in out)} expect different grids; score them apart")
    return out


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
    target: np.ndarray | None


def _load_prediction(sub: Submission, frame_id: str, grid: tuple[int, int, int]) -> tuple[np.ndarray | None,
                                                                                          bytes, list[str]]:
    source = sub.sources[frame_id]
    try:
        arr = sub.load_raw(frame_id)
    except SubmissionError as exc:
        return None, b"", exc.problems
    problems = check_prediction(arr, grid, source.describe())
    if problems:
        return None, b"", problems
    pred = normalise_prediction(arr)
    return pred, frame_digest(frame_id, pred), []


def _target_iterator(reader: DatasetReader, frame_ids: list[str]) -> Iterator[tuple[str, np.ndarray]] | None:
    """The ground-truth cache's iterator when the cache module exists, else None (load per frame)."""
    try:
        from occbench.datasets.cache import iter_targets  # written by the data engineer
    except ImportError:
        return None
    return iter_targets(reader, frame_ids)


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
    dataset: str | None = None,
    data_root: str | Path | None = None,
    protocols: str | Sequence[str] | None = None,
    partial: bool = False,
    workers: int = 1,
    shard: tuple[int, int] | None = None,
    progress: ProgressFn | None = None,
    breakdowns: bool = False,
) -> list[dict[str, Any]]:
    """Score a submission; one result dict per protocol (schema: :mod:`occbench.results`).

    Args:
        pred: submission directory / HDF5 file, or an opened :class:`Submission`.
        split: split name or alias (``val`` is NYUv2's ``test``).
        dataset: registry name; inferred from the submission when None (:func:`infer_dataset`).
        data_root: ground-truth root; default: the dataset's environment variable.
        protocols: None (the dataset's default, or the manifest's), ``"all"``, ``"a,b"`` or a list.
        partial: score a root holding fewer frames than the protocol expects (result ``complete: false``);
            predictions for frames absent from the root are then ignored.
        workers: threads reading predictions.
        shard: ``(index, count)``: score frames ``index::count`` of each frame list.
        progress: called as ``progress(done, total)`` after each frame.
        breakdowns: add ``result["breakdowns"]`` from :class:`occbench.breakdowns.BreakdownAccumulator`.

    Raises:
        SubmissionError: every problem of the submission, one line each.
        DataError: missing or incomplete ground truth.
        UsageError: unknown split, dataset or protocol, bad shard.
    """
    sub = pred if isinstance(pred, Submission) else open_submission(pred)
    dataset = infer_dataset(sub, dataset)
    protos = resolve_protocols(dataset, protocols, sub.manifest)
    if shard is not None:
        index, count = shard
        if count < 1 or not 0 <= index < count:
            raise UsageError(f"shard {index}/{count}: need 0 <= index < count")
    for proto in protos:
        proto.resolve_split(split)  # unknown split -> UsageError before touching data
    _check_manifest_split(sub, protos[0], split)
    reader, root = _open_reader(dataset, data_root)
    runs = _plan_runs(protos, split, reader, root, partial, shard)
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

    if breakdowns:
        try:
            from occbench.breakdowns import BreakdownAccumulator
        except ImportError:
            raise UsageError("breakdowns are unavailable (occbench.breakdowns is not installed)") from None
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
        gs = run.protocol.grid_shape
        if AxisOrderCheck is not None and gs[0] == gs[1]:
            run.axis_check = AxisOrderCheck(run.protocol)

    targets = _target_iterator(reader, present)

    def load(fid: str) -> _Loaded:
        p, d, probs = _load_prediction(sub, fid, grid)
        target = reader.load_target(fid) if targets is None and p is not None else None
        return _Loaded(fid, p, d, probs, target)

    total = len(present)
    try:
        _score_all(ordered_map(load, present, workers), targets, runs, problems, root, progress, total)
    finally:
        close_hdf5_handles()
    if problems:
        raise SubmissionError(problems)
    return [_build_result(run, dataset, shard) for run in runs]


def _score_all(loaded: Iterator[_Loaded], targets: Iterator[tuple[str, np.ndarray]] | None,
               runs: list[_ProtocolRun], problems: list[str], root: Path, progress: ProgressFn | None,
               total: int) -> None:
    """Consume the loaded frames in order: score valid ones, collect problems, report progress."""
    for done, item in enumerate(loaded, start=1):
        target = item.target
        if targets is not None:
            tid, target = next(targets)
            if tid != item.frame_id:
                raise DataError(f"{root}: ground-truth cache returned frame {tid} for {item.frame_id}")
        if item.problems:
            problems.extend(item.problems)
        elif not problems:  # once the submission is known invalid, only validation continues
            _score_frame(runs, item, target, root)
        if progress is not None:
            progress(done, total)
    if targets is not None:
        # run the iterator to its end: the cache publishes its entry after the last frame
        for tid, _ in targets:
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
               shard: tuple[int, int] | None) -> list[_ProtocolRun]:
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
    if problems:
        raise DataError(problems)
    return runs


def _score_frame(runs: list[_ProtocolRun], item: _Loaded, target: np.ndarray | None, root: Path) -> None:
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
                    raise DataError(f"{root}: target of frame {item.frame_id} has shape {target.shape}, "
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
                    raise DataError(f"{root}: target of frame {item.frame_id} has shape {gt.shape} under "
                                    f"protocol {proto.name}, expected {tuple(proto.grid_shape)}")
                cm = confusion_matrix(item.pred, gt, n_classes=proto.n_classes, ignore_id=proto.ignore_id)
                run.voxels_masked += int(gt.size - cm.sum())
        except ValueError as exc:  # GT values outside the classes: the data, not the submission
            raise DataError(f"{root}: frame {item.frame_id}: {exc}") from None
        assert run.cms is not None  # noqa: S101
        run.cms[pos] = cm
        run.digests[pos] = item.digest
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
        "per_frame": {"frame_ids": list(run.ids), "scene_ids": [_scene_of(f) for f in run.ids],
                      "confusion": encode_frame_confusions(run.cms)},
        "checkpoint_selected_on_eval_split": proto.checkpoint_selected_on_eval_split,
    }
    if shard is not None:
        result["per_frame"]["frame_digests"] = base64.b64encode(b"".join(run.digests)).decode("ascii")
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


def merge_results(results: Sequence[dict[str, Any]], origins: Sequence[str] | None = None) -> dict[str, Any]:
    """Merge the shard results of one evaluation into the result an unsharded run gives.

    Checks: all are shards of the same count, of the same dataset, split, protocol and fingerprint; every
    shard index appears exactly once; frames are disjoint and each shard holds frames ``index::count`` of
    the frame list. Matrices are summed and every number re-derived.

    Raises:
        ResultError: one line per inconsistency.
    """
    origins = list(origins) if origins is not None else [f"<result {i}>" for i in range(len(results))]
    if not results:
        raise ResultError("nothing to merge")
    problems: list[str] = []
    for res, origin in zip(results, origins, strict=True):
        if not res.get("shard"):
            problems.append(f"{origin}: not a shard result (no shard field)")
        if "frame_digests" not in res.get("per_frame", {}):
            problems.append(f"{origin}: per_frame.frame_digests missing; re-run the shard with this occbench")
        problems.extend(verify_result(res, origin))
    if problems:
        raise ResultError(problems)
    first, first_origin = results[0], origins[0]
    count = int(first["shard"]["count"])
    by_index: dict[int, tuple[dict[str, Any], str]] = {}
    for res, origin in zip(results, origins, strict=True):
        for key in ("dataset", "split", "n_frames_expected", "checkpoint_selected_on_eval_split", "protocol"):
            if res.get(key) != first.get(key):
                problems.append(f"{origin}: {key} {res.get(key)!r} differs from {first_origin} ({first.get(key)!r})")
        if int(res["shard"]["count"]) != count:
            problems.append(f"{origin}: shard count {res['shard']['count']} differs from {first_origin} ({count})")
        index = int(res["shard"]["index"])
        if index in by_index:
            problems.append(f"{origin}: shard {index}/{count} given twice (also {by_index[index][1]})")
        by_index[index] = (res, origin)
    missing = sorted(set(range(count)) - set(by_index))
    if missing:
        problems.append(f"shards {', '.join(f'{i}/{count}' for i in missing)} missing")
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
    for index, (res, _) in enumerate(shards):
        pf = res["per_frame"]
        n = len(pf["frame_ids"])
        shard_cms = decode_frame_confusions(pf["confusion"], n, n_classes)
        raw = base64.b64decode(pf["frame_digests"])
        for j in range(n):
            k = index + j * count
            frame_ids[k] = pf["frame_ids"][j]
            scene_ids[k] = pf["scene_ids"][j]
            cms[k] = shard_cms[j]
            digests[k] = raw[32 * j: 32 * (j + 1)]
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
        "voxels_masked": int(sum(int(r["voxels_masked"]) for r, _ in shards)),
        "predictions_digest": predictions_digest(digests),
        "per_frame": {"frame_ids": frame_ids, "scene_ids": scene_ids, "confusion": encode_frame_confusions(cms)},
        "checkpoint_selected_on_eval_split": first["checkpoint_selected_on_eval_split"],
    }
    with_breakdowns = [("breakdowns" in r) for r, _ in shards]
    if all(with_breakdowns):
        from occbench.breakdowns import merge_breakdowns
        from occbench.protocol import load_protocol

        merged["breakdowns"] = merge_breakdowns([r["breakdowns"] for r, _ in shards],
                                                load_protocol(first["protocol"]["name"]),
                                                [o for _, o in shards])
    elif any(with_breakdowns):
        raise ResultError("some shards carry breakdowns and some do not; run every shard with --breakdowns "
                          "or none")
    return merged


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
    dataset: str | None = None,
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
    dataset = infer_dataset(sub, dataset)
    protos = resolve_protocols(dataset, protocols, sub.manifest)
    grid: tuple[int, int, int] = tuple(protos[0].grid_shape)  # type: ignore[assignment]
    problems = list(sub.problems)
    frames = sub.frame_ids()
    coverage = "not checked (no split given)"
    if split is not None:
        for proto in protos:
            proto.resolve_split(split)
        _check_manifest_split(sub, protos[0], split)
        reader, root = _open_reader(dataset, data_root)
        runs = _plan_runs(protos, split, reader, root, partial=True, shard=None)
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
