"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.reporting.render`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "BACKGROUND": "occbench.reporting.render",
    "EDGE_SHADE": "occbench.reporting.render",
    "EDGE_WIDTH": "occbench.reporting.render",
    "FACE_SHADE": "occbench.reporting.render",
    "PALETTE": "occbench.reporting.render",
    "camera_basis": "occbench.reporting.render",
    "camera_facing_azimuth": "occbench.reporting.render",
    "compose_png": "occbench.reporting.render",
    "render_frame_png": "occbench.reporting.render",
    "render_grids_png": "occbench.reporting.render",
    "render_voxels": "occbench.reporting.render",
    "to_world_order": "occbench.reporting.render",
    "visible_voxels": "occbench.reporting.render",
})
