"""Tests of submissions/ metadata, the leaderboard renderer and `occbench leaderboard render [--check]`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from occbench.cli import cli
from occbench.errors import SubmissionError
from occbench.leaderboard.markdown import HEADER, build_leaderboard, check_leaderboard, render_leaderboard
from occbench.leaderboard.collect import collect_entries
from occbench.leaderboard.reproduced import RERUN_HINT, verify_reproduced
from occbench.leaderboard.rows import consistency_gap
from occbench.results import write_result
from occbench.leaderboard.entries import load_meta, parse_meta, parse_reported
from historic import make_historic

REPO = Path(__file__).resolve().parents[1]
SUBMISSIONS = REPO / "submissions"


FRAMES = ["scene0000_00/00000", "scene0000_00/00010", "scene0001_00/00020"]


def _meta(**over: Any) -> dict[str, Any]:
    meta = {"method": "Test method", "paper": None, "venue": None, "year": None, "code_url": None,
            "input_modality": "rgb", "pretrained_depth_prior": None, "extra_data": [],
            "training_data_fraction": 1.0, "protocol": "occscannet-embodiedocc-mini", "protocol_verified": True,
            "dataset": "occscannet", "split": "val", "source": "reproduced"}
    meta.update(over)
    return meta


def _write_entry(root: Path, slug: str, meta: dict[str, Any], result: dict[str, Any] | None = None,
                 reported: dict[str, Any] | None = None) -> Path:
    folder = root / slug
    folder.mkdir(parents=True)
    (folder / "meta.json").write_text(json.dumps(meta))
    if result is not None:
        write_result(result, folder / "results.json")
    if reported is not None:
        (folder / "reported.json").write_text(json.dumps(reported))
    return folder


def _result(**kw: Any) -> dict[str, Any]:
    return make_historic.build_result("occscannet-embodiedocc-mini", "occscannet", "val", FRAMES,
                                      make_historic.frame_confusions(3, 11), **kw)


@pytest.fixture()
def board(tmp_path: Path) -> tuple[Path, Path]:
    """A submissions dir with one reproduced and one reported entry, and its rendered LEADERBOARD.md."""
    subs = tmp_path / "submissions"
    _write_entry(subs, "repro", _meta(), result=_result())
    shutil.copytree(SUBMISSIONS / "nyuv2-ndc-scene", subs / "nyuv2-ndc-scene")
    out = tmp_path / "LEADERBOARD.md"
    res = CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return subs, out


def _check(subs: Path, out: Path) -> Any:
    return CliRunner().invoke(cli, ["leaderboard", "render", "--check", "--submissions", str(subs), "--out", str(out)])


# ------------------------------------------------------------------------------------------- metadata


def test_every_shipped_entry_is_valid() -> None:
    collected = collect_entries(SUBMISSIONS)
    assert collected.problems == []
    assert len(collected.rows) >= 20


def test_meta_refuses_unknown_missing_and_mistyped_fields(tmp_path: Path) -> None:
    data = _meta(colour="red", year="2024")
    del data["split"]
    with pytest.raises(SubmissionError) as err:
        parse_meta(data, tmp_path / "x" / "meta.json")
    text = "\n".join(err.value.problems)
    assert "unknown field 'colour'" in text
    assert "missing field 'split'" in text
    assert "field 'year' must be int/null" in text
    assert all("meta.json" in p for p in err.value.problems)


def test_meta_value_rules(tmp_path: Path) -> None:
    with pytest.raises(SubmissionError, match="training_data_fraction"):
        parse_meta(_meta(training_data_fraction=1.5), tmp_path / "meta.json")
    with pytest.raises(SubmissionError, match="reported_in"):
        parse_meta(_meta(source="reported"), tmp_path / "meta.json")
    with pytest.raises(SubmissionError, match="must name its protocol"):
        parse_meta(_meta(protocol=None, protocol_verified=False), tmp_path / "meta.json")
    with pytest.raises(SubmissionError, match="must be bool"):
        parse_meta(_meta(protocol_verified=1), tmp_path / "meta.json")


def test_reported_values_must_be_strings_as_printed(tmp_path: Path) -> None:
    with pytest.raises(SubmissionError, match="written as a decimal string as printed"):
        parse_reported({"miou": 29.03}, tmp_path / "reported.json")
    with pytest.raises(SubmissionError, match="exactly the 11 classes"):
        parse_reported({"miou": "29.03", "per_class_iou": {"wall": "1.00"}}, tmp_path / "reported.json")


@pytest.mark.parametrize("bad", ["-5.00", "1000000.00", "100.01", "1e2", "NaN", "inf", "+3.1", "31.", ".5",
                                 " 31.25", "31.1234567", "9" * 4000])
def test_reported_values_must_be_percentages(tmp_path: Path, bad: str) -> None:
    """F11: a reported.json claiming an impossible number (negative, over 100, not finite, not a plain decimal)
    was accepted and ranked; now it is one line naming the file and the field, with long values cut."""
    with pytest.raises(SubmissionError) as err:
        parse_reported({"iou": "40.00", "miou": bad}, tmp_path / "reported.json")
    [line] = err.value.problems
    assert line.startswith(f"{tmp_path / 'reported.json'}: miou must be a percentage in [0, 100]")
    assert len(line) < len(str(tmp_path)) + 160
    for good in ("0", "100", "100.00", "0.5", "47.673"):
        assert parse_reported({"miou": good}, tmp_path / "reported.json").miou.text == good


def test_an_impossible_reported_row_is_refused_by_render(tmp_path: Path) -> None:
    subs = tmp_path / "submissions"
    _write_entry(subs, "bogus", _meta(source="reported", reported_in="nowhere, Table 1", protocol="occscannet"),
                 reported={"iou": "-5.00", "miou": "1000000.00"})
    res = CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out",
                                   str(tmp_path / "LB.md")])
    assert res.exit_code == 2 and "Traceback" not in res.output
    lines = res.stderr.strip().splitlines()
    assert [line.split(": ", 2)[2][:40] for line in lines] == ["iou must be a percentage in [0, 100] wri",
                                                             "miou must be a percentage in [0, 100] wr"]
    assert not (tmp_path / "LB.md").exists()


# ----------------------------------------------------------------------------------------- consistency


def _classes(values: list[str]) -> dict[str, str]:
    names = ["ceiling", "floor", "wall", "window", "chair", "bed", "sofa", "table", "tvs", "furniture", "objects"]
    return dict(zip(names, values, strict=True))


def test_consistency_gap_bound_follows_printed_decimals(tmp_path: Path) -> None:
    rep = parse_reported({"miou": "10.00", "per_class_iou": _classes(["10.00"] * 11)}, tmp_path / "r.json")
    gap, bound = consistency_gap(rep)  # type: ignore[misc]
    assert gap == pytest.approx(0.0)
    assert bound == pytest.approx(0.01)
    rep = parse_reported({"miou": "10.00", "per_class_iou": _classes(["10.0"] * 11)}, tmp_path / "r.json")
    assert consistency_gap(rep)[1] == pytest.approx(0.055)  # type: ignore[index]
    rep = parse_reported({"miou": "10.00", "per_class_iou": _classes(["10.00"] * 11),
                          "per_class_printed_decimals": 1}, tmp_path / "r.json")
    assert consistency_gap(rep)[1] == pytest.approx(0.055)  # type: ignore[index]


def test_only_the_known_inconsistent_rows_are_flagged() -> None:
    rows = collect_entries(SUBMISSIONS).rows
    flagged = {r.meta.slug for r in rows if r.inconsistency}
    assert flagged == {"nyuv2-ndc-scene", "occscannet-roboocc"}
    ndc = next(r for r in rows if r.meta.slug == "nyuv2-ndc-scene")
    assert "29.580" in (ndc.inconsistency or "") and "29.03" in (ndc.inconsistency or "")


# ---------------------------------------------------------------------------------------------- render


def test_committed_leaderboard_is_up_to_date() -> None:
    assert check_leaderboard(SUBMISSIONS, REPO / "LEADERBOARD.md") == []


def test_render_is_pure_and_marks_sources() -> None:
    text = build_leaderboard(SUBMISSIONS)
    assert text == build_leaderboard(SUBMISSIONS)
    assert text.startswith(HEADER) and "do not edit" in HEADER
    assert "reported: ISO paper Table 2 (tab:perf_nyu)" in text
    assert "29.03 ⚠" in text  # NDC-Scene flagged in the table
    assert "## NYUv2: protocol `nyuv2`" in text and "## Occ-ScanNet: protocol `occscannet-embodiedocc`" in text
    assert "Unknown (255) voxels are **ignored**" in text and "**scored as empty**" in text
    assert "### Data scaling: Occ-ScanNet, protocol `occscannet`" in text
    assert "| ISO | reported: ISO paper Table 5 (tab:data_scale) | 10 % | 21.79 | 9.57 |" in text
    assert "? unverified protocol" in text  # TPVFormer's 'S-EO?'
    assert "‡" in text  # ISO / MonoScene printed in mixed-protocol tables


def test_protocols_are_never_ranked_together() -> None:
    text = build_leaderboard(SUBMISSIONS)
    # each table restarts its ranks: the S-ISO ISO row is rank 1 of its own table, although S-EO rows score higher
    section = text.split("## Occ-ScanNet: protocol `occscannet`\n", 1)[1].split("\n## ", 1)[0]
    assert "| 1 | ISO |" in section
    ranked = [line.split(" | ")[:2] for line in section.splitlines() if line[:3] in ("| 1", "| 2", "| 3", "| -")]
    assert ranked == [["| 1", "ISO"], ["| 2", "MonoScene*"]]


def test_ranking_sorted_by_miou_with_floor_last(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    _write_entry(subs, "a", _meta(method="Weak"), result=_result())
    strong_cms = make_historic.frame_confusions(3, 12, scale=4000)
    _write_entry(subs, "b", _meta(method="Strong"), result=make_historic.build_result(
        "occscannet-embodiedocc-mini", "occscannet", "val", FRAMES, strong_cms))
    floor_cms = make_historic.frame_confusions(3, 13, absent=(1, 2, 3, 4, 5, 6, 7, 8, 9, 10))
    _write_entry(subs, "c", _meta(method="prior", floor=True), result=make_historic.build_result(
        "occscannet-embodiedocc-mini", "occscannet", "val", FRAMES, floor_cms))
    rows = collect_entries(subs).rows
    text = render_leaderboard(rows)
    body = [line for line in text.splitlines() if line.startswith("| ") and "submitted result file" in line]
    assert [line.split(" | ")[1] for line in body] == sorted(
        ["Strong", "Weak"], key=lambda m: -next(r.miou_value for r in rows if r.meta.method == m)) + ["prior"]
    assert body[-1].startswith("| floor | prior |")


def test_scaling_table_for_reproduced_fractions(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    _write_entry(subs, "full", _meta(method="ISO"), result=_result())
    _write_entry(subs, "tenth", _meta(method="ISO", training_data_fraction=0.1), result=_result())
    text = build_leaderboard(subs)
    assert "### Data scaling" in text
    assert "| ISO | submitted result file (`submissions/tenth`, 3 frames) | 10 % |" in text
    assert "| ISO | submitted result file (`submissions/full`, 3 frames) | 100 % |" in text


# ----------------------------------------------------------------------------------------------- check


def test_check_passes_when_fresh(board: tuple[Path, Path]) -> None:
    res = _check(*board)
    assert res.exit_code == 0, res.output


def test_check_fails_when_stale(board: tuple[Path, Path]) -> None:
    subs, out = board
    out.write_text(out.read_text() + "hand edit\n")
    res = _check(subs, out)
    assert res.exit_code == 2
    assert "stale" in res.output and "Traceback" not in res.output


def test_check_fails_when_missing(board: tuple[Path, Path]) -> None:
    subs, out = board
    out.unlink()
    res = _check(subs, out)
    assert res.exit_code == 2 and "missing" in res.output


def test_check_fails_when_numbers_do_not_follow_from_the_matrix(board: tuple[Path, Path]) -> None:
    subs, out = board
    path = subs / "repro" / "results.json"
    data = json.loads(path.read_text())
    data["miou"] += 0.01
    path.write_text(json.dumps(data))
    res = _check(subs, out)
    assert res.exit_code == 2
    lines = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert any("results.json: miou" in line and "does not follow from the confusion matrix" in line
               for line in lines)


def test_check_fails_on_protocol_semantics_change(board: tuple[Path, Path]) -> None:
    subs, out = board
    path = subs / "repro" / "results.json"
    write_result(_result(semantics_hash="0123456789abcdef"), path)
    res = _check(subs, out)
    assert res.exit_code == 2
    assert "semantics hash '0123456789abcdef' does not match the current protocol file" in res.output


@pytest.mark.parametrize(("kw", "message"), [
    ({"complete": False, "n_frames_expected": 2375}, "incomplete result (3 of 2375 expected frames)"),
    ({"shard": {"index": 0, "count": 2}}, "partial (shard) result"),
])
def test_check_fails_on_incomplete_or_partial(board: tuple[Path, Path], kw: dict[str, Any], message: str) -> None:
    subs, out = board
    write_result(_result(**kw), subs / "repro" / "results.json")
    res = _check(subs, out)
    assert res.exit_code == 2
    assert message in res.output


def test_check_lists_every_problem_one_line_each(board: tuple[Path, Path]) -> None:
    subs, out = board
    write_result(_result(complete=False, semantics_hash="ffffffffffffffff"), subs / "repro" / "results.json")
    (subs / "nyuv2-ndc-scene" / "meta.json").write_text(json.dumps({**json.loads(
        (subs / "nyuv2-ndc-scene" / "meta.json").read_text()), "bogus": 1}))
    res = _check(subs, out)
    assert res.exit_code == 2
    errors = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert len(errors) >= 4  # hash, incomplete, unknown field, stale
    assert any("unknown field 'bogus'" in e for e in errors)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda r: r["per_frame"]["frame_ids"].__setitem__(0, 7), "per_frame.frame_ids[0] must be a string"),
    (lambda r: r.__setitem__("axis_check", {"n_frames": 3}), "axis_check.miou_as_given is missing"),
    (lambda r: r.__setitem__("extra", [1]), "extra must be an object or null, got a list"),
])
def test_check_refuses_a_malformed_result_in_one_line(board: tuple[Path, Path], edit: Any, message: str) -> None:
    """A frame id that is a number crashed ``render --check`` in ``verify_result`` (frame_list_hash)."""
    subs, out = board
    path = subs / "repro" / "results.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    before = out.read_text()
    for args in (["--check"], []):
        res = CliRunner().invoke(cli, ["leaderboard", "render", *args, "--submissions", str(subs), "--out", str(out)])
        assert res.exit_code == 2 and "Traceback" not in res.output, res.output
        lines = res.stderr.splitlines()
        assert lines and all(line.startswith("error: ") for line in lines), lines
        assert any(line.startswith(f"error: {path}: ") and message in line for line in lines), lines
    assert out.read_text() == before


def test_render_refuses_invalid_entries_and_writes_nothing(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    _write_entry(subs, "repro", _meta(), result=_result(complete=False, n_frames_expected=99))
    out = tmp_path / "LB.md"
    res = CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out)])
    assert res.exit_code == 2
    assert "incomplete result" in res.output
    assert not out.exists()


def test_missing_result_file_is_named(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    _write_entry(subs, "repro", _meta())
    collected = collect_entries(subs)
    assert len(collected.problems) == 1 and "repro/results.json" in collected.problems[0]


def test_load_meta_names_the_file(tmp_path: Path) -> None:
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "meta.json").write_text("{not json")
    with pytest.raises(SubmissionError, match=r"e/meta.json: not readable JSON"):
        load_meta(tmp_path / "e")


def test_a_reduced_data_row_alone_still_appears(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    _write_entry(subs, "tenth", _meta(method="MonoScene", training_data_fraction=0.1), result=_result())
    text = build_leaderboard(subs)
    assert "| MonoScene | submitted result file (`submissions/tenth`, 3 frames) | 10 % |" in text


def _synthetic_identity(version: int, seed: int = 0) -> dict[str, Any]:
    """``extra.data`` as run-baseline records it (occbench.synth.data_identity) for the default data."""
    return {"generator": "occbench.synth", "version": version,
            "config": {"format": "occscannet", "scenes": 30, "seed": seed, "views_per_scene": 10},
            "default": f"synth-occscannet-v{version}-seed{seed}"}


def test_check_fails_when_synthetic_data_changed_version(tmp_path: Path) -> None:
    from occbench.synth import SYNTH_VERSION

    frames = ["scene0000_00/00000", "scene0001_00/00000"]
    subs = tmp_path / "s"
    meta = _meta(protocol="synth-occscannet", dataset="synth-occscannet")
    for slug, version in (("now", SYNTH_VERSION), ("old", SYNTH_VERSION + 7)):
        result = make_historic.build_result("synth-occscannet", "synth-occscannet", "val", frames,
                                            make_historic.frame_confusions(2, 5),
                                            extra={"data": _synthetic_identity(version)})
        _write_entry(subs, slug, meta, result=result)
    problems = collect_entries(subs).problems
    assert problems == [f"{subs / 'old' / 'results.json'}: scored on the default synthetic data "
                        f"synth-occscannet-v{SYNTH_VERSION + 7}-seed0, the current generator makes "
                        f"synth-occscannet-v{SYNTH_VERSION}-seed0; re-run it (scripts/reproduce_submissions.sh)"]


def test_the_shipped_synthetic_entries_record_their_data_not_its_path() -> None:
    """Every reproduced synthetic entry says which generated data it was scored on (generator version and
    configuration), and none records where that data lay (an absolute path of the machine that ran it)."""
    from dataclasses import asdict

    from occbench.synth import DEFAULT_CONFIGS, SYNTH_VERSION

    for folder in sorted(SUBMISSIONS.glob("synth-*")):
        result = json.loads((folder / "results.json").read_text())
        assert "data_root" not in result["extra"], folder
        data = result["extra"]["data"]
        assert data == {"generator": "occbench.synth", "version": SYNTH_VERSION,
                        "config": asdict(DEFAULT_CONFIGS[result["dataset"]]),
                        "default": f"{result['dataset']}-v{SYNTH_VERSION}-seed0"}, folder


@pytest.mark.parametrize("where, value, field", [
    ("extra", {"data_root": "/home/someone/data/NYU"}, "extra.data_root"),
    ("extra", {"run": {"weights": "C:\\Users\\me\\iso.ckpt"}}, "extra.run.weights"),
    ("extra", {"note": "trained from ~/ckpt/iso.ckpt"}, "extra.note"),
    ("meta", {"notes": ["weights from /mnt/scratch/me/iso.ckpt"]}, "notes.0"),
    ("meta", {"code_url": "file:///home/me/repo"}, "code_url"),
])
def test_check_refuses_absolute_local_paths_in_an_entry(tmp_path: Path, where: str, value: dict[str, Any],
                                                        field: str) -> None:
    subs = tmp_path / "s"
    meta = _meta(**value) if where == "meta" else _meta()
    result = _result(extra=value) if where == "extra" else _result()
    _write_entry(subs, "e", meta, result=result)
    problems = collect_entries(subs).problems
    assert len(problems) == 1, problems
    assert f"field {field} holds an absolute local path" in problems[0]
    assert problems[0].startswith(str(subs / "e" / ("results.json" if where == "extra" else "meta.json")))


@pytest.mark.parametrize("text", ["https://github.com/me/work/repo", "scene0000_00/00000", "1/8 scale",
                                  "arXiv 2407.11730", "ISO iso/data/OccScanNet/occscannet_dataset.py",
                                  "255 -> 0 / unknown", "val/mIoU"])
def test_other_strings_are_not_local_paths(text: str) -> None:
    from occbench.leaderboard.local_paths import is_local_path

    assert not is_local_path(text)


# ---------------------------------------------------------- --check reads the leaderboard as any input


def _refused_once(res: Any, *expected: str) -> str:
    """The one error line of a refused command (exit 2, no traceback), checked to contain ``expected``."""
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    [line] = [ln for ln in res.stderr.splitlines() if ln.startswith("error: ")]
    assert all(e in line for e in expected), line
    return line


def test_check_refuses_a_leaderboard_that_is_not_text(board: tuple[Path, Path]) -> None:
    """Also for --check: a non-UTF-8 file given as the leaderboard is one line, not a traceback."""
    subs, out = board
    out.write_bytes(b"\x93NUMPY\x01\x00 binary")
    _refused_once(_check(subs, out), str(out), "not a leaderboard (not UTF-8 text at byte offset 0)")


# ------------------------------------------------------------------ nothing outside an entry is read


def _render(subs: Path, out: Path) -> Any:
    return CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out)])


@pytest.mark.parametrize(("result_file", "message"), [
    ("ABSOLUTE", "is an absolute path"),
    ("../../../../../../../../etc/passwd", "goes up with '..'"),
    ("sub/../../other/results.json", "goes up with '..'"),
    ("sub/", "does not name a file"),
])
def test_result_file_must_name_a_file_inside_the_entry(tmp_path: Path, result_file: str, message: str) -> None:
    """meta.json's result_file pointing outside the entry used to be read and ranked, and render --out
    could then overwrite that file."""
    subs = tmp_path / "s"
    victim = tmp_path / "victim.json"
    write_result(_result(), victim)
    before = victim.read_bytes()
    name = str(victim) if result_file == "ABSOLUTE" else result_file
    _write_entry(subs, "evil", _meta(method="EVIL", result_file=name))
    with pytest.raises(SubmissionError, match=r"evil/meta.json: result_file .*" + message):
        load_meta(subs / "evil")
    line = _refused_once(_render(subs, tmp_path / "LB.md"), "evil/meta.json", message)
    assert "EVIL" not in line
    assert not (tmp_path / "LB.md").exists()
    _refused_once(_render(subs, victim), "evil/meta.json")
    assert victim.read_bytes() == before


def test_a_result_file_symlinked_out_of_the_entry_is_refused(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    victim = tmp_path / "victim.json"
    write_result(_result(), victim)
    before = victim.read_bytes()
    folder = _write_entry(subs, "evil", _meta(method="EVIL"))
    (folder / "results.json").symlink_to(victim)
    _refused_once(_render(subs, victim), "evil/meta.json", "result file results.json is a symlink to",
                  "outside the entry folder")
    assert victim.read_bytes() == before
    # a dangling link leaving the entry, and a folder link leaving it, are refused the same way
    (folder / "results.json").unlink()
    (folder / "results.json").symlink_to(tmp_path / "not-there.json")
    _refused_once(_render(subs, tmp_path / "LB.md"), "evil/meta.json", "outside the entry folder")
    (folder / "results.json").unlink()
    (tmp_path / "elsewhere").mkdir()
    write_result(_result(), tmp_path / "elsewhere" / "results.json")
    (folder / "sub").symlink_to(tmp_path / "elsewhere")
    meta = _meta(method="EVIL", result_file="sub/results.json")
    (folder / "meta.json").write_text(json.dumps(meta))
    _refused_once(_render(subs, tmp_path / "LB.md"), "evil/meta.json", "result file sub/results.json resolves to",
                  "outside the entry folder")


def test_files_linked_inside_the_entry_are_fine(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    folder = _write_entry(subs, "repro", _meta(result_file="scored/r.json"))
    (folder / "scored").mkdir()
    write_result(_result(), folder / "scored" / "r.json")
    (folder / "results.json").symlink_to("scored/r.json")  # unused, but inside: harmless
    collected = collect_entries(subs)
    assert collected.problems == [] and [r.meta.slug for r in collected.rows] == ["repro"]


def test_meta_and_reported_json_symlinked_out_of_the_entry_are_refused(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    shutil.copytree(SUBMISSIONS / "nyuv2-ndc-scene", tmp_path / "outside")
    (subs / "linked-meta").mkdir(parents=True)
    (subs / "linked-meta" / "meta.json").symlink_to(tmp_path / "outside" / "meta.json")
    (subs / "linked-reported").mkdir()
    shutil.copy(tmp_path / "outside" / "meta.json", subs / "linked-reported" / "meta.json")
    (subs / "linked-reported" / "reported.json").symlink_to(tmp_path / "outside" / "reported.json")
    (subs / "linked-folder").symlink_to(tmp_path / "outside")
    problems = collect_entries(subs).problems
    assert len(problems) == 3, problems
    assert problems[0].startswith(f"{subs / 'linked-folder' / 'meta.json'}: the entry folder linked-folder "
                                  f"resolves to {tmp_path / 'outside'}, outside the submissions folder")
    assert problems[1].startswith(f"{subs / 'linked-meta' / 'meta.json'}: meta.json is a symlink to")
    assert problems[2].startswith(f"{subs / 'linked-reported' / 'meta.json'}: reported.json is a symlink to")


# ------------------------------------------------------------------------------- reproduced here / verify


def _forge_perfect(result: dict[str, Any]) -> dict[str, Any]:
    """The auditor's forgery (F11): every frame's matrix made diagonal, scores recomputed to match, a made-up
    predictions digest; consistent in itself, so the render check cannot tell."""
    import numpy as np

    from occbench.results import decode_frame_confusions, encode_frame_confusions, scores_dict

    forged = json.loads(json.dumps(result))
    ids = forged["per_frame"]["frame_ids"]
    cms = decode_frame_confusions(forged["per_frame"]["confusion"], len(ids))
    perfect = np.zeros_like(cms)
    for i in range(len(ids)):
        np.fill_diagonal(perfect[i], cms[i].sum(1))
    forged.update(scores_dict(perfect.sum(0)))
    forged["per_frame"]["confusion"] = encode_frame_confusions(perfect)
    forged.pop("axis_check", None)
    forged["predictions_digest"] = "sha256:" + "0" * 64
    return forged


def test_only_entries_the_project_regenerates_are_labelled_reproduced_here(tmp_path: Path) -> None:
    """F11: a forged results.json passed `render --check` as "reproduced here". A result file proves only that
    its scores follow from its own matrices: it is a "submitted result file" unless its slug is one that
    scripts/reproduce_submissions.sh regenerates (occbench/reproduced_entries.txt)."""
    from occbench.leaderboard.reproduced import reproducible_slugs

    subs, out = tmp_path / "submissions", tmp_path / "LB.md"
    shutil.copytree(SUBMISSIONS / "synth-prior", subs / "synth-prior")
    prior = json.loads((subs / "synth-prior" / "results.json").read_text())
    meta = json.loads((subs / "synth-prior" / "meta.json").read_text())
    meta.pop("floor")
    _write_entry(subs, "forged", {**meta, "method": "Forged"}, result=_forge_perfect(prior))
    assert CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out",
                                    str(out)]).exit_code == 0
    assert _check(subs, out).exit_code == 0  # consistent in itself: render --check cannot tell
    text = out.read_text()
    assert "| 1 | Forged | submitted result file (`submissions/forged`, 90 frames) | 100.00 |" in text
    assert "reproduced here (`submissions/forged`" not in text
    assert "| floor | prior (non-learned) | reproduced here (`submissions/synth-prior`, 90 frames) |" in text
    assert "nothing here checks that those matrices come from real predictions" in text
    from occbench.leaderboard.site import render_site

    site = render_site(collect_entries(subs).rows)
    index = site["index.html"].decode()
    assert 'submitted result file (<a href="entries/forged.html">' in index
    assert 'reproduced here (<a href="entries/synth-prior.html">' in index
    assert b"<dt>source</dt><dd>submitted result file</dd>" in site["entries/forged.html"]
    # the page's first sentence says the same as its source label (it used to call every page "Reproduced entry")
    assert b'<p class="intro">Submitted result file, <code>submissions/forged</code>' in site["entries/forged.html"]
    assert b"Reproduced" not in site["entries/forged.html"]
    assert b'<p class="intro">Reproduced here, <code>submissions/synth-prior</code>' in site["entries/synth-prior.html"]
    assert {p.parent.name for p in SUBMISSIONS.glob("*/results.json")} == set(reproducible_slugs())


def _verify(subs: Path, runs: Path, bench: Any) -> Any:
    return CliRunner().invoke(cli, ["leaderboard", "verify", "--runs", str(runs), "--submissions", str(subs),
                                    "--data-root", f"{bench.name}={bench.root}"])


def _honest_run(tmp_path: Path, bench: Any, slug: str = "honest") -> tuple[Path, Path, dict[str, Any]]:
    """An entry ``slug`` of submissions/ and its predictions in runs/ (under ``mock_dataset_registered``)."""
    from occbench.evaluation.score import evaluate
    from occbench.testing.mocks import mock_predictions
    from occbench.submissions.writer import write_submission

    subs, runs = tmp_path / "submissions", tmp_path / "runs"
    write_submission(runs / slug / "predictions", mock_predictions(bench), {"dataset": bench.name})
    [result] = evaluate(runs / slug / "predictions", dataset=bench.name, split="val", data_root=bench.root)
    return subs, runs, result


def test_verify_never_opens_a_protocol_path_named_by_the_entry(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """`leaderboard verify` passed the result's protocol.name to evaluate(), which loads protocol files
    (allow_path=True): an entry naming a path made verify open it. It re-scores under meta.json's protocol,
    registered only, and the result must name that one."""
    import occbench.evaluation.choose
    from occbench.testing.mocks import make_mock_benchmark, mock_dataset_registered

    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "cache"))
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=4, seed=3)
    secret = tmp_path / "secret.json"
    secret.write_text("{}")
    asked: list[str] = []
    real_load = occbench.evaluation.choose.load_protocol

    def spy(name: str, **kw: Any) -> Any:
        asked.append(name)
        return real_load(name, **kw)

    monkeypatch.setattr(occbench.evaluation.choose, "load_protocol", spy)
    with mock_dataset_registered(bench):
        subs, runs, result = _honest_run(tmp_path, bench)
        _write_entry(subs, "honest", _meta(dataset=bench.name, protocol=bench.name),
                     result={**result, "protocol": {**result["protocol"], "name": str(secret)}})
        res = _verify(subs, runs, bench)
        assert res.exit_code == 2 and "Traceback" not in res.output, res.output
        assert res.stderr.splitlines() == [
            f"error: {subs / 'honest' / 'results.json'}: protocol {str(secret)!r} differs from meta.json's "
            f"{bench.name!r}"]
        for bad in (str(secret), f"{bench.name},{bench.name}", "all"):
            shutil.rmtree(subs / "honest")
            _write_entry(subs, "honest", _meta(dataset=bench.name, protocol=bad),
                         result={**result, "protocol": {**result["protocol"], "name": bad}})
            res = _verify(subs, runs, bench)
            assert res.exit_code == 2 and "Traceback" not in res.output, res.output
            if bad == str(secret):  # refused as a local path before anything looks the name up
                [line] = res.stderr.splitlines()
                assert line.startswith(f"error: {subs / 'honest' / 'meta.json'}: field protocol holds an absolute "
                                       "local path (")
                continue
            assert res.stderr.splitlines() == [
                f"error: {subs / 'honest' / 'meta.json'}: protocol {bad!r} is not a registered protocol; "
                "an entry is re-scored under one registered protocol only"]
        shutil.rmtree(subs / "honest")
        _write_entry(subs, "honest", _meta(dataset=bench.name, protocol=bench.name), result=result)
        asked.clear()
        res = _verify(subs, runs, bench)
    assert res.exit_code == 0, res.output
    assert asked == [bench.name]  # the registered name, never secret.json


def test_verify_refuses_an_entry_folder_symlinked_out_of_submissions(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """verify_reproduced called load_meta(folder) without submissions_dir: a symlinked entry was followed."""
    from occbench.testing.mocks import make_mock_benchmark, mock_dataset_registered

    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "cache"))
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=4, seed=3)
    with mock_dataset_registered(bench):
        subs, runs, result = _honest_run(tmp_path, bench, "outside")
        _write_entry(tmp_path / "elsewhere", "outside", _meta(dataset=bench.name, protocol=bench.name),
                     result=result)
        subs.mkdir()
        (subs / "outside").symlink_to(tmp_path / "elsewhere" / "outside")
        res = _verify(subs, runs, bench)
    assert res.exit_code == 2 and "Traceback" not in res.output and "ok: " not in res.stdout, res.output
    assert res.stderr.splitlines()[0] == (
        f"error: {subs / 'outside' / 'meta.json'}: the entry folder outside resolves to "
        f"{tmp_path / 'elsewhere' / 'outside'}, outside the submissions folder {subs}; an entry's files must lie "
        "inside it")


def test_verify_rescores_predictions_and_catches_a_forged_result(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """F11: `leaderboard verify --runs DIR` ties a result file to predictions: DIR/<slug>/predictions are
    re-scored and must give the entry's digests and per-frame matrices."""
    from occbench.evaluation.score import evaluate
    from occbench.testing.mocks import make_mock_benchmark, mock_dataset_registered, mock_predictions
    from occbench.submissions.writer import write_submission

    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "cache"))
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=4, seed=3)
    subs, runs = tmp_path / "submissions", tmp_path / "runs"
    with mock_dataset_registered(bench):
        preds = mock_predictions(bench)
        manifest = {"dataset": bench.name, "protocol": bench.name}
        for slug in ("honest", "forged", "swapped", "relabelled"):
            write_submission(runs / slug / "predictions", preds, manifest)
        [result] = evaluate(runs / "honest" / "predictions", dataset=bench.name, split="val",
                            data_root=bench.root)
        meta = _meta(dataset=bench.name, protocol=bench.name)
        _write_entry(subs, "honest", meta, result=result)
        _write_entry(subs, "forged", meta, result=_forge_perfect(result))
        _write_entry(subs, "swapped", meta, result=result)
        # fields the matrices do not give: only a re-scoring can catch them (RESCORED_FIELDS)
        _write_entry(subs, "relabelled", meta, result={**result, "voxels_masked": result["voxels_masked"] + 1,
                                                        "n_frames_expected": 3})
        _write_entry(subs, "no-run", meta, result=result)
        _write_entry(subs, "paper", _meta(source="reported", reported_in="a paper, Table 1"),
                     reported={"miou": "9.00"})
        first = sorted(preds)[0]
        changed = preds[first].copy()
        changed.flat[0] = (int(changed.flat[0]) + 1) % 12  # one voxel of one frame
        write_submission(runs / "swapped" / "predictions", {first: changed})

        res = _verify(subs, runs, bench)
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert res.stdout.startswith("ok: honest: 4 frames of ") and res.stdout.count("ok: ") == 1
    errors = [line for line in res.stderr.splitlines() if line.startswith("error: ")]
    scores = "iou, precision, recall, miou, per_class_iou, per_class_precision, per_class_recall"
    hint = f"these predictions did not give this result; {RERUN_HINT}"
    assert errors == [
        f"error: {subs / 'forged' / 'results.json'}: does not match the re-scoring of "
        f"{runs / 'forged' / 'predictions'} (predictions_digest, confusion_matrix, per_frame, {scores} differ); "
        + hint,
        f"error: {subs / 'relabelled' / 'results.json'}: does not match the re-scoring of "
        f"{runs / 'relabelled' / 'predictions'} (voxels_masked, n_frames_expected differ); " + hint,
        f"error: {subs / 'swapped' / 'results.json'}: does not match the re-scoring of "
        f"{runs / 'swapped' / 'predictions'} (predictions_digest, confusion_matrix, per_frame, miou, per_class_iou, "
        "per_class_precision, per_class_recall differ); " + hint]
    assert f"note: no-run: not checked (no predictions at {runs / 'no-run' / 'predictions'})" in res.stderr
    for slug in ("forged", "swapped", "relabelled"):
        shutil.rmtree(subs / slug)
    with mock_dataset_registered(bench):
        assert _verify(subs, runs, bench).exit_code == 0
        # nothing to re-score is not a pass
        res = _verify(subs, tmp_path / "empty", bench)
    assert res.exit_code == 2 and "nothing verified" in res.stderr
    # the CLI's bars: one progress callback per entry re-scored, called once per frame
    calls: dict[str, list[tuple[int, int]]] = {}

    def progress_for(slug: str) -> Any:
        calls[slug] = []
        return lambda done, total: calls[slug].append((done, total))

    with mock_dataset_registered(bench):
        report = verify_reproduced(subs, runs, data_roots={bench.name: bench.root}, progress=progress_for)
    assert report.verified and calls == {"honest": [(1, 4), (2, 4), (3, 4), (4, 4)]}


def test_verify_checks_named_entries_against_run_baseline_out_folders(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """`leaderboard verify --run SLUG=DIR` checks one entry against one `run-baseline --out DIR` folder (its
    predictions/), whatever the folder is called; only the named entries are checked, and a name that is no
    reproduced entry, a folder without predictions or a malformed pair is one error line, exit 2."""
    from occbench.testing.mocks import make_mock_benchmark, mock_dataset_registered

    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "cache"))
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=4, seed=3)
    with mock_dataset_registered(bench):
        subs, runs, result = _honest_run(tmp_path, bench)
        meta = _meta(dataset=bench.name, protocol=bench.name)
        _write_entry(subs, "honest", meta, result=result)
        _write_entry(subs, "other", meta, result=_forge_perfect(result))  # not named: not checked
        _write_entry(subs, "paper", _meta(source="reported", reported_in="a paper, Table 1"),
                     reported={"miou": "9.00"})
        run = tmp_path / "my-run"
        shutil.move(str(runs / "honest"), str(run))  # run-baseline's default --out name, not the slug

        def verify(*pairs: str) -> Any:
            args = [a for pair in pairs for a in ("--run", pair)]
            return CliRunner().invoke(cli, ["leaderboard", "verify", *args, "--submissions", str(subs),
                                            "--data-root", f"{bench.name}={bench.root}"])

        res = verify(f"honest={run}")
        assert res.exit_code == 0, res.output
        assert res.stdout.startswith(f"ok: honest: 4 frames of {run / 'predictions'} re-scored")
        assert "other" not in res.output and "note:" not in res.output
        res = verify(f"other={run}")  # the forged entry against honest predictions
        assert res.exit_code == 2 and res.stderr.startswith(f"error: {subs / 'other' / 'results.json'}: does "
                                                            "not match the re-scoring"), res.output
        failures = {
            f"nosuch={run}": "error: nosuch: no reproduced entry of that name in",
            f"paper={run}": "error: paper: no reproduced entry of that name in",
            f"honest={tmp_path / 'empty'}": f"error: {tmp_path / 'empty'}: no predictions folder here to check "
                                            "against honest",
            "honest": "error: --run 'honest': expected SLUG=DIR",
        }
        for pair, start in failures.items():
            res = verify(pair)
            assert res.exit_code == 2 and "Traceback" not in res.output and "ok: " not in res.stdout, res.output
            assert res.stderr.startswith(start), (pair, res.stderr)
        res = verify(f"honest={run}", f"honest={run}")
        assert res.exit_code == 2 and "given twice" in res.stderr
        for args in (["--runs", str(runs), "--run", f"honest={run}"], []):  # both, or neither
            res = CliRunner().invoke(cli, ["leaderboard", "verify", *args, "--submissions", str(subs)])
            assert res.exit_code == 2 and res.stderr.startswith("error: leaderboard verify: give --runs DIR"), \
                res.output


def test_a_result_on_another_split_than_the_ranked_one_is_refused(tmp_path: Path) -> None:
    """Audit round 2, F5: a result scored on the training frames was ranked in the val table (neither its
    split nor meta.json's was compared with the split the protocol ranks)."""
    subs, out = tmp_path / "submissions", tmp_path / "LB.md"
    prior = json.loads((SUBMISSIONS / "synth-prior" / "results.json").read_text())
    meta = json.loads((SUBMISSIONS / "synth-prior" / "meta.json").read_text())
    meta.pop("floor")
    on_train = {**prior, "split": "train"}
    _write_entry(subs, "says-val", {**meta, "method": "Says val"}, result=on_train)
    _write_entry(subs, "says-train", {**meta, "method": "Says train", "split": "train"}, result=on_train)
    problems = collect_entries(subs).problems
    assert any("says-val/results.json: scored on split 'train', but meta.json says 'val'" in p for p in problems)
    assert any("says-train/results.json: scored on split 'train'; protocol 'synth-occscannet' ranks results on "
               "'val' only" in p for p in problems), problems
    res = CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out)])
    assert res.exit_code == 2 and not out.exists()
    # the shipped entry itself, on val, is fine
    _write_entry(tmp_path / "ok", "synth-prior", json.loads((SUBMISSIONS / "synth-prior" / "meta.json").read_text()),
                 result=prior)
    assert collect_entries(tmp_path / "ok").problems == []


def test_a_listed_slug_is_reproduced_here_only_with_the_listed_run(tmp_path: Path) -> None:
    """The label depended on the slug only: any result copied in as submissions/synth-prior was "reproduced
    here". The result's extra.run (run-baseline's baseline, train fraction, seed) must be the listed run."""
    subs, out = tmp_path / "submissions", tmp_path / "LB.md"
    shutil.copytree(SUBMISSIONS / "synth-prior", subs / "synth-prior")
    path = subs / "synth-prior" / "results.json"
    honest = json.loads(path.read_text())
    for change in ({"seed": 1}, {"baseline": "iso"}, {"train_fraction": 0.5}, {"seed": 0.0}, None):
        run = None if change is None else {**honest["extra"]["run"], **change}
        write_result({**honest, "extra": {**honest["extra"], "run": run}}, path)
        assert CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out",
                                        str(out)]).exit_code == 0
        assert "| floor | prior (non-learned) | submitted result file (`submissions/synth-prior`" in out.read_text()
    write_result(honest, path)
    res = CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "| floor | prior (non-learned) | reproduced here (`submissions/synth-prior`" in out.read_text()
    # the listed run under another method name or without its floor flag is not the listed entry either
    meta_path = subs / "synth-prior" / "meta.json"
    meta = json.loads(meta_path.read_text())
    for changed in ({**meta, "method": "My method", "floor": False}, {**meta, "method": "My method"}):
        meta_path.write_text(json.dumps(changed))
        res = CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out)])
        assert res.exit_code == 0, res.output
        assert "| My method | submitted result file (`submissions/synth-prior`" in out.read_text()


@pytest.mark.parametrize("line, message", [
    ("a|prior|1.0|0|m|none|null|[]", "line 2: needs 9 non-empty fields separated by '|'"),
    ("a|prior|1.0|0|m|none|null|[]|true|x", "got 10"),
    ("a|prior|1.0|0|m|none|null|[]|", "got 9"),  # an empty floor
    ("a|prior|2|0|m|none|null|[]|true", "line 2: train fraction must be in (0, 1]"),
    ("a|prior|1.0|-1|m|none|null|[]|true", "seed an integer"),
    ("a|prior|1.0|0|m|none|{|[]|true", "JSON"),
    ("a|prior|1.0|0|m|none|null|[]|yes", "floor true or false"),
    ("b|prior|1.0|0|m|none|null|[]|true", "line 2: slug 'b' is listed twice"),
])
def test_malformed_lines_of_the_entries_table_are_refused(line: str, message: str) -> None:
    from occbench.errors import SubmissionError
    from occbench.leaderboard.reproduced import parse_reproduced_entries

    with pytest.raises(SubmissionError) as err:
        parse_reproduced_entries(f"b|prior|1.0|0|m|none|null|[]|true\n{line}\n", "entries.txt")
    assert len(err.value.problems) == 1 and err.value.problems[0].startswith("entries.txt: line 2: ")
    assert message in err.value.problems[0], err.value.problems


def test_entries_are_trimmed_and_printed_for_the_script() -> None:
    """The script reads the parse of the leaderboard (`leaderboard reproduced-entries`): fields trimmed."""
    from occbench.leaderboard.reproduced import parse_reproduced_entries, reproduced_entries

    [entry] = parse_reproduced_entries("# c\n\n  a | prior | 1.0 | 0 | m | none | null | [] | true \n", "e").values()
    assert entry.fields == ("a", "prior", "1.0", "0", "m", "none", "null", "[]", "true")
    assert entry.run == {"baseline": "prior", "train_fraction": 1.0, "seed": 0}
    res = CliRunner().invoke(cli, ["leaderboard", "reproduced-entries"])
    assert res.exit_code == 0
    assert res.output.splitlines() == ["|".join(e.fields) for e in reproduced_entries().values()]
    assert len(res.output.splitlines()) == 9


@pytest.mark.parametrize("fraction", [10**400, 0, 1.5])
def test_a_training_fraction_out_of_range_is_one_line(tmp_path: Path, fraction: Any) -> None:
    """meta.json "training_data_fraction": 10**400 was an OverflowError traceback in `render --check`."""
    subs = tmp_path / "submissions"
    shutil.copytree(SUBMISSIONS / "synth-prior", subs / "synth-prior")
    meta_path = subs / "synth-prior" / "meta.json"
    meta_path.write_text(json.dumps({**json.loads(meta_path.read_text()), "training_data_fraction": fraction}))
    res = _check(subs, tmp_path / "LB.md")
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    assert f"error: {meta_path}: training_data_fraction must be in (0, 1], got " in res.stderr
