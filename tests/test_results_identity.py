"""Result identity (schema 2): the fingerprint names protocol id, dataset, semantics and frames; the
ground-truth digest names the data a result was scored against, and compare / merge / report / the
leaderboard refuse what does not match. Also ``data check --deep`` and markdown escaping."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner, Result

from occbench.cli import cli
from occbench.errors import ResultError
from occbench.evaluation.score import evaluate
from occbench.evaluation.merge import merge_results
from occbench.evaluation.verify import result_ground_truth_problems
from occbench.testing.mocks import MockBenchmark
from occbench.protocols import fingerprint_v1, frame_list_hash
from occbench.protocols import load_protocol
from occbench.reporting.report import comparison_table, load_report_entries
from occbench.reporting.text import escape_markdown_cell
from occbench.results import dumps_result, load_result, verify_result, write_result
from historic import make_historic
from conftest import MockSubmission


pytestmark = pytest.mark.usefixtures("private_cache")


@pytest.fixture()
def nyu(mock_submission: MockSubmission) -> tuple[MockBenchmark, Path]:
    return mock_submission("nyuv2", n_frames=4, seed=8)


def run(*args: str | Path) -> Result:
    return CliRunner().invoke(cli, [str(a) for a in args])


def _edit_one_voxel(bench: MockBenchmark, frame_id: str) -> None:
    """Change one ground-truth voxel of a frame (and move its mtime, as an edit does)."""
    path = bench.root / "targets" / f"{frame_id}.npy"
    target = np.load(path)
    target[10, 10, 10] = 7 if target[10, 10, 10] != 7 else 8
    np.save(path, target)
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))


def _reference_gt_digest(bench: MockBenchmark, frame_ids: list[str]) -> str:
    """From the definition: SHA-256 over, per frame in order, SHA-256(id NUL "60x36x60" NUL uint8 bytes)."""
    outer = hashlib.sha256()
    for fid in frame_ids:
        target = np.load(bench.root / "targets" / f"{fid}.npy")
        inner = hashlib.sha256(fid.encode() + b"\0" + "x".join(map(str, target.shape)).encode() + b"\0")
        inner.update(target.astype(np.uint8).tobytes(order="C"))
        outer.update(inner.digest())
    return "sha256:" + outer.hexdigest()


# ----------------------------------------------------------------------------------------- fingerprint


def test_same_semantics_same_frames_different_protocol_or_dataset_differ() -> None:
    frames = ["scene0000_00/00000", "scene0001_00/00010"]
    real, synth = load_protocol("occscannet"), load_protocol("synth-occscannet")
    assert real.semantics_hash() == synth.semantics_hash()  # the premise: ISO's semantics in both
    assert real.fingerprint(frames) != synth.fingerprint(frames)
    assert real.fingerprint(frames).endswith(frame_list_hash(frames))
    assert real.fingerprint(frames) == real.fingerprint(list(frames))


def test_results_are_v2_deterministic_and_carry_the_gt_digest(nyu: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = nyu
    [cold] = evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root)
    [warm] = evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root,
                      workers=2)  # served by the cache
    assert dumps_result(cold) == dumps_result(warm)
    assert cold["schema_version"] == 2 and verify_result(cold) == []
    assert cold["gt_digest"] == _reference_gt_digest(bench, bench.frame_ids["test"])
    proto = load_protocol(bench.protocol_paths[0])
    assert cold["protocol"]["fingerprint"] == proto.fingerprint(bench.frame_ids["test"])


def test_verify_checks_the_fingerprint_rule_of_each_version(nyu: tuple[MockBenchmark, Path]) -> None:
    bench, pred_dir = nyu
    [result] = evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root)
    sem, frames = result["protocol"]["semantics_hash"], result["protocol"]["frames_hash"]
    as_v1 = dict(result, protocol={**result["protocol"], "fingerprint": fingerprint_v1(sem, frames)})
    assert any("fingerprint" in p for p in verify_result(as_v1))  # a v2 result must use the v2 rule
    as_v1["schema_version"] = 1
    del as_v1["gt_digest"]
    assert verify_result(as_v1) == []
    renamed = dict(result, dataset="nyuv2")  # dataset edited: the fingerprint no longer follows
    assert any("fingerprint" in p for p in verify_result(renamed))
    no_digest = {k: v for k, v in result.items() if k != "gt_digest"}
    assert any("gt_digest" in p for p in verify_result(no_digest))


# ---------------------------------------------------------------------------------------- ground truth


def test_compare_refuses_results_scored_against_other_ground_truth(nyu: tuple[MockBenchmark, Path],
                                                                   tmp_path: Path) -> None:
    bench, pred_dir = nyu
    base = ("eval", "--pred", pred_dir, "--dataset", bench.name, "--split", "test", "--data-root", bench.root, "--out")
    assert run(*base, tmp_path / "a.json").exit_code == 0
    _edit_one_voxel(bench, bench.frame_ids["test"][2])
    assert run(*base, tmp_path / "b.json").exit_code == 0
    a, b = load_result(tmp_path / "a.json"), load_result(tmp_path / "b.json")
    assert a["predictions_digest"] == b["predictions_digest"] and a["gt_digest"] != b["gt_digest"]
    r = run("compare", tmp_path / "a.json", tmp_path / "b.json", "--n-resamples", "50")
    assert r.exit_code == 2
    [line] = r.stderr.strip().splitlines()
    assert "different ground truth" in line and "a.json" in line and "b.json" in line
    assert run("compare", tmp_path / "b.json", tmp_path / "b.json", "--n-resamples", "50").exit_code == 0


def test_merge_checks_the_shards_against_the_ground_truth(nyu: tuple[MockBenchmark, Path],
                                                          tmp_path: Path) -> None:
    bench, pred_dir = nyu
    shards = []
    for i in range(2):
        [res] = evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root, shard=(i, 2))
        write_result(res, tmp_path / f"s{i}.json")
        shards.append(tmp_path / f"s{i}.json")
    [full] = evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root)
    merged = merge_results([load_result(p) for p in shards])
    assert dumps_result(merged) == dumps_result({k: v for k, v in full.items() if k != "axis_check"})
    # one voxel of a frame of shard 0 changes after shard 0 was scored
    edited = bench.frame_ids["test"][0]
    _edit_one_voxel(bench, edited)
    r = run("merge", *shards, "--out", tmp_path / "m.json", "--data-root", bench.root)
    assert r.exit_code == 2 and not (tmp_path / "m.json").exists()
    [line] = r.stderr.strip().splitlines()
    assert "s0.json" in line and edited in line and "other ground truth" in line
    # without the data, merge says what it could not check
    r = run("merge", *shards, "--out", tmp_path / "m.json")
    assert r.exit_code == 0 and "not checked against the data" in r.stderr
    # a shard whose digest does not follow from its per-frame digests is refused
    tampered = load_result(shards[1])
    tampered["gt_digest"] = "sha256:" + "0" * 64
    with pytest.raises(ResultError, match="gt_digest does not follow"):
        merge_results([load_result(shards[0]), tampered])
    assert result_ground_truth_problems(load_result(shards[1]), "s1", bench.root) == []


def _v2(result: dict[str, Any], gt: str) -> dict[str, Any]:
    """A v1 result of make_historic turned into a schema-2 one with the given ground-truth digest."""
    proto = load_protocol(result["protocol"]["name"])
    out = dict(result, schema_version=2, gt_digest=gt)
    out["protocol"] = {**result["protocol"], "fingerprint": proto.fingerprint(result["per_frame"]["frame_ids"])}
    assert verify_result(out) == []
    return out


def test_leaderboard_check_catches_a_changed_ground_truth(tmp_path: Path) -> None:
    from occbench.leaderboard.markdown import check_leaderboard
    from occbench.leaderboard.collect import collect_entries

    frames = ["scene0000_00/00000", "scene0001_00/00000", "scene0002_00/00000"]
    subs = tmp_path / "subs"
    for slug, gt, seed in (("a", "sha256:" + "1" * 64, 1), ("b", "sha256:" + "2" * 64, 2)):
        folder = subs / slug
        folder.mkdir(parents=True)
        meta = {"method": f"M{slug}", "paper": None, "venue": None, "year": None, "code_url": None,
                "input_modality": "rgb", "pretrained_depth_prior": None, "extra_data": [],
                "training_data_fraction": 1.0, "protocol": "occscannet-embodiedocc-mini", "protocol_verified": True,
                "dataset": "occscannet", "split": "val", "source": "reproduced"}
        (folder / "meta.json").write_text(json.dumps(meta))
        result = make_historic.build_result("occscannet-embodiedocc-mini", "occscannet", "val", frames,
                                            make_historic.frame_confusions(3, seed))
        write_result(_v2(result, gt), folder / "results.json")
    problems = collect_entries(subs).problems
    assert len(problems) == 1 and "b/results.json: scored against other ground truth than" in problems[0]
    assert any("other ground truth" in p for p in check_leaderboard(subs, tmp_path / "LEADERBOARD.md"))


def test_leaderboard_recomputes_the_digest_when_the_data_is_here(nyu: tuple[MockBenchmark, Path]) -> None:
    from occbench.leaderboard.collect import entries_ground_truth_problems as board_problems

    bench, pred_dir = nyu
    [result] = evaluate(pred_dir, dataset=bench.name, split="test", data_root=bench.root)
    entry = (SimpleNamespace(result_path=Path("subs/x/results.json")), result)
    assert board_problems([entry], {bench.name: bench.root}) == []
    _edit_one_voxel(bench, bench.frame_ids["test"][1])
    [problem] = board_problems([entry], {bench.name: bench.root})
    assert "subs/x/results.json: scored against other ground truth" in problem


def test_data_check_deep_finds_a_same_size_same_mtime_change(tmp_path: Path) -> None:
    """An edit that keeps size and mtime is served fresh (the key holds the change time), and ``data check
    --deep`` still finds the entry built before it, reports the frame and removes the entry."""
    from datasets_fixtures import occscannet_record, random_occ_target, write_occscannet

    from occbench.datasets.cache import iter_targets, verify_cache_sources
    from occbench.datasets.occscannet import OccScanNetReader

    ids = [f"scene000{s}_00/0000{f}" for s in range(2) for f in range(2)]
    root = tmp_path / "data"
    write_occscannet(root, {f: occscannet_record(random_occ_target(i)) for i, f in enumerate(ids)},
                     {"val_subscenes.txt": ids}, media=False)
    cache = tmp_path / "cache"
    reader = OccScanNetReader(root)
    list(iter_targets(reader, ids, cache_dir=cache))
    assert verify_cache_sources(reader, cache_dir=cache) == (1, 4, [])
    # rewrite one frame's pickle with one voxel changed: same size, and the old mtime put back
    pkl = root / "gathered_data" / "scene0001_00" / "00000.pkl"
    st = pkl.stat()
    changed = random_occ_target(2)
    changed[5, 5, 5] = 11 if changed[5, 5, 5] != 11 else 1
    pkl.write_bytes(pickle.dumps(occscannet_record(changed), protocol=4))
    os.utime(pkl, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert pkl.stat().st_size == st.st_size and pkl.stat().st_mtime_ns == st.st_mtime_ns
    built_before = {p.name for p in (cache / "gt").glob("*.json")}
    served = dict(iter_targets(reader, ids, cache_dir=cache))  # the key's change time moved: a new entry
    assert np.array_equal(served["scene0001_00/00000"], changed)
    r = run("data", "check", "--dataset", "occscannet", "--data-root", root, "--targets-only", "--deep")
    assert "deep check: 8 frames of 2 ground-truth cache entries re-read from the sources, 1 changed" in r.stdout
    changed_lines = [line for line in r.stderr.splitlines() if "scene0001_00/00000" in line]
    assert r.exit_code == 2 and len(changed_lines) == 1 and "differs from the cache entry" in changed_lines[0]
    left = {p.name for p in (cache / "gt").glob("*.json")}
    assert len(left) == 1 and not left & built_before, "the entry built before the edit is removed"
    fresh = dict(iter_targets(reader, ids, cache_dir=cache))
    assert np.array_equal(fresh["scene0001_00/00000"], changed)


# ---------------------------------------------------------------------------------------------- report


def _report_result(tmp: Path, name: str, protocol: str, dataset: str, frames: list[str], seed: int,
                   **kw: Any) -> Path:
    result = make_historic.build_result(protocol, dataset, "val", frames,
                                        make_historic.frame_confusions(len(frames), seed), extra={"method": name},
                                        **kw)
    path = tmp / f"{name}.json"
    write_result(result, path)
    return path


def test_report_refuses_synthetic_and_real_rows_in_one_line(tmp_path: Path) -> None:
    frames = ["scene0000_00/00000", "scene0001_00/00000"]
    real = _report_result(tmp_path, "real", "occscannet", "occscannet", frames, 1)
    synth = _report_result(tmp_path, "synth", "synth-occscannet", "synth-occscannet", frames, 2)
    r = run("report", real, synth)
    assert r.exit_code == 2
    [line] = r.stderr.strip().splitlines()
    assert "real.json" in line and "synth.json" in line and "not comparable" in line
    assert run("report", real, synth, "--allow-mixed").exit_code == 0


def test_a_shard_or_partial_result_is_never_bold(tmp_path: Path) -> None:
    frames = [f"NYU{i:04d}_0000" for i in range(1, 7)]
    weak = _report_result(tmp_path, "weak", "nyuv2", "nyuv2", frames, 1)
    mid = _report_result(tmp_path, "mid", "nyuv2", "nyuv2", frames, 2)
    # the shard scores far better (larger diagonal) and shares the full list's fingerprint
    shard = make_historic.build_result("nyuv2", "nyuv2", "val", frames[:2],
                                       make_historic.frame_confusions(2, 3, scale=4000), complete=False,
                                       shard={"index": 0, "count": 3}, extra={"method": "shard"})
    full = load_result(weak)
    shard["protocol"] = dict(full["protocol"])
    shard["n_frames_expected"] = full["n_frames_expected"]
    write_result(shard, tmp_path / "shard.json")
    entries = load_report_entries([weak, mid, tmp_path / "shard.json"])
    text = comparison_table(entries, fmt="markdown")
    shard_row = next(line for line in text.splitlines() if line.startswith("| shard"))
    assert "**" not in shard_row and "partial: shard 0/3" in shard_row and "not ranked" in shard_row
    assert text.count("**") > 0 and "never set in bold" in text
    best = max(entries[:2], key=lambda e: round(e.percent("miou"), 2))
    assert f"**{best.percent('miou'):.2f}**" in text
    latex = comparison_table(entries, fmt="latex")
    assert all(r"\textbf" not in line for line in latex.splitlines() if line.startswith("shard"))


def test_markdown_escaping() -> None:
    assert escape_markdown_cell("a|b") == r"a\|b"
    assert escape_markdown_cell("<img src=x onerror=y>&") == "&lt;img src=x onerror=y&gt;&amp;"
    assert escape_markdown_cell("two\nlines\r\tand\x1b[31m") == "two lines  and [31m"
    assert escape_markdown_cell(r"back\slash") == r"back\\slash"


def test_leaderboard_escapes_names_methods_and_notes(tmp_path: Path) -> None:
    from occbench.leaderboard.markdown import build_leaderboard

    subs = tmp_path / "subs"
    folder = subs / "evil"
    folder.mkdir(parents=True)
    meta = {"method": "Evil | <script>alert(1)</script> & co", "paper": None, "venue": None, "year": None,
            "code_url": None, "input_modality": "rgb", "pretrained_depth_prior": None, "extra_data": ["a|b"],
            "training_data_fraction": 1.0, "protocol": "occscannet-embodiedocc-mini", "protocol_verified": True,
            "dataset": "occscannet", "split": "val", "source": "reproduced", "flags": ["<b>bold</b> | note"]}
    (folder / "meta.json").write_text(json.dumps(meta))
    write_result(make_historic.build_result("occscannet-embodiedocc-mini", "occscannet", "val",
                                            ["scene0000_00/00000"], make_historic.frame_confusions(1, 1)),
                 folder / "results.json")
    text = build_leaderboard(subs)
    assert "<script>" not in text and "<b>" not in text
    row = next(line for line in text.splitlines() if "Evil" in line)
    assert r"Evil \| &lt;script&gt;alert(1)&lt;/script&gt; &amp; co" in row
    header = next(line for line in text.splitlines() if line.startswith("| rank"))
    assert row.replace(r"\|", "").count("|") == header.count("|"), "no extra cell"
    assert "&lt;b&gt;bold&lt;/b&gt; \\| note" in text


def test_report_escapes_labels(tmp_path: Path) -> None:
    path = _report_result(tmp_path, "x", "nyuv2", "nyuv2", ["NYU0001_0000"], 1)
    data = json.loads(path.read_text())
    data["extra"]["method"] = "A|B <i>x</i>\nnext"
    path.write_text(json.dumps(data))
    text = comparison_table(load_report_entries([path]), fmt="markdown")
    assert r"| A\|B &lt;i&gt;x&lt;/i&gt; next |" in text
    unescaped_bars = [line.replace(r"\|", "").count("|") for line in text.splitlines() if line.startswith("|")]
    assert len(set(unescaped_bars)) == 1, "every row has the header's number of cells"
    latex = comparison_table(load_report_entries([path]), fmt="latex")
    assert r"A|B \textless{}i\textgreater{}x\textless{}/i\textgreater{} next" in latex
