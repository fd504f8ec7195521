"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.reporting.preview`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "PANEL_H": "occbench.reporting.preview",
    "PANEL_W": "occbench.reporting.preview",
    "camera_label_view": "occbench.reporting.preview",
    "detect_dataset": "occbench.reporting.preview",
    "render_frame": "occbench.reporting.preview",
    "render_frame_png": "occbench.reporting.preview:preview_frame_png",
})
