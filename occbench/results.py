"""The versioned result schema (what ``occbench eval`` writes) and its loader.

A result is a plain JSON object. Schema version 1 fields:

============================  ====================================================================
``schema_version``            1
``occbench_version``          version of the package that wrote it
``dataset``, ``split``        dataset registry name and the split as scored (aliases resolved)
``protocol``                  ``{name, version, id, semantics_hash, frames_hash, fingerprint}``
``complete``                  False when fewer frames than the protocol expects were scored, or a shard
``n_frames``                  distinct frames scored; ``n_frames_expected`` what the protocol expects
``shard``                     null or ``{index, count}`` (``--shard i/N``; merge with ``occbench merge``)
``iou precision recall miou`` fractions in [0, 1] (completion IoU/P/R, semantic mIoU over 1..11)
``per_class_iou``             class name -> fraction, all 12 classes; also ``per_class_precision/recall``
``confusion_matrix``          12x12 int64, rows = GT, columns = prediction, over the scored voxels
``voxels_scored/_masked``     voxels that entered / were excluded by the unknown policy
``predictions_digest``        ``sha256:<hex>`` over frame ids and prediction bytes, in frame order
``per_frame``                 ``{frame_ids, scene_ids, confusion}``; ``confusion`` is base64 of zlib of
                              int64 little-endian (n_frames, 12, 12), so statistics need no re-scoring
                              shard results add ``frame_digests``: base64 of the 32-byte per-frame SHA-256
                              digests, so ``occbench merge`` re-derives the unsharded predictions_digest
``checkpoint_selected_on_eval_split``  from the protocol (NYUv2: the val loader is the test set)
``ci``, ``breakdowns``        optional (``--ci``, breakdown options)
``axis_check``                optional: the axis-order check on square grids (``occbench.stats.AxisOrderCheck``)
``extra``                     optional free-form, not scored (e.g. the method's run settings)
============================  ====================================================================

Results contain no timestamps, so the same inputs give byte-identical files (:func:`dumps_result`).
"""

from __future__ import annotations

import base64
import json
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from occbench.errors import ResultError
from occbench.labels import CLASS_NAMES
from occbench.metrics import scores_from_confusion

SCHEMA_VERSION = 1

#: scalar fields recomputed from the confusion matrix by :func:`verify_result`
DERIVED_FIELDS = ("iou", "precision", "recall", "miou")


def encode_frame_confusions(cms: np.ndarray) -> str:
    """(n, C, C) int64 -> base64(zlib(int64 little-endian bytes)), deterministic."""
    arr = np.ascontiguousarray(cms, dtype="<i8")
    return base64.b64encode(zlib.compress(arr.tobytes(), 1)).decode("ascii")


def decode_frame_confusions(blob: str, n_frames: int, n_classes: int = 12) -> np.ndarray:
    """Inverse of :func:`encode_frame_confusions`."""
    raw = zlib.decompress(base64.b64decode(blob))
    return np.frombuffer(raw, dtype="<i8").reshape(n_frames, n_classes, n_classes).astype(np.int64)


def scores_dict(cm: np.ndarray, class_names: Sequence[str] = CLASS_NAMES, *, empty_id: int = 0,
                miou_classes: Sequence[int] = tuple(range(1, 12)), epsilon: float = 1e-5) -> dict[str, Any]:
    """The score fields of a result, derived from ``cm``."""
    s = scores_from_confusion(cm, empty_id=empty_id, miou_classes=miou_classes, epsilon=epsilon)
    return {
        "iou": s.iou, "precision": s.precision, "recall": s.recall, "miou": s.miou,
        "per_class_iou": dict(zip(class_names, s.per_class_iou, strict=True)),
        "per_class_precision": dict(zip(class_names, s.per_class_precision, strict=True)),
        "per_class_recall": dict(zip(class_names, s.per_class_recall, strict=True)),
        "confusion_matrix": np.asarray(cm, dtype=np.int64).tolist(),
    }


def dumps_result(result: dict[str, Any]) -> str:
    """Canonical JSON text of a result (sorted keys, 2-space indent, trailing newline)."""
    return json.dumps(result, indent=2, sort_keys=True, allow_nan=False) + "\n"


def write_result(result: dict[str, Any], path: str | Path) -> None:
    """Write a result atomically (temporary file in the same folder, then rename)."""
    from occbench.io_utils import atomic_write_text

    atomic_write_text(Path(path), dumps_result(result))


_UPGRADERS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {}


def load_result(path: str | Path) -> dict[str, Any]:
    """Load a result file of any known schema version, upgraded to the current one.

    Raises:
        ResultError: unreadable, not a result, or from a newer schema.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultError(f"{p}: not a readable result file ({exc})") from None
    if not isinstance(data, dict) or "schema_version" not in data:
        raise ResultError(f"{p}: not an occbench result (no schema_version)")
    version = data["schema_version"]
    if not isinstance(version, int) or version > SCHEMA_VERSION:
        raise ResultError(f"{p}: schema_version {version!r} is newer than this occbench ({SCHEMA_VERSION})")
    while data["schema_version"] < SCHEMA_VERSION:
        data = _UPGRADERS[data["schema_version"]](data)
    return data


def verify_result(result: dict[str, Any], origin: str = "<result>", tol: float = 1e-12) -> list[str]:
    """Problems with a result: numbers that do not follow from its confusion matrix. Empty list = fine."""
    problems: list[str] = []
    try:
        cm = np.asarray(result["confusion_matrix"], dtype=np.int64)
    except (KeyError, ValueError, TypeError):
        return [f"{origin}: missing or malformed confusion_matrix"]
    if cm.shape != (12, 12) or (cm < 0).any():
        return [f"{origin}: confusion_matrix must be 12x12 non-negative integers"]
    expected = scores_dict(cm)
    for key in DERIVED_FIELDS:
        if key not in result or abs(float(result[key]) - expected[key]) > tol:
            problems.append(f"{origin}: {key} = {result.get(key)!r} does not follow from the confusion matrix "
                            f"({expected[key]!r})")
    for name, value in expected["per_class_iou"].items():
        got = result.get("per_class_iou", {}).get(name)
        if got is None or abs(float(got) - value) > tol:
            problems.append(f"{origin}: per_class_iou[{name}] = {got!r} does not follow from the confusion matrix")
    per_frame = result.get("per_frame")
    if per_frame:
        frames = decode_frame_confusions(per_frame["confusion"], len(per_frame["frame_ids"]))
        if not np.array_equal(frames.sum(axis=0), cm):
            problems.append(f"{origin}: per-frame confusion matrices do not sum to confusion_matrix")
    return problems
