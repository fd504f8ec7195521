"""Tests of submissions/comparisons.json (occbench.leaderboard.comparisons) and its section of the leaderboard."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from occbench.cli import cli
from occbench.leaderboard.comparisons import (
    COMPARISONS_FILE,
    collect_comparisons,
    comparison_rows,
    load_comparisons,
    render_comparisons,
)
from occbench.errors import ResultError
from occbench.leaderboard.collect import Collected, collect_entries
from occbench.leaderboard.rows import Row
from occbench.leaderboard.markdown import render_leaderboard
from occbench.results import write_result
from occbench.stats import compare_results
from historic import make_historic

REPO = Path(__file__).resolve().parents[1]

#: 12 frames in 4 scenes (a scene-level comparison needs at least 2 scenes)
FRAMES = [f"scene{s:04d}_00/{i:05d}" for s in range(4) for i in range(3)]


def _rows_and_folder(collected: Collected) -> tuple[list[Row], Path | None]:
    """What the comparisons are computed from: the collected rows and the folder of comparisons.json."""
    return collected.rows, collected.submissions_dir


def _meta(method: str, fraction: float = 1.0) -> dict[str, Any]:
    return {"method": method, "paper": None, "venue": None, "year": None, "code_url": None,
            "input_modality": "rgb", "pretrained_depth_prior": None, "extra_data": [],
            "training_data_fraction": fraction, "protocol": "occscannet-embodiedocc-mini",
            "protocol_verified": True, "dataset": "occscannet", "split": "val", "source": "reproduced"}


def _cms(seed: int, boost: int = 0) -> np.ndarray:
    cms = make_historic.frame_confusions(len(FRAMES), seed)
    cms[:, 5, 5] += boost  # a better "chair" diagonal: more true positives of one class
    return cms


def _entry(subs: Path, slug: str, method: str, cms: np.ndarray, fraction: float = 1.0) -> Path:
    folder = subs / slug
    folder.mkdir(parents=True)
    (folder / "meta.json").write_text(json.dumps(_meta(method, fraction)))
    result = make_historic.build_result("occscannet-embodiedocc-mini", "occscannet", "val", FRAMES, cms)
    write_result(result, folder / "results.json")
    return folder / "results.json"


def _pairs(*items: dict[str, Any], **top: Any) -> dict[str, Any]:
    return {"n_resamples": 500, "seed": 3, "method": "bootstrap", "level": 0.95, "comparisons": list(items), **top}


@pytest.fixture()
def subs(tmp_path: Path) -> Path:
    """Entries: a strong and a weak method on the same frames, and the weak one on 10 % of the data."""
    root = tmp_path / "submissions"
    _entry(root, "strong", "Strong", _cms(1, boost=400))
    _entry(root, "weak", "Weak", _cms(1))
    _entry(root, "weak-10pct", "Weak", _cms(1), fraction=0.1)
    return root


def _write_pairs(subs: Path, data: Any) -> Path:
    path = subs / COMPARISONS_FILE
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


def test_no_file_means_no_comparisons(subs: Path) -> None:
    assert load_comparisons(subs / COMPARISONS_FILE) is None
    assert collect_comparisons(*_rows_and_folder(collect_entries(subs))) == ([], [])


def test_a_comparisons_file_linked_out_of_the_submissions_is_refused(subs: Path, tmp_path: Path) -> None:
    """Nothing outside the submissions folder is read: a comparisons.json symlinked elsewhere is a problem."""
    outside = tmp_path / "elsewhere.json"
    outside.write_text(json.dumps(_pairs({"a": "strong", "b": "weak", "claim": "x"})))
    (subs / COMPARISONS_FILE).symlink_to(outside)
    with pytest.raises(ResultError, match=r"comparisons.json: is a symlink to .*elsewhere.json, outside the "
                                          r"submissions folder"):
        load_comparisons(subs / COMPARISONS_FILE)
    rows, problems = collect_comparisons(*_rows_and_folder(collect_entries(subs)))
    assert rows == [] and len(problems) == 1 and "outside the submissions folder" in problems[0]


def test_file_validation_lists_every_problem(subs: Path) -> None:
    path = _write_pairs(subs, {"n_resamples": 0, "seed": -1, "method": "t-test", "level": 1.5, "extra": 1,
                               "comparisons": [{"a": "strong", "b": "strong", "claim": "x"},
                                               {"a": "strong", "claim": ""},
                                               {"a": "strong", "b": "weak", "claim": "x", "score": "acc", "why": 1},
                                               "not an object",
                                               {"a": "strong", "b": "weak", "claim": "x"},
                                               {"a": "strong", "b": "weak", "claim": "again"}]})
    with pytest.raises(ResultError) as err:
        load_comparisons(path)
    text = "\n".join(err.value.problems)
    for expected in ("unknown key 'extra'", "n_resamples must be a positive integer", "seed must be",
                     "method must be one of", "level must be", "compares 'strong' with itself",
                     "'b' must be a non-empty string", "'claim' must be a non-empty string", "score must be one of",
                     "unknown key 'why'", "comparisons[3]: expected an object", "listed twice"):
        assert expected in text, expected
    assert all(line.startswith(str(path)) for line in err.value.problems)
    _write_pairs(subs, "{not json")
    with pytest.raises(ResultError, match="not readable JSON"):
        load_comparisons(path)


@pytest.mark.parametrize(("top", "expected"), [
    ({"n_resamples": 10**12}, "n_resamples must be a positive integer of at most 100000, got 1000000000000"),
    ({"n_resamples": 100_001}, "n_resamples must be a positive integer of at most 100000"),
    ({"n_resamples": 10.0}, "n_resamples must be a positive integer"),
    ({"n_resamples": True}, "n_resamples must be a positive integer"),
    ({"seed": 2**63}, "seed must be an integer in [0, 2**63 - 1], got 9223372036854775808"),
    ({"seed": "0"}, "seed must be an integer in [0, 2**63 - 1]"),
    ({"level": [0.9]}, "level must be a number in (0, 1), got a list"),
    ({"method": ["bootstrap"]}, "method must be one of bootstrap, permutation, got a list"),
])
def test_settings_are_checked_by_type_and_bounded(subs: Path, top: dict[str, Any], expected: str) -> None:
    """F10: ``n_resamples`` had no upper bound, so ``leaderboard render --check`` ran for hours."""
    path = _write_pairs(subs, _pairs({"a": "strong", "b": "weak", "claim": "x"}, **top))
    with pytest.raises(ResultError) as err:
        load_comparisons(path)
    [line] = err.value.problems
    assert line.startswith(f"{path}: {expected}"), line


def test_an_unbounded_resample_count_is_refused_before_any_work(subs: Path, tmp_path: Path) -> None:
    import time

    _write_pairs(subs, _pairs({"a": "strong", "b": "weak", "claim": "x"}, n_resamples=10**12))
    started = time.perf_counter()
    res = CliRunner().invoke(cli, ["leaderboard", "render", "--check", "--submissions", str(subs),
                                   "--out", str(tmp_path / "LB.md")])
    assert time.perf_counter() - started < 30
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    assert "comparisons.json: n_resamples must be a positive integer of at most 100000" in res.stderr
    config = load_comparisons(_write_pairs(subs, _pairs({"a": "strong", "b": "weak", "claim": "x"},
                                                        n_resamples=100_000, seed=2**63 - 1)))
    assert config is not None and config.n_resamples == 100_000


def test_rows_are_compare_results_of_the_two_result_files(subs: Path) -> None:
    _write_pairs(subs, _pairs({"a": "strong", "b": "weak", "claim": "Strong beats Weak"},
                              {"a": "weak", "b": "weak-10pct", "claim": "more data", "score": "iou"}))
    (first, second) = comparison_rows(*_rows_and_folder(collect_entries(subs)))
    from occbench.results import load_result

    expected = compare_results(load_result(subs / "strong/results.json"), load_result(subs / "weak/results.json"),
                               n_resamples=500, seed=3)
    for key in ("miou", "iou"):
        got = first.scores[key]
        assert got.delta == expected[key]["delta"] and [got.ci_low, got.ci_high] == expected[key]["ci"]
        assert got.p_value == expected[key]["p_value"] and got.a == expected[key]["a"]
    assert first.verdict == "A > B" and first.n_scenes == 4 and first.n_frames == 12
    assert first.a_label == "Strong" and first.b_label == "Weak"
    # identical predictions: delta exactly 0, interval [0, 0], p = 1 (every resample is as extreme), not separated
    assert second.spec.score == "iou" and second.b_label == "Weak, 10 % of the training data"
    same = second.scores["iou"]
    assert (same.delta, same.ci_low, same.ci_high, same.p_value) == (0.0, 0.0, 0.0, 1.0)
    assert second.verdict == "not separated"


def test_verdict_follows_the_interval_of_the_claim_score(subs: Path) -> None:
    _write_pairs(subs, _pairs({"a": "weak", "b": "strong", "claim": "Weak beats Strong"}))
    (row,) = comparison_rows(*_rows_and_folder(collect_entries(subs)))
    assert row.claim_score.ci_high < 0 and row.verdict == "A < B"
    md = render_comparisons([row])
    assert "contradicted (A &lt; B)" in md and "Weak beats Strong" in md and "500 resamples" in md


def test_unknown_or_refused_entries_are_problems(subs: Path) -> None:
    _write_pairs(subs, _pairs({"a": "strong", "b": "nowhere", "claim": "x"}))
    rows, problems = collect_comparisons(*_rows_and_folder(collect_entries(subs)))
    assert rows == [] and len(problems) == 1 and "'nowhere' is not a reproduced leaderboard entry" in problems[0]
    # the collected entries carry the problem, so render and --check refuse
    collected = collect_entries(subs)
    assert any("nowhere" in p for p in collected.problems)


def test_leaderboard_section_and_check(subs: Path, tmp_path: Path) -> None:
    _write_pairs(subs, _pairs({"a": "strong", "b": "weak", "claim": "Strong beats Weak"}))
    out = tmp_path / "LEADERBOARD.md"
    runner = CliRunner()
    res = runner.invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    text = out.read_text()
    assert "### Paired comparisons: Occ-ScanNet, protocol `occscannet-embodiedocc-mini`" in text
    collected = collect_entries(subs)
    assert text == render_leaderboard(collected.rows, collected.comparisons)
    row = collected.comparisons[0]
    s = row.scores["miou"]
    assert (f"| Strong beats Weak | `strong` | `weak` | mIoU | {100 * s.a:.2f} | {100 * s.b:.2f} | "
            f"{100 * s.delta:+.2f} | [{100 * s.ci_low:+.2f}, {100 * s.ci_high:+.2f}] | {s.p_value:.4f} | supported |"
            ) in text
    check = ["leaderboard", "render", "--check", "--submissions", str(subs), "--out", str(out)]
    assert runner.invoke(cli, check).exit_code == 0
    # changing the list of pairs (or the seed) makes the file stale
    _write_pairs(subs, _pairs({"a": "strong", "b": "weak", "claim": "Strong beats Weak"}, seed=4))
    res = runner.invoke(cli, check)
    assert res.exit_code == 2 and "stale" in res.output
    # a bad file: one line naming it, exit 2, and nothing written
    _write_pairs(subs, _pairs({"a": "strong", "b": "ghost", "claim": "x"}))
    before = out.read_text()
    res = runner.invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out)])
    assert res.exit_code == 2 and "ghost" in res.output and "Traceback" not in res.output
    assert out.read_text() == before


def test_shipped_comparisons_name_shipped_entries() -> None:
    config = load_comparisons(REPO / "submissions" / COMPARISONS_FILE)
    assert config is not None and config.seed == 0 and config.n_resamples == 10000
    slugs = {p.name for p in (REPO / "submissions").iterdir() if (p / "meta.json").is_file()}
    for spec in config.comparisons:
        assert {spec.a, spec.b} <= slugs, spec
