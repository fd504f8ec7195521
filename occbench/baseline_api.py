"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.runs`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "BaselineSpec": "occbench.runs",
    "ENTRY_POINT_GROUP": "occbench.runs",
    "ExtraOption": "occbench.runs",
    "RunOptions": "occbench.runs",
    "available_baselines": "occbench.runs",
    "check_overrides": "occbench.runs",
    "load_baseline": "occbench.runs",
    "parse_overrides": "occbench.runs",
})
