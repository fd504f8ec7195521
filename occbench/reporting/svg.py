"""The SVG drawings of the charts (:mod:`occbench.reporting.charts`) and the confusion-matrix heatmap, inline in
the leaderboard site's pages.

Drawn as SVG text by hand rather than with matplotlib: the output is a pure function of the numbers (no ids,
dates or font metrics that change between matplotlib versions), so ``occbench leaderboard render --html
--check`` can compare pages byte for byte on any machine. Every label is HTML-escaped. Coordinates are
written with one decimal, colours as ``#rrggbb``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from html import escape

import numpy as np

from occbench.reporting.charts import ClassBarsChart, ScalingChart, class_rgb, series_colour

def _f(x: float) -> str:
    """A coordinate with one decimal, without a trailing ``.0`` (smaller, still deterministic)."""
    text = f"{x:.1f}"
    return text[:-2] if text.endswith(".0") else text


def hex_colour(rgb: tuple[int, int, int]) -> str:
    """``(r, g, b)`` -> ``#rrggbb``."""
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def class_colour(name: str) -> str:
    """The ISO paper's colour of a class (``occbench.labels.CLASS_COLORS``); grey for a name that is no class."""
    rgb = class_rgb(name)
    return hex_colour(rgb) if rgb is not None else "#888888"


def _text(x: float, y: float, text: str, *, size: int = 11, anchor: str = "middle", extra: str = "") -> str:
    return (f'<text x="{_f(x)}" y="{_f(y)}" font-size="{size}" text-anchor="{anchor}"{extra}>'
            f"{escape(text)}</text>")


def _percent_axes(width: int, height: int, margins: tuple[int, int, int, int], title: str, title_x: float,
                  y_label: str) -> tuple[list[str], Callable[[float], float], float, float]:
    """The frame of a 0..100 % chart: ``<svg>`` with its title, grid lines and tick labels every 20 %, the y label;
    returns ``(parts, y_of, plot_w, plot_h)`` (``y_of``: a percentage -> its y, clipped to 0..100)."""
    left, right, top, bottom = margins
    plot_w, plot_h = width - left - right, height - top - bottom

    def y_of(v: float) -> float:
        return top + plot_h * (1.0 - max(0.0, min(100.0, v)) / 100.0)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" class="chart" viewBox="0 0 {width} {height}" '
             f'width="{width}" height="{height}" role="img" aria-label="{escape(title)}">',
             _text(title_x, 16, title, size=13, extra=' font-weight="bold"')]
    for tick in range(0, 101, 20):
        y = y_of(tick)
        parts.append(f'<line x1="{left}" y1="{_f(y)}" x2="{left + plot_w}" y2="{_f(y)}" stroke="#ddd"/>')
        parts.append(_text(left - 6, y + 4, str(tick), size=10, anchor="end"))
    parts.append(_text(12, top + plot_h / 2, y_label, size=11,
                       extra=f' transform="rotate(-90 12 {_f(top + plot_h / 2)})"'))
    return parts, y_of, plot_w, plot_h


def class_bars_svg(chart: ClassBarsChart) -> str:
    """The bars of one entry in the classes' paper colours, the value on top, and the dashed reference (mIoU)
    line; several entries side by side in the series colours."""
    if len(chart.entries) != 1:
        return _grouped_bars_svg(chart)
    _, entry = chart.entries[0]
    miou = chart.reference
    names = list(chart.labels)
    width, height = 640, 300
    left, right, top, bottom = 44, 12, 28, 72
    parts, y_of, plot_w, plot_h = _percent_axes(width, height, (left, right, top, bottom), chart.title, width / 2,
                                                chart.y_label)
    step = plot_w / max(1, len(names))
    for i, (key, name) in enumerate(zip(chart.categories, names, strict=True)):
        v = entry[key]
        x = left + step * i + step * 0.15
        y = y_of(v)
        parts.append(f'<rect x="{_f(x)}" y="{_f(y)}" width="{_f(step * 0.7)}" height="{_f(top + plot_h - y)}" '
                     f'fill="{class_colour(key)}" stroke="#555" '
                     f'stroke-width="0.5"><title>{escape(name)}: {v:.2f} %</title></rect>')
        parts.append(_text(x + step * 0.35, y - 3, f"{v:.1f}", size=9))
        lx, ly = x + step * 0.35, top + plot_h + 10
        parts.append(_text(lx, ly, name, size=10, anchor="end",
                           extra=f' transform="rotate(-40 {_f(lx)} {_f(ly)})"'))
    if miou is not None:
        y = y_of(miou)
        parts.append(f'<line x1="{left}" y1="{_f(y)}" x2="{width - right}" y2="{_f(y)}" stroke="#222" '
                     f'stroke-dasharray="5 3"/>')
        # the legend of the dashed line sits in the top-right corner, clear of the bars' value labels
        lx = width - right - 110
        parts.append(f'<line x1="{lx}" y1="{top + 8}" x2="{lx + 22}" y2="{top + 8}" stroke="#222" '
                     f'stroke-dasharray="5 3"/>')
        parts.append(_text(lx + 28, top + 12, f"mIoU {miou:.2f}", size=10, anchor="start"))
    parts.append(f'<line x1="{left}" y1="{top + plot_h}" x2="{width - right}" y2="{top + plot_h}" stroke="#333"/>')
    parts.append("</svg>")
    return "\n".join(parts)


def _grouped_bars_svg(chart: ClassBarsChart) -> str:
    """Several entries' bars side by side per category, one series colour per entry, a legend on the right."""
    width, height = 760, 300
    left, right, top, bottom = 44, 180, 28, 72
    parts, y_of, plot_w, plot_h = _percent_axes(width, height, (left, right, top, bottom), chart.title,
                                                left + (width - left - right) / 2, chart.y_label)
    step = plot_w / max(1, len(chart.categories))
    bar = step * 0.8 / max(1, len(chart.entries))
    for i, (key, name) in enumerate(zip(chart.categories, chart.labels, strict=True)):
        for j, (label, values) in enumerate(chart.entries):
            x, y = left + step * i + step * 0.1 + bar * j, y_of(values[key])
            parts.append(f'<rect x="{_f(x)}" y="{_f(y)}" width="{_f(bar)}" height="{_f(top + plot_h - y)}" '
                         f'fill="{series_colour(j)}"><title>{escape(label)}, {escape(name)}: '
                         f"{values[key]:.2f} %</title></rect>")
        lx, ly = left + step * i + step * 0.5, top + plot_h + 10
        parts.append(_text(lx, ly, name, size=10, anchor="end", extra=f' transform="rotate(-40 {_f(lx)} {_f(ly)})"'))
    for j, (label, _) in enumerate(chart.entries):
        ly = top + 8 + 16 * j
        parts.append(f'<rect x="{left + plot_w + 12}" y="{ly - 8}" width="10" height="10" fill="{series_colour(j)}"/>')
        short = label if len(label) <= 26 else label[:25] + "…"
        parts.append(_text(left + plot_w + 28, ly + 1, short, size=10, anchor="start"))
    parts.append(f'<line x1="{left}" y1="{top + plot_h}" x2="{left + plot_w}" y2="{top + plot_h}" stroke="#333"/>')
    parts.append("</svg>")
    return "\n".join(parts)


def per_class_bars_svg(values: dict[str, float], *, title: str, miou: float | None = None) -> str:
    """One entry's bars (``values``: class name -> IoU in %) with a dashed mIoU line at ``miou`` (in %)."""
    names = tuple(values)
    return class_bars_svg(ClassBarsChart(title=title, categories=names, labels=names, entries=(("", values),),
                                         reference=miou))


def _blue(fraction: float) -> str:
    """White (0) to dark blue (1), linear in RGB."""
    f = max(0.0, min(1.0, fraction))
    low, high = (255, 255, 255), (8, 48, 107)
    return hex_colour(tuple(round(a + (b - a) * f) for a, b in zip(low, high, strict=True)))  # type: ignore[arg-type]


def _colour_scale(x: float, y: float, width: float, steps: int = 10) -> list[str]:
    """The heatmap's legend: ``steps`` swatches from 0 % to 100 % of a ground-truth row, labelled."""
    swatch = width / steps
    parts = [_text(x - 6, y + 11, "share of row", size=10, anchor="end")]
    for i in range(steps):
        centre = (i + 0.5) / steps
        parts.append(f'<rect class="scale" x="{_f(x + i * swatch)}" y="{_f(y)}" width="{_f(swatch)}" height="14" '
                     f'fill="{_blue(centre)}" stroke="#999" stroke-width="0.5"/>')
    for value in (0, 50, 100):
        parts.append(_text(x + width * value / 100, y + 27, f"{value} %", size=10))
    return parts


def confusion_heatmap_svg(cm: np.ndarray | Sequence[Sequence[int]], class_names: Sequence[str], *,
                          title: str) -> str:
    """Row-normalised confusion matrix: cell (g, p) = % of the voxels of ground-truth class g predicted as p.

    Rows = ground truth, columns = prediction (as the result schema's ``confusion_matrix``); each cell's
    tooltip gives the voxel count. Rows without ground-truth voxels are drawn grey ("absent").
    """
    m = np.asarray(cm, dtype=np.int64)
    n = m.shape[0]
    cell = 34
    left, top = 96, 40
    legend_h = 34  # the colour scale under the class labels
    size_w, size_h = left + n * cell + 16, top + n * cell + 62 + legend_h
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" class="chart" viewBox="0 0 {size_w} {size_h}" '
             f'width="{size_w}" height="{size_h}" role="img" aria-label="{escape(title)}">',
             _text(size_w / 2, 16, title, size=13, extra=' font-weight="bold"'),
             _text(left + n * cell / 2, 32, "predicted class (columns)", size=10)]
    for g in range(n):
        total = int(m[g].sum())
        y = top + g * cell
        parts.append(_text(left - 6, y + cell / 2 + 4, class_names[g], size=10, anchor="end"))
        for p in range(n):
            x = left + p * cell
            count = int(m[g, p])
            if total == 0:
                fill, label, tip = "#e6e6e6", "", f"GT {class_names[g]}: absent"
            else:
                share = count / total
                fill = _blue(share)
                label = f"{100 * share:.0f}" if count else ""
                tip = f"GT {class_names[g]} -> predicted {class_names[p]}: {count} voxels ({100 * share:.2f} %)"
            stroke = ' stroke="#000" stroke-width="1.5"' if g == p else ' stroke="#fff" stroke-width="0.5"'
            parts.append(f'<rect x="{x}" y="{y}" width="{cell}" height="{cell}" fill="{fill}"{stroke}>'
                         f"<title>{escape(tip)}</title></rect>")
            if label:
                colour = "#fff" if total and count / total > 0.55 else "#111"
                parts.append(_text(x + cell / 2, y + cell / 2 + 4, label, size=10, extra=f' fill="{colour}"'))
    for p in range(n):
        lx, ly = left + p * cell + cell / 2, top + n * cell + 8
        parts.append(_text(lx, ly, class_names[p], size=10, anchor="end",
                           extra=f' transform="rotate(-50 {_f(lx)} {_f(ly)})"'))
    parts.append(_text(10, top + n * cell / 2, "ground truth (rows)", size=10,
                       extra=f' transform="rotate(-90 10 {_f(top + n * cell / 2)})"'))
    parts.extend(_colour_scale(left, top + n * cell + 62, n * cell))
    parts.append("</svg>")
    return "\n".join(parts)


def scaling_svg(chart: ScalingChart) -> str:
    """Log-scale training fraction against mIoU (solid, circles) and IoU (dashed, squares), one colour per
    method, a tooltip on every point; the y axis ends at the next multiple of 10 above the best score."""
    series, title = chart.series, chart.title
    width, height = 820, 330
    left, right, top, bottom = 48, 330, 28, 48
    plot_w, plot_h = width - left - right, height - top - bottom
    fractions = sorted({f for points in series.values() for f, _, _ in points})
    lo, hi = math.log10(min(fractions)), math.log10(max(fractions))
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    pad = 0.06 * (hi - lo)
    # the y axis ends at the next multiple of 10 above the best score (at most 100), so low curves stay legible
    best = max((v for points in series.values() for _, u, m in points for v in (u, m) if v is not None), default=0.0)
    y_max = min(100.0, 10.0 * math.floor(best / 10.0) + 10.0)
    y_step = 20 if y_max > 50 else (10 if y_max > 20 else 5)

    def x_of(f: float) -> float:
        return left + plot_w * (math.log10(f) - lo + pad) / (hi - lo + 2 * pad)

    def y_of(v: float) -> float:
        return top + plot_h * (1.0 - max(0.0, min(y_max, v)) / y_max)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" class="chart" viewBox="0 0 {width} {height}" '
             f'width="{width}" height="{height}" role="img" aria-label="{escape(title)}">',
             _text(left, 16, title, size=13, anchor="start", extra=' font-weight="bold"')]
    for tick in range(0, int(y_max) + 1, y_step):
        y = y_of(tick)
        parts.append(f'<line x1="{left}" y1="{_f(y)}" x2="{left + plot_w}" y2="{_f(y)}" stroke="#ddd"/>')
        parts.append(_text(left - 6, y + 4, str(tick), size=10, anchor="end"))
    for f in fractions:
        x = x_of(f)
        parts.append(f'<line x1="{_f(x)}" y1="{top}" x2="{_f(x)}" y2="{top + plot_h}" stroke="#eee"/>')
        parts.append(_text(x, top + plot_h + 16, f"{100 * f:g} %", size=10))
    parts.append(_text(left + plot_w / 2, height - 8, chart.x_label, size=11))
    parts.append(_text(12, top + plot_h / 2, chart.y_label, size=11,
                       extra=f' transform="rotate(-90 12 {_f(top + plot_h / 2)})"'))
    parts.append(f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="none" stroke="#333"/>')
    legend_y = top + 6
    for i, (label, points) in enumerate(series.items()):
        colour = series_colour(i)
        for key, dash, marker in (("miou", "", "circle"), ("iou", ' stroke-dasharray="6 4"', "square")):
            pts = [(x_of(f), y_of(m if key == "miou" else u)) for f, u, m in points
                   if (m if key == "miou" else u) is not None]
            if not pts:
                continue
            path = " ".join(f"{_f(x)},{_f(y)}" for x, y in pts)
            parts.append(f'<polyline points="{path}" fill="none" stroke="{colour}" stroke-width="2"{dash}/>')
            for (x, y), (f, u, m) in zip(pts, [p for p in points if (p[2] if key == "miou" else p[1]) is not None],
                                         strict=True):
                value = m if key == "miou" else u
                tip = f"{label}, {100 * f:g} % data: {'mIoU' if key == 'miou' else 'IoU'} {value:.2f}"
                shape = (f'<circle cx="{_f(x)}" cy="{_f(y)}" r="4" fill="{colour}">' if marker == "circle" else
                         f'<rect x="{_f(x - 3.5)}" y="{_f(y - 3.5)}" width="7" height="7" fill="#fff" '
                         f'stroke="{colour}" stroke-width="2">')
                parts.append(f"{shape}<title>{escape(tip)}</title></{marker if marker == 'circle' else 'rect'}>")
            lx = left + plot_w + 14
            parts.append(f'<line x1="{lx}" y1="{_f(legend_y)}" x2="{lx + 22}" y2="{_f(legend_y)}" '
                         f'stroke="{colour}" stroke-width="2"{dash}/>')
            short = label if len(label) <= 48 else label[:47] + "…"
            parts.append(_text(lx + 28, legend_y + 4, f"{short} {'mIoU' if key == 'miou' else 'IoU'}", size=10,
                               anchor="start"))
            legend_y += 16
    parts.append("</svg>")
    return "\n".join(parts)


def data_scaling_svg(series: dict[str, list[tuple[float, float | None, float]]], *, title: str) -> str:
    """:func:`scaling_svg` of ``series`` (label -> ``[(fraction, IoU % or None, mIoU %), ...]``, sorted)."""
    return scaling_svg(ScalingChart(title=title, series=series))


def to_svg(chart: ClassBarsChart | ScalingChart) -> str:
    """The chart as SVG text."""
    return class_bars_svg(chart) if isinstance(chart, ClassBarsChart) else scaling_svg(chart)


__all__ = [
    "class_bars_svg", "class_colour", "confusion_heatmap_svg", "data_scaling_svg", "hex_colour",
    "per_class_bars_svg", "scaling_svg", "to_svg",
]
