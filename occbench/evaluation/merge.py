"""``occbench merge``: the shard results of one evaluation (``eval --shard i/N``) into the result an unsharded run
gives, byte for byte. Matrices are summed, every score re-derived, the split digests recomputed from the per-frame
digests the shards carry; every inconsistency between the shards is one line.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from occbench._version import __version__
from occbench.digests import decode_digests, gt_digest, predictions_digest
from occbench.errors import ResultError
from occbench.evaluation.breakdowns import merge_breakdowns
from occbench.evaluation.verify import load_protocol_for_result
from occbench.protocols import frame_list_hash, load_protocol
from occbench.result_schema import Result, result_schema_problems
from occbench.results import (
    SCHEMA_VERSION,
    decode_frame_confusions,
    encode_frame_confusions,
    scores_dict,
    verify_result,
)

#: top-level fields a shard must carry for merge_results (eval writes them all)
_MERGED_FIELDS = ("dataset", "split", "n_frames_expected", "checkpoint_selected_on_eval_split", "voxels_masked",
                  "per_class_iou", "per_frame")
#: missing shard indices named in merge's message
_MISSING_SHOWN = 10


def merge_results(results: Sequence[Result], origins: Sequence[str] | None = None) -> Result:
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
    merged: Result = {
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
        merged["breakdowns"] = merge_breakdowns([r["breakdowns"] for r, _ in shards],
                                                load_protocol(first["protocol"]["name"]),
                                                [o for _, o in shards])
    elif any(with_breakdowns):
        raise ResultError("some shards carry breakdowns and some do not; run every shard with --breakdowns "
                          "or none")
    return merged
