"""``occbench data check`` / ``data info`` / ``data prepare nyuv2``: reports, all problems listed, exit 2."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from datasets_fixtures import (occscannet_record, random_occ_target, random_raw_labels, write_nyu_raw_frame,
                               write_occscannet)
from occbench.cli import cli
from occbench.datasets.check import check_dataset
from occbench.errors import DataError

IDS = ["scene0000_00/00000", "scene0000_00/00001", "scene0001_00/00000"]


def _protocol_file(tmp_path: Path, base: str, counts: dict[str, int]) -> Path:
    """A copy of a shipped protocol with the expected frame counts of this tiny data set."""
    import json

    from occbench.protocols import protocol_dir

    data = json.loads((protocol_dir() / f"{base}.json").read_text())
    for split, n in counts.items():
        data["splits"][split]["expected_frames"] = n
    path = tmp_path / f"{base}-tiny.json"
    path.write_text(json.dumps(data))
    return path


@pytest.fixture()
def occ_root(tmp_path: Path) -> Path:
    frames = {fid: occscannet_record(random_occ_target(i, empty=(i == 2))) for i, fid in enumerate(IDS)}
    write_occscannet(tmp_path / "occ", frames, {"val_subscenes.txt": IDS, "train_subscenes.txt": IDS[:2]})
    return tmp_path / "occ"


def test_check_clean_dataset(occ_root: Path, tmp_path: Path) -> None:
    proto = _protocol_file(tmp_path, "occscannet", {"train": 2, "val": 3})
    report = check_dataset("occscannet", occ_root, str(proto))
    assert report.ok, report.problems
    text = "\n".join(report.lines())
    assert "split val: 3 frames (expected 3)" in text and "frames with no occupied voxel: 1" in text
    assert "scene0001_00/00000" in text and text.endswith("OK")
    result = CliRunner().invoke(cli, ["data", "check", "--dataset", "occscannet", "--data-root", str(occ_root),
                                      "--protocol", str(proto)])
    assert result.exit_code == 0, result.output
    assert "scene0001_00/00000" in result.output


def test_check_lists_every_problem(occ_root: Path, tmp_path: Path) -> None:
    # wrong label, missing pickle, missing image, missing depth, and the shipped protocol's real counts
    record = occscannet_record(random_occ_target(0))
    record["target_1_4"][0, 0, 0] = 40
    (occ_root / "gathered_data" / "scene0000_00" / "00000.pkl").write_bytes(pickle.dumps(record))
    (occ_root / "gathered_data" / "scene0000_00" / "00001.pkl").unlink()
    (occ_root / "posed_images" / "scene0001_00" / "00000.jpg").unlink()
    (occ_root / "posed_images" / "scene0001_00" / "00000.png").unlink()
    report = check_dataset("occscannet", occ_root)
    problems = "\n".join(report.problems)
    assert "split train has 2 frames, protocol occscannet expects 45755" in problems
    assert "split val has 3 frames, protocol occscannet expects 19764" in problems
    # named by the file that holds it (it used to be "frame <id>" only)
    bad_pickle = occ_root / "gathered_data" / "scene0000_00" / "00000.pkl"
    assert f"{bad_pickle}: target_1_4 has labels outside the protocol's classes" in problems
    assert "40" in problems
    assert "00001.pkl: frame scene0000_00/00001 listed but its pickle is missing" in problems
    assert "frame scene0001_00/00000: image missing" in problems
    assert "frame scene0001_00/00000: depth missing" in problems
    with pytest.raises(DataError):
        report.raise_if_problems()
    result = CliRunner().invoke(cli, ["data", "check", "--dataset", "occscannet", "--data-root", str(occ_root)])
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    assert "error: frame scene0001_00/00000: image missing" in result.output
    # --targets-only does not ask for images or depth
    report = check_dataset("occscannet", occ_root, media=False)
    assert not any("missing (" in p for p in report.problems)


def test_check_missing_root_and_list(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["data", "check", "--dataset", "occscannet", "--data-root",
                                      str(tmp_path / "none")])
    assert result.exit_code == 2 and "data root does not exist" in result.output
    (tmp_path / "empty").mkdir()
    report = check_dataset("occscannet", tmp_path / "empty")
    assert any("train_subscenes.txt: split list file not found" in p for p in report.problems)
    assert any("val_subscenes.txt: split list file not found" in p for p in report.problems)


def test_check_duplicates(occ_root: Path, tmp_path: Path) -> None:
    (occ_root / "val_subscenes.txt").write_text("".join(f"gathered_data/{f}.pkl\n" for f in IDS + IDS[:1]))
    report = check_dataset("occscannet", occ_root, str(_protocol_file(tmp_path, "occscannet",
                                                                      {"train": 2, "val": 4})))
    assert any("more than once" in p for p in report.problems)


def test_prepare_check_info_nyuv2(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    write_nyu_raw_frame(raw, "NYUtest", "NYU0002_0000", random_raw_labels(1),
                        depth_m=np.full((480, 640), 2.0))
    write_nyu_raw_frame(raw, "NYUtrain", "NYU0001_0000", random_raw_labels(2), depth_m=np.full((480, 640), 2.0))
    runner = CliRunner()
    result = runner.invoke(cli, ["data", "prepare", "nyuv2", "--raw", str(raw), "--out", str(raw)])
    assert result.exit_code == 0, result.output
    assert "NYUtest: 1 written, 0 already present" in result.output
    result = runner.invoke(cli, ["data", "prepare", "nyuv2", "--raw", str(raw), "--out", str(raw)])
    assert "NYUtest: 0 written, 1 already present" in result.output
    proto = _protocol_file(tmp_path, "nyuv2", {"train": 1, "test": 1})
    result = runner.invoke(cli, ["data", "check", "--dataset", "nyuv2", "--data-root", str(raw),
                                 "--protocol", str(proto)])
    assert result.exit_code == 0, result.output
    result = runner.invoke(cli, ["data", "check", "--dataset", "nyuv2", "--data-root", str(raw)])
    assert result.exit_code == 2 and "expects 654" in result.output
    result = runner.invoke(cli, ["data", "info", "--dataset", "nyuv2", "--data-root", str(raw)])
    assert result.exit_code == 0 and "protocol nyuv2 split test: 1 frames (expected 654)" in result.output
    result = runner.invoke(cli, ["data", "prepare", "nyuv2", "--raw", str(tmp_path / "x"), "--out", str(raw)])
    assert result.exit_code == 2 and "raw NYUv2 root does not exist" in result.output


def test_eval_names_the_ground_truth_file_of_an_out_of_range_label(occ_root: Path, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """Ground truth with a label outside the classes is the data's fault: one line naming the frame's
    pickle (it named only the root and the frame id), exit 2."""
    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "cache"))
    record = occscannet_record(random_occ_target(0))
    record["target_1_4"][0, 0, 0] = 40
    bad_pickle = occ_root / "gathered_data" / "scene0000_00" / "00000.pkl"
    bad_pickle.write_bytes(pickle.dumps(record))
    preds = tmp_path / "preds"
    for fid in IDS:
        (preds / fid).parent.mkdir(parents=True, exist_ok=True)
        np.save(preds / f"{fid}.npy", np.zeros((60, 60, 36), np.uint8))
    proto = _protocol_file(tmp_path, "occscannet", {"train": 2, "val": 3})
    result = CliRunner().invoke(cli, ["eval", "--pred", str(preds), "--split", "val", "--dataset", "occscannet",
                                      "--data-root", str(occ_root), "--protocol", str(proto)])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert result.stderr.splitlines() == [
        f"error: {bad_pickle}: ground-truth values outside [0, 12) other than 255"], result.stderr
