"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.io.safe_io`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "file_kind": "occbench.io.safe_io",
    "open_regular": "occbench.io.safe_io",
    "os_reason": "occbench.io.safe_io",
    "read_fd": "occbench.io.safe_io",
    "read_regular": "occbench.io.safe_io",
    "require_regular": "occbench.io.safe_io",
})
