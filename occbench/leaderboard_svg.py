"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.reporting.svg`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "SERIES_COLOURS": "occbench.reporting.svg",
    "class_colour": "occbench.reporting.svg",
    "confusion_heatmap_svg": "occbench.reporting.svg",
    "data_scaling_svg": "occbench.reporting.svg",
    "hex_colour": "occbench.reporting.svg",
    "per_class_bars_svg": "occbench.reporting.svg",
})
