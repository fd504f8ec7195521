"""Tests of occbench.stats: scene bootstrap CIs, paired comparison, axis-order check, tables, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from occbench.errors import ResultError, UsageError
from occbench.labels import CLASS_NAMES
from occbench.metrics import confusion_matrix, scores_from_confusion
from occbench.protocols import fingerprint_v1, frame_list_hash
from occbench.protocols import load_protocol
from occbench.results import encode_frame_confusions, scores_dict, write_result
from occbench.evaluation.diagnostics import AxisOrderCheck
from occbench.stats import (
    _bootstrap_counts, batch_scores, bootstrap_ci, compare_results, frame_bootstrap_ci, scene_confusions,
)
from occbench.reporting.text import format_ci, format_comparison


def random_cms(rng: np.random.Generator, n: int, *, quality: float = 0.7, voxels: int = 4000) -> np.ndarray:
    """Per-frame 12x12 matrices of a noisy predictor: each GT voxel predicted right with prob ``quality``."""
    gt_probs = np.array([0.6] + [0.4 / 11] * 11)
    out = np.zeros((n, 12, 12), dtype=np.int64)
    for f in range(n):
        q = np.clip(quality + rng.normal(0, 0.1), 0.05, 0.99)  # frames differ in difficulty
        gt_counts = rng.multinomial(voxels, gt_probs)
        for g, count in enumerate(gt_counts):
            wrong = np.full(12, (1 - q) / 11)
            wrong[g] = q
            out[f, g] = rng.multinomial(count, wrong)
    return out


def make_result(cms: np.ndarray, frame_ids: list[str], scene_ids: list[str],
                protocol: str = "occscannet") -> dict:
    """A minimal schema-1 result dict around per-frame matrices (the fields stats reads)."""
    proto = load_protocol(protocol)
    total = cms.sum(axis=0)
    frames_hash = frame_list_hash(frame_ids)
    result = {"schema_version": 1, "dataset": proto.dataset, "split": "val",
              "protocol": {**proto.summary(), "frames_hash": frames_hash,
                           "fingerprint": fingerprint_v1(proto.semantics_hash(), frames_hash)},
              "n_frames": len(frame_ids),
              "per_frame": {"frame_ids": frame_ids, "scene_ids": scene_ids,
                            "confusion": encode_frame_confusions(cms)}}
    result.update(scores_dict(total))
    return result


def clustered(rng: np.random.Generator, n_scenes: int, per_scene: int, quality: float = 0.7):
    """Per-frame matrices of ``n_scenes`` scenes x ``per_scene`` frames, with frame and scene ids."""
    cms = random_cms(rng, n_scenes * per_scene, quality=quality)
    scenes = [f"scene{s:04d}_00" for s in range(n_scenes) for _ in range(per_scene)]
    frames = [f"{s}/{i:05d}" for i, s in enumerate(scenes)]
    return cms, frames, scenes


# ---------------------------------------------------------------------------------------------- scores


def test_batch_scores_equal_reference_formulas_exactly() -> None:
    rng = np.random.default_rng(3)
    cms = rng.integers(0, 500, size=(50, 12, 12)).astype(np.int64)
    cms[5, :, 4] = 0
    cms[5, 4, :] = 0  # an absent class
    cms[7, 1:, 1:] = 0  # no completion TP -> P = R = IoU = 0
    batch = batch_scores(cms)
    for i in range(len(cms)):
        ref = scores_from_confusion(cms[i])
        assert batch["miou"][i] == ref.miou
        assert batch["iou"][i] == ref.iou
        assert batch["precision"][i] == ref.precision
        assert batch["recall"][i] == ref.recall
        assert tuple(batch["per_class_iou"][i]) == ref.per_class_iou
    assert batch["iou"][7] == 0.0 and batch["per_class_iou"][5, 4] == 0.0


def test_one_resample_equals_scores_of_its_matrix() -> None:
    rng = np.random.default_rng(0)
    cms, _, scenes = clustered(rng, 9, 3)
    _, scene_cms = scene_confusions(cms, scenes)
    counts = next(_bootstrap_counts(np.random.default_rng(11), 1, len(scene_cms)))[0]
    assert counts.sum() == len(scene_cms)  # S draws out of S
    resampled = np.tensordot(counts.astype(np.int64), scene_cms, axes=1)
    ref = scores_from_confusion(resampled)
    ci = bootstrap_ci(cms, scenes, n_resamples=1, seed=11)
    assert ci["miou"] == [ref.miou, ref.miou]
    assert ci["iou"] == [ref.iou, ref.iou]
    assert ci["per_class_iou"]["wall"] == [ref.per_class_iou[3]] * 2


def test_scene_confusions_sum_by_scene_in_first_seen_order() -> None:
    cms = np.arange(4 * 144, dtype=np.int64).reshape(4, 12, 12)
    scenes, summed = scene_confusions(cms, ["b", "a", "b", "c"])
    assert scenes == ["b", "a", "c"]
    assert np.array_equal(summed[0], cms[0] + cms[2])
    assert np.array_equal(summed[1], cms[1])
    assert np.array_equal(summed[2], cms[3])


# --------------------------------------------------------------------------------------------- bootstrap


def test_ci_contains_point_estimate_and_has_schema() -> None:
    rng = np.random.default_rng(1)
    cms, _, scenes = clustered(rng, 40, 5)
    ci = bootstrap_ci(cms, scenes, n_resamples=2000, seed=0)
    point = scores_from_confusion(cms.sum(axis=0))
    for key in ("miou", "iou", "precision", "recall"):
        lo, hi = ci[key]
        assert lo < getattr(point, key) < hi, key
        assert 0 <= lo < hi <= 1
    assert set(ci["per_class_iou"]) == set(CLASS_NAMES)
    for c, name in enumerate(CLASS_NAMES):
        lo, hi = ci["per_class_iou"][name]
        assert lo <= point.per_class_iou[c] <= hi
    assert ci["unit"] == "scene" and ci["n_scenes"] == 40 and ci["n_frames"] == 200
    assert ci["n_resamples"] == 2000 and ci["seed"] == 0 and ci["level"] == 0.95
    json.dumps(ci, allow_nan=False)  # JSON-safe


def test_ci_shrinks_with_more_scenes() -> None:
    rng = np.random.default_rng(2)
    small = bootstrap_ci(*clustered(rng, 10, 4)[::2], n_resamples=1000)
    large = bootstrap_ci(*clustered(rng, 250, 4)[::2], n_resamples=1000)
    width = lambda ci: ci["miou"][1] - ci["miou"][0]  # noqa: E731
    # width ~ 1/sqrt(scenes): 25x the scenes -> ~5x narrower; ask for at least 2.5x
    assert width(large) * 2.5 < width(small)


def test_higher_level_gives_wider_interval() -> None:
    cms, _, scenes = clustered(np.random.default_rng(4), 30, 2)
    narrow = bootstrap_ci(cms, scenes, n_resamples=1000, level=0.5)
    wide = bootstrap_ci(cms, scenes, n_resamples=1000, level=0.99)
    assert wide["miou"][0] < narrow["miou"][0] < narrow["miou"][1] < wide["miou"][1]


def test_scene_bootstrap_is_wider_than_frame_bootstrap_on_repeated_frames() -> None:
    """30 identical views per room carry the information of one view: the scene bootstrap must see that."""
    rng = np.random.default_rng(5)
    one_view = random_cms(rng, 40)
    cms = np.repeat(one_view, 30, axis=0)
    scenes = [f"scene{s:04d}_00" for s in range(40) for _ in range(30)]
    by_scene = bootstrap_ci(cms, scenes, n_resamples=1000)
    by_frame = frame_bootstrap_ci(cms, n_resamples=1000)
    width = lambda ci: ci["miou"][1] - ci["miou"][0]  # noqa: E731
    # frames are 30 exact copies: frame resampling underestimates the width by ~sqrt(30) = 5.5
    assert width(by_scene) > 3 * width(by_frame)
    assert by_frame["unit"] == "frame"


def test_bootstrap_is_deterministic_per_seed() -> None:
    cms, _, scenes = clustered(np.random.default_rng(6), 20, 3)
    first = bootstrap_ci(cms, scenes, n_resamples=500, seed=7)
    assert bootstrap_ci(cms, scenes, n_resamples=500, seed=7) == first
    assert bootstrap_ci(cms, scenes, n_resamples=500, seed=8)["miou"] != first["miou"]


def test_bootstrap_chunked_resampling_covers_all_resamples() -> None:
    # more resamples than one block: every resample must be drawn (values collected from all blocks)
    counts = list(_bootstrap_counts(np.random.default_rng(0), 9000, 5))
    assert sum(len(c) for c in counts) == 9000
    assert all((c.sum(axis=1) == 5).all() for c in counts)


def test_bootstrap_rejects_bad_input() -> None:
    cms = np.zeros((3, 12, 12), dtype=np.int64)
    with pytest.raises(UsageError, match="at least 2 scenes"):
        bootstrap_ci(cms, ["s", "s", "s"])
    with pytest.raises(ResultError, match="3 per-frame"):
        bootstrap_ci(cms, ["a", "b"])
    with pytest.raises(UsageError, match="level"):
        bootstrap_ci(cms, ["a", "b", "c"], level=1.5)
    with pytest.raises(UsageError, match="n_resamples"):
        bootstrap_ci(cms, ["a", "b", "c"], n_resamples=0)
    # every resample's scores are kept: 10**9 asked for ~130 GB before a MemoryError traceback
    with pytest.raises(UsageError, match=r"n_resamples must be at most 1,000,000, got 1,000,000,000"):
        bootstrap_ci(cms, ["a", "b", "c"], n_resamples=10**9)


# -------------------------------------------------------------------------------------------- comparison


def test_compare_identical_results_gives_zero_delta_and_p_one() -> None:
    cms, frames, scenes = clustered(np.random.default_rng(8), 25, 3)
    a = make_result(cms, frames, scenes)
    for method in ("bootstrap", "permutation"):
        cmp = compare_results(a, a, n_resamples=500, method=method)
        for key in ("miou", "iou", "precision", "recall"):
            assert cmp[key]["delta"] == 0.0
            assert cmp[key]["ci"] == [0.0, 0.0]
            assert cmp[key]["p_value"] == 1.0
        assert cmp["per_class_iou"]["chair"]["p_value"] == 1.0
        assert cmp["method"] == method and cmp["unit"] == "scene" and cmp["n_scenes"] == 25


def test_compare_clearly_better_method_has_small_p() -> None:
    rng = np.random.default_rng(9)
    cms_good, frames, scenes = clustered(rng, 30, 4, quality=0.8)
    cms_bad = random_cms(rng, len(frames), quality=0.5)
    # same GT per frame: rebuild the weak method's matrices on the good method's GT row sums
    for f in range(len(frames)):
        for g in range(12):
            p = np.full(12, 0.5 / 11)
            p[g] = 0.5
            cms_bad[f, g] = rng.multinomial(cms_good[f, g].sum(), p)
    a, b = make_result(cms_good, frames, scenes), make_result(cms_bad, frames, scenes)
    for method in ("bootstrap", "permutation"):
        cmp = compare_results(a, b, n_resamples=1000, method=method)
        assert cmp["miou"]["delta"] > 0.1
        assert cmp["miou"]["p_value"] < 0.01
        assert cmp["miou"]["ci"][0] > 0  # the interval excludes 0
        assert cmp["miou"]["a"] == pytest.approx(a["miou"]) and cmp["miou"]["b"] == pytest.approx(b["miou"])
    reverse = compare_results(b, a, n_resamples=1000)
    assert reverse["miou"]["delta"] == pytest.approx(-compare_results(a, b, n_resamples=1000)["miou"]["delta"])
    json.dumps(reverse, allow_nan=False)


def test_compare_similar_methods_not_significant() -> None:
    rng = np.random.default_rng(10)
    cms_a, frames, scenes = clustered(rng, 30, 3, quality=0.7)
    cms_b = random_cms(rng, len(frames), quality=0.7)
    for f in range(len(frames)):  # same GT, same quality, independent errors
        for g in range(12):
            p = np.full(12, 0.3 / 11)
            p[g] = 0.7
            cms_b[f, g] = rng.multinomial(cms_a[f, g].sum(), p)
    cmp = compare_results(make_result(cms_a, frames, scenes), make_result(cms_b, frames, scenes),
                          n_resamples=1000, method="permutation")
    assert cmp["miou"]["p_value"] > 0.05


def test_compare_aligns_frames_by_id() -> None:
    rng = np.random.default_rng(11)
    cms_a, frames, scenes = clustered(rng, 12, 3, quality=0.8)
    cms_b = random_cms(rng, len(frames), quality=0.6)
    a, b = make_result(cms_a, frames, scenes), make_result(cms_b, frames, scenes)
    order = rng.permutation(len(frames))
    b_shuffled = make_result(cms_b[order], [frames[i] for i in order], [scenes[i] for i in order])
    b_shuffled["protocol"] = b["protocol"]
    assert compare_results(a, b_shuffled, n_resamples=300) == compare_results(a, b, n_resamples=300)


def test_compare_refuses_other_protocol_and_other_frames() -> None:
    cms, frames, scenes = clustered(np.random.default_rng(12), 6, 2)
    a = make_result(cms, frames, scenes, protocol="occscannet")
    other_protocol = make_result(cms, frames, scenes, protocol="occscannet-embodiedocc")
    with pytest.raises(ResultError, match="different protocols") as exc:
        compare_results(a, other_protocol, names=("a.json", "b.json"))
    assert len(exc.value.problems) == 1 and "a.json" in exc.value.problems[0]
    fewer = make_result(cms[:-1], frames[:-1], scenes[:-1])
    with pytest.raises(ResultError, match="different frame sets"):
        compare_results(a, fewer)
    no_frames = dict(a)
    del no_frames["per_frame"]
    with pytest.raises(ResultError, match="no per_frame"):
        compare_results(a, no_frames)
    with pytest.raises(UsageError, match="method"):
        compare_results(a, a, method="t-test")


# ------------------------------------------------------------------------------------------- axis check


def room_like_grid(rng: np.random.Generator) -> np.ndarray:
    """A 60x60x36 GT with asymmetric content: floor, two walls, furniture boxes, some 255."""
    gt = np.zeros((60, 60, 36), dtype=np.uint8)
    gt[:, :, 0:2] = 2  # floor
    gt[0:3, :, :] = 3  # wall at x = 0 only (not at y = 0): transposing moves it
    for _ in range(8):
        x, y = rng.integers(5, 45, size=2)
        gt[x:x + rng.integers(3, 15), y:y + rng.integers(2, 6), 2:rng.integers(5, 20)] = rng.integers(5, 12)
    gt[50:, 50:, 30:] = 255
    return gt


def test_axis_check_warns_on_transposed_prediction_only() -> None:
    protocol = load_protocol("occscannet")
    rng = np.random.default_rng(13)
    good, bad = AxisOrderCheck(protocol), AxisOrderCheck(protocol)
    for _ in range(3):
        gt = room_like_grid(rng)
        noisy = gt.copy()
        noisy[gt == 255] = 0
        flip = rng.random(gt.shape) < 0.1
        noisy[flip] = rng.integers(0, 12, size=int(flip.sum()))
        good.add(noisy, gt)
        bad.add(np.ascontiguousarray(np.swapaxes(noisy, 0, 1)), gt)
    assert good.warning() is None
    report = good.to_dict()
    assert report["n_frames"] == 3 and report["miou_as_given"] > report["miou_axes_swapped"]
    expected = scores_from_confusion(confusion_matrix(noisy, gt)).miou
    assert AxisOrderCheck(protocol).to_dict()["miou_as_given"] is None
    single = AxisOrderCheck(protocol)
    single.add(noisy, gt)
    assert single.to_dict()["miou_as_given"] == expected
    message = bad.warning()
    assert message is not None and "\n" not in message
    assert "occscannet-embodiedocc" in message and "swapped" in message
    assert bad.to_dict()["miou_axes_swapped"] > 1.5 * bad.to_dict()["miou_as_given"]


def test_axis_check_names_iso_order_under_embodiedocc_and_stops_after_max_frames() -> None:
    protocol = load_protocol("occscannet-embodiedocc")
    check = AxisOrderCheck(protocol, max_frames=2)
    gt = room_like_grid(np.random.default_rng(14))
    pred = np.where(gt == 255, 0, gt).astype(np.uint8)
    for _ in range(4):
        check.add(np.ascontiguousarray(np.swapaxes(pred, 0, 1)), gt)
    assert check.n_frames == 2 and not check.wants_more
    assert "protocol occscannet" in check.warning()


def test_axis_check_not_applicable_to_non_square_grid() -> None:
    protocol = load_protocol("nyuv2")
    check = AxisOrderCheck(protocol)
    gt = np.zeros((60, 36, 60), dtype=np.uint8)
    check.add(gt, gt)
    assert not check.applicable and check.to_dict()["n_frames"] == 0 and check.warning() is None


# -------------------------------------------------------------------------------------------- tables, CLI


def table_rows(text: str) -> list[list[str]]:
    """Cells of the body rows of the markdown tables in ``text``."""
    return [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith("|") and not line.startswith("|--") and not line.startswith("|:")]


def test_format_ci_and_comparison_tables() -> None:
    cms, frames, scenes = clustered(np.random.default_rng(15), 10, 2)
    result = make_result(cms, frames, scenes)
    assert format_ci(result) == ""
    result["ci"] = bootstrap_ci(cms, scenes, n_resamples=200)
    text = format_ci(result)
    rows = {cells[0]: cells[1:] for cells in table_rows(text)}
    assert rows["miou"] == [f"{100 * result['miou']:.2f}", f"{100 * result['ci']['miou'][0]:.2f}",
                            f"{100 * result['ci']['miou'][1]:.2f}"]
    assert rows["IoU chair"][0] == f"{100 * result['per_class_iou']['chair']:.2f}" and "10 scenes" in text
    cmp_text = format_comparison(compare_results(result, result, n_resamples=50))
    assert "+0.00" in cmp_text and "1.0000" in cmp_text


def test_cli_compare_and_breakdown(tmp_path) -> None:
    from occbench.cli import cli

    rng = np.random.default_rng(16)
    cms_a, frames, scenes = clustered(rng, 8, 2, quality=0.8)
    cms_b = cms_a.copy()
    cms_b[:, 3, 3] -= cms_b[:, 3, 3] // 2  # B loses half its wall TPs to empty
    cms_b[:, 3, 0] += cms_a[:, 3, 3] // 2
    path_a, path_b, out = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "cmp.json"
    write_result(make_result(cms_a, frames, scenes), path_a)
    write_result(make_result(cms_b, frames, scenes), path_b)
    runner = CliRunner()
    res = runner.invoke(cli, ["compare", str(path_a), str(path_b), "--n-resamples", "300", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "| miou" in res.output and "IoU wall" in res.output
    saved = json.loads(out.read_text())
    assert saved["per_class_iou"]["wall"]["delta"] > 0 and saved["n_resamples"] == 300

    other = tmp_path / "other.json"
    write_result(make_result(cms_a[:-1], frames[:-1], scenes[:-1]), other)
    res = runner.invoke(cli, ["compare", str(path_a), str(other)])
    assert res.exit_code == 2
    assert res.output.count("\n") == 1 and res.output.startswith("error: ") and "frame sets" in res.output

    res = runner.invoke(cli, ["breakdown", str(path_a)])
    assert res.exit_code == 2 and "neither" in res.output
    res = runner.invoke(cli, ["breakdown", str(path_a), "--ci", "--n-resamples", "200"])
    assert res.exit_code == 0, res.output
    assert "percentile bootstrap over 8 scenes" in res.output


def test_format_axis_check_line() -> None:
    from occbench.reporting.text import format_axis_check

    assert format_axis_check({}) == ""
    assert format_axis_check({"axis_check": {"n_frames": 0}}) == ""
    text = format_axis_check({"axis_check": {"n_frames": 3, "miou_as_given": 0.05, "miou_axes_swapped": 0.3,
                                             "iou_as_given": 0.1, "iou_axes_swapped": 0.5, "warning": "swap!"}})
    assert text == ("axis-order check over 3 frames: mIoU 5.00 as given, 30.00 with axes 0 and 1 swapped\n"
                    "warning: swap!")


@pytest.mark.parametrize("command", [["compare", "a.json", "b.json"], ["breakdown", "--ci", "a.json"],
                                     ["eval", "--pred", "p", "--split", "val", "--ci"]])
def test_a_negative_seed_is_refused_by_the_option(command: list[str]) -> None:
    """numpy's default_rng raised ValueError on a negative seed: a traceback after the files were read."""
    from occbench.cli import cli

    res = CliRunner().invoke(cli, [*command, "--seed", "-1"])
    assert res.exit_code == 2 and "'--seed': -1 is not in the range 0<=x<=9223372036854775807" in res.output, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)



def test_cli_refuses_more_resamples_than_the_bound_in_one_line(tmp_path) -> None:
    """``occbench compare --n-resamples 10**9`` is one line and exit 2, before any resample is drawn."""
    from click.testing import CliRunner

    from occbench.cli import cli

    res = CliRunner().invoke(cli, ["compare", str(tmp_path / "a.json"), str(tmp_path / "b.json"),
                                   "--n-resamples", str(10**9)])
    assert res.exit_code == 2 and "1000000000 is not in the range" in res.output
