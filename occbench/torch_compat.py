"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to
:mod:`occbench.integrations.torch_compat`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "import_beside_cpu_torch": "occbench.integrations.torch_compat",
})
