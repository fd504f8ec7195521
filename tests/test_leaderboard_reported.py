"""The reported entries taken from the ISO paper match the paper's LaTeX source (arXiv 2407.11730)
digit for digit.

An independent re-read of the LaTeX tables: a transcription error in a reported.json fails here. The tables'
cells are read from tests/data/reference/paper/iso_paper_tables.json, extracted verbatim from the paper's
LaTeX source (README.md there).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from reference_data import REFERENCE_DIR, reference_file

REPO = Path(__file__).resolve().parents[1]
TABLES = REFERENCE_DIR / "paper" / "iso_paper_tables.json"
CLASSES = ["ceiling", "floor", "wall", "window", "chair", "bed", "sofa", "table", "tvs", "furniture", "objects"]

pytestmark = pytest.mark.golden


def _table_rows(label: str) -> list[list[str]]:
    """Data rows (cells, LaTeX markup removed) of the table whose \\label is ``label``."""
    (table,) = [t for t in json.loads(reference_file(TABLES).read_text())["tables"] if t["label"] == label]
    return [[re.sub(r"\\textbf\{([^}]*)\}", r"\1", cell) for cell in row] for row in table["rows"]]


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
