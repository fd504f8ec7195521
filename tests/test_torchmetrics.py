"""occbench.integrations.torchmetrics: SSCMetric against `occbench eval` bit for bit, and SSCMetrics against the
official
class (golden values) and a slow reference written here from its definition (monoscene/loss/sscMetrics.py).

The slow references share no code with occbench: per-voxel Python loops over small arrays, or per-class
boolean counts in numpy.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")
pytest.importorskip("occbench.integrations.torchmetrics")  # needs torchmetrics (extra "torch"); imports it safely

from click.testing import CliRunner  # noqa: E402

from occbench.cli import cli  # noqa: E402
from occbench.testing.mocks import MockReader, make_mock_benchmark, mock_dataset_registered, mock_predictions  # noqa: E402
from occbench.protocols import load_protocol  # noqa: E402
from occbench.results import load_result  # noqa: E402
from occbench.submissions.writer import write_submission  # noqa: E402
from occbench.integrations.torchmetrics import (  # noqa: E402
    MetricInputError,
    SSCMetric,
    SSCMetrics,
    confusion_counts,
    to_protocol_grid,
)
from reference_data import REFERENCE_DIR, reference_file  # noqa: E402

GOLDEN = REFERENCE_DIR / "golden"
SCORE_FIELDS = ("iou", "precision", "recall", "miou", "per_class_iou", "per_class_precision", "per_class_recall",
                "confusion_matrix")
#: mock protocol suffix -> the shipped protocol with the same semantics
SHIPPED = {"mock-nyuv2": "nyuv2", "mock-occscannet": "occscannet",
           "mock-occscannet-embodiedocc": "occscannet-embodiedocc"}


# ------------------------------------------------------------------------------ parity with `occbench eval`


def _edit_targets(bench, reader: MockReader) -> dict[str, np.ndarray]:  # noqa: ANN001
    """Stored targets with: one all-unknown frame, class 9 absent everywhere, class 10 never in the GT."""
    ids = next(iter(bench.frame_ids.values()))
    targets = {}
    for k, fid in enumerate(ids):
        t = reader.load_target(fid).copy()
        t[t == 9] = 4
        t[t == 10] = 5
        if k == 1:
            t[:] = 255
        np.save(bench.root / "targets" / f"{fid}.npy", t)
        targets[fid] = t
    return targets


def _edit_predictions(preds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {}
    for fid, p in preds.items():
        p = p.copy()
        p[p == 9] = 0  # class 9: absent from GT and predictions -> IoU 0, still in the mean
        out[fid] = p
    return out


@pytest.fixture(scope="module", params=["nyuv2", "occscannet"])
def scored(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A mock benchmark, predictions, and the `occbench eval --protocol all` result of each protocol."""
    like = request.param
    tmp = tmp_path_factory.mktemp(f"tm-{like}")
    bench = make_mock_benchmark(tmp / "gt", like, n_frames=5, seed=3)
    reader = MockReader(bench.root)
    targets = _edit_targets(bench, reader)
    preds = _edit_predictions(mock_predictions(bench, seed=5, flip=0.3))
    write_submission(tmp / "pred", preds, {"dataset": bench.name})
    with mock_dataset_registered(bench):
        res = CliRunner().invoke(cli, ["eval", "--pred", str(tmp / "pred"), "--dataset", bench.name, "--split",
                                       "val", "--data-root", str(bench.root), "--protocol", "all",
                                       "--out", str(tmp / "r.json")])
    assert res.exit_code == 0, res.output
    results = {}
    for path in bench.protocol_paths:
        proto = load_protocol(path, allow_path=True)
        one = len(bench.protocol_paths) == 1  # with several protocols, --out r.json becomes r.<protocol>.json
        results[proto.name] = (proto, load_result(tmp / ("r.json" if one else f"r.{proto.name}.json")))
    return {"bench": bench, "targets": targets, "preds": preds, "results": results}


def _assert_same_scores(ours: dict, result: dict) -> None:
    for field in SCORE_FIELDS:
        assert ours[field] == result[field], field  # exact: same integers, same float64 operations


def test_mock_protocols_have_the_shipped_semantics(scored: dict) -> None:
    for name, (proto, _) in scored["results"].items():
        assert proto.semantics_hash() == load_protocol(SHIPPED[name]).semantics_hash()


def test_labels_frame_by_frame_equal_occbench_eval(scored: dict) -> None:
    """Each protocol, by its shipped name, fed unbatched labels and targets as stored."""
    for name, (_, result) in scored["results"].items():
        metric = SSCMetric(SHIPPED[name])
        for fid, pred in scored["preds"].items():
            metric.update(torch.from_numpy(pred), torch.from_numpy(scored["targets"][fid]))
        ours = metric.compute()
        _assert_same_scores(ours, result)
        assert ours["confusion_matrix"][9] == [0] * 12 and all(row[9] == 0 for row in ours["confusion_matrix"])
        assert ours["per_class_iou"]["tvs"] == 0.0 and ours["per_class_iou"]["furniture"] == 0.0


def test_the_fixture_exercises_every_rule(scored: dict) -> None:
    """The all-unknown frame, absent classes and the axis swap each change the numbers here, so the parity
    above would catch a metric that got any of them wrong."""
    results = scored["results"]
    ids = list(scored["preds"])
    unknown_frame = ids[1]
    for name, (proto, result) in results.items():
        without = SSCMetric(proto)
        for fid in ids:
            if fid != unknown_frame:
                without.update(torch.from_numpy(scored["preds"][fid]), torch.from_numpy(scored["targets"][fid]))
        changed = without.compute()["confusion_matrix"] != result["confusion_matrix"]
        assert changed == (proto.unknown_policy == "as_empty"), name  # ignored: the frame adds nothing
        assert result["miou"] * 11 == pytest.approx(sum(v for k, v in result["per_class_iou"].items()
                                                        if k != "empty"))  # divisor 11 with two zero classes
    if "mock-occscannet-embodiedocc" in results:
        proto, result = results["mock-occscannet-embodiedocc"]
        unswapped = SSCMetric(proto, target_grid="protocol")  # wrong on purpose: stored targets, no swap
        for fid, pred in scored["preds"].items():
            unswapped.update(torch.from_numpy(pred), torch.from_numpy(scored["targets"][fid]))
        assert unswapped.compute()["confusion_matrix"] != result["confusion_matrix"]


def test_batches_logits_and_target_layouts_equal_occbench_eval(scored: dict) -> None:
    ids = list(scored["preds"])
    preds = np.stack([scored["preds"][f] for f in ids])
    stored = np.stack([scored["targets"][f] for f in ids])
    for name, (proto, result) in scored["results"].items():
        # uneven batches of labels, int64 (as an argmax gives them)
        m = SSCMetric(proto)
        m.update(torch.from_numpy(preds[:3]).long(), torch.from_numpy(stored[:3]))
        m.update(torch.from_numpy(preds[3:]).long(), torch.from_numpy(stored[3:]).long())
        _assert_same_scores(m.compute(), result)
        # logits (B, C, *grid) whose argmax is the prediction, in two batches with two batch axes
        m = SSCMetric(proto)
        gen = torch.Generator().manual_seed(0)
        for sl in (slice(0, 4), slice(4, 5)):
            lab = torch.from_numpy(preds[sl]).long()
            logits = torch.rand((lab.shape[0], 12, *lab.shape[1:]), generator=gen)
            logits.scatter_(1, lab.unsqueeze(1), 2.0)  # the predicted class wins by a margin
            m.update(logits.unsqueeze(0), torch.from_numpy(stored[sl]).unsqueeze(0))
        _assert_same_scores(m.compute(), result)
        # targets already in the protocol's grid (as EmbodiedOcc's loader gives them)
        m = SSCMetric(proto, target_grid="protocol")
        in_grid = np.stack([np.transpose(t, proto.gt_axes_transform) if proto.gt_axes_transform else t
                            for t in stored])
        m.update(torch.from_numpy(preds), torch.from_numpy(np.ascontiguousarray(in_grid)))
        _assert_same_scores(m.compute(), result)
        # the scatter_add histogram (what runs on accelerators) and numpy inputs
        m = SSCMetric(proto, histogram="scatter_add")
        m.update(preds, stored)
        _assert_same_scores(m.compute(), result)


def test_forward_returns_the_batch_and_accumulates(scored: dict) -> None:
    name, (proto, result) = next(iter(scored["results"].items()))
    m = SSCMetric(proto)
    ids = list(scored["preds"])
    first = m(torch.from_numpy(scored["preds"][ids[0]]), torch.from_numpy(scored["targets"][ids[0]]))
    single = SSCMetric(proto)
    single.update(torch.from_numpy(scored["preds"][ids[0]]), torch.from_numpy(scored["targets"][ids[0]]))
    assert first == single.compute()
    for fid in ids[1:]:
        m(torch.from_numpy(scored["preds"][fid]), torch.from_numpy(scored["targets"][fid]))
    _assert_same_scores(m.compute(), result)
    m.reset()
    assert int(m.confusion.sum()) == 0 and m.confusion.dtype == torch.int64


# ------------------------------------------------------------------------------------- hand-computed cases


def _hand_case(grid: tuple[int, int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    gt = torch.zeros(grid, dtype=torch.uint8)
    pred = torch.zeros(grid, dtype=torch.uint8)
    gt[0, 0, 0] = 1; pred[0, 0, 0] = 1      # completion TP, class-1 TP  # noqa: E702
    gt[0, 0, 1] = 1                         # completion FN, class-1 FN
    gt[0, 0, 2] = 255; pred[0, 0, 2] = 3    # unknown voxel predicted occupied  # noqa: E702
    pred[1, 1, 1] = 2                       # completion FP, class-2 FP
    return pred, gt


def test_hand_computed_ignore_policy() -> None:
    pred, gt = _hand_case((60, 36, 60))
    m = SSCMetric("nyuv2")
    m.update(pred, gt)
    s = m.compute()
    assert (s["precision"], s["recall"], s["iou"]) == (0.5, 0.5, 1 / 3)
    n_valid = 60 * 36 * 60 - 1
    tp0 = n_valid - 3
    assert s["per_class_iou"]["empty"] == tp0 / (tp0 + 1 + 1 + 1e-5)
    assert s["per_class_iou"]["ceiling"] == 1 / (1 + 0 + 1 + 1e-5)
    assert s["per_class_iou"]["floor"] == 0.0 and s["per_class_iou"]["wall"] == 0.0
    assert s["miou"] == pytest.approx((1 / (2 + 1e-5)) / 11, abs=1e-16)
    assert sum(map(sum, s["confusion_matrix"])) == n_valid


def test_hand_computed_as_empty_policy() -> None:
    """ISO's Occ-ScanNet: the unknown voxel is empty ground truth, so predicting 3 there is an FP."""
    pred, gt = _hand_case((60, 60, 36))
    m = SSCMetric("occscannet")
    m.update(pred, gt)
    s = m.compute()
    assert (s["precision"], s["recall"], s["iou"]) == (1 / 3, 0.5, 0.25)
    assert s["confusion_matrix"][0][3] == 1 and sum(map(sum, s["confusion_matrix"])) == 60 * 60 * 36
    assert s["per_class_iou"]["wall"] == 0.0


def test_hand_computed_axis_swap() -> None:
    """EmbodiedOcc: a stored voxel (i, j, k) is scored at (j, i, k) of the prediction grid."""
    gt = torch.zeros((60, 60, 36), dtype=torch.uint8)
    gt[1, 5, 2] = 4
    pred = torch.zeros_like(gt)
    pred[5, 1, 2] = 4
    m = SSCMetric("occscannet-embodiedocc")
    m.update(pred, gt)
    assert m.compute()["per_class_iou"]["window"] == 1 / (1 + 1e-5)
    m = SSCMetric("occscannet")
    m.update(pred, gt)
    assert m.compute()["per_class_iou"]["window"] == 0.0


def test_all_unknown_frames_score_nothing_under_ignore_and_empty_under_as_empty() -> None:
    gt = torch.full((2, 60, 36, 60), 255, dtype=torch.uint8)
    m = SSCMetric("nyuv2")
    m.update(torch.ones_like(gt), gt)
    s = m.compute()
    assert sum(map(sum, s["confusion_matrix"])) == 0
    assert (s["iou"], s["precision"], s["recall"], s["miou"]) == (0.0, 0.0, 0.0, 0.0)
    gt = torch.full((60, 60, 36), 255, dtype=torch.uint8)
    m = SSCMetric("occscannet")
    m.update(torch.zeros_like(gt), gt)
    assert m.compute()["confusion_matrix"][0][0] == 60 * 60 * 36


def test_to_protocol_grid_matches_numpy_transpose() -> None:
    x = torch.arange(2 * 60 * 60 * 36).reshape(2, 60, 60, 36)
    proto = load_protocol("occscannet-embodiedocc")
    assert torch.equal(to_protocol_grid(x, proto), torch.from_numpy(np.transpose(x.numpy(), (0, 2, 1, 3))))
    assert to_protocol_grid(x, "occscannet") is x


# ------------------------------------------------------------------------------------------ bad input


def test_out_of_range_values_raise_and_leave_the_counts_alone() -> None:
    m = SSCMetric("nyuv2")
    gt = torch.zeros((60, 36, 60), dtype=torch.uint8)
    pred = torch.zeros_like(gt)
    m.update(pred, gt)
    before = m.confusion.clone()
    bad_pred = pred.clone()
    bad_pred[0, 0, :3] = 12
    with pytest.raises(MetricInputError, match=r"3 predicted labels outside 0\.\.11 \(e\.g\. 12\)"):
        m.update(bad_pred, gt)
    neg = pred.long()
    neg[5, 5, 5] = -1
    with pytest.raises(ValueError, match=r"outside 0\.\.11 \(e\.g\. -1\)"):
        m.update(neg, gt)
    bad_gt = gt.long()
    bad_gt[1, 1, 1] = 13
    bad_gt[1, 1, 2] = 70000
    bad_gt[1, 1, 3] = 255  # the ignore id is fine
    with pytest.raises(MetricInputError, match=r"2 target voxels that are neither a class 0\.\.11 nor the ignore "
                                               r"id 255 \(e\.g\. 13, 70000\)") as err:
        m.update(pred, bad_gt)
    assert len(err.value.problems) == 1
    with pytest.raises(MetricInputError) as err:
        m.update(bad_pred, bad_gt)
    assert len(err.value.problems) == 2  # one line per problem, both listed
    pred_on_unknown = bad_pred.clone()
    gt_unknown = gt.clone()
    gt_unknown[0, 0, :3] = 255
    with pytest.raises(MetricInputError):  # checked on ignored voxels too, as `occbench validate` does
        m.update(pred_on_unknown, gt_unknown)
    assert torch.equal(m.confusion, before)


def test_shapes_dtypes_and_devices_are_checked() -> None:
    m = SSCMetric("nyuv2")
    gt = torch.zeros((2, 60, 36, 60), dtype=torch.uint8)
    cases = {
        "labels of shape": (torch.zeros((1, 60, 36, 60), dtype=torch.uint8), gt),
        "grid": (torch.zeros((60, 60, 36), dtype=torch.uint8), torch.zeros((60, 60, 36), dtype=torch.uint8)),
        "logits of shape": (torch.zeros((2, 11, 60, 36, 60)), gt),
        "integer labels or floating logits": (torch.zeros((2, 60, 36, 60), dtype=torch.bool), gt),
        "target must hold integer labels": (torch.zeros((2, 60, 36, 60), dtype=torch.uint8), gt.float()),
    }
    for message, (pred, target) in cases.items():
        with pytest.raises(MetricInputError, match=message):
            m.update(pred, target)
    with pytest.raises(MetricInputError, match="must be a torch.Tensor or numpy.ndarray"):
        m.update([0, 1], gt)
    with pytest.raises(MetricInputError, match="target_grid"):
        SSCMetric("nyuv2", target_grid="eval")  # type: ignore[arg-type]
    from occbench.errors import UsageError

    with pytest.raises(UsageError, match="unknown protocol"):
        SSCMetric("kitti")


# ------------------------------------------------------------------- the histogram against a slow reference


def slow_counts(labels: np.ndarray, target: np.ndarray, n_classes: int, ignore_id: int):  # noqa: ANN201
    """Per-voxel loop: the confusion matrix, predictions on unknown voxels, voxels with bad values."""
    cm = [[0] * n_classes for _ in range(n_classes)]
    unknown = [0] * n_classes
    invalid = 0
    for p, g in zip(labels.ravel().tolist(), target.ravel().tolist(), strict=True):
        if not 0 <= p < n_classes or not (0 <= g < n_classes or g == ignore_id):
            invalid += 1
        elif g == ignore_id:
            unknown[p] += 1
        else:
            cm[g][p] += 1
    return cm, unknown, invalid


DTYPES = {"uint8": (torch.uint8, 0, 255), "int8": (torch.int8, -128, 127), "int16": (torch.int16, -40000, 40000),
          "int32": (torch.int32, -2**31, 2**31 - 1), "int64": (torch.int64, -2**40, 2**40)}


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(0, 300), pred_dtype=st.sampled_from(sorted(DTYPES)),
       gt_dtype=st.sampled_from(sorted(DTYPES)), wild=st.floats(0, 0.2), histogram=st.sampled_from(
           ["bincount", "scatter_add"]))
def test_confusion_counts_match_a_per_voxel_loop(seed: int, n: int, pred_dtype: str, gt_dtype: str, wild: float,
                                                 histogram: str) -> None:
    rng = np.random.default_rng(seed)
    pdt, plo, phi = DTYPES[pred_dtype]
    gdt, glo, ghi = DTYPES[gt_dtype]
    labels = rng.integers(0, 12, n)
    target = np.where(rng.random(n) < 0.2, 255, rng.integers(0, 12, n))
    # a few wild values of each dtype's full range (out of range: must land in `invalid`, never in a class)
    lw = rng.random(n) < wild
    labels[lw] = rng.integers(max(plo, -2**40), min(phi, 2**40) + 1, int(lw.sum()))
    gw = rng.random(n) < wild
    target[gw] = rng.integers(max(glo, -2**40), min(ghi, 2**40) + 1, int(gw.sum()))
    labels_t = torch.from_numpy(labels.astype(np.int64)).clamp(plo, phi).to(pdt)
    target_t = torch.from_numpy(target.astype(np.int64))
    if gt_dtype == "int8":
        target_t = torch.where(target_t == 255, -1, target_t)  # int8 has no 255: then -1 is simply invalid
    target_t = target_t.clamp(glo, ghi).to(gdt)
    cm, unknown, invalid = confusion_counts(labels_t, target_t, n_classes=12, ignore_id=255, histogram=histogram)
    ref_cm, ref_unknown, ref_invalid = slow_counts(labels_t.long().numpy(), target_t.long().numpy(), 12, 255)
    assert cm.tolist() == ref_cm
    assert unknown.tolist() == ref_unknown
    assert int(invalid) == ref_invalid
    assert labels_t.dtype == pdt  # inputs untouched in dtype


def test_inputs_are_not_modified() -> None:
    labels = torch.full((60, 36, 60), 3, dtype=torch.int16)
    target = torch.full((60, 36, 60), 2, dtype=torch.int16)
    m = SSCMetric("nyuv2")
    m.update(labels, target)
    assert int(labels.unique()) == 3 and int(target.unique()) == 2


# --------------------------------------------------------------------- SSCMetrics (the drop-in) vs official


def slow_official(batches: list[tuple]) -> dict:  # noqa: C901 - written to follow the definition literally
    """MonoScene's SSCMetrics from its definition, one voxel at a time: for each add_batch,
    completion over voxels with y_true != 255 [and nonempty] [and nonsurface]; semantic over
    y_true != 255 [and nonempty]; counts summed; ratios once in get_stats."""
    n_classes = 12
    c_tp = c_fp = c_fn = 0
    tps, fps, fns = [0] * n_classes, [0] * n_classes, [0] * n_classes
    for y_pred, y_true, nonempty, nonsurface in batches:
        y_pred, y_true = np.asarray(y_pred), np.asarray(y_true)
        ne = np.ones(y_true.shape, bool) if nonempty is None else np.broadcast_to(np.asarray(nonempty) == 1,
                                                                                   y_true.shape)
        ns = np.ones(y_true.shape, bool) if nonsurface is None else np.broadcast_to(np.asarray(nonsurface) == 1,
                                                                                     y_true.shape)
        for p, g, a, b in zip(y_pred.ravel().tolist(), y_true.ravel().tolist(), ne.ravel().tolist(),
                              ns.ravel().tolist(), strict=True):
            if g == 255 or not a:
                continue
            if b:
                c_tp += int(g > 0 and p > 0)
                c_fp += int(g == 0 and p > 0)
                c_fn += int(g > 0 and p == 0)
            for c in range(n_classes):
                tps[c] += int(g == c and p == c)
                fps[c] += int(g != c and p == c)
                fns[c] += int(g == c and p != c)
    if c_tp:
        precision, recall, iou = c_tp / (c_tp + c_fp), c_tp / (c_tp + c_fn), c_tp / (c_tp + c_fp + c_fn)
    else:
        precision = recall = iou = 0
    iou_ssc = [tps[c] / (tps[c] + fps[c] + fns[c] + 1e-5) for c in range(n_classes)]
    return {"precision": precision, "recall": recall, "iou": iou, "iou_ssc": iou_ssc,
            "iou_ssc_mean": sum(iou_ssc[1:]) / (n_classes - 1)}


def _assert_stats(stats: dict, ref: dict, tol: float = 1e-12) -> None:
    assert set(stats) == {"precision", "recall", "iou", "iou_ssc", "iou_ssc_mean"}
    for key in ("precision", "recall", "iou", "iou_ssc_mean"):
        assert abs(stats[key] - ref[key]) <= tol, key
    np.testing.assert_allclose(stats["iou_ssc"], ref["iou_ssc"], rtol=0, atol=tol)


@pytest.fixture(scope="module")
def golden() -> tuple[dict, dict]:
    data = json.loads(reference_file(GOLDEN / "golden_nyu_synthetic.json").read_text())
    arrays = np.load(reference_file(GOLDEN / "golden_nyu_synthetic.npz"))
    return data, {k: arrays[k] for k in ("metrics_y_pred", "metrics_y_true")}


@pytest.mark.golden
def test_drop_in_reproduces_the_official_golden_values_exactly(golden: tuple[dict, dict]) -> None:
    """One add_batch of the 2-frame batch the official class was run on: every count and score, bit for bit."""
    data, arrays = golden
    y_pred, y_true = arrays["metrics_y_pred"], arrays["metrics_y_true"]
    for make in (lambda a: a, torch.from_numpy):  # numpy arrays (as the repositories pass) and tensors
        m = SSCMetrics(12)
        m.add_batch(make(y_pred), make(y_true))
        stats = m.get_stats()
        ref = data["SSCMetrics_after_one_add_batch"]
        for key in ("precision", "recall", "iou", "iou_ssc_mean"):
            assert stats[key] == ref[key], key
        assert stats["iou_ssc"].tolist() == ref["iou_ssc"]
        assert stats["iou_ssc"].dtype == np.float64 and isinstance(stats["iou_ssc_mean"], np.floating)
        raw = data["SSCMetrics_raw"]
        assert (m.completion_tp, m.completion_fp, m.completion_fn) == (raw["completion_tp"], raw["completion_fp"],
                                                                       raw["completion_fn"])
        assert m.tps.tolist() == raw["tps"] and m.fps.tolist() == raw["fps"] and m.fns.tolist() == raw["fns"]
    # frame by frame gives the same (split-level sums)
    m = SSCMetrics(12)
    for p, t in zip(y_pred, y_true, strict=True):
        m.add_batch(p[None], t[None])
    assert m.get_stats()["iou_ssc"].tolist() == data["SSCMetrics_after_one_add_batch"]["iou_ssc"]


@pytest.mark.golden
def test_drop_in_on_golden_arrays_agrees_with_the_slow_reference(golden: tuple[dict, dict]) -> None:
    _, arrays = golden
    y_pred, y_true = arrays["metrics_y_pred"][:, :20, :10, :20], arrays["metrics_y_true"][:, :20, :10, :20]
    rng = np.random.default_rng(0)
    nonempty = rng.random(y_true.shape) < 0.7
    m = SSCMetrics(12)
    m.add_batch(y_pred, y_true, nonempty=nonempty)
    _assert_stats(m.get_stats(), slow_official([(y_pred, y_true, nonempty, None)]))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n_batches=st.integers(1, 3), with_nonempty=st.booleans(),
       with_nonsurface=st.booleans(), int_masks=st.booleans(), as_tensor=st.booleans())
def test_drop_in_matches_the_slow_reference_with_masks(seed: int, n_batches: int, with_nonempty: bool,
                                                       with_nonsurface: bool, int_masks: bool,
                                                       as_tensor: bool) -> None:
    rng = np.random.default_rng(seed)
    m = SSCMetrics(12)
    batches = []
    for _ in range(n_batches):
        shape = (int(rng.integers(1, 3)), 4, 3, 5)
        y_true = np.where(rng.random(shape) < 0.2, 255, rng.integers(0, 12, shape)).astype(np.uint8)
        y_pred = rng.integers(0, 12, shape)
        y_pred[rng.random(shape) < 0.5] = 0  # plenty of empties
        nonempty = (rng.random(shape) < 0.6) if with_nonempty else None
        nonsurface = (rng.random(shape[1:]) < 0.6) if with_nonsurface else None  # broadcasts over the batch
        if int_masks:
            nonempty = None if nonempty is None else nonempty.astype(np.int64)
            nonsurface = None if nonsurface is None else nonsurface.astype(np.uint8)
        batches.append((y_pred, y_true, nonempty, nonsurface))
        conv = (lambda a: None if a is None else torch.from_numpy(np.ascontiguousarray(a))) if as_tensor else \
            (lambda a: a)
        m.add_batch(conv(y_pred), conv(y_true), conv(nonempty), conv(nonsurface))
    _assert_stats(m.get_stats(), slow_official(batches))


def test_drop_in_interface_reset_and_errors() -> None:
    m = SSCMetrics(12)
    assert m.get_stats()["iou"] == 0 and m.get_stats()["iou_ssc_mean"] == 0.0  # before any batch
    y = np.zeros((1, 4, 4, 4), np.uint8)
    y[0, 0, 0, 0] = 2
    m.add_batch(y.astype(np.int64), y)
    assert m.get_stats()["iou"] == 1.0 and m.count == pytest.approx(1.0)
    m.reset()
    assert m.completion_tp == 0 and m.tps.sum() == 0 and m.count == pytest.approx(1e-8)
    with pytest.raises(MetricInputError, match="predicted labels outside"):
        m.add_batch(np.full((1, 4, 4, 4), 255), y)  # the official class would count 255 as a class-less FN
    with pytest.raises(MetricInputError, match="only 0 and 1"):
        m.add_batch(y, y, nonempty=np.full(y.shape, 2))
    with pytest.raises(MetricInputError, match="does not broadcast"):
        m.add_batch(y, y, nonempty=np.ones((3, 3), bool))
    with pytest.raises(MetricInputError, match="boolean or 0/1"):
        m.add_batch(y, y, nonsurface=np.ones(y.shape, np.float32))
    assert m.completion_tp == 0  # nothing was counted by the failed calls
    # logits work too (class axis before the grid), as do other grids than the protocols'
    logits = np.zeros((1, 12, 4, 4, 4), np.float32)
    logits[:, 0] = 1.0
    m.add_batch(logits, np.zeros((1, 4, 4, 4), np.int64))
    assert m.get_stats()["iou_ssc"][0] == 64 / (64 + 1e-5)


def test_logits_reduce_exactly_as_torch_argmax_ties_and_nan_included() -> None:
    gen = torch.Generator().manual_seed(1)
    logits = torch.randint(0, 3, (2, 12, 60, 36, 60), generator=gen).float()  # many ties
    logits[0, 4, 0, 0, :5] = float("nan")
    logits[1, :, 1, 1, 1] = float("nan")
    target = torch.randint(0, 12, (2, 60, 36, 60), generator=gen, dtype=torch.uint8)
    from_logits, from_labels = SSCMetric("nyuv2"), SSCMetric("nyuv2")
    from_logits.update(logits, target)
    from_labels.update(logits.argmax(dim=1), target)
    assert torch.equal(from_logits.confusion, from_labels.confusion)


def test_docs_worked_example_sum_the_counts_not_the_ratios() -> None:
    """docs/torchmetrics.md: rank 0 holds 1 chair voxel (predicted chair), rank 1 holds 9 (predicted empty).
    ``merge_state`` applies the same ``dist_reduce_fx`` sum a DDP sync applies."""
    chair = 5
    gt0 = torch.zeros((60, 36, 60), dtype=torch.uint8)
    gt0[0, 0, 0] = chair
    pred0 = gt0.clone()
    gt1 = torch.zeros_like(gt0)
    gt1[0, 0, :9] = chair
    pred1 = torch.zeros_like(gt0)
    rank0, rank1 = SSCMetric("nyuv2"), SSCMetric("nyuv2")
    rank0.update(pred0, gt0)
    rank1.update(pred1, gt1)
    s0, s1 = rank0.compute(), rank1.compute()
    assert (s0["per_class_iou"]["chair"], s0["iou"]) == (1 / (1 + 1e-5), 1.0)
    assert (s1["per_class_iou"]["chair"], s1["iou"]) == (0.0, 0.0)
    averaged = {k: (s0[k] + s1[k]) / 2 for k in ("iou", "miou")}
    rank0.merge_state(rank1)
    pooled = rank0.compute()
    assert pooled["per_class_iou"]["chair"] == 1 / (10 + 1e-5) and pooled["iou"] == 0.1
    assert round(averaged["iou"], 4) == 0.5 and round(averaged["miou"], 4) == 0.0455
    assert round(pooled["miou"], 4) == 0.0091
    single = SSCMetric("nyuv2")
    single.update(torch.stack([pred0, pred1]), torch.stack([gt0, gt1]))
    assert single.compute() == pooled
    with pytest.raises(MetricInputError, match="cannot be added"):
        rank0.merge_state(SSCMetric("occscannet"))


def test_class_count_limits_of_the_int16_codes() -> None:
    rng = np.random.default_rng(3)
    labels = torch.from_numpy(rng.integers(0, 125, 500))
    target = torch.from_numpy(np.where(rng.random(500) < 0.1, 255, rng.integers(0, 125, 500)))
    cm, unknown, invalid = confusion_counts(labels, target, n_classes=125, ignore_id=255)
    ref_cm, ref_unknown, ref_invalid = slow_counts(labels.numpy(), target.numpy(), 125, 255)
    assert cm.tolist() == ref_cm and unknown.tolist() == ref_unknown and int(invalid) == ref_invalid == 0
    with pytest.raises(MetricInputError, match=r"n_classes must be in 1\.\.125"):
        SSCMetrics(126)
    with pytest.raises(MetricInputError, match="ignore id"):
        SSCMetrics(12, ignore_id=5)
