"""Historic result files (tests/data/historic/*.json) must keep loading and verifying.

The files pin the schema-v1 format as it was written; a loader change that breaks them fails here
(as MTEB's historic-results test). Their numbers were derived from their confusion matrices by
make_historic.py, never typed by hand.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from occbench.results import decode_frame_confusions, load_result, verify_result

HISTORIC = Path(__file__).parent / "data" / "historic"
FILES = sorted(HISTORIC.glob("*.json"))


def test_there_are_historic_files() -> None:
    assert len(FILES) >= 4


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_historic_result_loads_and_verifies(path: Path) -> None:
    result = load_result(path)
    assert result["schema_version"] == 1
    assert verify_result(result, str(path)) == []
    frames = decode_frame_confusions(result["per_frame"]["confusion"], result["n_frames"])
    assert np.array_equal(frames.sum(axis=0), np.asarray(result["confusion_matrix"]))


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_tampered_historic_result_fails_verification(path: Path, tmp_path: Path) -> None:
    data = json.loads(path.read_text())
    data["miou"] = float(data["miou"]) + 1e-3
    data["per_class_iou"]["wall"] = 0.0
    bad = tmp_path / path.name
    bad.write_text(json.dumps(data))
    problems = verify_result(load_result(bad), str(bad))
    assert any("miou" in p for p in problems)
    assert any("per_class_iou[wall]" in p for p in problems)


def test_absent_class_counts_as_zero_in_miou() -> None:
    result = load_result(HISTORIC / "v1_occscannet_absent_class.json")
    assert result["per_class_iou"]["tvs"] == 0.0
    semantic = [result["per_class_iou"][c] for c in ("ceiling", "floor", "wall", "window", "chair", "bed", "sofa",
                                                     "table", "tvs", "furniture", "objects")]
    assert result["miou"] == pytest.approx(sum(semantic) / 11, abs=1e-12)
