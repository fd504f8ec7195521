"""`occbench submit` (occbench.leaderboard.submit + occbench.cli.submit_cmd): one command per entry, checked as CI
checks it.

Every test works on a temporary copy of submissions/ and LEADERBOARD.md; the real ones are never touched.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from historic import make_historic

from occbench.cli import cli
from occbench.errors import SubmissionError
from occbench.leaderboard.collect import collect_entries
from occbench.leaderboard.markdown import changed_rows, check_leaderboard
from occbench.leaderboard.submit import (
    derive_slug,
    parse_scores_text,
    prepare_reported,
    prepare_reproduced,
    slug_problems,
)
from occbench.results import dumps_result, write_result

REPO = Path(__file__).resolve().parents[1]
SUBMISSIONS = REPO / "submissions"


FRAMES = ["scene0000_00/00000", "scene0001_00/00000", "scene0002_00/00000"]
FIELDS = ["--method", "My method", "--paper", "none", "--input-modality", "rgb", "--depth-prior", "none",
          "--extra-data", "none"]


def _fields(method: str) -> list[str]:
    """FIELDS under another method name (a slug of reproduced_entries.txt takes only its listed method)."""
    return ["--method", method, *FIELDS[2:]]
CLASS_VALUES = {"ceiling": "14.21", "floor": "93.47", "wall": "15.89", "window": "15.14", "chair": "18.35",
                "bed": "50.01", "sofa": "40.82", "table": "18.25", "tvs": "25.90", "furniture": "34.08",
                "objects": "17.67"}  # the ISO paper's NYUv2 row: mean 31.254 -> printed mIoU 31.25


def _synth_result(seed: int = 5, **kw: Any) -> dict[str, Any]:
    """A valid complete synth-occscannet result (3 frames; the protocol's count is not checked by the fixture)."""
    return make_historic.build_result("synth-occscannet", "synth-occscannet", "val", FRAMES,
                                      make_historic.frame_confusions(3, seed, scale=4000), **kw)


@pytest.fixture()
def board(tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the real submissions/ and LEADERBOARD.md."""
    subs, md = tmp_path / "submissions", tmp_path / "LEADERBOARD.md"
    shutil.copytree(SUBMISSIONS, subs)
    shutil.copy(REPO / "LEADERBOARD.md", md)
    return subs, md


def _submit(board: tuple[Path, Path], *args: str, input: str | None = None) -> Any:
    subs, md = board
    return CliRunner().invoke(cli, ["submit", *args, "--submissions", str(subs), "--leaderboard", str(md)],
                              input=input)


def _ci_check(board: tuple[Path, Path]) -> Any:
    subs, md = board
    return CliRunner().invoke(cli, ["leaderboard", "render", "--check", "--submissions", str(subs), "--out", str(md)])


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------------------------ names


@pytest.mark.parametrize("slug", ["nyuv2-iso", "synth-iso-10pct", "occscannet-mini-iso", "a", "x_1.v2"])
def test_safe_slugs_are_accepted(slug: str) -> None:
    assert slug_problems(slug) == []


@pytest.mark.parametrize("slug", ["", "../evil", "a/b", "A-B", "-x", "x-", ".hidden", "a..b", "a--b", "x y",
                                  "é", "a" * 65])
def test_unsafe_slugs_are_refused(slug: str) -> None:
    assert slug_problems(slug) and "not a safe entry name" in slug_problems(slug)[0]


def test_derived_slugs() -> None:
    assert derive_slug("nyuv2", "ISO") == "nyuv2-iso"
    assert derive_slug("synth-occscannet", "MonoScene (re-implemented)", 0.1) == "synth-occscannet-monoscene-re-implemented-10pct"
    assert derive_slug("nyuv2", "X", 0.125) == "nyuv2-x-12p5pct"
    assert slug_problems(derive_slug("occscannet", "AdaOcc† (EfficientNet encoder)")) == []


# --------------------------------------------------------------------------------------- row diff


def test_changed_rows_reports_new_rows_and_moves_not_unchanged_rows() -> None:
    head = "| rank | method | source | mIoU |\n|---|---|---|---|\n"
    old = "# t\n\n## A\n\n" + head + "| 1 | X | s | 9 |\n| 2 | Y | s | 5 |\n\n## B\n\n" + head + "| 1 | Z | s | 1 |\n"
    new = ("# t\n\n## A\n\n" + head + "| 1 | X | s | 9 |\n| 2 | New | s | 7 |\n| 3 | Y | s | 5 |\n\n## B\n\n" + head
           + "| 1 | Z | s | 2 |\n")
    assert changed_rows(old, new) == [
        "## A", "+ | 2 | New | s | 7 |", "~ Y (s): rank 2 -> 3",
        "## B", "- | 1 | Z | s | 1 |", "+ | 1 | Z | s | 2 |"]
    assert changed_rows(new, new) == []
    # a table without a rank column (data scaling): every cell is the identity
    scaling = "### S\n\n| method | source | training data | mIoU |\n|---|---|---|---|\n| X | s | 10 % | 3 |\n"
    assert changed_rows("", scaling) == ["### S", "+ | X | s | 10 % | 3 |"]


# ----------------------------------------------------------------------------------- scores files


def test_scores_csv_keeps_printed_text_and_accepts_table_abbreviations() -> None:
    text = "IoU,ceil.,floor,wall,win.,chair,bed,sofa,table,tvs,furn.,objs.,mIoU\n" \
           "47.11,14.21,93.47,15.89,15.14,18.35,50.01,40.82,18.25,25.90,34.08,17.67,31.25\n"
    data = parse_scores_text(text, "s.csv")
    assert data == {"iou": "47.11", "miou": "31.25", "per_class_iou": CLASS_VALUES}


def test_scores_json_is_the_reported_json_object() -> None:
    assert parse_scores_text('{"miou": "27.0"}', "s.json") == {"miou": "27.0"}


@pytest.mark.parametrize(("text", "message"), [
    ("iou,colour\n1,2\n", "unknown column 'colour'"),
    ("iou,IoU\n1,2\n", "given twice"),
    ("iou,miou\n1,2\n3,4\n", "one header line and one line of values"),
    ("{not json", "not readable JSON"),
])
def test_bad_scores_files_are_refused(text: str, message: str) -> None:
    with pytest.raises(SubmissionError, match=message):
        parse_scores_text(text, "s.csv")


# ------------------------------------------------------------------------------- reproduced (pure)


GIVEN = {"method": "M", "paper": "none", "input_modality": "rgb", "pretrained_depth_prior": "none",
         "extra_data": ["none"]}


def test_prepare_reproduced_takes_dataset_split_protocol_from_the_result() -> None:
    result = _synth_result(extra={"run": {"baseline": "iso", "train_fraction": 0.5}})
    entry = prepare_reproduced(result, "r.json", GIVEN)
    assert entry.slug == "synth-occscannet-m-50pct"
    assert entry.meta["dataset"] == "synth-occscannet" and entry.meta["split"] == "val"
    assert entry.meta["protocol"] == "synth-occscannet" and entry.meta["protocol_verified"] is True
    assert entry.meta["training_data_fraction"] == 0.5  # from the run record
    assert entry.meta["paper"] is None and entry.meta["extra_data"] == []
    assert entry.files["results.json"] == dumps_result(result).encode()


@pytest.mark.parametrize(("kw", "message"), [
    ({"complete": False, "n_frames_expected": 90}, "incomplete result (3 of 90 expected frames)"),
    ({"shard": {"index": 0, "count": 2}}, "partial (shard) result"),
    ({"semantics_hash": "0123456789abcdef"}, "does not match the current protocol file"),
])
def test_prepare_reproduced_refuses_incomplete_sharded_and_stale_results(kw: dict[str, Any], message: str) -> None:
    with pytest.raises(SubmissionError, match=re.escape(message)):
        prepare_reproduced(_synth_result(**kw), "r.json", GIVEN)


@pytest.mark.parametrize(("change", "message"), [
    ({"registered": False}, "unregistered protocol"),
    ({"name": "my-protocol"}, "'my-protocol' is not a registered protocol"),
    ({"id": "synth_occscannet_iso_v9"}, "is not the registered 'synth-occscannet' protocol's id"),
    ({"version": 9}, "protocol version 9"),
])
def test_prepare_reproduced_refuses_unregistered_protocols(change: dict[str, Any], message: str) -> None:
    result = _synth_result()
    result["protocol"].update(change)
    with pytest.raises(SubmissionError, match=re.escape(message)):
        prepare_reproduced(result, "r.json", GIVEN)


def test_prepare_reproduced_lists_every_problem_at_once() -> None:
    result = _synth_result(complete=False, n_frames_expected=90, extra={"train_fraction": 0.5})
    result["miou"] += 0.01
    with pytest.raises(SubmissionError) as err:
        prepare_reproduced(result, "r.json", {"method": "M", "training_data_fraction": 1.0},
                           slug="Bad Slug", )
    text = "\n".join(err.value.problems)
    for expected in ("missing --paper", "missing --input-modality", "missing --depth-prior", "missing --extra-data",
                     "not a safe entry name", "records a training fraction of 0.5", "r.json: miou",
                     "incomplete result"):
        assert expected in text, expected


def test_prepare_reproduced_refuses_options_that_contradict_the_result() -> None:
    with pytest.raises(SubmissionError) as err:
        prepare_reproduced(_synth_result(), "r.json", {**GIVEN, "dataset": "nyuv2", "split": "train",
                                                       "protocol": "nyuv2"})
    text = "\n".join(err.value.problems)
    assert "not --dataset 'nyuv2'" in text and "not --split 'train'" in text and "not --protocol 'nyuv2'" in text


# --------------------------------------------------------------------------------- reported (pure)


REPORTED = {**GIVEN, "paper": "X (CVPR 2025)", "reported_in": "X paper Table 2", "dataset": "nyuv2",
            "split": "val", "protocol": "nyuv2"}


def test_prepare_reported_resolves_split_aliases_and_keeps_printed_text() -> None:
    entry = prepare_reported({"iou": "45.10", "miou": "27.0"}, REPORTED)
    assert entry.meta["split"] == "test"  # NYUv2's val loader is the test set
    assert json.loads(entry.files["reported.json"]) == {"iou": "45.10", "miou": "27.0"}
    assert entry.meta["source"] == "reported" and entry.meta["protocol_verified"] is True


def test_prepare_reported_without_a_protocol_is_unverified() -> None:
    entry = prepare_reported({"miou": "30.00"}, {**REPORTED, "protocol": "none", "split": "val (mini)"})
    assert entry.meta["protocol"] is None and entry.meta["protocol_verified"] is False


def test_prepare_reported_refusals() -> None:
    with pytest.raises(SubmissionError) as err:
        prepare_reported({"miou": 30.1, "iou": "x"}, {**REPORTED, "paper": "none", "reported_in": None,
                                                     "protocol": "occscannet"})
    text = "\n".join(err.value.problems)
    assert "missing --table" in text
    assert "names the paper" in text
    assert "scores dataset 'occscannet', not 'nyuv2'" in text
    assert "miou must be a percentage in [0, 100] written as a decimal string" in text
    with pytest.raises(SubmissionError, match="'nyu-v9' is not a registered protocol"):
        prepare_reported({"miou": "1.0"}, {**REPORTED, "protocol": "nyu-v9"})
    with pytest.raises(SubmissionError, match="not a registered dataset"):
        prepare_reported({"miou": "1.0"}, {**REPORTED, "dataset": "kitti", "protocol": "none"})


def test_prepare_reported_warns_when_the_printed_miou_is_not_the_class_mean() -> None:
    entry = prepare_reported({"miou": "31.25", "per_class_iou": CLASS_VALUES}, REPORTED)
    assert entry.warnings == ()
    entry = prepare_reported({"miou": "32.25", "per_class_iou": CLASS_VALUES}, REPORTED)
    assert len(entry.warnings) == 1 and "not the mean" in entry.warnings[0]


# ------------------------------------------------------------------------------------- one command


def test_submit_adds_a_reproduced_entry_and_ci_check_passes(board: tuple[Path, Path], tmp_path: Path) -> None:
    result = _synth_result()
    write_result(result, tmp_path / "r.json")
    res = _submit(board, "--result", str(tmp_path / "r.json"), *FIELDS, "--slug", "synth-my-method")
    assert res.exit_code == 0, res.output
    subs, md = board
    folder = subs / "synth-my-method"
    assert sorted(p.name for p in folder.iterdir()) == ["meta.json", "results.json"]
    assert (folder / "results.json").read_text() == dumps_result(result)
    # a result file sent in is labelled as what it is, not as reproduced by the project
    assert "+ | " in res.output and "| My method | submitted result file (`submissions/synth-my-method`, 3 frames)" \
        in res.output
    assert "| My method |" in md.read_text()
    assert check_leaderboard(subs, md) == []
    assert _ci_check(board).exit_code == 0
    assert not [p for p in subs.iterdir() if p.name.startswith(".")]  # no staging left behind


def test_submit_strips_absolute_local_paths_from_the_results_extra(board: tuple[Path, Path], tmp_path: Path) -> None:
    """A result's free-form extra may record paths of the machine that made it (older run-baseline versions
    wrote the data root, a --weights path is recorded as given): the entry would publish them, so submit removes
    them, one warning line each, and changes nothing else."""
    extra = {"data_root": "/home/someone/cache/synth/synth-occscannet-v3-seed0",
             "run": {"baseline": "mine", "weights": "/home/someone/runs/best.ckpt", "seed": 0},
             "logs": ["relative/log.txt", "C:\\Users\\someone\\log.txt"]}
    result = _synth_result(extra=extra)
    write_result(result, tmp_path / "r.json")
    res = _submit(board, "--result", str(tmp_path / "r.json"), *FIELDS, "--slug", "synth-my-method")
    assert res.exit_code == 0, res.output
    warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("warning: ")]
    assert [w.split(": removed ")[1].split(" (")[0] for w in warnings] == ["extra.data_root", "extra.logs.1",
                                                                         "extra.run.weights"]
    written = json.loads((board[0] / "synth-my-method" / "results.json").read_text())
    assert written["extra"] == {"run": {"baseline": "mine", "seed": 0}, "logs": ["relative/log.txt"]}
    assert {k: v for k, v in written.items() if k != "extra"} == {k: v for k, v in result.items() if k != "extra"}
    assert _ci_check(board).exit_code == 0


def test_submit_refuses_an_absolute_local_path_in_a_field_it_writes(board: tuple[Path, Path], tmp_path: Path) -> None:
    write_result(_synth_result(), tmp_path / "r.json")
    before = _snapshot(board[0])
    res = _submit(board, "--result", str(tmp_path / "r.json"), *FIELDS, "--slug", "synth-my-method",
                  "--note", "weights in /home/someone/runs")
    assert res.exit_code == 2
    assert "field notes.0 holds an absolute local path" in res.stderr and "Traceback" not in res.output
    assert _snapshot(board[0]) == before


def test_submit_adds_a_reported_entry_from_a_scores_csv(board: tuple[Path, Path], tmp_path: Path) -> None:
    scores = tmp_path / "scores.csv"
    scores.write_text(",".join(CLASS_VALUES) + "\n" + ",".join(CLASS_VALUES.values()) + "\n")
    res = _submit(board, "--reported", "--dataset", "nyuv2", "--split", "test", "--protocol", "nyuv2",
                  "--method", "Paper method", "--paper", "Paper (CVPR 2025)", "--table", "Paper Table 2",
                  "--input-modality", "rgb", "--depth-prior", "Depth-Anything", "--extra-data", "none",
                  "--iou", "47.10", "--miou", "31.25", "--scores", str(scores))
    assert res.exit_code == 0, res.output
    subs, md = board
    reported = json.loads((subs / "nyuv2-paper-method" / "reported.json").read_text())
    assert reported == {"iou": "47.10", "miou": "31.25", "per_class_iou": CLASS_VALUES}
    meta = json.loads((subs / "nyuv2-paper-method" / "meta.json").read_text())
    assert meta["pretrained_depth_prior"] == "Depth-Anything" and meta["reported_in"] == "Paper Table 2"
    assert "~ " in res.output  # the rows below it moved down one rank
    assert _ci_check(board).exit_code == 0
    row = next(r for r in collect_entries(subs).rows if r.meta.slug == "nyuv2-paper-method")
    assert row.miou == "31.25" and row.inconsistency is None


def test_submit_scores_options_and_file_must_not_overlap(board: tuple[Path, Path], tmp_path: Path) -> None:
    scores = tmp_path / "s.json"
    scores.write_text('{"miou": "30.00"}')
    res = _submit(board, "--reported", "--miou", "31.00", "--scores", str(scores), *FIELDS)
    assert res.exit_code == 2 and "miou is also given as an option" in res.output


#: what run-baseline records in extra.run for the synth-prior line of occbench/reproduced_entries.txt
PRIOR_RUN = {"baseline": "prior", "dataset": "synth-occscannet", "seed": 0, "train_fraction": 1.0}


def test_submit_refuses_an_existing_slug_and_replaces_it_with_replace(board: tuple[Path, Path], tmp_path: Path) -> None:
    subs, md = board
    write_result({**_synth_result(seed=7), "extra": {"run": PRIOR_RUN}}, tmp_path / "r.json")
    before, board_text = _snapshot(subs / "synth-prior"), md.read_text()
    prior = _fields("prior (non-learned)")  # the listed entry's own method: only --replace stands between
    res = _submit(board, "--result", str(tmp_path / "r.json"), *prior, "--slug", "synth-prior", "--floor")
    assert res.exit_code == 2 and "an entry of this name exists; pass --replace" in res.output
    assert _snapshot(subs / "synth-prior") == before and md.read_text() == board_text

    res = _submit(board, "--result", str(tmp_path / "r.json"), *prior, "--slug", "synth-prior", "--floor",
                  "--replace")
    assert res.exit_code == 0, res.output
    assert res.output.startswith("replaced ")
    meta = json.loads((subs / "synth-prior" / "meta.json").read_text())
    assert meta["method"] == "prior (non-learned)" and meta["floor"] is True
    assert (subs / "synth-prior" / "results.json").read_text() == (tmp_path / "r.json").read_text()
    assert "| floor | prior (non-learned) | reproduced here" in md.read_text()
    assert _ci_check(board).exit_code == 0
    assert not [p for p in subs.iterdir() if p.name.startswith(".")]


def test_a_failed_check_rolls_everything_back(board: tuple[Path, Path], tmp_path: Path) -> None:
    subs, md = board
    # another entry is broken (its numbers no longer follow from its matrix): the leaderboard cannot be
    # rendered, so nothing may change, not even the entry being replaced
    broken = subs / "synth-prior" / "results.json"
    data = json.loads(broken.read_text())
    data["miou"] += 0.01
    broken.write_text(json.dumps(data))
    before, board_text = _snapshot(subs), md.read_text()
    # the run synth-iso lists (a slug of reproduced_entries.txt takes only its own run)
    write_result({**_synth_result(), "extra": {"run": {**PRIOR_RUN, "baseline": "iso"}}}, tmp_path / "r.json")
    for fields, extra in ((FIELDS, []), (_fields("ISO (re-implemented)"), ["--slug", "synth-iso", "--replace"])):
        res = _submit(board, "--result", str(tmp_path / "r.json"), *fields, *extra)
        assert res.exit_code == 2, res.output
        assert "synth-prior/results.json: miou" in res.output and "Traceback" not in res.output
        assert _snapshot(subs) == before and md.read_text() == board_text


@pytest.mark.parametrize(("literal", "expected"), [
    ("1e999", "not a readable result file (a number too large for a float)"),  # dumps failed on the inf
    ("[1, {}]", "frame_ids[0] must be a string"),
])
def test_submit_refuses_a_malformed_result_file_in_one_line(board: tuple[Path, Path], tmp_path: Path, literal: str,
                                                          expected: str) -> None:
    result = _synth_result()
    if literal == "1e999":
        result["extra"] = {"n": "X"}
    else:
        result["per_frame"]["frame_ids"][0] = "X"
    path = tmp_path / "r.json"
    path.write_text(dumps_result(result).replace('"X"', literal))
    subs, md = board
    before, board_text = _snapshot(subs), md.read_text()
    res = _submit(board, "--result", str(path), *FIELDS, "--slug", "synth-my-method", input="")
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    errors = [line for line in res.stderr.splitlines() if line.startswith("error: ")]
    assert errors and all(line.startswith(f"error: {path}: ") for line in errors), errors
    assert expected in errors[0], errors
    assert _snapshot(subs) == before and md.read_text() == board_text


def test_submit_without_a_terminal_lists_every_missing_field(board: tuple[Path, Path], tmp_path: Path) -> None:
    subs, _ = board
    write_result(_synth_result(), tmp_path / "r.json")
    before = _snapshot(subs)
    res = _submit(board, "--result", str(tmp_path / "r.json"), "--method", "M")
    assert res.exit_code == 2
    errors = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 4 and all("standard input is not a terminal" in e for e in errors)
    assert {"--paper", "--input-modality", "--depth-prior", "--extra-data"} == {e.split()[2] for e in errors}
    assert _snapshot(subs) == before


def test_submit_asks_for_missing_fields_on_a_terminal(board: tuple[Path, Path], tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import occbench.cli.submit_cmd as submit_cmd

    monkeypatch.setattr(submit_cmd, "stdin_is_terminal", lambda: True)
    write_result(_synth_result(), tmp_path / "r.json")
    answers = "Asked method\nnone\nrgb\nDepth-Anything\nGT-depth supervision; extra scans\n"
    res = _submit(board, "--result", str(tmp_path / "r.json"), "--slug", "synth-asked", input=answers)
    assert res.exit_code == 0, res.output
    meta = json.loads((board[0] / "synth-asked" / "meta.json").read_text())
    assert meta["method"] == "Asked method" and meta["paper"] is None and meta["input_modality"] == "rgb"
    assert meta["pretrained_depth_prior"] == "Depth-Anything"
    assert meta["extra_data"] == ["GT-depth supervision", "extra scans"]


@pytest.mark.parametrize(("args", "message"), [
    ([], "give exactly one of --result FILE, --pred DIR"),
    (["--reported", "--pred", "x"], "(got --pred, --reported)"),
    (["--result", "r.json", "--miou", "3.0"], "--miou: only for reported entries"),
])
def test_submit_usage_errors(board: tuple[Path, Path], args: list[str], message: str) -> None:
    res = _submit(board, *args, *FIELDS)
    assert res.exit_code == 2 and message in res.output and "Traceback" not in res.output


def test_submit_refuses_an_unsafe_slug(board: tuple[Path, Path], tmp_path: Path) -> None:
    write_result(_synth_result(), tmp_path / "r.json")
    res = _submit(board, "--result", str(tmp_path / "r.json"), *FIELDS, "--slug", "../outside")
    assert res.exit_code == 2 and "not a safe entry name" in res.output
    assert not (board[0].parent / "outside").exists()


def test_submit_refuses_a_leaderboard_inside_the_submissions(board: tuple[Path, Path], tmp_path: Path) -> None:
    subs, _ = board
    write_result(_synth_result(), tmp_path / "r.json")
    res = CliRunner().invoke(cli, ["submit", "--result", str(tmp_path / "r.json"), *FIELDS, "--submissions",
                                   str(subs), "--leaderboard", str(subs / "synth-iso" / "results.json")])
    assert res.exit_code == 2 and "inside the input folder" in res.output


def test_submit_rerenders_the_site_when_asked(board: tuple[Path, Path], tmp_path: Path) -> None:
    subs, md = board
    site = tmp_path / "site"
    write_result(_synth_result(), tmp_path / "r.json")
    res = _submit(board, "--result", str(tmp_path / "r.json"), *FIELDS, "--slug", "synth-my-method",
                  "--html", str(site))
    assert res.exit_code == 0, res.output
    assert (site / "entries" / "synth-my-method.html").is_file()
    check = CliRunner().invoke(cli, ["leaderboard", "render", "--check", "--submissions", str(subs), "--out", str(md),
                                     "--html", str(site)])
    assert check.exit_code == 0, check.output


def test_submit_pred_refuses_a_protocol_only_the_manifest_names(board: tuple[Path, Path], tmp_path: Path) -> None:
    """F12: `submit --pred` scores as `eval` does, so a submission.json naming a protocol does not choose it:
    a one-line error, and no entry is written."""
    from occbench.submissions.writer import write_submission
    from occbench.testing.mocks import make_mock_benchmark, mock_dataset_registered, mock_predictions

    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=3)
    with mock_dataset_registered(bench):
        pred = write_submission(tmp_path / "pred", mock_predictions(bench),
                                {"dataset": bench.name, "protocol": "mock-occscannet-embodiedocc"})
        res = _submit(board, "--pred", str(pred), "--dataset", bench.name, "--split", "val", "--data-root",
                      str(bench.root), *FIELDS, "--slug", "mock-entry")
    assert res.exit_code == 2, res.output
    assert res.stderr.strip() == (f"error: {pred / 'submission.json'}: declares protocol "
                                  "'mock-occscannet-embodiedocc' but this evaluation uses 'mock-occscannet' (the "
                                  "default of dataset mock-occscannet); pass --protocol mock-occscannet-embodiedocc "
                                  "to score under the protocol it declares")
    assert not (board[0] / "mock-entry").exists()


@pytest.mark.slow
def test_submit_scores_predictions_like_eval(board: tuple[Path, Path], tmp_path: Path) -> None:
    """--pred on the embedded default data: the entry's result is byte for byte what `occbench eval` writes."""
    from occbench.datasets import open_dataset
    from occbench.protocols import load_protocol
    from occbench.submissions.writer import SubmissionWriter
    from occbench.synth import default_root

    name = "synth-occscannet"
    root = default_root(name)
    reader, proto = open_dataset(name, root), load_protocol(name)
    rng = np.random.default_rng(0)
    with SubmissionWriter(tmp_path / "pred", {"dataset": name}, grid_shape=tuple(proto.grid_shape)) as writer:  # type: ignore[arg-type]
        for fid in reader.frame_ids(proto.resolve_split("val")):
            gt = proto.prepare_gt(reader.load_target(fid))
            gt[gt == proto.ignore_id] = proto.empty_id
            noise = rng.random(gt.shape) < 0.2
            gt[noise] = rng.integers(0, 12, size=int(noise.sum()))
            writer.add(fid, gt)
    evaluated = CliRunner().invoke(cli, ["eval", "--pred", str(tmp_path / "pred"), "--split", "val", "--dataset", name,
                                         "--out", str(tmp_path / "eval.json")])
    assert evaluated.exit_code == 0, evaluated.output
    res = _submit(board, "--pred", str(tmp_path / "pred"), "--dataset", name, "--split", "val", *FIELDS,
                  "--slug", "synth-noisy-gt")
    assert res.exit_code == 0, res.output
    subs, _ = board
    assert (subs / "synth-noisy-gt" / "results.json").read_bytes() == (tmp_path / "eval.json").read_bytes()
    assert _ci_check(board).exit_code == 0


# ------------------------------------------------------------------------------------ directory swap


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_replace_dir_swaps_whole_folders(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, exchange: bool) -> None:
    import occbench.io.outputs as io_utils

    if not exchange:  # the fallback for kernels / file systems without RENAME_EXCHANGE
        monkeypatch.setattr(io_utils, "_exchange", lambda a, b: False)
    new, target = tmp_path / "new", tmp_path / "target"
    new.mkdir()
    (new / "meta.json").write_text("new")
    assert io_utils.replace_dir(new, target) is False  # nothing there yet: a plain rename
    assert (target / "meta.json").read_text() == "new" and not new.exists()
    new.mkdir()
    (new / "results.json").write_text("newer")
    assert io_utils.replace_dir(new, target) is True
    assert sorted(p.name for p in target.iterdir()) == ["results.json"]  # no file of the old folder survives
    assert (new / "meta.json").read_text() == "new"  # the old folder, for the caller to delete or swap back
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new", "target"]


# ---------------------------------------------------------------- --leaderboard never replaces an input


def _refused_once(res: Any, *expected: str) -> None:
    """Exit 2 with one error line containing ``expected``, and no traceback."""
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("error: ")]
    assert lines and all(any(e in ln for ln in lines) for e in expected), lines


def test_submit_never_writes_the_leaderboard_over_its_result_file(board: tuple[Path, Path], tmp_path: Path,
                                                                   private_cache: Path) -> None:
    """`submit --result in.json --leaderboard in.json` used to replace the result with markdown."""
    import os

    subs, _ = board
    result = tmp_path / "in.json"
    write_result(_synth_result(), result)
    before, entries = result.read_bytes(), _snapshot(subs)
    link, hard = tmp_path / "link.md", tmp_path / "hard.md"
    link.symlink_to(result)
    os.link(result, hard)
    for leaderboard, message in ((result, "is the input"), (link, "is the input"), (hard, "is a hard link of")):
        res = CliRunner().invoke(cli, ["submit", "--result", str(result), *FIELDS, "--submissions", str(subs),
                                       "--leaderboard", str(leaderboard)])
        _refused_once(res, f"--leaderboard {leaderboard}: {message}")
    assert result.read_bytes() == before and _snapshot(subs) == entries


def test_submit_checks_the_leaderboard_against_the_predictions_before_scoring(
        board: tuple[Path, Path], tmp_path: Path, private_cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`submit --pred P --leaderboard P/submission.json` used to overwrite the manifest (after scoring), and a
    frame file given as the leaderboard gave a UnicodeDecodeError traceback."""
    import occbench.evaluation.score
    from occbench.submissions.writer import write_submission
    from occbench.testing.mocks import make_mock_benchmark, mock_dataset_registered, mock_predictions

    def boom(*args: object, **kwargs: object) -> None:
        raise AssertionError("scored although --leaderboard was refused")

    monkeypatch.setattr(occbench.evaluation.score, "evaluate", boom)
    subs, _ = board
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=3, seed=2)
    with mock_dataset_registered(bench):
        pred = write_submission(tmp_path / "pred", mock_predictions(bench), {"dataset": bench.name})
        frame = next(pred.rglob("*.npy"))
        private_cache.joinpath("gt").mkdir(parents=True)
        before, entries = _snapshot(pred), _snapshot(subs)
        base = ["submit", "--pred", str(pred), "--dataset", bench.name, "--split", "val", "--data-root",
                str(bench.root), *FIELDS, "--submissions", str(subs), "--leaderboard"]
        for leaderboard in (pred / "submission.json", frame, bench.root / "LB.md", private_cache / "gt" / "LB.md"):
            res = CliRunner().invoke(cli, [*base, str(leaderboard)])
            _refused_once(res, f"--leaderboard {leaderboard}: lies inside the input folder")
        res = CliRunner().invoke(cli, [*base, str(tmp_path / "LB.md"), "--html", str(pred / "site")])
        _refused_once(res, f"--html {pred / 'site'}: overlaps the input {pred}")
    assert _snapshot(pred) == before and _snapshot(subs) == entries
    assert not (bench.root / "LB.md").exists()


def test_submit_refuses_an_existing_leaderboard_that_is_not_text(board: tuple[Path, Path], tmp_path: Path,
                                                                 private_cache: Path) -> None:
    subs, _ = board
    write_result(_synth_result(), tmp_path / "r.json")
    binary = tmp_path / "frame.md"
    binary.write_bytes(b"\x93NUMPY\x01\x00v" + bytes(range(256)))
    before, entries = binary.read_bytes(), _snapshot(subs)
    res = CliRunner().invoke(cli, ["submit", "--result", str(tmp_path / "r.json"), *FIELDS, "--slug", "synth-x",
                                   "--submissions", str(subs), "--leaderboard", str(binary)])
    _refused_once(res, f"--leaderboard {binary}: not a leaderboard (not UTF-8 text at byte offset 0)")
    assert binary.read_bytes() == before and _snapshot(subs) == entries


@pytest.mark.parametrize("run", [None, {**PRIOR_RUN, "seed": 1}, {**PRIOR_RUN, "baseline": "iso"},
                                 {**PRIOR_RUN, "train_fraction": 0.5},
                                 PRIOR_RUN])  # the listed run itself, but under another method name (FIELDS)
def test_a_slug_of_the_reproduced_entries_is_reserved_for_their_runs(board: tuple[Path, Path], tmp_path: Path,
                                                                    run: dict[str, Any] | None) -> None:
    """`submit --result mine.json --slug synth-prior --replace` put anyone's result under a slug the
    leaderboard labels "reproduced here"; the slug is now reserved unless the result records the listed run."""
    subs, md = board
    result = _synth_result(seed=7) if run is None else {**_synth_result(seed=7), "extra": {"run": run}}
    write_result(result, tmp_path / "r.json")
    before, board_text = _snapshot(subs / "synth-prior"), md.read_text()
    res = _submit(board, "--result", str(tmp_path / "r.json"), *FIELDS, "--slug", "synth-prior", "--replace")
    assert res.exit_code == 2 and res.stdout == "" and "Traceback" not in res.output, res.output
    assert res.stderr == ("error: --slug synth-prior: reserved for the project's reproduced entries "
                          "(reproduced_entries.txt); this entry is not its listed run, choose another slug\n")
    assert _snapshot(subs / "synth-prior") == before and md.read_text() == board_text
    res = _submit(board, "--reported", "--slug", "synth-iso", "--replace", "--dataset", "nyuv2", "--split", "test",
                  "--protocol", "nyuv2", "--method", "Paper method", "--paper", "Paper (CVPR 2025)", "--table",
                  "Paper Table 2", "--input-modality", "rgb", "--depth-prior", "none", "--extra-data", "none",
                  "--miou", "9.00")
    assert res.exit_code == 2 and "--slug synth-iso: reserved for the project's reproduced entries" in res.output
