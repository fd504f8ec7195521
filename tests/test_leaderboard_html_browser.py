"""The leaderboard site in a real browser: headless Chromium (Debian's `chromium`) driven by Playwright.

Asserts that every row is in the DOM, that clicking the mIoU header sorts the rows (descending, then
ascending, stable, with an indicator) and clicking rank restores the leaderboard order, that the pages load
nothing from anywhere (no request but the page itself) and raise no script error, and that the screenshots
are not blank. Set OCCBENCH_SCREENSHOT_DIR to keep the screenshots (docs/img/leaderboard_site_*.png are
made that way). Skipped, with the reason, when Playwright or Chromium is missing; CI installs both.
"""

from __future__ import annotations

import io
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import pytest

from occbench.leaderboard.collect import collect_entries
from occbench.leaderboard.rows import grouped_rows
from occbench.leaderboard.site import build_site, write_site

REPO = Path(__file__).resolve().parents[1]
SUBMISSIONS = REPO / "submissions"
CHROMIUM_NAMES = ("chromium", "chromium-browser")
# flags that keep a headless Chromium offline and quiet in a container (root: no sandbox)
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def _chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("site") / "site"
    write_site(build_site(SUBMISSIONS), out)
    return out


def _unavailable(reason: str) -> NoReturn:
    """Skip locally; in CI (CI=true, where .ci/run installs both) a missing browser is a failure, not a skip."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason}; CI must run the browser test")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    try:
        from playwright import sync_api
    except ImportError:
        _unavailable("playwright is not installed (the test extra)")
    executable = _chromium()
    if executable is None:
        _unavailable("no Chromium on PATH (Debian: apt-get install chromium; .ci/run installs it)")
    with sync_api.sync_playwright() as p:
        # never Playwright's own browser download: the system Chromium, nothing fetched
        browser = p.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS, headless=True)
        yield browser
        browser.close()


@pytest.fixture()
def page(browser: Any) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1400, "height": 900}, device_scale_factor=1)
    page = context.new_page()
    page.requests = []  # type: ignore[attr-defined]
    page.errors = []  # type: ignore[attr-defined]
    page.on("request", lambda r: page.requests.append(r.url))
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    yield page
    context.close()


def _keep(name: str, png: bytes) -> None:
    target = os.environ.get("OCCBENCH_SCREENSHOT_DIR")
    if target:
        Path(target).mkdir(parents=True, exist_ok=True)
        (Path(target) / name).write_bytes(png)


def _not_blank(png: bytes) -> tuple[int, float]:
    """(distinct colours, grey-level standard deviation) of a screenshot; a blank one has 1 and 0."""
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    colours = len(np.unique(image.reshape(-1, 3), axis=0))
    return colours, float(image.mean(axis=2).std())


def _column(page: Any, table: str, index: int) -> list[str]:
    return page.eval_on_selector_all(f"#{table} tbody tr", f"rows => rows.map(r => r.cells[{index}].getAttribute('data-v'))")


def _methods(page: Any, table: str) -> list[str]:
    return page.eval_on_selector_all(f"#{table} tbody tr", "rows => rows.map(r => r.cells[1].textContent.trim())")


def test_every_row_is_in_the_dom(site: Path, page: Any) -> None:
    page.goto((site / "index.html").as_uri())
    groups = grouped_rows(collect_entries(SUBMISSIONS).rows)
    tables = page.eval_on_selector_all("table.lb", "ts => ts.map(t => t.id)")
    full_groups = [g for _, g in groups if any(r.meta.training_data_fraction == 1.0 for r in g)]
    assert len(tables) == len(full_groups)
    for table, group in zip(tables, full_groups, strict=True):
        expected = sorted(r.meta.method for r in group if r.meta.training_data_fraction == 1.0)
        assert sorted(_methods(page, table)) == expected
    slugs = set(page.eval_on_selector_all("tr[data-slug]", "rows => rows.map(r => r.dataset.slug)"))
    assert slugs == {r.meta.slug for _, g in groups for r in g}
    assert page.errors == []
    assert all(url.startswith("file://") for url in page.requests), page.requests  # nothing fetched


def test_clicking_miou_sorts_the_rows(site: Path, page: Any) -> None:
    page.goto((site / "index.html").as_uri())
    table = page.eval_on_selector("#t-nyuv2-nyuv2 table.lb", "t => t.id")
    miou_col = page.eval_on_selector(f"#{table} thead tr", "tr => [...tr.cells].findIndex(c => c.textContent.startsWith('mIoU'))")
    iou_col = page.eval_on_selector(f"#{table} thead tr", "tr => [...tr.cells].findIndex(c => c.textContent.startsWith('IoU'))")
    header = page.locator(f"#{table} thead th").nth(miou_col)
    initial = _methods(page, table)
    before_png = page.locator(f"#{table}").screenshot()
    _keep("leaderboard_site_index.png", page.screenshot())

    header.locator("button").click()  # a real click: the first sorts scores best first
    values = [float(v) for v in _column(page, table, miou_col)]
    assert values == sorted(values, reverse=True)
    assert header.get_attribute("aria-sort") == "descending" and "▼" in header.inner_text()

    header.locator("button").click()  # the second toggles
    values = [float(v) for v in _column(page, table, miou_col)]
    assert values == sorted(values)
    assert header.get_attribute("aria-sort") == "ascending" and "▲" in header.inner_text()
    assert _methods(page, table) != initial and _methods(page, table) == initial[::-1]
    after_png = page.locator(f"#{table}").screenshot()
    _keep("leaderboard_site_sorted.png", page.screenshot())
    assert after_png != before_png

    page.locator(f"#{table} thead th").nth(iou_col).locator("button").click()  # IoU, best first
    ious = [float(v) for v in _column(page, table, iou_col)]
    assert ious == sorted(ious, reverse=True) and _methods(page, table)[0] == "OccDepth (released NYU model)"
    assert header.get_attribute("aria-sort") == "none"

    page.locator(f"#{table} thead th").nth(0).locator("button").click()  # rank restores the leaderboard order
    assert _methods(page, table) == initial
    assert page.errors == []

    colours, spread = _not_blank(before_png)
    assert colours >= 8 and spread > 10.0, (colours, spread)


def _tie_entries(root: Path) -> Path:
    """Four reported NYUv2 entries made for the sort rules: bed ties at 5.00 in three of them, mIoU orders
    them, and one printed no per-class values (its cells are empty)."""
    import json

    classes = ("ceiling", "floor", "wall", "window", "chair", "bed", "sofa", "table", "tvs", "furniture", "objects")
    entries = {"tie-a": ("10.00", "5.00"), "tie-b": ("30.00", "5.00"), "tie-c": ("20.00", "5.00"), "gap": ("25.00", None)}
    for slug, (miou, bed) in entries.items():
        folder = root / slug
        folder.mkdir(parents=True)
        meta = {"method": slug, "paper": f"{slug} (test)", "venue": None, "year": None, "code_url": None,
                "input_modality": "rgb", "pretrained_depth_prior": None, "extra_data": [],
                "training_data_fraction": 1.0, "protocol": "nyuv2", "protocol_verified": True, "dataset": "nyuv2",
                "split": "test", "source": "reported", "reported_in": "test table"}
        scores: dict[str, object] = {"iou": "40.00", "miou": miou}
        if bed is not None:  # the other ten classes average with bed to the printed mIoU
            rest = f"{(float(miou) * 11 - float(bed)) / 10:.2f}"
            scores["per_class_iou"] = {c: (bed if c == "bed" else rest) for c in classes}
        (folder / "meta.json").write_text(json.dumps(meta))
        (folder / "reported.json").write_text(json.dumps(scores))
    return root


def test_sorting_is_stable_and_keeps_missing_values_last(tmp_path: Path, page: Any) -> None:
    site = tmp_path / "site"
    write_site(build_site(_tie_entries(tmp_path / "submissions")), site)
    page.goto((site / "index.html").as_uri())
    table = page.eval_on_selector("#t-nyuv2-nyuv2 table.lb", "t => t.id")
    initial = _methods(page, table)
    assert initial == ["tie-b", "gap", "tie-c", "tie-a"]  # the leaderboard's order: by mIoU
    bed = page.eval_on_selector(f"#{table} thead tr", "tr => [...tr.cells].findIndex(c => c.title === 'bed')")
    miou = page.eval_on_selector(f"#{table} thead tr", "tr => [...tr.cells].findIndex(c => c.textContent.startsWith('mIoU'))")
    for _ in range(2):  # either direction: the three ties keep their order, the empty cell stays last
        page.locator(f"#{table} thead th").nth(bed).locator("button").click()
        assert _column(page, table, bed) == ["5.00", "5.00", "5.00", ""]
        assert _methods(page, table) == ["tie-b", "tie-c", "tie-a", "gap"]
    page.locator(f"#{table} thead th").nth(miou).locator("button").click()  # best first
    page.locator(f"#{table} thead th").nth(miou).locator("button").click()  # then worst first
    flipped = _methods(page, table)
    assert flipped == ["tie-a", "tie-c", "gap", "tie-b"]
    page.locator(f"#{table} thead th").nth(bed).locator("button").click()  # ties keep the new order
    assert _methods(page, table) == ["tie-a", "tie-c", "tie-b", "gap"]
    assert page.errors == []


def test_entry_page_shows_its_charts(site: Path, page: Any) -> None:
    page.goto((site / "entries" / "synth-iso.html").as_uri())
    assert page.locator("h1").inner_text() == "ISO (re-implemented)"
    assert page.locator("svg.chart").count() == 2
    assert page.locator("#per-class tbody tr").count() == 11
    _keep("leaderboard_site_entry.png", page.screenshot(full_page=True))
    heatmap = page.locator("figure.heatmap svg").screenshot()
    colours, spread = _not_blank(heatmap)
    assert colours >= 20 and spread > 10.0, (colours, spread)
    bars = page.locator("figure.bars svg").screenshot()
    assert _not_blank(bars)[0] >= 11  # eleven class colours at least
    page.locator("a", has_text="leaderboard").first.click()
    assert page.url.endswith("index.html#t-synth-occscannet-synth-occscannet")
    assert page.errors == [] and all(url.startswith("file://") for url in page.requests)


def test_scaling_plot_renders(site: Path, page: Any) -> None:
    page.goto((site / "index.html").as_uri())
    plots = page.locator("figure.scaling-plot svg")
    assert plots.count() == 2
    section = page.locator("#t-synth-occscannet-synth-occscannet")
    _keep("leaderboard_site_synthetic.png", section.screenshot())
    colours, spread = _not_blank(plots.nth(1).screenshot())
    assert colours >= 6 and spread > 3.0, (colours, spread)
