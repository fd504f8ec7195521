"""The result schema helpers: derived numbers, per-frame encoding, verification, canonical JSON."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from occbench.errors import ResultError
from occbench.protocols import frame_list_hash
from occbench.protocols import load_protocol
from occbench.results import (
    SCHEMA_VERSION, decode_frame_confusions, dumps_result, encode_frame_confusions, load_result, scores_dict,
    verify_result, write_result,
)
from occbench.digests import gt_digest


def _random_cm(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 1000, size=(12, 12)).astype(np.int64)


def test_frame_confusions_round_trip() -> None:
    """Counts as large as a frame can hold (at most 2**24 voxels per frame, occbench.result_schema)."""
    cms = np.random.default_rng(1).integers(0, 2**16, size=(7, 12, 12)).astype(np.int64)
    blob = encode_frame_confusions(cms)
    np.testing.assert_array_equal(decode_frame_confusions(blob, 7), cms)
    assert encode_frame_confusions(cms) == blob  # deterministic


def test_scores_dict_hand_case() -> None:
    cm = np.zeros((12, 12), dtype=np.int64)
    cm[0, 0] = 5  # empty correct
    cm[0, 1] = 1  # FP occupied
    cm[2, 0] = 2  # FN
    cm[2, 2] = 3  # TP floor
    cm[3, 2] = 1  # occupied, wrong class: completion TP
    s = scores_dict(cm)
    assert s["precision"] == pytest.approx(4 / 5, abs=1e-15)
    assert s["recall"] == pytest.approx(4 / 6, abs=1e-15)
    assert s["iou"] == pytest.approx(4 / 7, abs=1e-15)
    assert s["per_class_iou"]["floor"] == pytest.approx(3 / (3 + 1 + 2 + 1e-5), abs=1e-15)
    assert s["per_class_iou"]["wall"] == 0.0
    assert s["miou"] == pytest.approx(3 / (6 + 1e-5) / 11, abs=1e-15)


def _result(cm: np.ndarray) -> dict:
    frames = np.stack([cm // 2, cm - cm // 2])
    proto = load_protocol("nyuv2")
    ids = ["a", "b"]
    return {"schema_version": SCHEMA_VERSION, **scores_dict(cm), "dataset": "nyuv2",
            "protocol": {**proto.summary(), "frames_hash": frame_list_hash(ids), "fingerprint": proto.fingerprint(ids)},
            "gt_digest": gt_digest([hashlib.sha256(f.encode()).digest() for f in ids]),
            "per_frame": {"frame_ids": ids, "scene_ids": ids, "confusion": encode_frame_confusions(frames)}}


def test_verify_accepts_consistent_and_flags_edited(tmp_path) -> None:
    res = _result(_random_cm(2))
    assert verify_result(res) == []
    edited = dict(res, miou=res["miou"] + 0.01)
    problems = verify_result(edited, "r.json")
    assert len(problems) == 1 and "miou" in problems[0] and "r.json" in problems[0]
    res2 = _result(_random_cm(3))
    res2["per_frame"] = _result(_random_cm(4))["per_frame"]
    assert any("per-frame" in p for p in verify_result(res2))


def test_write_is_canonical_and_loads(tmp_path) -> None:
    res = _result(_random_cm(5))
    path = tmp_path / "r.json"
    write_result(res, path)
    assert path.read_text() == dumps_result(res)
    assert load_result(path) == json.loads(dumps_result(res))
    assert not list(tmp_path.glob(".*tmp"))


def test_load_refuses_non_results(tmp_path) -> None:
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(ResultError, match="no schema_version"):
        load_result(tmp_path / "x.json")
    (tmp_path / "y.json").write_text("{not json")
    with pytest.raises(ResultError, match="not a readable result"):
        load_result(tmp_path / "y.json")
    (tmp_path / "z.json").write_text(json.dumps({"schema_version": 99}))
    with pytest.raises(ResultError, match="newer"):
        load_result(tmp_path / "z.json")


def _shipped_prior() -> dict:
    from pathlib import Path

    return json.loads((Path(__file__).resolve().parents[1] / "submissions" / "synth-prior" / "results.json")
                      .read_text())


@pytest.mark.parametrize(("edit", "expected"), [
    (lambda r: r["per_class_precision"].__setitem__("floor", 0.99),
     "per_class_precision[floor] = 0.99 does not follow"),
    (lambda r: r["per_class_recall"].__setitem__("wall", 0.5), "per_class_recall[wall] = 0.5 does not follow"),
    (lambda r: r["per_class_recall"].__setitem__("extra", 0.5), "per_class_recall holds 1 names that are not classes"),
    (lambda r: r.__setitem__("voxels_scored", r["voxels_scored"] + 1), "is not the confusion matrix total"),
    (lambda r: r.__setitem__("ci", {"miou": [0.6, 0.4]}), "ci.miou = [0.6, 0.4] has its lower bound above"),
    (lambda r: r.__setitem__("ci", {"per_class_iou": {"floor": [0.9, 0.1]}}), "ci.per_class_iou[floor] = [0.9, 0.1]"),
])
def test_verify_result_checks_every_field_that_follows_from_the_matrix(edit, expected: str) -> None:
    """F1: per-class precision / recall, voxels_scored and the ci bounds' order were never checked, so a page
    could show precision 99.00 under "every number below follows from the confusion matrix"."""
    result = _shipped_prior()
    assert verify_result(result, "r.json") == []
    edit(result)
    problems = verify_result(result, "r.json")
    assert len(problems) == 1 and problems[0].startswith("r.json: ") and expected in problems[0], problems
