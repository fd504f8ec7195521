"""``occbench eval / validate / merge / list`` through click's CliRunner: output, files, and every bad input."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner, Result

from occbench.cli import cli
from occbench.testing.mocks import MockBenchmark, make_mock_benchmark, mock_dataset_registered, mock_predictions
from occbench.results import load_result, verify_result
from occbench.submissions.writer import write_submission
from conftest import MockSubmission

NYU = (60, 36, 60)


pytestmark = pytest.mark.usefixtures("private_cache")


@pytest.fixture()
def nyu(mock_submission: MockSubmission) -> tuple[MockBenchmark, Path]:
    return mock_submission("nyuv2", n_frames=4, seed=5, method="noisy")


@pytest.fixture()
def scannet(mock_submission: MockSubmission) -> tuple[MockBenchmark, Path]:
    return mock_submission("occscannet", n_frames=6, seed=6)


def run(*args: str | Path) -> Result:
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_clean_error(result: Result, expected: str) -> None:
    """Exit 2, the expected text, one 'error:' line per problem, no traceback."""
    assert result.exit_code == 2, (result.stdout, result.stderr)
    assert expected in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert lines and all(line.startswith("error: ") for line in lines), lines
    assert "Traceback" not in result.output
    assert result.stdout == ""


# ------------------------------------------------------------------------------------------- success


def test_eval_prints_the_iso_style_table_and_writes_json(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred_dir = nyu
    out = tmp_path / "results.json"
    result = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "val", "--data-root", bench.root,
                 "--out", out)
    assert result.exit_code == 0, result.output
    header, table = result.stdout.split("\n", 1)
    assert "protocol mock-nyuv2" in header and "split test" in header and "4/4 frames" in header
    columns = table.splitlines()[0].split()
    assert columns == ["method", "IoU", "Prec", "Rec", "ceiling", "floor", "wall", "window", "chair", "bed",
                       "sofa", "table", "tvs", "furniture", "objects", "mIoU"]
    saved = load_result(out)
    assert verify_result(saved) == []
    row = table.splitlines()[2].split()
    assert row[0] == "noisy"
    assert row[-1] == f"{100 * saved['miou']:.2f}" and row[1] == f"{100 * saved['iou']:.2f}"


def test_formats(nyu: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = nyu
    base = ("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root)
    as_json = json.loads(run(*base, "--format", "json").stdout)
    assert as_json["protocol"]["name"] == "mock-nyuv2"
    csv_lines = run(*base, "--format", "csv").stdout.splitlines()
    assert csv_lines[0].startswith("protocol,split,n_frames,method,IoU") and len(csv_lines) == 2
    md = run(*base, "--format", "markdown").stdout
    assert "| method" in md and "|:--" in md


def test_protocol_all_writes_one_file_per_protocol(scannet: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred_dir = scannet
    out = tmp_path / "r.json"
    result = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "val", "--data-root", bench.root,
                 "--protocol", "all", "--out", out)
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in tmp_path.glob("r.*.json"))
    assert names == ["r.mock-occscannet-embodiedocc.json", "r.mock-occscannet.json"]
    assert not out.exists()
    # the mock predictions follow ISO's order; under the EmbodiedOcc transpose the axis check warns
    assert "warning: mock-occscannet-embodiedocc: axis order" in result.stderr


def test_shard_and_merge(scannet: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred_dir = scannet
    paths = []
    for i in range(3):
        path = tmp_path / f"s{i}.json"
        r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "val", "--data-root", bench.root,
                "--shard", f"{i}/3", "--out", path, "--workers", "2")
        assert r.exit_code == 0, r.output
        paths.append(path)
    merged = tmp_path / "merged.json"
    r = run("merge", *paths, "--out", merged)
    assert r.exit_code == 0, r.output
    full = tmp_path / "full.json"
    run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "val", "--data-root", bench.root, "--out", full)
    a, b = load_result(merged), load_result(full)
    b.pop("axis_check", None)
    assert a == b
    r = run("merge", paths[0], paths[1], "--out", tmp_path / "bad.json")
    assert_clean_error(r, "shards 2/3 missing")
    assert not (tmp_path / "bad.json").exists()


def test_a_manifest_protocol_is_checked_never_chosen(scannet: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    """F12: without --protocol, a submission.json naming another protocol used to make `eval` score under it
    (a submission choosing its own scoring rules); now it is a one-line error naming the file, what it
    declares and what the evaluation uses, and nothing is written."""
    bench, pred_dir = scannet
    (pred_dir / "submission.json").write_text(json.dumps({"dataset": bench.name,
                                                          "protocol": "mock-occscannet-embodiedocc"}))
    out = tmp_path / "r.json"
    base = ("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "val", "--data-root", bench.root)
    for command in (base + ("--out", out), ("validate", "--pred", pred_dir, "--dataset", bench.name)):
        r = run(*command)
        assert_clean_error(r, f"error: {pred_dir / 'submission.json'}: declares protocol "
                              "'mock-occscannet-embodiedocc' but this evaluation uses 'mock-occscannet' (the default "
                              "of dataset mock-occscannet); pass --protocol mock-occscannet-embodiedocc to score "
                              "under the protocol it declares")
        assert len(r.stderr.splitlines()) == 1
    assert not out.exists()
    # the operator names another protocol than the declared one: refused as well, saying --protocol
    r = run(*base, "--protocol", bench.protocol_paths[0])
    assert_clean_error(r, "but this evaluation uses 'mock-occscannet' (--protocol)")
    # the operator names the declared one: scored under it
    r = run(*base, "--protocol", bench.protocol_paths[1], "--out", out)
    assert r.exit_code == 0, r.output
    assert load_result(out)["protocol"]["name"] == "mock-occscannet-embodiedocc"


def test_a_manifest_dataset_is_checked_never_chosen(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """F12: a submission.json "dataset" no longer stands in for --dataset: the dataset is guessed from the
    frames (here the only NYUv2-grid dataset with a root variable set) and the declared one must match it."""
    bench, pred_dir = nyu
    monkeypatch.setenv(bench.info().root_env, str(bench.root))
    for env in ("OCCBENCH_NYUV2_ROOT", "OCCBENCH_SYNTH_NYUV2_ROOT"):
        monkeypatch.delenv(env, raising=False)
    (pred_dir / "submission.json").write_text(json.dumps({"dataset": "nyuv2"}))
    out = tmp_path / "r.json"
    r = run("eval", "--pred", pred_dir, "--split", "test", "--out", out)
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert r.stderr.strip() == (f"error: {pred_dir / 'submission.json'}: declares dataset 'nyuv2' but this "
                                f"evaluation uses '{bench.name}' (guessed from the frame ids); pass --dataset nyuv2 "
                                "to score against the dataset it declares")
    assert not out.exists()
    (pred_dir / "submission.json").write_text(json.dumps({"dataset": bench.name}))
    assert run("eval", "--pred", pred_dir, "--split", "test", "--out", out).exit_code == 0


def test_validate_ok_and_bad(nyu: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = nyu
    r = run("validate", "--pred", pred_dir, "--dataset", bench.name)
    assert r.exit_code == 0 and r.stdout.startswith("ok: ")
    r = run("validate", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root)
    assert r.exit_code == 0 and "4 of 4 frames" in r.stdout
    np.save(pred_dir / "NYU0001_0000.npy", np.zeros((60, 60, 36), np.uint8))
    assert_clean_error(run("validate", "--pred", pred_dir, "--dataset", bench.name), "with axes 1 and 2 swapped")


def test_list() -> None:
    r = run("list", "protocols")
    assert r.exit_code == 0
    assert "occscannet_iso_v1" in r.stdout and "as_empty" in r.stdout and "19764" in r.stdout
    r = run("list", "datasets")
    assert r.exit_code == 0 and "OCCBENCH_NYUV2_ROOT" in r.stdout


# -------------------------------------------------------------------------------------- bad inputs


def _outside_symlink(d: Path) -> None:
    target = d.parent / "outside.npy"
    np.save(target, np.zeros(NYU, np.uint8))
    (d / "NYU0001_0000.npy").unlink()
    (d / "NYU0001_0000.npy").symlink_to(target)


def _directory(d: Path) -> None:
    (d / "NYU0001_0000.npy").unlink()
    (d / "NYU0001_0000.npy").mkdir()


def _hostile_pickle(d: Path) -> None:
    class Payload:
        def __reduce__(self) -> tuple[object, tuple[str, str]]:
            return (open, (str(d.parent / "PWNED"), "w"))

    (d / "NYU0001_0000.npy").unlink()
    (d / "NYU0001_0000.pkl").write_bytes(pickle.dumps({"y_pred": Payload()}))


def _save(name: str, arr: np.ndarray) -> Callable[[Path], None]:
    return lambda d: np.save(d / name, arr)


def _write(name: str, data: bytes) -> Callable[[Path], None]:
    return lambda d: (d / name).write_bytes(data)


def _truncate(name: str) -> Callable[[Path], None]:
    def corrupt(d: Path) -> None:
        data = (d / name).read_bytes()
        (d / name).write_bytes(data[: len(data) // 2])
    return corrupt


def _npz_corrupt(d: Path) -> None:
    (d / "NYU0001_0000.npy").unlink()
    np.savez(d / "NYU0001_0000.npz", a=np.zeros(NYU, np.uint8))
    _truncate("NYU0001_0000.npz")(d)


def _object_array(d: Path) -> None:
    np.save(d / "NYU0001_0000.npy", np.array([{"x": 1}], dtype=object), allow_pickle=True)


BAD_INPUTS: dict[str, tuple[Callable[[Path], None], str]] = {
    "missing frame": (lambda d: (d / "NYU0002_0000.npy").unlink(), "missing frame NYU0002_0000"),
    "unknown extra frame": (_save("NYU0999_0000.npy", np.zeros(NYU, np.uint8)), "unknown extra frame NYU0999_0000"),
    "same frame twice": (lambda d: np.savez(d / "NYU0001_0000.npz", a=np.zeros(NYU, np.uint8)),
                         "frame NYU0001_0000 given twice"),
    "wrong shape": (_save("NYU0001_0000.npy", np.zeros((60, 36, 59), np.uint8)), "expected (60, 36, 60)"),
    "axes swapped": (_save("NYU0001_0000.npy", np.zeros((60, 60, 36), np.uint8)),
                     "shape (60, 60, 36) looks like the NYUv2 grid (60, 36, 60) with axes 1 and 2 swapped"),
    "float dtype": (_save("NYU0001_0000.npy", np.zeros(NYU, np.float32)), "float32 dtype"),
    "bool dtype": (_save("NYU0001_0000.npy", np.zeros(NYU, bool)), "bool dtype"),
    "NaN": (_save("NYU0001_0000.npy", np.full(NYU, np.nan)), "float64 dtype with NaN values"),
    "label 12": (_save("NYU0001_0000.npy", np.full(NYU, 12, np.uint8)), "labels out of range 0..11: 12"),
    "label 254": (_save("NYU0001_0000.npy", np.full(NYU, 254, np.uint8)), "labels out of range 0..11: 254"),
    "negative label": (_save("NYU0001_0000.npy", np.full(NYU, -3, np.int16)), "labels out of range 0..11: -3"),
    "255 in prediction": (_save("NYU0001_0000.npy", np.full(NYU, 255, np.uint8)), "255 (unknown) in 129600"),
    "0-d array": (_save("NYU0001_0000.npy", np.array(7, np.uint8)), "0-d array"),
    "empty file": (_write("NYU0001_0000.npy", b""), "NYU0001_0000.npy: empty file"),
    "truncated npy": (_truncate("NYU0001_0000.npy"), "NYU0001_0000.npy: not a readable .npy file"),
    "corrupt npz": (_npz_corrupt, "NYU0001_0000.npz: not a readable .npz file"),
    "object array": (_object_array, "object array (pickled Python objects are refused)"),
    "hostile pickle": (_hostile_pickle, "pickle refused"),
    "symlink outside": (_outside_symlink, "symlink pointing outside the submission"),
    "directory for a file": (_directory, "NYU0001_0000.npy: is a directory where a prediction file was expected"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
@pytest.mark.parametrize("command", ["eval", "validate"])
def test_bad_input_is_one_line_exit_2_and_no_output_file(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                                          case: str, command: str) -> None:
    bench, pred_dir = nyu
    corrupt, expected = BAD_INPUTS[case]
    corrupt(pred_dir)
    out = tmp_path / "results.json"
    args: list[str | Path] = [command, "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root",
                              bench.root]
    if command == "eval":
        args += ["--out", out]
    assert_clean_error(run(*args), expected)
    assert not out.exists()
    assert not (tmp_path / "PWNED").exists()


def test_truncated_hdf5_submission(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, _ = nyu
    h5 = tmp_path / "preds.h5"
    with h5py.File(h5, "w") as fh:
        for fid, arr in mock_predictions(bench).items():
            fh[fid] = arr
    ok = run("eval", "--pred", h5, "--split", "test", "--data-root", bench.root, "--dataset", bench.name)
    assert ok.exit_code == 0, ok.output
    _truncate("preds.h5")(tmp_path)
    assert_clean_error(run("eval", "--pred", h5, "--split", "test", "--data-root", bench.root, "--dataset",
                           bench.name), "preds.h5")


def test_several_problems_are_all_listed(nyu: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = nyu
    for case in ("missing frame", "axes swapped", "unknown extra frame"):
        BAD_INPUTS[case][0](pred_dir)
    r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root)
    assert_clean_error(r, "missing frame")
    assert len(r.stderr.strip().splitlines()) == 3


@pytest.mark.parametrize(("extra", "expected"), [
    (["--split", "bogus"], "unknown split 'bogus'"),
    (["--split", "test", "--dataset", "nyuv3"], "unknown dataset 'nyuv3'"),
    (["--split", "test", "--shard", "3/2"], "--shard '3/2'"),
    (["--split", "test", "--shard", "x"], "expected i/N"),
    (["--split", "test", "--protocol", "nope"], "unknown protocol 'nope'"),
    (["--split", "test", "--protocol", "occscannet"], "scores dataset 'occscannet', not 'mock-nyuv2'"),
])
def test_usage_errors(nyu: tuple[MockBenchmark, Path], extra: list[str], expected: str) -> None:
    bench, pred_dir = nyu
    assert_clean_error(run("eval", "--pred", pred_dir, "--dataset", bench.name, "--data-root", bench.root, *extra),
                           expected)


def test_missing_or_incomplete_ground_truth(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    bench, pred_dir = nyu
    monkeypatch.delenv("OCCBENCH_MOCK_NYUV2_ROOT", raising=False)
    assert_clean_error(run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test"),
                       "no ground-truth root for dataset 'mock-nyuv2': pass --data-root or set "
                       "OCCBENCH_MOCK_NYUV2_ROOT")
    assert_clean_error(run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root",
                           tmp_path / "nowhere"),
                       "ground-truth root not found")
    monkeypatch.setenv("OCCBENCH_MOCK_NYUV2_ROOT", str(bench.root))
    assert run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split",
               "test").exit_code == 0  # root from the environment
    (bench.root / "test.txt").unlink()
    assert_clean_error(run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test"),
                           "split list not found")


def test_incomplete_root_and_partial(tmp_path: Path) -> None:
    bench = make_mock_benchmark(tmp_path / "gt", "nyuv2", n_frames=3, expected_frames=5)
    with mock_dataset_registered(bench):
        pred_dir = write_submission(tmp_path / "pred", mock_predictions(bench), {"dataset": bench.name})
        out = tmp_path / "r.json"
        args = ["eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root,
                "--out", out]
        assert_clean_error(run(*args), "holds 3 of the 5 test frames")
        assert not out.exists()
        r = run(*args, "--partial")
        assert r.exit_code == 0 and "INCOMPLETE" in r.stdout
        assert "warning: mock-nyuv2: only 3 of 5 frames scored" in r.stderr
        assert load_result(out)["complete"] is False


def test_python_dash_m_occbench_works() -> None:
    proc = subprocess.run([sys.executable, "-m", "occbench", "list", "protocols"], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "nyuv2_monoscene_v1" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "occbench", "eval", "--pred", "/nonexistent/pred", "--split",
                           "val"], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2 and proc.stderr.strip() == "error: /nonexistent/pred: submission not found"


def test_synthetic_dataset_without_root_uses_the_generated_default(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    import occbench.synth

    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=3)
    info = dataclasses.replace(bench.info(), default_data="occbench.synth")
    calls: list[str] = []

    def fake_default_root(name: str, *, generate: bool = True) -> Path:
        calls.append(name)
        return bench.root

    monkeypatch.setattr(occbench.synth, "default_root", fake_default_root)
    monkeypatch.delenv(info.root_env, raising=False)
    with mock_dataset_registered(bench):
        from occbench.datasets import register_dataset

        register_dataset(info, replace=True)
        pred_dir = write_submission(tmp_path / "pred", mock_predictions(bench), {"dataset": bench.name})
        r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "val")
    assert r.exit_code == 0, r.output
    assert calls and set(calls) == {bench.name}  # asked once without generating (output check), once to use it


def test_guessing_the_dataset_never_generates_synthetic_data(tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """Occ-ScanNet-style ids fit occscannet and synth-occscannet: with neither configured the guess must
    fail with a clear error, and must not generate the synthetic default as a side effect."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("OCCBENCH_CACHE", str(cache))
    for env in ("OCCBENCH_OCCSCANNET_ROOT", "OCCBENCH_SYNTH_OCCSCANNET_ROOT"):
        monkeypatch.delenv(env, raising=False)
    preds = {"scene0000_00/00000": np.zeros((60, 60, 36), dtype=np.uint8)}
    pred_dir = write_submission(tmp_path / "pred", preds, {})
    r = run("eval", "--pred", pred_dir, "--split", "val")
    assert r.exit_code == 2
    assert "cannot tell the dataset" in r.output
    assert not (cache / "synth").exists()
