"""Checks of a result against what it claims: the ground truth it was scored against and its scoring constants.

* :func:`result_ground_truth_problems`: recompute the per-frame target digests of a result's frames from the data
  at a root (through the ground-truth cache) and compare them with its ``gt_digest``;
* :func:`load_protocol_for_result`: the scoring constants of a result's protocol, to re-derive its scores.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from occbench.datasets.cache import target_digests
from occbench.digests import decode_digests, gt_digest
from occbench.errors import DataError, ResultError
from occbench.evaluation.choose import open_reader
from occbench.labels import CLASS_NAMES
from occbench.protocols import list_protocols, load_protocol
from occbench.result_schema import Result


def result_ground_truth_problems(result: Result, origin: str, data_root: str | Path) -> list[str]:
    """Whether a result was scored against the ground truth at ``data_root`` as it is now (empty list: yes).

    Recomputes the per-frame target digests of the result's frames (through the ground-truth cache, so a
    warm check costs a read of the packed targets) and compares them with the result's ``gt_digest`` (for a
    shard, frame by frame, naming the frames that differ). A result without a digest (schema 1) is one
    problem line.
    """
    recorded = result.get("gt_digest")
    if not isinstance(recorded, str):
        return [f"{origin}: carries no ground-truth digest (schema {result.get('schema_version')}); "
                "re-evaluate it with this occbench"]
    frame_ids = list((result.get("per_frame") or {}).get("frame_ids") or [])
    root = Path(data_root)
    reader, _ = open_reader(str(result.get("dataset")), root)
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


def load_protocol_for_result(result: Result) -> dict[str, Any]:
    """Scoring constants of a result's protocol: the shipped protocol with the same id and semantics hash,
    else MonoScene's (class-id order of the canonical names, empty 0, mIoU over 1..11, eps 1e-5).

    A result read back from JSON has its ``per_class_iou`` keys sorted, so the class order cannot come from it.
    """
    for proto in map(load_protocol, list_protocols()):
        if proto.id == result["protocol"]["id"] and proto.semantics_hash() == result["protocol"]["semantics_hash"]:
            return {"classes": proto.classes, "empty_id": proto.empty_id, "miou_classes": proto.miou_classes,
                    "epsilon": proto.class_iou_epsilon}
    names = set(result["per_class_iou"])
    if names != set(CLASS_NAMES):
        raise ResultError(f"protocol {result['protocol']['id']!r} is not shipped and its classes are not the "
                          "canonical 12; cannot re-derive its scores")
    return {"classes": CLASS_NAMES, "empty_id": 0, "miou_classes": tuple(range(1, 12)), "epsilon": 1e-5}
