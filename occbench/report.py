"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.reporting.report`,
:mod:`occbench.reporting.text`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "COLUMNS": "occbench.reporting.report",
    "PLOT_FILES": "occbench.reporting.report",
    "ReportEntry": "occbench.reporting.report",
    "SEMANTIC": "occbench.reporting.report",
    "check_comparable": "occbench.reporting.report",
    "comparison_table": "occbench.reporting.report",
    "data_scaling_png": "occbench.reporting.report",
    "escape_markdown_cell": "occbench.reporting.text",
    "load_report_entries": "occbench.reporting.report",
    "meta_beside": "occbench.reporting.report",
    "per_class_bars_png": "occbench.reporting.report",
    "report_inputs": "occbench.reporting.report",
    "scaling_series": "occbench.reporting.report",
    "write_plots": "occbench.reporting.report",
})
