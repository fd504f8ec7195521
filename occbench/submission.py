"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.digests`,
:mod:`occbench.submissions`, :mod:`occbench.submissions.declared`, :mod:`occbench.submissions.sources`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "ARRAY_SUFFIXES": "occbench.submissions",
    "FrameSource": "occbench.submissions",
    "GRID_NAMES": "occbench.submissions.sources",
    "HDF5_SUFFIXES": "occbench.submissions",
    "MANIFEST_FILE": "occbench.submissions",
    "MAX_H5_CHUNKS": "occbench.submissions.sources",
    "MAX_ITEMSIZE": "occbench.submissions.sources",
    "MAX_LISTED_FRAMES": "occbench.submissions.sources",
    "MAX_MANIFEST_BYTES": "occbench.submissions.sources",
    "MAX_NDIM": "occbench.submissions.sources",
    "MAX_NPY_HEADER": "occbench.submissions.sources",
    "MAX_SHOWN_NUMBER": "occbench.submissions.declared",
    "MAX_SHOWN_SHAPE": "occbench.submissions.declared",
    "MAX_SUBMISSION_ENTRIES": "occbench.submissions.sources",
    "MAX_UNCHECKED_VOXELS": "occbench.submissions.sources",
    "NPZ_OVERHEAD": "occbench.submissions.sources",
    "OFFICIAL_PKL_FOLDER": "occbench.submissions.sources",
    "SourceKind": "occbench.submissions.sources",
    "Submission": "occbench.submissions",
    "SubmissionWriter": "occbench.submissions",
    "check_coverage": "occbench.submissions",
    "check_prediction": "occbench.submissions",
    "close_hdf5_handles": "occbench.submissions",
    "frame_digest": "occbench.digests",
    "frame_id_problem": "occbench.submissions",
    "load_array": "occbench.submissions",
    "normalise_prediction": "occbench.submissions",
    "open_submission": "occbench.submissions",
    "predictions_digest": "occbench.digests",
    "write_submission": "occbench.submissions",
})
