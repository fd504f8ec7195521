"""The reported entries taken from the ISO paper match the paper source (iso-paper.tex) digit for digit.

An independent re-read of the LaTeX tables: a transcription error in a reported.json fails here. Skipped
where the reference folder is not available.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEX = Path("/work/shared/reference/iso-paper.tex")
CLASSES = ["ceiling", "floor", "wall", "window", "chair", "bed", "sofa", "table", "tvs", "furniture", "objects"]

pytestmark = pytest.mark.skipif(not TEX.is_file(), reason="reference iso-paper.tex not available")


def _table_rows(label: str) -> list[list[str]]:
    """Data rows (cells, LaTeX markup removed) of the tabular whose \\label is ``label``."""
    text = TEX.read_text()
    end = text.index(rf"\label{{{label}}}")
    start = text.rindex(r"\begin{table}", 0, end)
    body = text[start:end]
    rows = []
    for line in body.splitlines():
        if "&" not in line or "rotatebox" in line or "multicolumn" in line:
            continue
        line = re.sub(r"\\textbf\{([^}]*)\}", r"\1", line)
        cells = [c.strip().rstrip("\\").strip() for c in line.split("&")]
        rows.append(cells)
    return rows


def _reported(slug: str) -> dict:
    return json.loads((REPO / "submissions" / slug / "reported.json").read_text())


@pytest.mark.parametrize(("label", "prefix", "slug"), [
    ("tab:perf_nyu", "LMSCNet", "nyuv2-lmscnet-rgb"),
    ("tab:perf_nyu", "AICNet", "nyuv2-aicnet-rgb"),
    ("tab:perf_nyu", "3DSketch", "nyuv2-3dsketch-rgb"),
    ("tab:perf_nyu", "MonoScene", "nyuv2-monoscene"),
    ("tab:perf_nyu", "NDC-Scene", "nyuv2-ndc-scene"),
    ("tab:perf_nyu", r"\methodname", "nyuv2-iso"),
    ("tab:perf_scannet", "MonoScene*", "occscannet-monoscene-iso-retrained"),
    ("tab:perf_scannet", r"\methodname", "occscannet-iso"),
])
def test_per_class_rows_match_the_paper(label: str, prefix: str, slug: str) -> None:
    row = next(r for r in _table_rows(label) if r[0].startswith(prefix))
    numbers = [c for c in row[2:] if c]
    rep = _reported(slug)
    assert numbers[0] == rep["iou"]
    assert numbers[1:12] == [rep["per_class_iou"][c] for c in CLASSES]
    assert numbers[12] == rep["miou"]


@pytest.mark.parametrize(("label", "prefix", "cols", "slug"), [
    ("tab:data_scale", r"10\%", (2, 3), "occscannet-iso-10pct"),
    ("tab:data_scale", r"100\%", (2, 3), "occscannet-iso"),
    ("tab:ablation_nyu_occ_scannet", "+ voxel-depth", (4, 5), "occscannet-mini-iso"),
    ("tab:ablation_nyu_occ_scannet", "baseline", (4, 5), "occscannet-mini-iso-no-depth-fusion"),
])
def test_iou_miou_rows_match_the_paper(label: str, prefix: str, cols: tuple[int, int], slug: str) -> None:
    row = next(r for r in _table_rows(label) if r[0].startswith(prefix))
    rep = _reported(slug)
    assert (row[cols[0]], row[cols[1]]) == (rep["iou"], rep["miou"])
