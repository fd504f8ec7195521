"""occbench.reporting.charts: one specification per chart, drawn to PNG (reports) and SVG (the site)."""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET

from PIL import Image

from occbench.labels import CLASS_NAMES
from occbench.reporting.charts import SERIES_COLOURS, ClassBarsChart, ScalingChart, to_png
from occbench.reporting.svg import class_colour, to_svg

SVG = "{http://www.w3.org/2000/svg}"
CLASSES = tuple(CLASS_NAMES[1:])


def _bars(entries: int) -> ClassBarsChart:
    return ClassBarsChart(title="Per-class IoU", categories=CLASSES, labels=CLASSES,
                          entries=tuple((f"method {j}", {c: 5.0 * (i + j) for i, c in enumerate(CLASSES)})
                                        for j in range(entries)), reference=40.0 if entries == 1 else None)


def _rects(svg: str) -> list[ET.Element]:
    return [r for r in ET.fromstring(svg).iter(f"{SVG}rect") if r.find(f"{SVG}title") is not None]


def test_one_entry_is_drawn_in_the_class_colours_with_its_reference_line() -> None:
    svg = to_svg(_bars(1))
    bars = _rects(svg)
    assert [b.get("fill") for b in bars] == [class_colour(c) for c in CLASSES]
    assert [b.find(f"{SVG}title").text for b in bars][:2] == ["ceiling: 0.00 %", "floor: 5.00 %"]
    assert "mIoU 40.00" in svg and 'stroke-dasharray="5 3"' in svg


def test_several_entries_side_by_side_in_the_series_colours() -> None:
    svg = to_svg(_bars(3))
    bars = _rects(svg)
    assert len(bars) == 3 * len(CLASSES)
    assert {b.get("fill") for b in bars} == set(SERIES_COLOURS[:3])
    assert bars[1].find(f"{SVG}title").text == "method 1, ceiling: 5.00 %"
    legend = [t.text for t in ET.fromstring(svg).iter(f"{SVG}text") if t.text and t.text.startswith("method")]
    assert legend == ["method 0", "method 1", "method 2"]


def test_the_same_specification_draws_a_png() -> None:
    for chart in (_bars(1), _bars(3),
                  ScalingChart(title="Data scaling", series={"ISO": [(0.1, 20.0, 10.0), (1.0, 30.0, 15.0)]})):
        png = to_png(chart)
        image = Image.open(io.BytesIO(png))
        assert image.format == "PNG" and image.size[0] > 400


def test_the_scaling_chart_has_a_point_per_value_and_a_tooltip_each() -> None:
    chart = ScalingChart(title="Data scaling: X", series={"ISO": [(0.1, 20.0, 10.0), (1.0, None, 15.0)],
                                                         "MonoScene": [(0.5, 25.0, 12.0), (1.0, 28.0, 13.0)]})
    root = ET.fromstring(to_svg(chart))
    tips = [t.text for t in root.iter(f"{SVG}title")]
    assert len(tips) == 7  # four mIoU points, three IoU points (one IoU missing)
    assert "ISO, 10 % data: mIoU 10.00" in tips and "MonoScene, 100 % data: IoU 28.00" in tips
    assert [p.get("stroke") for p in root.iter(f"{SVG}polyline")] == [SERIES_COLOURS[0]] * 2 + [SERIES_COLOURS[1]] * 2
