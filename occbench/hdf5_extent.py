"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to
:mod:`occbench.submissions.hdf5_extent`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "ExtentUnknown": "occbench.submissions.hdf5_extent",
    "FileLayout": "occbench.submissions.hdf5_extent",
    "MAX_CONTINUATIONS": "occbench.submissions.hdf5_extent",
    "MAX_HEADER_BYTES": "occbench.submissions.hdf5_extent",
    "MAX_NAME_HEAP_BYTES": "occbench.submissions.hdf5_extent",
    "MAX_OBJECT_HEADER_BYTES": "occbench.submissions.hdf5_extent",
    "Message": "occbench.submissions.hdf5_extent",
    "VlenExtent": "occbench.submissions.hdf5_extent",
    "object_problems": "occbench.submissions.hdf5_extent",
    "read_layout": "occbench.submissions.hdf5_extent",
    "root_vlen_attribute_extent": "occbench.submissions.hdf5_extent",
    "vlen_attribute_extent": "occbench.submissions.hdf5_extent",
})
