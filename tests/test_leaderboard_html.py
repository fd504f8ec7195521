"""The static leaderboard site (occbench.leaderboard.site, occbench.reporting.svg) and `leaderboard render --html`.

The browser checks (rows in the DOM, sorting by a real click, screenshots) are in
tests/test_leaderboard_html_browser.py; these tests read the HTML as text.
"""

from __future__ import annotations

import json
import re
import shutil
from html import unescape
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from occbench.cli import cli
from occbench.errors import UsageError
from occbench.leaderboard.collect import collect_entries
from occbench.leaderboard.markdown import render_leaderboard
from occbench.leaderboard.site import (
    GENERATOR,
    build_site,
    check_site,
    render_site,
    site_dir_problems,
    write_site,
)
from occbench.reporting.svg import confusion_heatmap_svg, data_scaling_svg, per_class_bars_svg
from occbench.results import write_result
from historic import make_historic

REPO = Path(__file__).resolve().parents[1]
SUBMISSIONS = REPO / "submissions"


FRAMES = ["scene0000_00/00000", "scene0001_00/00000", "scene0002_00/00000"]
EVIL = '<script>alert("x")</script> & <img src=x onerror=alert(1)>'


class _Tables(HTMLParser):
    """Rows of every ``<table>`` of a page: ``{table id: [[cell text, ...], ...]}`` (body rows only)."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self._table: str | None = None
        self._in_body = False
        self._row: list[str] | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "table":
            self._table = dict(attrs).get("id") or f"table{len(self.tables)}"
            self.tables[self._table] = []
        elif tag == "tbody":
            self._in_body = True
        elif tag == "tr" and self._in_body:
            self._row = []
        elif tag == "td" and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag == "td" and self._row is not None and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None and self._table is not None:
            self.tables[self._table].append(self._row)
            self._row = None
        elif tag == "tbody":
            self._in_body = False

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


def _tables(html: bytes) -> dict[str, list[list[str]]]:
    parser = _Tables()
    parser.feed(html.decode("utf-8"))
    return parser.tables


def _markdown_tables(text: str) -> list[list[list[str]]]:
    """Body rows of every markdown table, in page order (cells stripped)."""
    tables: list[list[list[str]]] = []
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if re.match(r"^\|(?:-+\|)+$", line):
            rows = []
            for body in lines[i + 1:]:
                if not body.startswith("|"):
                    break
                # split on unescaped pipes, then undo the markdown cell escaping
                # (occbench.reporting.text.escape_markdown_cell)
                cells = re.split(r"(?<!\\) \| ", body[2:-2])
                rows.append([unescape(c.strip().replace("\\|", "|").replace("\\\\", "\\")) for c in cells])
            tables.append(rows)
    return tables


def _meta(**over: Any) -> dict[str, Any]:
    meta = {"method": "Test method", "paper": None, "venue": None, "year": None, "code_url": None,
            "input_modality": "rgb", "pretrained_depth_prior": None, "extra_data": [],
            "training_data_fraction": 1.0, "protocol": "synth-occscannet", "protocol_verified": True,
            "dataset": "synth-occscannet", "split": "val", "source": "reproduced"}
    meta.update(over)
    return meta


def _entry(root: Path, slug: str, meta: dict[str, Any], seed: int = 3) -> None:
    folder = root / slug
    folder.mkdir(parents=True)
    (folder / "meta.json").write_text(json.dumps(meta))
    write_result(make_historic.build_result("synth-occscannet", "synth-occscannet", "val", FRAMES,
                                            make_historic.frame_confusions(3, seed, scale=4000)),
                 folder / "results.json")


@pytest.fixture(scope="module")
def shipped_site() -> dict[str, bytes]:
    return build_site(SUBMISSIONS)


# --------------------------------------------------------------------------------------- same data


def test_site_shows_exactly_the_rows_of_the_markdown_in_its_order(shipped_site: dict[str, bytes]) -> None:
    collected = collect_entries(SUBMISSIONS)
    markdown = _markdown_tables(render_leaderboard(collected.rows, collected.comparisons))
    html = list(_tables(shipped_site["index.html"]).values())
    assert len(html) == len(markdown) >= 10
    for md_rows, html_rows in zip(markdown, html, strict=True):
        assert len(md_rows) == len(html_rows)
        for md_row, html_row in zip(md_rows, html_rows, strict=True):
            # cell for cell the same text (rank, method, source, scores, notes with their footnote marks);
            # the HTML shows the markdown's `code` spans as <code>
            assert html_row == [c.replace("`", "") for c in md_row]


def test_site_has_footnotes_protocol_cards_scaling_plots_and_entry_pages(shipped_site: dict[str, bytes]) -> None:
    index = shipped_site["index.html"].decode()
    assert "NDC-Scene: printed mIoU 29.03 is not the mean of the printed per-class values" in index
    assert "Unknown (255) voxels are <strong>ignored</strong>" in index
    assert index.count('class="card"') == len(re.findall(r"<h2>[^<]*protocol <code>", index)) == 6
    assert index.count('<figure class="scaling-plot">') == 2  # Occ-ScanNet (ISO paper) and the synthetic one
    assert "<h3>Paired comparisons: synthetic Occ-ScanNet (embedded)" in index  # submissions/comparisons.json
    reproduced = sorted(r.meta.slug for r in collect_entries(SUBMISSIONS).rows if r.meta.source == "reproduced")
    assert {k for k in shipped_site if k.startswith("entries/")} == {f"entries/{s}.html" for s in reproduced}
    page = shipped_site["entries/synth-iso.html"].decode()
    assert 'aria-label="Per-class IoU (%)"' in page and 'aria-label="Confusion matrix' in page
    assert "synth_occscannet_iso_v1" in page


def test_pages_are_self_contained(shipped_site: dict[str, bytes]) -> None:
    for name, data in shipped_site.items():
        text = data.decode()
        assert text.startswith("<!doctype html>\n" + GENERATOR), name
        assert not re.search(r"<(link|img|iframe|object|embed)\b", text), name
        assert not re.search(r"\ssrc=", text), name
        assert "@import" not in text and "url(" not in text, name
        # the only absolute links are the entries' own code URLs (plain <a>, never loaded)
        assert all(h.startswith(("#", "entries/", "../index.html", "https://github.com/"))
                   for h in re.findall(r'href="([^"]*)"', text)), name


def test_render_is_deterministic(shipped_site: dict[str, bytes]) -> None:
    assert build_site(SUBMISSIONS) == shipped_site


# ---------------------------------------------------------------------------------------- escaping


def test_every_submission_text_is_escaped(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    _entry(subs, "evil", _meta(method=EVIL, paper=EVIL, venue=EVIL, code_url="javascript:alert(1)", flags=[EVIL],
                               extra_data=[EVIL], pretrained_depth_prior=EVIL, input_modality=EVIL))
    _entry(subs, "evil-10pct", _meta(method=EVIL, training_data_fraction=0.1))
    site = build_site(subs)
    for name, data in site.items():
        text = data.decode()
        assert "<script>alert" not in text and "<img" not in text, name
        assert 'href="javascript' not in text, name
    page = site["entries/evil.html"].decode()
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; &lt;img src=x onerror=alert(1)&gt;" in page
    assert "javascript:alert(1)" in page  # shown as text, not as a link


def test_entry_folder_names_must_be_safe_page_names(tmp_path: Path) -> None:
    subs = tmp_path / "s"
    _entry(subs, "bad name", _meta())
    rows = collect_entries(subs).rows
    with pytest.raises(Exception, match="not a safe page name"):
        render_site(rows)


# ------------------------------------------------------------------------------------------ --check


@pytest.fixture()
def rendered(tmp_path: Path) -> tuple[Path, Path, Path]:
    subs, out, site = tmp_path / "submissions", tmp_path / "LEADERBOARD.md", tmp_path / "site"
    _entry(subs, "synth-a", _meta(method="A"), seed=3)
    _entry(subs, "synth-b", _meta(method="B"), seed=4)
    res = CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out),
                                   "--html", str(site)])
    assert res.exit_code == 0, res.output
    assert "wrote" in res.output and "(3 pages)" in res.output
    return subs, out, site


def _check(subs: Path, out: Path, site: Path) -> Any:
    return CliRunner().invoke(cli, ["leaderboard", "render", "--check", "--submissions", str(subs), "--out", str(out),
                                    "--html", str(site)])


def test_check_passes_on_a_fresh_site(rendered: tuple[Path, Path, Path]) -> None:
    res = _check(*rendered)
    assert res.exit_code == 0, res.output


def test_check_fails_on_a_hand_edited_missing_or_extra_page(rendered: tuple[Path, Path, Path]) -> None:
    subs, out, site = rendered
    page = site / "entries" / "synth-a.html"
    page.write_bytes(page.read_bytes().replace(b"<h1>A</h1>", b"<h1>A (best)</h1>"))
    (site / "entries" / "synth-b.html").unlink()
    (site / "entries" / "synth-old.html").write_text("left over")
    res = _check(subs, out, site)
    assert res.exit_code == 2 and "Traceback" not in res.output
    errors = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert any("synth-a.html: stale" in e for e in errors)
    assert any("synth-b.html: missing" in e for e in errors)
    assert any("synth-old.html: not part of the rendered site" in e for e in errors)


def test_check_fails_when_an_entry_changes_after_rendering(rendered: tuple[Path, Path, Path]) -> None:
    subs, out, site = rendered
    _entry(subs, "synth-c", _meta(method="C"), seed=5)
    problems = check_site(subs, site)
    assert any("index.html: stale" in p for p in problems) and any("synth-c.html: missing" in p for p in problems)


def test_check_fails_when_the_site_is_missing(rendered: tuple[Path, Path, Path]) -> None:
    subs, out, site = rendered
    shutil.rmtree(site)
    res = _check(subs, out, site)
    assert res.exit_code == 2 and "site directory missing" in res.output


# ------------------------------------------------------------------------------------------- writing


def test_rerender_replaces_the_whole_site(rendered: tuple[Path, Path, Path]) -> None:
    subs, out, site = rendered
    shutil.rmtree(subs / "synth-b")
    res = CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out),
                                   "--html", str(site)])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (site / "entries").iterdir()) == ["synth-a.html"]
    assert not [p for p in site.parent.iterdir() if p.name.startswith(".site")]  # no temporary left
    assert _check(subs, out, site).exit_code == 0


def test_refuses_to_replace_a_folder_that_is_not_a_site(tmp_path: Path, rendered: tuple[Path, Path, Path]) -> None:
    subs, out, _ = rendered
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "notes.md").write_text("keep me")
    res = CliRunner().invoke(cli, ["leaderboard", "render", "--submissions", str(subs), "--out", str(out),
                                   "--html", str(docs)])
    assert res.exit_code == 2 and "not an occbench leaderboard site" in res.output
    assert (docs / "notes.md").read_text() == "keep me"


def test_refuses_a_site_folder_overlapping_the_inputs(rendered: tuple[Path, Path, Path]) -> None:
    subs, out, _ = rendered
    for where in (subs, subs / "synth-a" / "site", subs.parent):
        problems = site_dir_problems(where, inputs=[subs, out])
        assert any("overlaps the input" in p for p in problems), where
    with pytest.raises(UsageError, match="overlaps the input"):
        write_site({"index.html": b""}, subs, inputs=[subs])


# ------------------------------------------------------------------------------------------- charts


def test_heatmap_cells_are_row_normalised_counts() -> None:
    cm = np.zeros((12, 12), dtype=np.int64)
    cm[1, 1], cm[1, 2], cm[2, 2] = 3, 1, 5
    svg = confusion_heatmap_svg(cm, ["empty", "ceiling", "floor", *[f"c{i}" for i in range(3, 12)]], title="t")
    assert "GT ceiling -&gt; predicted ceiling: 3 voxels (75.00 %)" in svg
    assert "GT ceiling -&gt; predicted floor: 1 voxels (25.00 %)" in svg
    assert "GT floor -&gt; predicted floor: 5 voxels (100.00 %)" in svg
    assert svg.count("absent") == 12 * 10  # ten classes without ground truth, twelve cells each
    assert svg == confusion_heatmap_svg(cm, ["empty", "ceiling", "floor", *[f"c{i}" for i in range(3, 12)]], title="t")


def test_heatmap_has_a_colour_scale_from_white_to_the_full_row_colour() -> None:
    cm = np.eye(12, dtype=np.int64)
    svg = confusion_heatmap_svg(cm, [f"c{i}" for i in range(12)], title="t")
    swatches = re.findall(r'<rect class="scale"[^>]*fill="(#[0-9a-f]{6})"', svg)
    assert len(swatches) == 10
    # lightest first, darkest last, every swatch distinct
    brightness = [sum(int(c[i:i + 2], 16) for i in (1, 3, 5)) for c in swatches]
    assert brightness == sorted(brightness, reverse=True) and len(set(brightness)) == 10
    assert ">0 %</text>" in svg and ">100 %</text>" in svg and "share of row" in svg


def test_bar_heights_follow_the_values() -> None:
    svg = per_class_bars_svg({"ceiling": 50.0, "floor": 100.0, "wall": 0.0}, title="t", miou=25.0)
    heights = [float(h) for h in re.findall(r'<rect [^>]*height="([\d.]+)" fill="#', svg)]
    assert heights[1] == pytest.approx(2 * heights[0], abs=0.11) and heights[2] == 0.0
    assert 'fill="#d62628"' in svg  # ceiling in the ISO paper's colour (214, 38, 40)
    assert "mIoU 25.00" in svg


def test_scaling_plot_is_ordered_by_fraction_on_a_log_axis() -> None:
    svg = data_scaling_svg({"M": [(0.1, 20.0, 5.0), (0.5, 30.0, 8.0), (1.0, 35.0, 10.0)]}, title="t")
    xs = [float(x) for x in re.findall(r'<circle cx="([\d.]+)"', svg)]
    assert xs == sorted(xs) and len(xs) == 3
    # log scale: 0.1 -> 0.5 spans log10(5) = 0.699 of the 1.0 decade from 0.1 to 1
    assert (xs[1] - xs[0]) / (xs[2] - xs[0]) == pytest.approx(np.log10(5), abs=0.01)
    assert "M mIoU" in svg and "M IoU" in svg
