"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.protocols`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "MAX_GRID_VOXELS": "occbench.protocols",
    "MAX_PROTOCOL_BYTES": "occbench.protocols",
    "Protocol": "occbench.protocols",
    "SEMANTIC_FIELDS": "occbench.protocols",
    "SplitSpec": "occbench.protocols",
    "UnknownPolicy": "occbench.protocols",
    "fingerprint_from_fields": "occbench.protocols",
    "fingerprint_v1": "occbench.protocols",
    "frame_list_hash": "occbench.protocols",
    "list_protocols": "occbench.protocols",
    "load_protocol": "occbench.protocols",
    "parse_protocol": "occbench.protocols",
    "protocol_identity_hash": "occbench.protocols",
    "protocols_for_dataset": "occbench.protocols",
    "split_path_problem": "occbench.protocols",
})
