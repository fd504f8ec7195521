"""evaluate() / merge_results() / validate() on mock ground truth (occbench.testing.mocks)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from occbench.errors import DataError, ResultError, SubmissionError, UsageError
from occbench.evaluation.score import evaluate
from occbench.evaluation.validate import validate
from occbench.evaluation.merge import merge_results
from occbench.evaluation.choose import infer_dataset
from occbench.metrics import confusion_matrix, scores_from_confusion
from occbench.testing.mocks import (
    MockBenchmark,
    MockReader,
    make_mock_benchmark,
    mock_dataset_registered,
    mock_predictions,
)
from occbench.protocols import load_protocol, register_protocol_file
from occbench.results import decode_frame_confusions, dumps_result, verify_result
from occbench.submissions.scan import open_submission
from occbench.submissions.writer import write_submission
from conftest import MockSubmission

RESULT_FIELDS = {
    "schema_version", "occbench_version", "dataset", "split", "protocol", "complete", "n_frames",
    "n_frames_expected", "shard", "iou", "precision", "recall", "miou", "per_class_iou", "per_class_precision",
    "per_class_recall", "confusion_matrix", "voxels_scored", "voxels_masked", "predictions_digest", "per_frame",
    "checkpoint_selected_on_eval_split",
}


pytestmark = pytest.mark.usefixtures("private_cache")


@pytest.fixture()
def nyu(mock_submission: MockSubmission) -> tuple[MockBenchmark, Path]:
    return mock_submission("nyuv2", n_frames=5, seed=3)


@pytest.fixture()
def scannet(mock_submission: MockSubmission) -> tuple[MockBenchmark, Path]:
    return mock_submission("occscannet", n_frames=7, seed=4)


def expected_cm(bench: MockBenchmark, pred_dir: Path, protocol_path: str) -> np.ndarray:
    """The split matrix computed directly, frame by frame, without the evaluator."""
    proto = load_protocol(protocol_path)
    reader = MockReader(bench.root)
    cm = np.zeros((12, 12), dtype=np.int64)
    for fid in next(iter(bench.frame_ids.values())):
        pred = np.load(pred_dir / f"{fid}.npy")
        cm += confusion_matrix(pred, proto.prepare_gt(reader.load_target(fid)))
    return cm


def test_result_has_every_schema_field_and_right_numbers(nyu: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = nyu
    [result] = evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root)
    assert RESULT_FIELDS <= set(result)
    assert set(result["protocol"]) == {"name", "version", "id", "semantics_hash", "frames_hash", "fingerprint"}
    assert result["split"] == "test"  # alias resolved
    assert result["complete"] is True and result["shard"] is None
    assert result["n_frames"] == result["n_frames_expected"] == 5
    cm = expected_cm(bench, pred_dir, bench.protocol_paths[0])
    assert result["confusion_matrix"] == cm.tolist()
    s = scores_from_confusion(cm)
    assert result["miou"] == s.miou and result["iou"] == s.iou
    assert result["voxels_scored"] == int(cm.sum())
    assert result["voxels_scored"] + result["voxels_masked"] == 5 * 60 * 36 * 60
    assert result["voxels_masked"] > 0  # NYUv2 ignores 255
    assert result["checkpoint_selected_on_eval_split"] is True
    assert result["predictions_digest"].startswith("sha256:")
    assert verify_result(result) == []
    frames = decode_frame_confusions(result["per_frame"]["confusion"], 5)
    assert np.array_equal(frames.sum(axis=0), cm)
    assert result["per_frame"]["scene_ids"] == result["per_frame"]["frame_ids"]


def test_protocol_all_scores_every_protocol_in_one_pass(scannet: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = scannet
    results = evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root, protocols="all")
    assert [r["protocol"]["name"] for r in results] == ["mock-occscannet", "mock-occscannet-embodiedocc"]
    iso, embodied = results
    assert iso["voxels_masked"] == 0  # as_empty: every voxel counts
    assert embodied["voxels_masked"] > 0
    for result, path in zip(results, bench.protocol_paths, strict=True):
        assert result["confusion_matrix"] == expected_cm(bench, pred_dir, path).tolist()
        single = evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root, protocols=path)[0]
        assert dumps_result(single) == dumps_result(result)
    assert iso["per_frame"]["scene_ids"][0] == "scene0000_00"


def test_byte_identical_and_worker_independent(scannet: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = scannet
    a = dumps_result(evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root)[0])
    b = dumps_result(evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root, workers=3)[0])
    assert a == b


def test_digest_follows_predictions_not_dtype(scannet: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred_dir = scannet
    base = evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root)[0]["predictions_digest"]
    other = tmp_path / "pred64"
    shutil.copytree(pred_dir, other)
    fid = bench.frame_ids["val"][0]
    arr = np.load(other / f"{fid}.npy")
    np.save(other / f"{fid}.npy", arr.astype(np.int64))
    assert evaluate(other, dataset=bench.name, split="val", data_root=bench.root)[0]["predictions_digest"] == base
    arr[0, 0, 0] = (arr[0, 0, 0] + 1) % 12
    np.save(other / f"{fid}.npy", arr)
    assert evaluate(other, dataset=bench.name, split="val", data_root=bench.root)[0]["predictions_digest"] != base


@pytest.mark.parametrize("count", [1, 2, 3, 7, 9])
def test_shards_merge_to_the_unsharded_result(scannet: tuple[MockBenchmark, Path], count: int) -> None:
    bench, pred_dir = scannet
    full = evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root)[0]
    shards = [evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root, shard=(i,
                       count))[0] for i in range(count)]
    for i, shard in enumerate(shards):
        assert shard["shard"] == {"index": i, "count": count} and shard["complete"] is False
        assert shard["protocol"]["fingerprint"] == full["protocol"]["fingerprint"]
        assert shard["per_frame"]["frame_ids"] == bench.frame_ids["val"][i::count]
    merged = merge_results(list(reversed(shards)))
    full.pop("axis_check", None)  # merge keeps what can be summed; the axis check is per run
    assert dumps_result(merged) == dumps_result(full)


def test_merge_refuses_inconsistent_shards(scannet: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = scannet
    shards = [evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root, shard=(i,
                       3))[0] for i in range(3)]
    with pytest.raises(ResultError, match="shards 2/3 missing"):
        merge_results(shards[:2])
    with pytest.raises(ResultError, match="given twice"):
        merge_results([shards[0], shards[0], shards[1], shards[2]])
    other = evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root, protocols=bench.protocol_paths[1],
                     shard=(2, 3))[0]
    with pytest.raises(ResultError, match="protocol"):
        merge_results([shards[0], shards[1], other])
    full = evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root)[0]
    with pytest.raises(ResultError, match="not a shard result"):
        merge_results([full])
    tampered = json.loads(dumps_result(shards[1]))
    tampered["miou"] = 0.5
    with pytest.raises(ResultError, match="does not follow from the confusion matrix"):
        merge_results([shards[0], tampered, shards[2]])


def test_incomplete_root_needs_partial(tmp_path: Path) -> None:
    bench = make_mock_benchmark(tmp_path / "gt", "nyuv2", n_frames=4, expected_frames=6)
    with mock_dataset_registered(bench):
        pred_dir = write_submission(tmp_path / "pred", mock_predictions(bench))
        with pytest.raises(DataError, match="holds 4 of the 6 test frames .* pass --partial"):
            evaluate(pred_dir, split="test", dataset=bench.name, data_root=bench.root)
        [result] = evaluate(pred_dir, split="test", dataset=bench.name, data_root=bench.root, partial=True)
        assert result["complete"] is False and result["n_frames"] == 4 and result["n_frames_expected"] == 6


def test_missing_root_and_unknown_split(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred_dir = nyu
    with pytest.raises(DataError, match="ground-truth root not found"):
        evaluate(pred_dir, dataset=bench.name, split="test", data_root=tmp_path / "nowhere")
    with pytest.raises(DataError, match="no ground-truth root for dataset 'mock-nyuv2'"):
        evaluate(pred_dir, dataset=bench.name, split="test")
    with pytest.raises(UsageError, match="unknown split 'train2'"):
        evaluate(pred_dir, dataset=bench.name, split="train2", data_root=bench.root)
    with pytest.raises(UsageError, match="unknown dataset 'nyuv3'"):
        evaluate(pred_dir, split="test", dataset="nyuv3", data_root=bench.root)
    with pytest.raises(UsageError, match="shard"):
        evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root, shard=(3, 3))


def test_all_problems_are_collected_in_one_error(nyu: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = nyu
    ids = bench.frame_ids["test"]
    (pred_dir / f"{ids[0]}.npy").unlink()
    np.save(pred_dir / f"{ids[1]}.npy", np.zeros((60, 60, 36), np.uint8))
    np.save(pred_dir / f"{ids[2]}.npy", np.full((60, 36, 60), 255, np.uint8))
    np.save(pred_dir / "NYU9999_0000.npy", np.zeros((60, 36, 60), np.uint8))
    with pytest.raises(SubmissionError) as info:
        evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root)
    text = "\n".join(info.value.problems)
    assert f"missing frame {ids[0]}" in text
    assert "with axes 1 and 2 swapped" in text
    assert "255 (unknown)" in text
    assert "unknown extra frame NYU9999_0000" in text
    assert len(info.value.problems) == 4


def test_manifest_conflicts(nyu: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = nyu
    (pred_dir / "submission.json").write_text(json.dumps({"dataset": bench.name, "split": "train"}))
    with pytest.raises(UsageError, match="submission.json says split 'train'"):
        evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root)
    with pytest.raises(UsageError, match="declares dataset 'mock-nyuv2' but this evaluation uses 'nyuv2'"):
        evaluate(pred_dir, split="test", dataset="nyuv2", data_root=bench.root)


def test_the_manifest_never_chooses_the_dataset(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """F12: a manifest's "dataset" used to pick the dataset when --dataset was not given; now the dataset is
    given or guessed from the frames, and the manifest's is only checked against it."""
    import occbench.datasets as ds
    from occbench.registry import Registry

    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=3)
    for path in bench.protocol_paths:  # the datasets below use the mock's protocol files
        register_protocol_file(path, replace=True)
    registry: Registry[ds.DatasetInfo] = Registry("dataset")
    registry.register(bench.name, bench.info())
    registry.register("other", ds.DatasetInfo("other", bench.info().reader, bench.protocol_paths[0],
                                              bench.protocol_paths, "OCCBENCH_TEST_OTHER_ROOT"))
    monkeypatch.setattr(ds, "DATASETS", registry)
    monkeypatch.delenv("OCCBENCH_MOCK_OCCSCANNET_ROOT", raising=False)
    monkeypatch.delenv("OCCBENCH_TEST_OTHER_ROOT", raising=False)
    pred_dir = write_submission(tmp_path / "pred", mock_predictions(bench), {"dataset": "other"})
    # ambiguous frames: the manifest does not settle it, the error says what it declares
    with pytest.raises(UsageError, match=r"cannot tell the dataset .*; pass --dataset \(submission.json declares "
                                         r"'other'\)"):
        evaluate(pred_dir, split="val", data_root=bench.root)
    # a guess (one root variable set) that the manifest contradicts is refused, naming both
    monkeypatch.setenv("OCCBENCH_MOCK_OCCSCANNET_ROOT", str(bench.root))
    with pytest.raises(UsageError) as info:
        evaluate(pred_dir, split="val", data_root=bench.root)
    [line] = info.value.problems
    assert line == (f"{pred_dir / 'submission.json'}: declares dataset 'other' but this evaluation uses "
                    f"'{bench.name}' (guessed from the frame ids); pass --dataset other to score against the "
                    "dataset it declares")
    # the operator's --dataset, when it is the declared one, is used
    assert infer_dataset(open_submission(pred_dir), "other") == "other"


def test_the_manifest_never_chooses_the_protocol(scannet: tuple[MockBenchmark, Path]) -> None:
    """F12: a manifest's "protocol" used to pick the protocol when --protocol was not given; now it is
    checked against the protocols used (the dataset's default unless the operator names others)."""
    bench, pred_dir = scannet
    default, other = (load_protocol(p, allow_path=True).name for p in bench.protocol_paths[:2])
    (pred_dir / "submission.json").write_text(json.dumps({"dataset": bench.name, "protocol": other}))
    with pytest.raises(UsageError) as info:
        evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root)
    [line] = info.value.problems
    assert line == (f"{pred_dir / 'submission.json'}: declares protocol '{other}' but this evaluation uses "
                    f"'{default}' (the default of dataset {bench.name}); pass --protocol {other} to score under "
                    "the protocol it declares")
    with pytest.raises(UsageError, match=f"declares protocol '{other}' .* uses '{default}' \\(--protocol\\)"):
        validate(pred_dir, dataset=bench.name, protocols=bench.protocol_paths[0])
    # the operator names it: scored under it; under several protocols including it: fine as well
    [result] = evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root,
                        protocols=bench.protocol_paths[1])
    assert result["protocol"]["name"] == other
    results = evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root, protocols="all")
    assert [r["protocol"]["name"] for r in results][:2] == [default, other]
    # "all" declared: every protocol of the dataset must be scored
    (pred_dir / "submission.json").write_text(json.dumps({"protocol": "all"}))
    with pytest.raises(UsageError, match="declares protocol 'all' but this evaluation uses"):
        evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root)


def test_dataset_inference(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import occbench.datasets as ds
    from occbench.registry import Registry

    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=3)
    pred_dir = write_submission(tmp_path / "pred", mock_predictions(bench))  # no manifest
    for path in bench.protocol_paths:  # the datasets below use the mock's protocol files
        register_protocol_file(path, replace=True)
    registry: Registry[ds.DatasetInfo] = Registry("dataset")
    registry.register(bench.name, bench.info())
    monkeypatch.setattr(ds, "DATASETS", registry)
    assert infer_dataset(open_submission(pred_dir)) == bench.name
    [result] = evaluate(pred_dir, split="val", data_root=bench.root)
    assert result["dataset"] == bench.name
    # a second dataset with the same grid makes it ambiguous ...
    registry.register("other", ds.DatasetInfo("other", bench.info().reader, bench.protocol_paths[0],
                                              bench.protocol_paths, "OCCBENCH_TEST_OTHER_ROOT"))
    monkeypatch.delenv("OCCBENCH_MOCK_OCCSCANNET_ROOT", raising=False)
    with pytest.raises(UsageError, match="cannot tell the dataset .* mock-occscannet, other"):
        infer_dataset(open_submission(pred_dir))
    # ... unless exactly one of them has its root configured
    monkeypatch.setenv("OCCBENCH_TEST_OTHER_ROOT", str(bench.root))
    assert infer_dataset(open_submission(pred_dir)) == "other"


def test_validate(scannet: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = scannet
    summary = validate(pred_dir, dataset=bench.name)
    assert summary["n_frames"] == 7 and summary["coverage"].startswith("not checked")
    assert validate(pred_dir, dataset=bench.name, split="val",
                    data_root=bench.root)["coverage"] == "7 of 7 frames of split val"
    np.save(pred_dir / "scene0000_00/00000.npy", np.zeros((60, 60, 36), np.float32))
    with pytest.raises(SubmissionError, match="float32 dtype"):
        validate(pred_dir, dataset=bench.name)


def test_progress_is_reported(scannet: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = scannet
    calls: list[tuple[int, int]] = []
    evaluate(pred_dir, dataset=bench.name, split="val", data_root=bench.root, progress=lambda d, t: calls.append((d,
             t)))
    assert calls == [(i, 7) for i in range(1, 8)]


def test_fast_path_after_the_axis_check_frames(tmp_path: Path) -> None:
    """Past the first 64 frames (axis check) the evaluator scores through the fused kernel; same numbers."""
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=70, seed=9, scenes=5)
    with mock_dataset_registered(bench):
        pred_dir = write_submission(tmp_path / "pred", mock_predictions(bench))
        results = evaluate(pred_dir, split="val", dataset=bench.name, data_root=bench.root, protocols="all")
        for result, path in zip(results, bench.protocol_paths, strict=True):
            assert result["confusion_matrix"] == expected_cm(bench, pred_dir, path).tolist()
            assert result["axis_check"]["n_frames"] == 64
        assert results[0]["voxels_masked"] == 0 and results[1]["voxels_masked"] > 0


def test_hdf5_and_official_pickle_submissions_score_like_npy(scannet: tuple[MockBenchmark, Path],
                                                              tmp_path: Path) -> None:
    import pickle

    import h5py

    bench, pred_dir = scannet
    base = evaluate(pred_dir, split="val", dataset=bench.name, data_root=bench.root)[0]
    preds = mock_predictions(bench)
    with h5py.File(tmp_path / "p.h5", "w") as fh:
        for fid, arr in preds.items():
            fh[fid] = arr.astype(np.int32)
    pkl_dir = tmp_path / "pkl"
    for fid, arr in preds.items():
        path = pkl_dir / f"{fid}.pkl"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(pickle.dumps({"y_pred": arr.astype(np.uint16), "target": arr.astype(np.uint16)}))
    for sub in (tmp_path / "p.h5", pkl_dir):
        other = evaluate(sub, split="val", dataset=bench.name, data_root=bench.root, workers=2)[0]
        assert dumps_result(other) == dumps_result(base)


def test_breakdowns_hook_is_called_when_available(nyu: tuple[MockBenchmark, Path]) -> None:
    pytest.importorskip("occbench.evaluation.breakdowns")
    bench, pred_dir = nyu
    [result] = evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root, breakdowns=True)
    assert isinstance(result["breakdowns"], dict) and result["breakdowns"]
    [plain] = evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root)
    assert "breakdowns" not in plain and plain["confusion_matrix"] == result["confusion_matrix"]
