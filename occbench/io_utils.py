"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.io.outputs`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "atomic_write_bytes": "occbench.io.outputs",
    "atomic_write_text": "occbench.io.outputs",
    "check_output_dir": "occbench.io.outputs",
    "check_output_path": "occbench.io.outputs",
    "check_output_paths": "occbench.io.outputs",
    "default_dir_mode": "occbench.io.outputs",
    "default_file_mode": "occbench.io.outputs",
    "is_inside": "occbench.io.outputs",
    "output_path_problems": "occbench.io.outputs",
    "replace_dir": "occbench.io.outputs",
    "resolves_below": "occbench.io.outputs",
})
