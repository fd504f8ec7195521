"""The charts of occbench, each specified once and drawn two ways: PNG (matplotlib, headless Agg canvas: ``occbench
report --plot-dir``) and SVG (text written by hand, a pure function of the numbers: the leaderboard site,
:mod:`occbench.reporting.svg`).

* :class:`ClassBarsChart`: per-class IoU in % (0..100), the classes in the ISO paper's colours; one entry's bars
  with a dashed mIoU line (an entry page), or several entries side by side (a report);
* :class:`ScalingChart`: training-data fraction (log scale) against mIoU (solid, circles) and IoU (dashed,
  squares), one colour per method (the ISO paper's data-scaling table, drawn).

A specification holds what the chart shows (title, axis labels, values, colours); each renderer decides only
how to lay it out.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from occbench.labels import CLASS_COLORS, CLASS_NAMES

#: series colours (colour-blind-safe; the i-th series takes ``SERIES_COLOURS[i % 8]``)
SERIES_COLOURS: tuple[str, ...] = ("#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3",
                                   "#8c8c8c")
IOU_AXIS = "IoU (%)"
SCORE_AXIS = "score (%)"
SCALING_AXIS = "training data (% of the train split, log scale)"


def series_colour(index: int) -> str:
    """The colour of the ``index``-th series."""
    return SERIES_COLOURS[index % len(SERIES_COLOURS)]


def class_rgb(name: str) -> tuple[int, int, int] | None:
    """The ISO paper's colour of a class (``occbench.labels.CLASS_COLORS``), None for a name that is no class."""
    return CLASS_COLORS[CLASS_NAMES.index(name)] if name in CLASS_NAMES else None


@dataclass(frozen=True)
class ClassBarsChart:
    """Per-class IoU bars in % (0..100).

    Attributes:
        title: the chart's title.
        categories: the bars' keys (class names; a report adds ``miou``), in order.
        labels: what each category is called on the axis (``mIoU`` for ``miou``).
        entries: ``(label, {category: IoU %})`` of each entry; one entry is drawn in the classes' colours.
        reference: a dashed line at this value (the entry's mIoU, in %), or None.
    """

    title: str
    categories: tuple[str, ...]
    labels: tuple[str, ...]
    entries: tuple[tuple[str, Mapping[str, float]], ...]
    reference: float | None = None
    y_label: str = IOU_AXIS


@dataclass(frozen=True)
class ScalingChart:
    """Training fraction against mIoU and IoU: ``series`` maps a method's label to its points
    ``[(fraction in (0, 1], IoU % or None, mIoU %), ...]``, sorted by fraction."""

    title: str
    series: Mapping[str, Sequence[tuple[float, float | None, float]]]
    x_label: str = SCALING_AXIS
    y_label: str = SCORE_AXIS


# ----------------------------------------------------------------------------------------------- PNG


def _figure(width: float, height: float) -> Any:
    # the object-oriented API with an Agg canvas: no pyplot, no display, no global state; matplotlib is imported
    # here, on first use, since it costs ~0.5 s that the commands drawing nothing skip
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def class_bars_png(chart: ClassBarsChart) -> bytes:
    """Grouped bars, one bar colour per entry; class names on the axis in their (darkened) colour."""
    import numpy as np

    keys, entries = chart.categories, chart.entries
    fig = _figure(max(8.0, 0.9 * len(keys) + 0.25 * len(entries) * len(keys) / 3), 4.6)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(keys))
    width = 0.8 / max(1, len(entries))
    for i, (label, values) in enumerate(entries):
        ax.bar(x - 0.4 + width * (i + 0.5), [values[k] for k in keys], width, label=label, color=series_colour(i))
    ax.set_xticks(x)
    ax.set_xticklabels(list(chart.labels), rotation=45, ha="right")
    for tick, key in zip(ax.get_xticklabels(), keys, strict=True):
        rgb = class_rgb(key)
        if rgb is not None:
            tick.set_color(tuple(c / 255 * 0.8 for c in rgb))  # darkened: light colours stay readable
            tick.set_fontweight("bold")
    ax.set_ylabel(chart.y_label)
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(chart.title)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return _png(fig)


def scaling_png(chart: ScalingChart) -> bytes:
    """Log-scale training fraction against mIoU (solid) and IoU (dashed), 0..100 %."""
    fig = _figure(6.4, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    for i, (label, points) in enumerate(chart.series.items()):
        xs = [100 * f for f, _, _ in points]
        c = series_colour(i)
        ax.plot(xs, [m for _, _, m in points], "-o", color=c, label=f"{label} mIoU")
        ax.plot(xs, [u for _, u, _ in points], "--s", color=c, label=f"{label} IoU")
    ax.set_xscale("log")
    ticks = sorted({100 * f for points in chart.series.values() for f, _, _ in points})
    ax.set_xticks(ticks)
    ax.set_xticklabels([f"{t:g} %" for t in ticks])
    ax.minorticks_off()
    ax.set_xlabel(chart.x_label)
    ax.set_ylabel(chart.y_label)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3, which="both")
    ax.set_title(chart.title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def to_png(chart: ClassBarsChart | ScalingChart) -> bytes:
    """The chart as PNG bytes."""
    return class_bars_png(chart) if isinstance(chart, ClassBarsChart) else scaling_png(chart)


__all__ = [
    "IOU_AXIS", "SCALING_AXIS", "SCORE_AXIS", "SERIES_COLOURS", "ClassBarsChart", "ScalingChart", "class_bars_png",
    "class_rgb", "scaling_png", "series_colour", "to_png",
]
