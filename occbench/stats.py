"""Scene-level statistics of a result: bootstrap confidence intervals, paired comparison, axis-order check.

Every number here is a function of the per-frame 12x12 confusion matrices a result stores
(``result["per_frame"]``), so nothing is re-scored.

**Why scenes, not frames.** Occ-ScanNet's val frames are up to 30 views of each of a few hundred rooms, and train
and val share their rooms (the ISO paper, arXiv 2407.11730, splits each ScanNet scene's frames 7/3; EmbodiedOcc's
test list, ``tests/data/reference/real-samples/README.md``: 2 to 30 frames per scene, median 30). Frames of one room
are strongly correlated, so a frame-level bootstrap treats ~20,000 correlated frames as independent and gives
intervals that are far too narrow. We resample *scenes* (clusters) with replacement: each resample draws ``S``
scenes out of ``S`` uniformly with replacement, and its confusion matrix is ``sum_s n_s * CM_s`` where ``n_s`` is
how often scene ``s`` was drawn. On NYUv2 a scene is one frame (its frame id), so the scene bootstrap is the
ordinary frame bootstrap there.

**Scores of a resample** are the split-level formulas of :func:`occbench.metrics.scores_from_confusion` (MonoScene's
``SSCMetrics``, ``monoscene/loss/sscMetrics.py``): per-class ``IoU_c = TP_c / (TP_c + FP_c + FN_c + 1e-5)``, mIoU =
mean over classes 1..11 (absent classes count 0), completion P/R/IoU from the occupied/empty collapse with no
epsilon (0 when TP = 0). They are evaluated here on a whole stack ``(R, 12, 12)`` at once.

**Intervals** are percentile bootstrap intervals: ``[q(a/2), q(1 - a/2)]`` of the resampled statistic with
``a = 1 - level`` and numpy's default (linear) quantile interpolation (Efron & Tibshirani 1993, ch. 13).

**Paired comparison** (:func:`compare_results`): A and B scored on the same frames. ``method="bootstrap"``
draws the same scene resample for both methods and records ``d* = s(A*) - s(B*)``; the interval is the
percentile interval of ``d*`` and the two-sided p-value is that of the bootstrap distribution centred on
the observed difference ``d`` (Hall & Wilson 1991): ``p = (1 + #{|d* - d| >= |d|}) / (R + 1)``.
``method="permutation"`` is a paired sign-flip test: each scene's A and B matrices are swapped with
probability 1/2, ``p = (1 + #{|d_perm| >= |d|}) / (R + 1)``; its interval is still the paired-bootstrap one.
Both p-values use the ``+1`` correction so a p-value is never 0 (its resolution is ``1 / (R + 1)``).

All of this is numpy only (no torch, no printing).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from occbench._lazy import forward_to
from occbench.errors import ResultError, UsageError
from occbench.labels import CLASS_NAMES
from occbench.metrics import scores_from_confusion
from occbench.result_schema import MAX_RESAMPLES, Result
from occbench.results import decode_frame_confusions

#: cap on the number of float64 entries of one (chunk, scenes) count block (~64 MB), to bound memory
_MAX_BLOCK_ENTRIES = 8_000_000

#: the scalar scores every interval / comparison reports, in print order
SCALAR_SCORES: tuple[str, ...] = ("miou", "iou", "precision", "recall")
#: absolute tolerance when counting resampled differences "at least as extreme": float rounding must not
#: turn an exact tie (e.g. identical inputs, d = d* = 0) into "less extreme"
_TIE_TOL = 1e-12


# --------------------------------------------------------------------------------------------------------
# vectorised scores
# --------------------------------------------------------------------------------------------------------

def batch_scores(cms: np.ndarray, *, empty_id: int = 0, miou_classes: Sequence[int] = tuple(range(1, 12)),
                 epsilon: float = 1e-5) -> dict[str, np.ndarray]:
    """Scores of a stack of confusion matrices ``(R, C, C)`` (float64 or int64), vectorised over R.

    Same formulas as :func:`occbench.metrics.scores_from_confusion` (see the module docstring). Counts stay
    exact in float64 up to 2**53 voxels, far above a split's 2.6e9.

    Returns:
        ``{"miou": (R,), "iou": (R,), "precision": (R,), "recall": (R,), "per_class_iou": (R, C)}``.
    """
    cms = np.asarray(cms, dtype=np.float64)
    if cms.ndim != 3 or cms.shape[1] != cms.shape[2]:
        raise ValueError(f"expected a (R, C, C) stack of confusion matrices, got shape {cms.shape}")
    n_classes = cms.shape[1]
    tp_c = np.diagonal(cms, axis1=1, axis2=2)
    fp_c = cms.sum(axis=1) - tp_c
    fn_c = cms.sum(axis=2) - tp_c
    iou_c = tp_c / (tp_c + fp_c + fn_c + epsilon)
    # contiguous rows: numpy then sums each row in the same (pairwise) order as the 1-D mean of the reference
    miou = np.mean(np.ascontiguousarray(iou_c[:, list(miou_classes)]), axis=1)
    occ = np.ones(n_classes, dtype=bool)
    occ[empty_id] = False
    sc_tp = cms[:, occ][:, :, occ].sum(axis=(1, 2))
    sc_fp = cms[:, empty_id, occ].sum(axis=1)
    sc_fn = cms[:, occ, empty_id].sum(axis=1)
    has_tp = sc_tp > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(has_tp, sc_tp / (sc_tp + sc_fp), 0.0)
        recall = np.where(has_tp, sc_tp / (sc_tp + sc_fn), 0.0)
        iou = np.where(has_tp, sc_tp / (sc_tp + sc_fp + sc_fn), 0.0)
    return {"miou": miou, "iou": iou, "precision": precision, "recall": recall, "per_class_iou": iou_c}


def _point_scores(cm: np.ndarray, **score_kwargs: Any) -> dict[str, np.ndarray]:
    """:func:`batch_scores` of one matrix, through :func:`scores_from_confusion` (the reference path)."""
    s = scores_from_confusion(cm, **score_kwargs)
    return {"miou": np.array([s.miou]), "iou": np.array([s.iou]), "precision": np.array([s.precision]),
            "recall": np.array([s.recall]), "per_class_iou": np.array([s.per_class_iou])}


# --------------------------------------------------------------------------------------------------------
# scene clusters and resampling
# --------------------------------------------------------------------------------------------------------

def scene_confusions(frame_cms: np.ndarray, scene_ids: Sequence[str]) -> tuple[list[str], np.ndarray]:
    """Sum per-frame matrices ``(n, C, C)`` by scene.

    Returns:
        ``(scenes, scene_cms)``: scene ids in order of first appearance and their summed ``(S, C, C)`` int64
        matrices.
    """
    frame_cms = np.asarray(frame_cms)
    if frame_cms.ndim != 3 or frame_cms.shape[1] != frame_cms.shape[2]:
        raise ResultError(f"per-frame confusion matrices must have shape (n, C, C), got {frame_cms.shape}")
    if len(scene_ids) != frame_cms.shape[0]:
        raise ResultError(f"{len(scene_ids)} scene ids for {frame_cms.shape[0]} per-frame confusion matrices")
    index: dict[str, int] = {}
    inverse = np.fromiter((index.setdefault(s, len(index)) for s in scene_ids), dtype=np.int64,
                          count=len(scene_ids))
    scenes = list(index)
    out = np.zeros((len(scenes),) + frame_cms.shape[1:], dtype=np.int64)
    if len(scene_ids):
        order = np.argsort(inverse, kind="stable")
        sorted_inv = inverse[order]
        starts = np.flatnonzero(np.r_[True, sorted_inv[1:] != sorted_inv[:-1]])
        out[sorted_inv[starts]] = np.add.reduceat(frame_cms[order].astype(np.int64), starts, axis=0)
    return scenes, out


def _chunk_size(n_scenes: int) -> int:
    """Resamples per block, a function of the scene count only (so results do not depend on the machine)."""
    return max(1, min(4096, _MAX_BLOCK_ENTRIES // max(n_scenes, 1)))


def _bootstrap_counts(rng: np.random.Generator, n_resamples: int, n_scenes: int) -> Iterator[np.ndarray]:
    """Blocks ``(r, S)`` float64 of multinomial counts: how often each scene is drawn in each resample.

    Each resample draws ``S`` scene indices uniformly with replacement (``rng.integers``) and counts them
    with one ``bincount`` over the whole block (row offset ``row * S``).
    """
    chunk = _chunk_size(n_scenes)
    done = 0
    while done < n_resamples:
        r = min(chunk, n_resamples - done)
        draws = rng.integers(0, n_scenes, size=(r, n_scenes), dtype=np.int64)
        draws += (np.arange(r, dtype=np.int64) * n_scenes)[:, None]
        counts = np.bincount(draws.ravel(), minlength=r * n_scenes).reshape(r, n_scenes)
        yield counts.astype(np.float64)
        done += r


def _sign_flips(rng: np.random.Generator, n_resamples: int, n_scenes: int) -> Iterator[np.ndarray]:
    """Blocks ``(r, S)`` float64 of 0/1: 1 where scene s swaps its A and B matrices in a permutation."""
    chunk = _chunk_size(n_scenes)
    done = 0
    while done < n_resamples:
        r = min(chunk, n_resamples - done)
        yield rng.integers(0, 2, size=(r, n_scenes), dtype=np.int8).astype(np.float64)
        done += r


def _collect(blocks: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([b[k] for b in blocks], axis=0) for k in blocks[0]}


def _interval(values: np.ndarray, level: float) -> list[float]:
    """Percentile interval ``[q(a/2), q(1-a/2)]`` over axis 0 (numpy linear interpolation)."""
    alpha = 1.0 - level
    lo, hi = np.quantile(values, [alpha / 2.0, 1.0 - alpha / 2.0], axis=0)
    return [float(lo), float(hi)]


def _check_options(n_resamples: int, level: float) -> None:
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)) or n_resamples < 1:
        raise UsageError(f"n_resamples must be a positive integer, got {n_resamples!r}")
    if n_resamples > MAX_RESAMPLES:
        raise UsageError(f"n_resamples must be at most {MAX_RESAMPLES:,}, got {n_resamples:,}")
    if not 0.0 < level < 1.0:
        raise UsageError(f"confidence level must be in (0, 1), got {level!r}")


# --------------------------------------------------------------------------------------------------------
# bootstrap confidence intervals
# --------------------------------------------------------------------------------------------------------

def bootstrap_ci(frame_cms: np.ndarray, scene_ids: Sequence[str], *, n_resamples: int = 10000, seed: int = 0,
                 level: float = 0.95, class_names: Sequence[str] = CLASS_NAMES, empty_id: int = 0,
                 miou_classes: Sequence[int] = tuple(range(1, 12)), epsilon: float = 1e-5) -> dict[str, Any]:
    """Percentile bootstrap confidence intervals of mIoU, IoU, precision, recall and per-class IoU.

    Resamples scenes (clusters) with replacement, not frames (module docstring). The per-scene matrices are
    summed once (S, C, C); each block of resamples gets its matrices as one matmul ``counts @ scene_cms``
    of (r, S) x (S, C*C), then :func:`batch_scores`.

    Args:
        frame_cms: (n, C, C) int64 per-frame confusion matrices (``results.decode_frame_confusions``).
        scene_ids: scene of each frame (``result["per_frame"]["scene_ids"]``).
        n_resamples: bootstrap resamples R.
        seed: seed of ``numpy.random.default_rng``; the same inputs and seed give the same interval.
        level: coverage of the interval (0.95 -> 2.5th and 97.5th percentiles).

    Returns:
        ``{"miou": [lo, hi], "iou": .., "precision": .., "recall": .., "per_class_iou": {name: [lo, hi]},
        "n_resamples", "seed", "level", "unit": "scene", "n_scenes", "n_frames", "method"}`` (fractions).

    Raises:
        UsageError: fewer than 2 scenes, or invalid ``n_resamples`` / ``level``.
        ResultError: malformed matrices or a scene list of the wrong length.
    """
    _check_options(n_resamples, level)
    scenes, scene_cms = scene_confusions(frame_cms, scene_ids)
    if len(scenes) < 2:
        raise UsageError(f"a scene-level confidence interval needs at least 2 scenes, got {len(scenes)}")
    n_classes = scene_cms.shape[1]
    if len(class_names) != n_classes:
        raise ResultError(f"{len(class_names)} class names for {n_classes}x{n_classes} confusion matrices")
    flat = scene_cms.reshape(len(scenes), -1).astype(np.float64)
    rng = np.random.default_rng(seed)
    kwargs = {"empty_id": empty_id, "miou_classes": miou_classes, "epsilon": epsilon}
    blocks = [batch_scores((counts @ flat).reshape(-1, n_classes, n_classes), **kwargs)
              for counts in _bootstrap_counts(rng, n_resamples, len(scenes))]
    dist = _collect(blocks)
    out: dict[str, Any] = {key: _interval(dist[key], level) for key in SCALAR_SCORES}
    lo, hi = np.quantile(dist["per_class_iou"], [(1 - level) / 2, 1 - (1 - level) / 2], axis=0)
    out["per_class_iou"] = {name: [float(a), float(b)] for name, a, b in zip(class_names, lo, hi, strict=True)}
    out.update({"n_resamples": int(n_resamples), "seed": int(seed), "level": float(level), "unit": "scene",
                "n_scenes": len(scenes), "n_frames": int(np.asarray(frame_cms).shape[0]),
                "method": "percentile bootstrap over scenes"})
    return out


def frame_bootstrap_ci(frame_cms: np.ndarray, **kwargs: Any) -> dict[str, Any]:
    """The (naive) frame-level bootstrap: :func:`bootstrap_ci` with every frame its own scene.

    Only for comparison with the scene bootstrap (documentation, tests); results never store it.
    """
    n = np.asarray(frame_cms).shape[0]
    out = bootstrap_ci(frame_cms, [str(i) for i in range(n)], **kwargs)
    out["unit"] = "frame"
    out["method"] = "percentile bootstrap over frames"
    return out


# --------------------------------------------------------------------------------------------------------
# paired comparison of two results
# --------------------------------------------------------------------------------------------------------

def result_frames(result: Result, name: str) -> tuple[list[str], list[str], np.ndarray]:
    """(frame_ids, scene_ids, (n, 12, 12) matrices) of a result, checked against its confusion_matrix."""
    per_frame = result.get("per_frame")
    if not isinstance(per_frame, dict) or not {"frame_ids", "confusion"} <= set(per_frame):
        raise ResultError(f"{name}: no per_frame confusion matrices (re-run occbench eval to write them)")
    frame_ids = list(per_frame["frame_ids"])
    scene_ids = list(per_frame.get("scene_ids") or [f.split("/", 1)[0] for f in frame_ids])
    if len(scene_ids) != len(frame_ids):
        raise ResultError(f"{name}: per_frame has {len(frame_ids)} frame ids but {len(scene_ids)} scene ids")
    if len(set(frame_ids)) != len(frame_ids):
        raise ResultError(f"{name}: per_frame lists a frame more than once")
    try:
        cms = decode_frame_confusions(per_frame["confusion"], len(frame_ids))
    except Exception as exc:  # noqa: BLE001 - any decoding failure is a malformed file
        raise ResultError(f"{name}: per_frame confusion matrices cannot be decoded ({exc})") from None
    total = result.get("confusion_matrix")
    if total is not None and not np.array_equal(cms.sum(axis=0), np.asarray(total, dtype=np.int64)):
        raise ResultError(f"{name}: per-frame confusion matrices do not sum to confusion_matrix")
    return frame_ids, scene_ids, cms


def _protocol_key(result: Result) -> tuple[Any, Any, Any]:
    proto = result.get("protocol") or {}
    return proto.get("id"), proto.get("version"), proto.get("semantics_hash")


def compare_results(a: dict[str, Any], b: dict[str, Any], *, n_resamples: int = 10000, seed: int = 0,
                    method: str = "bootstrap", level: float = 0.95,
                    names: tuple[str, str] = ("A", "B"),
                    class_names: Sequence[str] = CLASS_NAMES) -> dict[str, Any]:
    """Paired test of result ``a`` against result ``b`` on the same frames (formulas: module docstring).

    Scenes are the resampling unit; frames are aligned by id (B is reordered to A's frame order).

    Returns:
        ``{"miou": {"delta", "ci", "p_value", "a", "b"}, "iou": {..}, "precision": {..}, "recall": {..},
        "per_class_iou": {name: {..}}, "method", "n_resamples", "seed", "level", "unit": "scene",
        "n_scenes", "n_frames", "protocol", "names"}``; ``delta`` = score(A) - score(B) (fractions).

    Raises:
        ResultError: different protocols (id, version or scoring semantics) or datasets, different frame
            sets, different ground truth (both results carry a ``gt_digest`` and they differ), missing or
            inconsistent per-frame matrices.
        UsageError: unknown ``method``, fewer than 2 scenes, invalid options.
    """
    _check_options(n_resamples, level)
    if method not in ("bootstrap", "permutation"):
        raise UsageError(f"unknown comparison method {method!r}; known: bootstrap, permutation")
    name_a, name_b = names
    key_a, key_b = _protocol_key(a), _protocol_key(b)
    if None in key_a or None in key_b:
        missing = name_a if None in key_a else name_b
        raise ResultError(f"{missing}: result has no protocol id/version/semantics_hash")
    if key_a != key_b:
        raise ResultError(f"{name_a} and {name_b} were scored under different protocols "
                          f"({key_a[0]} v{key_a[1]} {key_a[2]} vs {key_b[0]} v{key_b[1]} {key_b[2]}); "
                          "only results of one protocol can be compared")
    if a.get("dataset") != b.get("dataset"):
        raise ResultError(f"{name_a} and {name_b} were scored on different datasets ({a.get('dataset')} vs "
                          f"{b.get('dataset')}); only results of one dataset can be compared")
    frames_a, scenes_a, cms_a = result_frames(a, name_a)
    frames_b, scenes_b, cms_b = result_frames(b, name_b)
    gt_a, gt_b = a.get("gt_digest"), b.get("gt_digest")
    if gt_a is not None and gt_b is not None and gt_a != gt_b and set(frames_a) == set(frames_b):
        order = "" if frames_a == frames_b else " (their frames are also listed in another order)"
        raise ResultError(f"{name_a} and {name_b} were scored against different ground truth (gt_digest "
                          f"{gt_a} vs {gt_b}){order}; re-evaluate both on the same data")
    if set(frames_a) != set(frames_b):
        only_a = sorted(set(frames_a) - set(frames_b))
        only_b = sorted(set(frames_b) - set(frames_a))
        example = (only_a or only_b)[0]
        raise ResultError(f"{name_a} and {name_b} were scored on different frame sets ({len(only_a)} frames "
                          f"only in {name_a}, {len(only_b)} only in {name_b}, e.g. {example}); "
                          "a paired comparison needs the same frames")
    position_b = {f: i for i, f in enumerate(frames_b)}
    order_b = np.array([position_b[f] for f in frames_a], dtype=np.int64)
    cms_b = cms_b[order_b]
    if [scenes_b[i] for i in order_b] != scenes_a:
        raise ResultError(f"{name_a} and {name_b} assign the same frames to different scenes")
    scenes, scene_a = scene_confusions(cms_a, scenes_a)
    _, scene_b = scene_confusions(cms_b, scenes_a)
    n_scenes = len(scenes)
    if n_scenes < 2:
        raise UsageError(f"a scene-level comparison needs at least 2 scenes, got {n_scenes}")
    n_classes = scene_a.shape[1]
    # not the keys of a["per_class_iou"]: result files are written with sorted keys, so their order is
    # alphabetical, not the class-id order of the matrices
    if len(class_names) != n_classes:
        raise ResultError(f"{len(class_names)} class names for {n_classes}x{n_classes} confusion matrices")

    flat_a = scene_a.reshape(n_scenes, -1).astype(np.float64)
    flat_b = scene_b.reshape(n_scenes, -1).astype(np.float64)
    total_a, total_b = scene_a.sum(axis=0), scene_b.sum(axis=0)
    point_a, point_b = _point_scores(total_a), _point_scores(total_b)
    observed = {k: point_a[k][0] - point_b[k][0] for k in point_a}
    rng = np.random.default_rng(seed)

    shape = (-1, n_classes, n_classes)
    boot_blocks = []
    for counts in _bootstrap_counts(rng, n_resamples, n_scenes):
        sa, sb = batch_scores((counts @ flat_a).reshape(shape)), batch_scores((counts @ flat_b).reshape(shape))
        boot_blocks.append({k: sa[k] - sb[k] for k in sa})
    boot = _collect(boot_blocks)
    if method == "bootstrap":
        # centred bootstrap: how often does |d* - d| reach |d|
        extreme = {k: np.abs(boot[k] - observed[k]) >= np.abs(observed[k]) - _TIE_TOL for k in boot}
    else:
        diff = flat_a - flat_b
        perm_blocks = []
        for flips in _sign_flips(rng, n_resamples, n_scenes):
            moved = flips @ diff  # what A hands over to B when the flipped scenes swap
            sa = batch_scores((total_a.reshape(1, -1) - moved).reshape(shape))
            sb = batch_scores((total_b.reshape(1, -1) + moved).reshape(shape))
            perm_blocks.append({k: sa[k] - sb[k] for k in sa})
        perm = _collect(perm_blocks)
        extreme = {k: np.abs(perm[k]) >= np.abs(observed[k]) - _TIE_TOL for k in perm}

    def entry(key: str, column: int | None = None) -> dict[str, Any]:
        sel = (lambda arr: arr) if column is None else (lambda arr: arr[:, column])  # noqa: E731
        delta = float(observed[key] if column is None else observed[key][column])
        n_extreme = int(np.count_nonzero(sel(extreme[key])))
        return {"delta": delta, "ci": _interval(sel(boot[key]), level),
                "p_value": (1 + n_extreme) / (n_resamples + 1),
                "a": float(point_a[key][0] if column is None else point_a[key][0][column]),
                "b": float(point_b[key][0] if column is None else point_b[key][0][column])}

    out: dict[str, Any] = {key: entry(key) for key in SCALAR_SCORES}
    out["per_class_iou"] = {name: entry("per_class_iou", c) for c, name in enumerate(class_names)}
    out.update({"method": method, "n_resamples": int(n_resamples), "seed": int(seed), "level": float(level),
                "unit": "scene", "n_scenes": n_scenes, "n_frames": len(frames_a),
                "protocol": dict(a.get("protocol") or {}), "names": [name_a, name_b]})
    return out


# --------------------------------------------------------------------------------------------------------
# intervals of a result
# --------------------------------------------------------------------------------------------------------

def add_confidence_intervals(result: Result, *, n_resamples: int = 10000, seed: int = 0,
                             level: float = 0.95) -> Result:
    """Add ``result["ci"]``: :func:`bootstrap_ci` over the result's stored per-frame matrices, resampling its
    scenes (``per_frame.scene_ids``)."""
    per_frame = result["per_frame"]
    cms = decode_frame_confusions(per_frame["confusion"], len(per_frame["frame_ids"]))
    result["ci"] = bootstrap_ci(cms, per_frame["scene_ids"], n_resamples=n_resamples, seed=seed, level=level)
    return result


# names that moved out of this module in occbench 0.2: still importable from here, with a
# DeprecationWarning naming the new home, until occbench 0.3
__getattr__ = forward_to(__name__, {
    "AxisOrderCheck": "occbench.evaluation",
    "FAR_MARGIN": "occbench.evaluation.diagnostics",
    "FAR_RATIO": "occbench.evaluation.diagnostics",
    "format_axis_check": "occbench.reporting.text",
    "format_ci": "occbench.reporting.text",
    "format_comparison": "occbench.reporting.text",
})
