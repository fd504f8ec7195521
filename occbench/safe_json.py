"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.io.safe_json`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "MAX_JSON_BYTES": "occbench.io.safe_json",
    "MAX_JSON_DEPTH": "occbench.io.safe_json",
    "load_json_file": "occbench.io.safe_json",
    "loads_json": "occbench.io.safe_json",
})
