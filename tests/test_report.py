"""Tests of `occbench report`: markdown / CSV / LaTeX comparison tables and PNG plots."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from occbench.cli import cli
from occbench.errors import ResultError
from occbench.reporting.report import comparison_table, load_report_entries, scaling_series
from occbench.results import write_result
from historic import make_historic


FRAMES = ["NYU0001_0000", "NYU0002_0000"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _write(tmp: Path, name: str, seed: int, *, protocol: str = "nyuv2", frames: list[str] | None = None,
           fraction: float | None = None, scale: int = 400) -> Path:
    ids = frames or FRAMES
    extra: dict[str, Any] = {"method": name}
    if fraction is not None:
        extra["train_fraction"] = fraction
    result = make_historic.build_result(protocol, "nyuv2", "test", ids,
                                        make_historic.frame_confusions(len(ids), seed, scale=scale), extra=extra)
    path = tmp / f"{name}-{seed}.json"
    write_result(result, path)
    return path


def _run(*args: str) -> Any:
    return CliRunner().invoke(cli, ["report", *args])


def test_markdown_table_bolds_the_best_of_each_column(tmp_path: Path) -> None:
    a, b = _write(tmp_path, "A", 1), _write(tmp_path, "B", 2)
    entries = load_report_entries([a, b])
    text = comparison_table(entries, fmt="markdown")
    rows = [line for line in text.splitlines() if line.startswith("| A ") or line.startswith("| B ")]
    assert len(rows) == 2
    best_miou = max(entries, key=lambda e: round(e.percent("miou"), 2))
    assert f"**{best_miou.percent('miou'):.2f}**" in text
    # every numeric column has exactly one bold cell unless tied
    cells = [r.strip("|").split("|")[1:] for r in rows]
    for col in range(len(cells[0])):
        assert sum("**" in row[col] for row in cells) >= 1
    assert "fingerprint" in text


def test_latex_is_booktabs(tmp_path: Path) -> None:
    entries = load_report_entries([_write(tmp_path, "A_1", 1), _write(tmp_path, "B", 2)])
    text = comparison_table(entries, fmt="latex")
    assert text.index(r"\toprule") < text.index(r"\midrule") < text.index(r"\bottomrule")
    assert r"\textbf{" in text and r"A\_1" in text
    assert text.count(r" \\") == 3  # header + 2 rows


def test_csv_values_are_percent_of_the_result(tmp_path: Path) -> None:
    path = _write(tmp_path, "A", 1)
    entry = load_report_entries([path])[0]
    rows = list(csv.DictReader(io.StringIO(comparison_table([entry], fmt="csv"))))
    assert rows[0]["method"] == "A"
    assert float(rows[0]["miou"]) == pytest.approx(100 * entry.result["miou"], abs=1e-4)
    assert float(rows[0]["wall"]) == pytest.approx(100 * entry.result["per_class_iou"]["wall"], abs=1e-4)


def test_different_protocols_are_refused(tmp_path: Path) -> None:
    a = _write(tmp_path, "A", 1)
    b = _write(tmp_path, "B", 2, frames=["NYU0001_0000", "NYU0009_0000"])  # another frame list
    res = _run(str(a), str(b))
    assert res.exit_code == 2
    assert "not comparable" in res.output and "Traceback" not in res.output
    res = _run(str(a), str(b), "--allow-mixed")
    assert res.exit_code == 0
    assert "⚠" in res.output and "**" not in res.output


def test_tampered_result_is_refused_naming_the_file(tmp_path: Path) -> None:
    path = _write(tmp_path, "A", 1)
    data = json.loads(path.read_text())
    data["iou"] = 0.5
    path.write_text(json.dumps(data))
    res = _run(str(path))
    assert res.exit_code == 2
    assert f"{path}: iou" in res.output


def test_unreadable_file_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("[]")
    res = _run(str(bad))
    assert res.exit_code == 2 and "bad.json" in res.output


def test_out_and_plots(tmp_path: Path) -> None:
    paths = [_write(tmp_path, "ISO", 1, fraction=0.1, scale=200), _write(tmp_path, "ISO", 2, fraction=1.0),
             _write(tmp_path, "MonoScene", 3, fraction=0.1, scale=150), _write(tmp_path, "MonoScene", 4)]
    out = tmp_path / "t.tex"
    plots = tmp_path / "plots"
    res = _run(*map(str, paths), "--format", "latex", "--out", str(out), "--plot-dir", str(plots))
    assert res.exit_code == 0, res.output
    assert out.read_text().startswith(r"\begin{tabular}")
    for name in ("per_class_iou.png", "data_scaling.png"):
        assert (plots / name).read_bytes().startswith(PNG_MAGIC)
    series = scaling_series(load_report_entries(paths))
    assert sorted(series) == ["ISO", "MonoScene"]
    assert [f for f, _, _ in series["ISO"]] == [0.1, 1.0]


def test_meta_json_next_to_a_result_names_it(tmp_path: Path) -> None:
    folder = tmp_path / "entry"
    folder.mkdir()
    path = _write(folder, "ignored", 1)
    path.rename(folder / "results.json")
    (folder / "meta.json").write_text(json.dumps({"method": "From meta", "training_data_fraction": 0.25}))
    entry = load_report_entries([folder / "results.json"])[0]
    assert entry.label == "From meta" and entry.training_fraction == 0.25


def test_empty_input_is_an_error() -> None:
    with pytest.raises(ResultError):
        comparison_table([], fmt="markdown")


@pytest.mark.parametrize("extra", [{"method": 5}, {"method": ["A"]}, {"run": {"baseline": {}}},
                                   {"method": "", "train_fraction": 10**400}])
def test_labels_come_only_from_strings_in_extra(tmp_path: Path, extra: dict[str, Any]) -> None:
    """``extra`` is free-form: a method that is not a string fell into the label (a list is unhashable in the
    plots' grouping, a number cannot take the ``(partial ...)`` suffix)."""
    path = _write(tmp_path, "A", 1)
    data = json.loads(path.read_text())
    data["extra"] = extra
    data["shard"], data["complete"] = {"index": 0, "count": 1}, False  # gets the "(partial: ...)" suffix
    path.write_text(json.dumps(data))
    (entry,) = load_report_entries([path])
    assert entry.label.startswith(f"{path.stem} (partial: shard 0/1") and entry.training_fraction == 1.0
    res = _run(str(path), str(_write(tmp_path, "B", 2)), "--plot-dir", str(tmp_path / "plots"))
    assert res.exit_code == 0, res.output
