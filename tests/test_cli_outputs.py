"""Every command that writes checks its output paths before any work starts: a directory, an unwritable place
or anything that resolves to an input (directly, through a symlink or a hard link) is one line, exit 2,
nothing scored and nothing replaced. Also: what eval prints (guessed dataset, breakdowns, empty shards)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner, Result

from occbench.cli import cli
from occbench.testing.mocks import MockBenchmark, make_mock_benchmark, mock_dataset_registered, mock_predictions
from occbench.submissions.writer import write_submission
from conftest import MockSubmission

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("private_cache")


@pytest.fixture()
def nyu(mock_submission: MockSubmission) -> tuple[MockBenchmark, Path]:
    return mock_submission("nyuv2", n_frames=4, seed=5)


@pytest.fixture()
def no_scoring(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make any evaluation fail loudly: a refused --out must come before it."""
    forbid_scoring(monkeypatch)


def forbid_scoring(monkeypatch: pytest.MonkeyPatch) -> None:
    """From now on, any evaluation fails loudly (:func:`no_scoring` for part of a test)."""
    import occbench.evaluation.score

    def boom(*args: object, **kwargs: object) -> None:
        raise AssertionError("the scorer ran although --out was refused")

    monkeypatch.setattr(occbench.evaluation.score, "evaluate", boom)
    monkeypatch.setattr(occbench.evaluation.score, "_score_all", boom)


def run(*args: str | Path) -> Result:
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_refused(result: Result, expected: str) -> None:
    assert result.exit_code == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert lines and all(line.startswith("error: ") for line in lines), lines
    assert any(expected in line for line in lines), lines
    assert "Traceback" not in result.output and result.stdout == ""


def _snapshot(*folders: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for f in folders for p in sorted(f.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------------------------------ eval


def test_eval_refuses_bad_outputs_before_scoring(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                                 no_scoring: None) -> None:
    bench, pred_dir = nyu
    pred_file = next(pred_dir.glob("*.npy"))
    before = _snapshot(pred_dir, bench.root)
    base = ("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root, "--out")
    assert_refused(run(*base, pred_file), "lies inside the input folder")
    assert_refused(run(*base, pred_dir / "results.json"), "lies inside the input folder")
    assert_refused(run(*base, bench.root / "test.txt"), "lies inside the input folder")
    link = tmp_path / "link.npy"
    link.symlink_to(pred_file)
    assert_refused(run(*base, link), "lies inside the input folder")
    hard = tmp_path / "hard.npy"
    os.link(pred_file, hard)
    assert_refused(run(*base, hard), "hard link of the input")
    assert_refused(run(*base, tmp_path), "is a directory")
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    assert_refused(run(*base, blocker / "r.json"), "cannot be created")
    if Path("/proc").is_dir():
        assert_refused(run(*base, "/proc/occbench-nowhere/r.json"), "cannot write in /proc")
    assert _snapshot(pred_dir, bench.root) == before, "no input was touched"


def test_eval_hdf5_submission_and_every_protocol_file(tmp_path: Path, no_scoring: None) -> None:
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=3, seed=6)
    with mock_dataset_registered(bench):
        h5 = tmp_path / "preds.h5"
        with h5py.File(h5, "w") as fh:
            for fid, arr in mock_predictions(bench).items():
                fh[fid] = arr
        data = h5.read_bytes()
        base = ("eval", "--pred", h5, "--split", "val", "--data-root", bench.root, "--dataset", bench.name)
        assert_refused(run(*base, "--out", h5), "is the input")
        # --protocol all writes r.<protocol>.json for each: every one of them is checked
        clash = tmp_path / "r.mock-occscannet-embodiedocc.json"
        clash.symlink_to(h5)
        assert_refused(run(*base, "--protocol", "all", "--out", tmp_path / "r.json"), "is the input")
        assert h5.read_bytes() == data


def test_eval_writes_when_the_output_is_fine(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred_dir = nyu
    out = tmp_path / "new" / "r.json"
    r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root,
            "--out", out)
    assert r.exit_code == 0, r.output
    assert json.loads(out.read_text())["schema_version"] == 2


def test_eval_on_a_full_disk_is_one_line_and_writes_nothing(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """Old code: with the disk full (a 3 MB tmpfs) or over `ulimit -f`, `eval --out` scored everything, then
    died with an OSError traceback (exit 1) writing the result; the ground-truth cache's index write did too."""
    import errno

    def disk_full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)  # every atomic write: the cache index, then the result
    bench, pred_dir = nyu
    out = tmp_path / "new" / "r.json"
    r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root,
            "--out", out)
    assert r.exit_code == 2, r.output
    assert r.stderr.strip().splitlines()[-1] == (f"error: {out}: cannot be written (No space left on device); "
                                                 "nothing was written there")
    assert "Traceback" not in r.output and list(out.parent.iterdir()) == []


# ------------------------------------------------------------------------------- merge, compare, report


def _shards(bench: MockBenchmark, pred_dir: Path, tmp_path: Path, count: int = 2) -> list[Path]:
    paths = []
    for i in range(count):
        path = tmp_path / f"s{i}.json"
        r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root,
                "--shard", f"{i}/{count}", "--out", path)
        assert r.exit_code == 0, r.output
        paths.append(path)
    return paths


def test_merge_compare_report_never_overwrite_their_inputs(nyu: tuple[MockBenchmark, Path],
                                                           tmp_path: Path) -> None:
    bench, pred_dir = nyu
    s0, s1 = _shards(bench, pred_dir, tmp_path)
    before = {p: p.read_bytes() for p in (s0, s1)}
    assert_refused(run("merge", s0, s1, "--out", s0), "is the input")
    hard = tmp_path / "hard.json"
    os.link(s1, hard)
    assert_refused(run("merge", s0, s1, "--out", hard), "hard link of the input")
    full = tmp_path / "full.json"
    assert run("merge", s0, s1, "--out", full, "--data-root", bench.root).exit_code == 0
    assert_refused(run("compare", full, full, "--out", full), "is the input")
    assert_refused(run("compare", full, full, "--out", tmp_path), "is a directory")
    assert_refused(run("report", full, "--out", full), "is the input")
    assert_refused(run("report", full, "--out", tmp_path), "is a directory")
    assert_refused(run("report", full, "--plot-dir", full), "exists and is not a directory")
    plots = tmp_path / "plots"
    plots.mkdir()
    (plots / "per_class_iou.png").symlink_to(full)
    assert_refused(run("report", full, "--plot-dir", plots), "is the input")
    assert {p: p.read_bytes() for p in (s0, s1)} == before


def test_leaderboard_render_out_inside_the_submissions_is_refused(tmp_path: Path) -> None:
    subs = tmp_path / "subs"
    subs.mkdir()
    assert_refused(run("leaderboard", "render", "--submissions", subs, "--out", subs / "x.md"),
                   "lies inside the input folder")
    assert_refused(run("leaderboard", "render", "--submissions", subs, "--out", tmp_path), "is a directory")


def test_render_accepts_hdf5_infers_the_dataset_and_checks_out(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    bench = make_mock_benchmark(tmp_path / "gt", "nyuv2", n_frames=2, seed=7)
    with mock_dataset_registered(bench):
        monkeypatch.setenv(bench.info().root_env, str(bench.root))
        for env in ("OCCBENCH_NYUV2_ROOT", "OCCBENCH_SYNTH_NYUV2_ROOT"):
            monkeypatch.delenv(env, raising=False)
        h5 = tmp_path / "preds.h5"
        with h5py.File(h5, "w") as fh:
            for fid, arr in mock_predictions(bench).items():
                fh[fid] = arr
        frame = bench.frame_ids["test"][0]
        assert_refused(run("render", "--pred", h5, "--frame", frame, "--out", h5), "is the input")
        assert_refused(run("render", "--pred", h5, "--frame", frame, "--out", bench.root / "x.png"),
                       "lies inside the input folder")
        out = tmp_path / "frame.png"
        r = run("render", "--pred", h5, "--frame", frame, "--out", out)
        assert r.exit_code == 0, r.output
        assert r.stderr.splitlines()[0].startswith(f"note: dataset {bench.name} (guessed:")
        assert out.read_bytes().startswith(b"\x89PNG")


def test_data_commands_check_their_output_folders(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_refused(run("data", "prepare", "nyuv2", "--raw", tmp_path, "--out", blocker), "not a directory")
    assert_refused(run("data", "synth", "--format", "occscannet", "--scenes", "1", "--views-per-scene", "1",
                       "--out", blocker / "x"), "cannot be created")


def test_a_directory_where_a_cache_file_belongs(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    from occbench.datasets.cache import cache_key
    from occbench.testing.mocks import MockReader

    bench, pred_dir = nyu
    ids = bench.frame_ids["test"]
    key = cache_key(MockReader(bench.root), ids)
    (tmp_path / "cache" / "gt" / f"{key}.npy").mkdir(parents=True)
    assert_refused(run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root",
                       bench.root),
                   "a directory where a ground-truth cache file belongs")


def test_cache_files_get_the_mode_of_plain_files(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred_dir = nyu
    old = os.umask(0o022)
    try:
        assert run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root",
                   bench.root).exit_code == 0
    finally:
        os.umask(old)
    modes = {p.suffix: p.stat().st_mode & 0o777 for p in (tmp_path / "cache" / "gt").iterdir()}
    assert modes == {".npy": 0o644, ".json": 0o644}


# ------------------------------------------------------------------------------------- what eval prints


def test_breakdowns_are_printed(nyu: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = nyu
    r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root,
            "--breakdowns")
    assert r.exit_code == 0, r.output
    assert "breakdowns, protocol mock-nyuv2" in r.stdout and r.stdout.count("|") > 20
    as_json = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root,
                  "--breakdowns", "--format", "json")
    assert "breakdowns" in json.loads(as_json.stdout)  # JSON output stays one JSON document


def test_an_empty_shard_warns(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred_dir = nyu
    r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root,
            "--shard", "5/6",
            "--out", tmp_path / "s5.json")
    assert r.exit_code == 0, r.output
    assert "holds none of the frames" in r.stderr and "not a measurement" in r.stderr


def _scene_submission(tmp_path: Path, ids: list[str]) -> Path:
    preds = {fid: np.zeros((60, 60, 36), dtype=np.uint8) for fid in ids}
    return write_submission(tmp_path / "pred", preds, {})


def test_a_set_root_variable_wins_over_the_synthetic_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Occ-ScanNet ids fit occscannet and synth-occscannet: the real dataset whose variable is set wins even
    when the synthetic default exists, and the first line says so."""
    import occbench.synth
    from datasets_fixtures import occscannet_record, random_occ_target, write_occscannet

    ids = ["scene0000_00/00000", "scene0000_00/00001"]
    real = tmp_path / "real"
    write_occscannet(real, {f: occscannet_record(random_occ_target(i)) for i, f in enumerate(ids)},
                     {"val_subscenes.txt": ids}, media=False)
    monkeypatch.setenv("OCCBENCH_OCCSCANNET_ROOT", str(real))
    monkeypatch.delenv("OCCBENCH_SYNTH_OCCSCANNET_ROOT", raising=False)
    monkeypatch.setattr(occbench.synth, "default_root", lambda name, *, generate=True: real)  # "exists"
    pred = _scene_submission(tmp_path, ids)
    r = run("eval", "--pred", pred, "--split", "val", "--partial")
    assert r.exit_code == 0, r.output
    first = r.stderr.splitlines()[0]
    assert first.startswith("note: dataset occscannet (guessed:") and "OCCBENCH_OCCSCANNET_ROOT is set" in first
    assert "protocol occscannet " in r.stdout


def test_a_guess_that_finds_no_frame_says_pass_dataset(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import occbench.synth
    from datasets_fixtures import occscannet_record, random_occ_target, write_occscannet

    synth_ids = ["scene0000_00/00000", "scene0000_00/00001"]
    synth_root = tmp_path / "synth"
    write_occscannet(synth_root, {f: occscannet_record(random_occ_target(i)) for i, f in enumerate(synth_ids)},
                     {"val_subscenes.txt": synth_ids}, media=False)
    for env in ("OCCBENCH_OCCSCANNET_ROOT", "OCCBENCH_SYNTH_OCCSCANNET_ROOT"):
        monkeypatch.delenv(env, raising=False)
    monkeypatch.setattr(occbench.synth, "default_root", lambda name, *, generate=True: synth_root)
    pred = _scene_submission(tmp_path, [f"scene{s:04d}_00/{f:05d}" for s in range(700, 760) for f in range(5)])
    r = run("eval", "--pred", pred, "--split", "val")  # a real submission; only synthetic data here
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert lines[0].startswith("note: dataset synth-occscannet (guessed:") and "only synth-occscannet" in lines[0]
    assert len(lines) == 2 and lines[1].startswith("error: ")
    assert "none of the 300 predicted frames is in split val" in lines[1] and lines[1].endswith("pass --dataset")


def test_run_baseline_checks_its_folder_before_training(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_refused(run("run-baseline", "prior", "--out", blocker), "exists and is not a directory")
    gt = tmp_path / "gt"
    gt.mkdir()
    assert_refused(run("run-baseline", "prior", "--data-root", gt, "--out", gt / "run"),
                   "lies inside the input folder")
    assert not (gt / "run").exists()


# --------------------------------------------------------------- the ground truth and its cache are inputs


def _first_eval(bench: MockBenchmark, pred_dir: Path, tmp_path: Path) -> Path:
    """Score once, so that the ground-truth cache holds the split; return its packed .npy."""
    r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root)
    assert r.exit_code == 0, r.output
    return next((tmp_path / "cache" / "gt").glob("*.npy"))


def test_eval_never_writes_into_the_ground_truth_cache(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """`eval --out <cache>/gt/<key>.npy` used to replace the packed ground truth of the next evaluations."""
    bench, pred_dir = nyu
    packed = _first_eval(bench, pred_dir, tmp_path)
    cache = tmp_path / "cache" / "gt"
    before = _snapshot(cache)
    hard = tmp_path / "hard.npy"
    os.link(packed, hard)
    forbid_scoring(monkeypatch)
    base = ("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root, "--out")
    assert_refused(run(*base, packed), f"--out {packed}: lies inside the input folder {cache}")
    assert_refused(run(*base, cache / "r.json"), "lies inside the input folder")
    assert_refused(run(*base, hard), f"--out {hard}: is a hard link of the input {packed}")
    assert _snapshot(cache) == before


def test_merge_never_writes_into_the_ground_truth_it_rechecks(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """`merge s0 s1 --out <data root>/<split list>` used to replace the frame list it had just read."""
    bench, pred_dir = nyu
    s0, s1 = _shards(bench, pred_dir, tmp_path)
    before = _snapshot(bench.root, tmp_path / "cache")
    split_list = bench.root / "test.txt"
    assert split_list.is_file()
    assert_refused(run("merge", s0, s1, "--data-root", bench.root, "--out", split_list),
                   f"--out {split_list}: lies inside the input folder {bench.root}")
    # the root the shards' dataset resolves to (its root variable), found only once the shards are read
    monkeypatch.setenv(bench.info().root_env, str(bench.root))
    assert_refused(run("merge", s0, s1, "--out", split_list), "lies inside the input folder")
    assert_refused(run("merge", s0, s1, "--out", tmp_path / "cache" / "gt" / "m.json"), "lies inside the input folder")
    assert _snapshot(bench.root, tmp_path / "cache") == before


def test_leaderboard_render_never_writes_into_the_ground_truth(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`leaderboard render --out <root>/val_subscenes.txt --data-root synth-occscannet=<root>` used to replace
    the frame list; the roots the digests are checked against, and the cache, are inputs whether given or found."""
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=2, seed=3)
    subs = tmp_path / "subs"
    shutil.copytree(REPO / "submissions" / "nyuv2-ndc-scene", subs / "e")  # one reported entry
    split_list = next(p for p in bench.root.iterdir() if p.suffix == ".txt")
    before = _snapshot(bench.root)
    base = ("leaderboard", "render", "--submissions", subs)
    assert_refused(run(*base, "--out", split_list, "--data-root", f"synth-occscannet={bench.root}"),
                   f"--out {split_list}: lies inside the input folder {bench.root}")
    monkeypatch.setenv("OCCBENCH_OCCSCANNET_ROOT", str(bench.root))
    assert_refused(run(*base, "--out", split_list), "lies inside the input folder")
    assert_refused(run(*base, "--out", tmp_path / "cache" / "gt" / "LB.md"), "lies inside the input folder")
    assert_refused(run(*base, "--out", tmp_path / "LB.md", "--html", bench.root / "site"),
                   f"--html {bench.root / 'site'}: overlaps the input {bench.root}")
    assert not (tmp_path / "LB.md").exists()
    assert _snapshot(bench.root) == before
    assert run(*base, "--out", tmp_path / "LB.md").exit_code == 0


def test_preview_render_and_run_baseline_keep_out_of_the_ground_truth(nyu: tuple[MockBenchmark, Path],
                                                                      tmp_path: Path) -> None:
    bench, pred_dir = nyu
    split_list = bench.root / "test.txt"
    before = split_list.read_bytes()
    frame = bench.frame_ids["test"][0]
    assert_refused(run("data", "synth-preview", "--data-root", bench.root, "--frame", frame, "--out", split_list),
                   f"--out {split_list}: lies inside the input folder {bench.root}")
    assert split_list.read_bytes() == before
    cache = tmp_path / "cache" / "gt"
    assert_refused(run("render", "--pred", pred_dir, "--dataset", bench.name, "--frame", frame, "--data-root",
                       bench.root, "--out", cache / "x.png"), f"lies inside the input folder {cache}")
    assert_refused(run("run-baseline", "prior", "--out", cache / "run"), f"lies inside the input folder {cache}")
    assert not (cache / "run").exists()


# ------------------------------------------------------------ report reads the meta.json beside each result


def test_report_never_writes_over_the_meta_json_it_reads(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    """`report rep/results.json --out rep/meta.json` used to replace the meta.json that labels the row."""
    bench, pred_dir = nyu
    rep = tmp_path / "rep"
    rep.mkdir()
    r = run("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root,
            "--out", rep / "results.json")
    assert r.exit_code == 0, r.output
    meta = rep / "meta.json"
    meta.write_text('{"method": "m"}')
    assert_refused(run("report", rep / "results.json", "--out", meta), f"--out {meta}: is the input {meta}")
    link = tmp_path / "link.md"
    link.symlink_to(meta)
    assert_refused(run("report", rep / "results.json", "--out", link), "is the input")
    plots = tmp_path / "plots"
    plots.mkdir()
    (plots / "per_class_iou.png").symlink_to(meta)
    assert_refused(run("report", rep / "results.json", "--plot-dir", plots), "is the input")
    assert meta.read_text() == '{"method": "m"}'
    ok = run("report", rep / "results.json", "--out", tmp_path / "table.md")
    assert ok.exit_code == 0 and "| m |" in (tmp_path / "table.md").read_text()
