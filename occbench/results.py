"""The versioned result schema (what ``occbench eval`` writes) and its loader.

A result is a plain JSON object. Schema version 2 fields (version 1: the same without ``gt_digest`` and
``per_frame.gt_frame_digests``, and with the version-1 fingerprint rule):

============================  ====================================================================
``schema_version``            2
``occbench_version``          version of the package that wrote it
``dataset``, ``split``        dataset registry name and the split as scored (aliases resolved)
``protocol``                  ``{name, version, id, semantics_hash, frames_hash, fingerprint}``;
                              ``fingerprint`` = ``<identity hash>-<frames_hash>``, identity hash = SHA-256
                              of the canonical JSON of ``{id, dataset, semantics_hash}``
                              (:func:`occbench.protocols.spec.fingerprint_from_fields`); v1:
                              ``<semantics_hash>-<frames_hash>``
``complete``                  False when fewer frames than the protocol expects were scored, or a shard
``n_frames``                  distinct frames scored; ``n_frames_expected`` what the protocol expects
``shard``                     null or ``{index, count}`` (``--shard i/N``, N at most 200,000; merge with
                              ``occbench merge``)
``iou precision recall miou`` fractions in [0, 1] (completion IoU/P/R, semantic mIoU over 1..11)
``per_class_iou``             class name -> fraction, all 12 classes; also ``per_class_precision/recall``
``confusion_matrix``          12x12 int64, rows = GT, columns = prediction, over the scored voxels
``voxels_scored/_masked``     voxels that entered / were excluded by the unknown policy
``predictions_digest``        ``sha256:<hex>`` over frame ids and prediction bytes, in frame order
``gt_digest``                 ``sha256:<hex>`` over the per-frame ground-truth digests in frame order; a
                              frame's digest is SHA-256 of (frame id, NUL, stored grid shape, NUL, stored
                              uint8 target bytes) (:func:`occbench.digests.target_digest`): the
                              ground truth the result was scored against (v2)
``per_frame``                 ``{frame_ids, scene_ids, confusion}``; ``confusion`` is base64 of zlib of
                              int64 little-endian (n_frames, 12, 12), so statistics need no re-scoring
                              shard results add ``frame_digests`` and ``gt_frame_digests``: base64 of the
                              32-byte per-frame prediction / ground-truth digests, so ``occbench merge``
                              re-derives the unsharded ``predictions_digest`` and ``gt_digest``
``checkpoint_selected_on_eval_split``  from the protocol (NYUv2: the val loader is the test set)
``ci``, ``breakdowns``        optional (``--ci``, breakdown options)
``axis_check``                optional: the axis-order check on square grids
(``occbench.evaluation.diagnostics.AxisOrderCheck``)
``extra``                     optional free-form, not scored (e.g. the method's run settings)
============================  ====================================================================

Every field is checked for its type and size when a file is loaded (:func:`load_result`) and when a dict is
verified (:func:`verify_result`), by :func:`occbench.result_schema.result_schema_problems`: fields are checked
where present (unknown fields are allowed), frame and scene ids are strings, ``ci`` intervals ``[lower,
upper]`` fractions, counts integers below 2**63, a confusion matrix at most 2**24 voxels per frame
(:data:`occbench.result_schema.MAX_FRAME_VOXELS` times ``n_frames``, so no sum wraps int64),
``shard.count`` at most 200,000
(:data:`occbench.result_schema.MAX_SHARD_COUNT`; ``eval --shard`` refuses more) with ``0 <= index < count``,
``per_frame`` at most 200,000 frames (:data:`MAX_RESULT_FRAMES`), breakdown band lists at most 100 edges
(:data:`occbench.result_schema.MAX_BAND_EDGES`), ``extra`` an object or null. A file that fails is refused
with one line per field, naming the file and the field.

Results contain no timestamps, so the same inputs give byte-identical files (:func:`dumps_result`).
Version-1 files load as they are (:func:`load_result` keeps their ``schema_version``) and verify under the
version-1 fingerprint rule; they carry no ground-truth digest.
"""

from __future__ import annotations

import base64
import binascii
import json
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from occbench._lazy import forward_to
from occbench.digests import decode_digests, gt_digest
from occbench.errors import ResultError
from occbench.io.outputs import atomic_write_text
from occbench.io.safe_json import load_json_file
from occbench.labels import CLASS_NAMES
from occbench.metrics import scores_from_confusion
from occbench.protocols import fingerprint_from_fields, fingerprint_v1, frame_list_hash
from occbench.result_schema import MAX_FRAME_VOXELS, MAX_RESULT_FRAMES, Result, result_schema_problems

SCHEMA_VERSION = 2

#: versions :func:`load_result` returns as they are (a later version only added fields)
READABLE_VERSIONS: tuple[int, ...] = (1, 2)

#: scalar fields recomputed from the confusion matrix by :func:`verify_result`
DERIVED_FIELDS = ("iou", "precision", "recall", "miou")
#: class name -> fraction fields recomputed from the confusion matrix by :func:`verify_result`
PER_CLASS_FIELDS = ("per_class_iou", "per_class_precision", "per_class_recall")


def encode_frame_confusions(cms: np.ndarray) -> str:
    """(n, C, C) int64 -> base64(zlib(int64 little-endian bytes)), deterministic."""
    arr = np.ascontiguousarray(cms, dtype="<i8")
    return base64.b64encode(zlib.compress(arr.tobytes(), 1)).decode("ascii")


def decode_frame_confusions(blob: str, n_frames: int, n_classes: int = 12,
                            max_total: int = MAX_FRAME_VOXELS) -> np.ndarray:
    """Inverse of :func:`encode_frame_confusions`, inflated with a bound: the zlib stream must give exactly
    ``n_frames * n_classes**2 * 8`` bytes and is never inflated past that (a decompression bomb in a result
    file stops there), with ``n_frames`` at most :data:`MAX_RESULT_FRAMES`. Every count must be non-negative
    and every matrix hold at most ``max_total`` voxels (one frame's grid by default; per-scene matrices pass
    :data:`MAX_MATRIX_TOTAL`), so no sum over them wraps int64.

    Raises:
        ResultError: not base64 of a zlib stream of that size, or counts out of bounds (one line, without the
            file name).
    """
    if not isinstance(blob, str) or isinstance(n_frames, bool) or not isinstance(n_frames, int) \
            or not 0 <= n_frames <= MAX_RESULT_FRAMES:
        raise ResultError(f"per-frame confusion matrices: need a base64 string and 0..{MAX_RESULT_FRAMES} frames")
    want = n_frames * n_classes * n_classes * 8
    try:
        inflater = zlib.decompressobj()
        raw = inflater.decompress(base64.b64decode(blob, validate=True), want + 1)
    except (binascii.Error, ValueError, zlib.error):
        raise ResultError("per-frame confusion matrices are not base64 of zlib data") from None
    if len(raw) != want or not inflater.eof or inflater.unconsumed_tail:
        raise ResultError(f"per-frame confusion matrices do not inflate to {n_frames} x {n_classes} x "
                          f"{n_classes} int64 (at most {want} bytes are inflated)")
    cms = np.frombuffer(raw, dtype="<i8").reshape(n_frames, n_classes, n_classes).astype(np.int64)
    # per-count bound first, so the per-matrix sums below cannot wrap either
    if (cms < 0).any() or (cms > max_total).any() or (cms.sum(axis=(1, 2)) > max_total).any():
        raise ResultError(f"per-frame confusion matrices hold negative counts or more than {max_total} voxels "
                          "in one matrix")
    return cms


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


def dumps_result(result: Result) -> str:
    """Canonical JSON text of a result (sorted keys, 2-space indent, trailing newline)."""
    return json.dumps(result, indent=2, sort_keys=True, allow_nan=False) + "\n"


def write_result(result: Result, path: str | Path) -> None:
    """Write a result atomically (temporary file in the same folder, then rename)."""
    atomic_write_text(Path(path), dumps_result(result))


#: upgraders of versions that cannot be read as they are (none so far: version 2 only added fields)
_UPGRADERS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {}


def load_result(path: str | Path) -> Result:
    """Load a result file of any known schema version.

    Versions in :data:`READABLE_VERSIONS` are returned as written (their ``schema_version`` tells
    :func:`verify_result` which fingerprint rule applies); older ones would be upgraded. Every field is then
    checked for its type and size (:func:`occbench.result_schema.result_schema_problems`), so no command
    meets a malformed one.

    Raises:
        ResultError: unreadable, not a result, from a newer schema, or a field of the wrong type or size
            (one line per field, naming the file).
    """
    p = Path(path)
    # bounded: regular files only, size and nesting capped, no NaN (occbench.io.safe_json)
    data = load_json_file(p, ResultError, problem="not a readable result file", what="result file")
    if not isinstance(data, dict) or "schema_version" not in data:
        raise ResultError(f"{p}: not an occbench result (no schema_version)")
    version = data["schema_version"]
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ResultError(f"{p}: schema_version {version!r} is not a schema version (1..{SCHEMA_VERSION})")
    if version > SCHEMA_VERSION:
        raise ResultError(f"{p}: schema_version {version!r} is newer than this occbench ({SCHEMA_VERSION})")
    while data["schema_version"] not in READABLE_VERSIONS:
        data = _UPGRADERS[data["schema_version"]](data)
    problems = result_schema_problems(data, str(p))
    if problems:
        raise ResultError(problems)
    return data


def comparison_key(result: Result) -> tuple[Any, Any, Any, Any]:
    """What makes two results comparable, the same for every schema version: ``(protocol id, dataset,
    semantics hash, frames hash)`` (the inputs of the version-2 fingerprint)."""
    proto = result.get("protocol") if isinstance(result.get("protocol"), dict) else {}
    return proto.get("id"), result.get("dataset"), proto.get("semantics_hash"), proto.get("frames_hash")


def expected_fingerprint(result: Result) -> str | None:
    """The fingerprint a result's recorded protocol fields give under its schema version's rule."""
    proto = result.get("protocol")
    if not isinstance(proto, dict):
        return None
    sem, frames = proto.get("semantics_hash"), proto.get("frames_hash")
    if not isinstance(sem, str) or not isinstance(frames, str):
        return None
    if result.get("schema_version") == 1:
        return fingerprint_v1(sem, frames)
    pid, dataset = proto.get("id"), result.get("dataset")
    if not isinstance(pid, str) or not isinstance(dataset, str):
        return None
    return fingerprint_from_fields(pid, dataset, sem, frames)


def verify_result(result: Result, origin: str = "<result>", tol: float = 1e-12) -> list[str]:
    """Problems with a result (empty list = fine): numbers that do not follow from its confusion matrix (the
    scores of :data:`DERIVED_FIELDS` and :data:`PER_CLASS_FIELDS`, ``voxels_scored`` = the matrix total,
    per-frame matrices summing to it; ``ci`` intervals ordered), and a
    protocol fingerprint, frame-list hash or ground-truth digest that does not follow from what it records
    (:func:`_identity_problems`). A field of the wrong type or size is reported alone
    (:func:`occbench.result_schema.result_schema_problems`): the checks below rely on the types."""
    problems = result_schema_problems(result, origin)
    if problems:
        return problems
    try:
        cm = np.asarray(result["confusion_matrix"], dtype=np.int64)
    except (KeyError, ValueError, TypeError, OverflowError):
        return [f"{origin}: missing or malformed confusion_matrix"]
    if cm.shape != (12, 12) or (cm < 0).any():
        return [f"{origin}: confusion_matrix must be 12x12 non-negative integers"]
    expected = scores_dict(cm)
    for key in DERIVED_FIELDS:
        got = _number(result.get(key))
        if got is None or abs(got - expected[key]) > tol:
            problems.append(f"{origin}: {key} = {_shown(result.get(key))} does not follow from the confusion "
                            f"matrix ({expected[key]!r})")
    for key in PER_CLASS_FIELDS:
        if key == "per_class_iou" or key in result:  # IoU is required; precision/recall where recorded
            problems.extend(_per_class_problems(result.get(key), expected[key], key, origin, tol))
    if "voxels_scored" in result and result["voxels_scored"] != int(cm.sum()):
        problems.append(f"{origin}: voxels_scored = {_shown(result['voxels_scored'])} is not the confusion "
                        f"matrix total ({int(cm.sum())})")
    problems.extend(_ci_problems(result, origin))
    per_frame = result.get("per_frame")
    if per_frame:
        try:
            ids = per_frame["frame_ids"] if isinstance(per_frame, dict) else None
            frames = decode_frame_confusions(per_frame["confusion"] if isinstance(ids, list) else None,
                                             len(ids) if isinstance(ids, list) else -1)
        except (ResultError, KeyError) as exc:
            reason = exc.problems[0] if isinstance(exc, ResultError) else "per_frame lacks confusion / frame_ids"
            problems.append(f"{origin}: {reason}")
        else:
            if not np.array_equal(frames.sum(axis=0), cm):
                problems.append(f"{origin}: per-frame confusion matrices do not sum to confusion_matrix")
    problems.extend(_identity_problems(result, origin))
    return problems


def _per_class_problems(recorded: Any, expected: dict[str, float], key: str, origin: str,
                        tol: float) -> list[str]:
    """``recorded`` (class name -> fraction) holds every class of ``expected`` with its value, and no other."""
    per_class = recorded if isinstance(recorded, dict) else {}
    problems = [f"{origin}: {key}[{name}] = {_shown(per_class.get(name))} does not follow from the confusion "
                "matrix" for name, value in expected.items()
                if (got := _number(per_class.get(name))) is None or abs(got - value) > tol]
    if set(per_class) - set(expected):
        problems.append(f"{origin}: {key} holds {len(set(per_class) - set(expected))} names that are not classes")
    return problems


def _ci_problems(result: Result, origin: str) -> list[str]:
    """Every interval of ``ci`` is ``lower <= upper`` (the schema has checked both are in [0, 1]). A bootstrap
    interval need not contain the point estimate, so nothing more follows from the matrices."""
    ci = result.get("ci") if isinstance(result.get("ci"), dict) else {}
    intervals = [(k, ci[k]) for k in ("iou", "precision", "recall", "miou") if k in ci]
    if isinstance(ci.get("per_class_iou"), dict):
        intervals += [(f"per_class_iou[{name}]", v) for name, v in ci["per_class_iou"].items()]
    return [f"{origin}: ci.{name} = [{v[0]!r}, {v[1]!r}] has its lower bound above its upper bound"
            for name, v in intervals if v[0] > v[1]]


def _number(value: Any) -> float | None:
    """``value`` as a float when it is a JSON number (not a bool, not text), else None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def _shown(value: Any) -> str:
    """A recorded value for a message: numbers as they are, anything else by its type only."""
    return repr(value) if value is None or _number(value) is not None else f"a {type(value).__name__}"


def _identity_problems(result: Result, origin: str) -> list[str]:
    """The fingerprint follows from the recorded protocol fields (rule of the schema version); an unsharded
    result's ``frames_hash`` is the hash of its frame ids; a v2 result's ``gt_digest`` is there and, for a
    shard, follows from ``per_frame.gt_frame_digests``."""
    problems: list[str] = []
    proto = result.get("protocol")
    if not isinstance(proto, dict):
        return [f"{origin}: no protocol record"]
    wanted = expected_fingerprint(result)
    if wanted is None or proto.get("fingerprint") != wanted:
        problems.append(f"{origin}: protocol fingerprint {proto.get('fingerprint')!r} does not follow from its "
                        f"protocol id, dataset, semantics and frame-list hashes ({wanted!r})")
    per_frame = result.get("per_frame") if isinstance(result.get("per_frame"), dict) else {}
    ids = per_frame.get("frame_ids")
    if not result.get("shard") and isinstance(ids, list) and proto.get("frames_hash") != frame_list_hash(ids):
        problems.append(f"{origin}: frames_hash {proto.get('frames_hash')!r} is not the hash of its frame ids")
    if result.get("schema_version", SCHEMA_VERSION) >= 2:
        digest = result.get("gt_digest")
        if not isinstance(digest, str) or not digest.startswith("sha256:"):
            problems.append(f"{origin}: no ground-truth digest (gt_digest), which schema 2 requires")
        elif result.get("shard"):
            blob = per_frame.get("gt_frame_digests")
            try:
                frames = decode_digests(blob, len(ids or [])) if isinstance(blob, str) else None
            except ResultError as exc:
                problems.append(f"{origin}: per_frame.gt_frame_digests: {exc.problems[0]}")
            else:
                if frames is None:
                    problems.append(f"{origin}: a shard result without per_frame.gt_frame_digests")
                elif gt_digest(frames) != digest:
                    problems.append(f"{origin}: gt_digest does not follow from per_frame.gt_frame_digests")
    return problems


# names that moved out of this module in occbench 0.2: still importable from here, with a
# DeprecationWarning naming the new home, until occbench 0.3
__getattr__ = forward_to(__name__, {
    "encode_digests": "occbench.digests",
})
