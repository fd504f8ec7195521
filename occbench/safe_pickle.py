"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.io.safe_pickle`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "DEFAULT_BUDGET": "occbench.io.safe_pickle",
    "PickleBudget": "occbench.io.safe_pickle",
    "safe_load": "occbench.io.safe_pickle",
    "safe_loads": "occbench.io.safe_pickle",
})
