"""The metric core against a deliberately naive re-implementation of MonoScene's SSCMetrics formulas.

The reference below is written from the definitions in MonoScene's ``monoscene/loss/sscMetrics.py`` only
(per-frame, per-class boolean counts, summed over frames, ratios once at the end); it shares no code with
occbench.metrics or occbench._kernels.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from occbench import _kernels
from occbench.metrics import SSCConfusion, confusion_matrix, scores_from_confusion
from occbench.protocols import load_protocol
from reference_data import REFERENCE_DIR, reference_file

GOLDEN = REFERENCE_DIR / "golden"
N_CLASSES = 12
TOL = 1e-12


# ------------------------------------------------------------------------------------- naive reference


def reference_ssc_metrics(frames: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, object]:
    """MonoScene's SSCMetrics by its definition: loop over frames and classes, sum counts, then divide.

    completion: occupied = label > 0 over gt != 255; P/R/IoU without epsilon, all 0 when TP == 0.
    per class c: TP_c/(TP_c+FP_c+FN_c+1e-5) over gt != 255; mIoU = mean of classes 1..11 (absent -> 0).
    """
    tp = fp = fn = 0
    tps = [0] * N_CLASSES
    fps = [0] * N_CLASSES
    fns = [0] * N_CLASSES
    for pred, gt in frames:
        pred = np.asarray(pred).reshape(-1).astype(np.int64)
        gt = np.asarray(gt).reshape(-1).astype(np.int64)
        valid = gt != 255
        p = pred[valid]
        g = gt[valid]
        tp += int(np.sum((g > 0) & (p > 0)))
        fp += int(np.sum((g == 0) & (p > 0)))
        fn += int(np.sum((g > 0) & (p == 0)))
        for c in range(N_CLASSES):
            tps[c] += int(np.sum((g == c) & (p == c)))
            fps[c] += int(np.sum((g != c) & (p == c)))
            fns[c] += int(np.sum((g == c) & (p != c)))
    if tp > 0:
        precision = tp / (tp + fp)
        recall = tp / (tp + fn)
        iou = tp / (tp + fp + fn)
    else:
        precision = recall = iou = 0.0
    iou_c = [tps[c] / (tps[c] + fps[c] + fns[c] + 1e-5) for c in range(N_CLASSES)]
    miou = sum(iou_c[1:]) / 11
    return {"precision": precision, "recall": recall, "iou": iou, "iou_c": iou_c, "miou": miou,
            "tp": tp, "fp": fp, "fn": fn, "tps": tps, "fps": fps, "fns": fns}


def occbench_metrics(frames: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, object]:
    acc = SSCConfusion()
    for pred, gt in frames:
        acc.update(pred, gt)
    s = acc.compute()
    return {"precision": s.precision, "recall": s.recall, "iou": s.iou, "iou_c": list(s.per_class_iou),
            "miou": s.miou, "tp": s.completion_tp, "fp": s.completion_fp, "fn": s.completion_fn}


def assert_same(ours: dict[str, object], ref: dict[str, object]) -> None:
    for key in ("tp", "fp", "fn"):
        assert ours[key] == ref[key], key
    for key in ("precision", "recall", "iou", "miou"):
        assert abs(float(ours[key]) - float(ref[key])) <= TOL, (key, ours[key], ref[key])  # type: ignore[arg-type]
    np.testing.assert_allclose(ours["iou_c"], ref["iou_c"], rtol=0, atol=TOL)  # type: ignore[arg-type]


def random_frames(rng: np.random.Generator, *, dtype: type = np.uint8, gt_dtype: type = np.uint8,
                  ) -> list[tuple[np.ndarray, np.ndarray]]:
    """1-4 frames of a random small shape; random ignore fraction; some classes absent from GT / pred."""
    n_frames = int(rng.integers(1, 5))
    shape = tuple(int(s) for s in rng.integers(1, 13, size=3))
    gt_classes = rng.choice(N_CLASSES, size=int(rng.integers(1, N_CLASSES + 1)), replace=False)
    pred_classes = rng.choice(N_CLASSES, size=int(rng.integers(1, N_CLASSES + 1)), replace=False)
    ignore = float(rng.choice([0.0, 0.2, 0.5, 1.0]))
    frames = []
    for _ in range(n_frames):
        gt = rng.choice(gt_classes, size=shape).astype(gt_dtype)
        gt[rng.random(shape) < ignore] = 255
        pred = rng.choice(pred_classes, size=shape).astype(dtype)
        frames.append((pred, gt))
    return frames


# ---------------------------------------------------------------------------------------- random cases


@pytest.mark.parametrize("seed", range(150))
def test_random_cases_match_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    frames = random_frames(rng)
    assert_same(occbench_metrics(frames), reference_ssc_metrics(frames))


@pytest.mark.parametrize("dtype", [np.int8, np.int16, np.uint16, np.int32, np.int64, np.uint64])
def test_other_integer_dtypes_match_reference(dtype: type) -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        frames = random_frames(rng, dtype=dtype)
        assert_same(occbench_metrics(frames), reference_ssc_metrics(frames))


def test_non_uint8_ground_truth_matches_reference() -> None:
    rng = np.random.default_rng(8)
    for _ in range(20):
        frames = random_frames(rng, gt_dtype=np.int64)
        assert_same(occbench_metrics(frames), reference_ssc_metrics(frames))


@pytest.mark.parametrize("n_voxels", [1, 7, 8, 9, 15, 16, 17, 129_600, 129_601])
def test_fast_path_lengths_and_tails(n_voxels: int) -> None:
    """The 8-voxel-word fast path plus its scalar tail agree with numpy's bincount on any length."""
    rng = np.random.default_rng(n_voxels)
    gt = rng.integers(0, 12, n_voxels, dtype=np.uint8)
    gt[rng.random(n_voxels) < 0.2] = 255
    pred = rng.integers(0, 12, n_voxels, dtype=np.uint8)
    ours = confusion_matrix(pred, gt)
    assert np.array_equal(ours, _kernels.confusion_numpy(pred, gt, 12, 255))
    assert ours.dtype == np.int64 and ours.shape == (12, 12)


def test_fast_path_on_full_grids_matches_reference() -> None:
    rng = np.random.default_rng(3)
    for shape in [(60, 36, 60), (60, 60, 36)]:
        gt = np.zeros(shape, dtype=np.uint8)
        gt[:, :5] = rng.integers(1, 12, (shape[0], 5, shape[2]), dtype=np.uint8)
        gt[rng.random(shape) < 0.1] = 255
        pred = np.where(rng.random(shape) < 0.3, rng.integers(0, 12, shape), np.where(gt == 255, 0, gt))
        frames = [(pred.astype(np.uint8), gt)]
        assert_same(occbench_metrics(frames), reference_ssc_metrics(frames))


def test_non_contiguous_and_other_ignore_ids() -> None:
    rng = np.random.default_rng(4)
    gt = rng.integers(0, 12, (20, 30, 10), dtype=np.uint8)
    pred = rng.integers(0, 12, (20, 30, 10), dtype=np.uint8)
    view_p, view_g = pred[:, ::2], gt[:, ::2]
    assert np.array_equal(confusion_matrix(view_p, view_g), _kernels.confusion_numpy(view_p, view_g, 12, 255))
    gt[gt == 5] = 200  # an ignore id whose byte codes would collide: general path
    assert np.array_equal(confusion_matrix(pred, gt, ignore_id=200), _kernels.confusion_numpy(pred, gt, 12, 200))
    assert confusion_matrix(pred, gt, ignore_id=200)[5].sum() == 0


# --------------------------------------------------------------------------------------- edge cases


def test_all_unknown_frames_give_zero_everything() -> None:
    gt = np.full((6, 5, 4), 255, dtype=np.uint8)
    pred = np.random.default_rng(0).integers(0, 12, gt.shape, dtype=np.uint8)
    cm = confusion_matrix(pred, gt)
    assert cm.sum() == 0
    ours = occbench_metrics([(pred, gt), (pred, gt)])
    assert_same(ours, reference_ssc_metrics([(pred, gt), (pred, gt)]))
    assert ours["iou"] == ours["miou"] == ours["precision"] == ours["recall"] == 0.0


def test_as_empty_protocol_remap_matches_reference_on_remapped_gt() -> None:
    """ISO's Occ-ScanNet: 255 -> empty before scoring, so every voxel counts
    (``iso/data/OccScanNet/occscannet_dataset.py``)."""
    proto = load_protocol("occscannet")
    rng = np.random.default_rng(5)
    for _ in range(10):
        stored = rng.integers(0, 12, (60, 60, 36), dtype=np.uint8)
        stored[rng.random(stored.shape) < 0.3] = 255
        pred = rng.integers(0, 12, stored.shape, dtype=np.uint8)
        gt = proto.prepare_gt(stored)
        assert (gt != 255).all()
        cm = confusion_matrix(pred, gt, ignore_id=proto.ignore_id)
        assert cm.sum() == stored.size
        remapped = np.where(stored == 255, 0, stored)
        assert_same(occbench_metrics([(pred, gt)]), reference_ssc_metrics([(pred, remapped)]))


def test_ignore_policy_excludes_unknown() -> None:
    proto = load_protocol("nyuv2")
    stored = np.array([[[0, 255, 3, 255]]], dtype=np.uint8)
    assert confusion_matrix(np.array([[[1, 1, 3, 0]]], dtype=np.uint8), proto.prepare_gt(stored)).sum() == 2


def test_batchwise_equals_one_shot_and_merge_equals_sequential() -> None:
    rng = np.random.default_rng(6)
    for _ in range(20):
        frames = random_frames(rng)
        one_shot = confusion_matrix(np.concatenate([p.ravel() for p, _ in frames]),
                                    np.concatenate([g.ravel() for _, g in frames]))
        seq = SSCConfusion()
        a, b = SSCConfusion(), SSCConfusion()
        for i, (p, g) in enumerate(frames):
            seq.update(p, g)
            (a if i % 2 else b).update(p, g)
        a.merge(b)
        assert np.array_equal(seq.cm, one_shot)
        assert np.array_equal(a.cm, one_shot)
        assert seq.compute() == a.compute() == scores_from_confusion(one_shot)


def test_permutation_invariance() -> None:
    rng = np.random.default_rng(9)
    for _ in range(20):
        pred, gt = random_frames(rng)[0]
        perm = rng.permutation(pred.size)
        assert np.array_equal(confusion_matrix(pred, gt),
                              confusion_matrix(pred.ravel()[perm], gt.ravel()[perm]))


def test_predictions_on_ignored_voxels_do_not_matter() -> None:
    rng = np.random.default_rng(10)
    for _ in range(20):
        pred, gt = random_frames(rng)[0]
        other = pred.copy()
        ignored = gt == 255
        other[ignored] = rng.integers(0, 12, int(ignored.sum()), dtype=np.uint8)
        assert np.array_equal(confusion_matrix(pred, gt), confusion_matrix(other, gt))


def test_out_of_range_values_raise() -> None:
    gt = np.zeros(16, dtype=np.uint8)
    pred = np.zeros(16, dtype=np.uint8)
    pred[3] = 12  # would alias into (gt 1, pred 0) if counted
    with pytest.raises(ValueError, match="prediction"):
        confusion_matrix(pred, gt)
    with pytest.raises(ValueError, match="prediction"):
        confusion_matrix(pred.astype(np.int64), gt)
    gt[5] = 254
    with pytest.raises(ValueError, match="ground-truth"):
        confusion_matrix(np.zeros(16, dtype=np.uint8), gt)
    with pytest.raises(ValueError, match="shape"):
        confusion_matrix(np.zeros(4, dtype=np.uint8), np.zeros(5, dtype=np.uint8))


def test_counts_do_not_overflow_int32() -> None:
    """Split-level counts above 2**31 (Occ-ScanNet val has 2.56e9 voxels) stay exact in int64."""
    acc = SSCConfusion()
    frame = np.zeros((60, 60, 36), dtype=np.uint8)
    acc.update(frame, frame)
    acc.cm *= 20_000  # 20,000 such frames
    assert acc.cm[0, 0] == 129_600 * 20_000 > 2**31
    assert acc.cm.dtype == np.int64


# ----------------------------------------------------------------------------------- hand-computed


def test_hand_computed_case() -> None:
    """Eight voxels worked out by hand.

    gt   = [0, 0, 1, 1, 2, 2, 255, 3]
    pred = [0, 1, 1, 2, 2, 0,   5, 0]
    valid: the first six and the last (gt 255 dropped).
    completion: TP = #(gt>0, pred>0) = voxels 2,3,4 -> 3; FP = #(gt=0, pred>0) = voxel 1 -> 1;
                FN = #(gt>0, pred=0) = voxels 5,7 -> 2.
                P = 3/4, R = 3/5, IoU = 3/6 = 1/2.
    class 0: TP 1 (v0), FP 2 (v5, v7), FN 1 (v1) -> 1/(4 + 1e-5)
    class 1: TP 1 (v2), FP 1 (v1), FN 1 (v3)     -> 1/(3 + 1e-5)
    class 2: TP 1 (v4), FP 1 (v3), FN 1 (v5)     -> 1/(3 + 1e-5)
    class 3: TP 0, FP 0, FN 1 (v7)               -> 0
    classes 4..11 absent everywhere -> 0 each, still in the divisor:
    mIoU = (1/(3+1e-5) + 1/(3+1e-5)) / 11.
    """
    gt = np.array([0, 0, 1, 1, 2, 2, 255, 3], dtype=np.uint8)
    pred = np.array([0, 1, 1, 2, 2, 0, 5, 0], dtype=np.uint8)
    s = scores_from_confusion(confusion_matrix(pred, gt))
    assert (s.completion_tp, s.completion_fp, s.completion_fn) == (3, 1, 2)
    assert s.precision == 0.75 and s.recall == 0.6 and s.iou == 0.5
    assert s.per_class_iou[0] == pytest.approx(1 / (4 + 1e-5), abs=1e-15)
    assert s.per_class_iou[1] == pytest.approx(1 / (3 + 1e-5), abs=1e-15)
    assert s.per_class_iou[2] == pytest.approx(1 / (3 + 1e-5), abs=1e-15)
    assert s.per_class_iou[3:] == (0.0,) * 9
    assert s.miou == pytest.approx(2 / (3 + 1e-5) / 11, abs=1e-15)


def test_hand_computed_no_true_positive_gives_zero_completion() -> None:
    """gt = [0, 1], pred = [1, 0]: TP = 0, so P = R = IoU = 0 (no division by zero), FP = FN = 1."""
    s = scores_from_confusion(confusion_matrix(np.array([1, 0], np.uint8), np.array([0, 1], np.uint8)))
    assert (s.completion_tp, s.completion_fp, s.completion_fn) == (0, 1, 1)
    assert s.precision == s.recall == s.iou == 0.0
    assert s.miou == 0.0


def test_hand_computed_perfect_prediction() -> None:
    """gt = pred = [0, 3, 3, 7]: every present class gets 1/(1 + 1e-5/n); classes absent count 0."""
    gt = np.array([0, 3, 3, 7], np.uint8)
    s = scores_from_confusion(confusion_matrix(gt.copy(), gt))
    assert s.iou == s.precision == s.recall == 1.0
    assert s.per_class_iou[3] == pytest.approx(2 / (2 + 1e-5), abs=1e-15)
    assert s.per_class_iou[7] == pytest.approx(1 / (1 + 1e-5), abs=1e-15)
    assert s.miou == pytest.approx((2 / (2 + 1e-5) + 1 / (1 + 1e-5)) / 11, abs=1e-15)


# ----------------------------------------------------------------------------------------- golden


@pytest.fixture(scope="module")
def golden() -> tuple[dict, np.lib.npyio.NpzFile]:
    data = json.loads(reference_file(GOLDEN / "golden_nyu_synthetic.json").read_text())
    return data, np.load(reference_file(GOLDEN / "golden_nyu_synthetic.npz"))


@pytest.mark.golden
def test_golden_sscmetrics_one_add_batch_of_two_frames(golden: tuple[dict, np.lib.npyio.NpzFile]) -> None:
    """The official SSCMetrics after ONE add_batch of the 2-frame batch metrics_y_pred / metrics_y_true."""
    data, arrays = golden
    y_pred, y_true = arrays["metrics_y_pred"], arrays["metrics_y_true"]
    assert y_pred.shape == y_true.shape == (2, 60, 36, 60)
    acc = SSCConfusion()
    for pred, gt in zip(y_pred, y_true, strict=True):
        acc.update(pred, gt)
    s = acc.compute()
    raw = data["SSCMetrics_raw"]
    assert (s.completion_tp, s.completion_fp, s.completion_fn) == (raw["completion_tp"], raw["completion_fp"],
                                                                   raw["completion_fn"])
    cm = acc.cm
    tps = np.diag(cm)
    assert tps.tolist() == raw["tps"]
    assert (cm.sum(axis=0) - tps).tolist() == raw["fps"]
    assert (cm.sum(axis=1) - tps).tolist() == raw["fns"]
    stats = data["SSCMetrics_after_one_add_batch"]
    assert abs(s.precision - stats["precision"]) <= TOL
    assert abs(s.recall - stats["recall"]) <= TOL
    assert abs(s.iou - stats["iou"]) <= TOL
    np.testing.assert_allclose(s.per_class_iou, stats["iou_ssc"], rtol=0, atol=TOL)
    assert abs(s.miou - stats["iou_ssc_mean"]) <= TOL
    # the naive reference agrees too
    assert_same(occbench_metrics(list(zip(y_pred, y_true, strict=True))),
                reference_ssc_metrics(list(zip(y_pred, y_true, strict=True))))


@pytest.mark.golden
def test_golden_timing_stats_follow_the_conventions() -> None:
    """timings_data.json's 'get_stats_after_4_add_batch' (its inputs are not stored, so only the conventions
    can be checked): IoU = 1/(1/P + 1/R - 1) without epsilon, and mIoU = mean of classes 1..11 (divisor 11)."""
    path = reference_file(GOLDEN / "timings_data.json")
    stats = json.loads(path.read_text())["SSCMetrics.get_stats_after_4_add_batch"]
    p, r = stats["precision"], stats["recall"]
    assert abs(stats["iou"] - 1 / (1 / p + 1 / r - 1)) <= TOL
    assert abs(stats["iou_ssc_mean"] - float(np.mean(stats["iou_ssc"][1:]))) <= TOL
    assert abs(stats["iou_ssc_mean"] - float(np.mean(stats["iou_ssc"]))) > 1e-4  # not over 12 classes


def test_numpy_fallback_matches_kernel() -> None:
    rng = np.random.default_rng(11)
    for _ in range(20):
        pred, gt = random_frames(rng)[0]
        assert np.array_equal(_kernels.confusion_numpy(pred, gt, 12, 255), confusion_matrix(pred, gt))


@st.composite
def frame_pairs(draw: st.DrawFn) -> list[tuple[np.ndarray, np.ndarray]]:
    n = draw(st.integers(1, 3))
    size = draw(st.integers(1, 300))
    labels = st.sampled_from(list(range(12)) + [255])
    out = []
    for _ in range(n):
        gt = draw(arrays(np.uint8, size, elements=labels))
        pred = draw(arrays(np.uint8, size, elements=st.integers(0, 11)))
        out.append((pred, gt))
    return out


@settings(max_examples=150, deadline=None)
@given(frame_pairs())
def test_property_matches_reference(frames: list[tuple[np.ndarray, np.ndarray]]) -> None:
    assert_same(occbench_metrics(frames), reference_ssc_metrics(frames))
    s = occbench_metrics(frames)
    for key in ("precision", "recall", "iou", "miou"):
        assert 0.0 <= float(s[key]) <= 1.0  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["nyuv2", "occscannet", "occscannet-mini"])
def test_fused_unknown_counts_equal_prepare_gt(name: str) -> None:
    """cm + unknown row (one pass) == the matrix of protocol.prepare_gt(stored), for both unknown policies."""
    from occbench.metrics import confusion_matrix_with_unknown

    proto = load_protocol(name)
    rng = np.random.default_rng(13)
    for dtype in (np.uint8, np.int64):
        stored = rng.integers(0, 12, proto.grid_shape).astype(np.uint8)
        stored[rng.random(stored.shape) < 0.25] = 255
        pred = rng.integers(0, 12, proto.grid_shape).astype(dtype)
        cm, unknown = confusion_matrix_with_unknown(pred, stored)
        assert unknown.sum() == (stored == 255).sum()
        if proto.unknown_policy == "as_empty":
            cm[proto.empty_id] += unknown
        assert np.array_equal(cm, confusion_matrix(pred, proto.prepare_gt(stored)))


def test_fast_kernel_splits_long_inputs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Inputs longer than _MAX_WORDS_PER_CALL words go through several kernel calls (so that no uint32 bin
    overflows; real grids need one call): with a tiny limit, the split sums to the same matrix."""
    rng = np.random.default_rng(14)
    gt = rng.integers(0, 12, 16 * 10 + 5, dtype=np.uint8)
    gt[::5] = 255
    pred = rng.integers(0, 12, gt.size, dtype=np.uint8)
    whole = confusion_matrix(pred, gt)
    monkeypatch.setattr(_kernels, "_MAX_WORDS_PER_CALL", 4)
    assert np.array_equal(confusion_matrix(pred, gt), whole)
    assert np.array_equal(whole, _kernels.confusion_numpy(pred, gt, 12, 255))
    pred[-20] = 12  # a bad value in a later call is still caught
    with pytest.raises(ValueError, match="prediction"):
        confusion_matrix(pred, gt)
