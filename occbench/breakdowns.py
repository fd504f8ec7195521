"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.evaluation`,
:mod:`occbench.evaluation.breakdowns`, :mod:`occbench.reporting.text`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "BreakdownAccumulator": "occbench.evaluation",
    "DEFAULT_DISTANCE_EDGES_M": "occbench.evaluation.breakdowns",
    "DEFAULT_HEIGHT_EDGES_M": "occbench.evaluation.breakdowns",
    "DEFAULT_ROOM_EDGES_M2": "occbench.evaluation.breakdowns",
    "VISIBILITY_GROUPS": "occbench.evaluation.breakdowns",
    "band_names": "occbench.evaluation.breakdowns",
    "format_breakdowns": "occbench.reporting.text",
    "merge_breakdowns": "occbench.evaluation",
    "miou_present": "occbench.evaluation.breakdowns",
})
