"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.testing`,
:mod:`occbench.testing.mocks`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "IMITATED_PROTOCOLS": "occbench.testing",
    "MockBenchmark": "occbench.testing",
    "MockKind": "occbench.testing.mocks",
    "MockReader": "occbench.testing",
    "STORED_GRID": "occbench.testing",
    "make_mock_benchmark": "occbench.testing",
    "mock_dataset_registered": "occbench.testing",
    "mock_frame_ids": "occbench.testing",
    "mock_predictions": "occbench.testing",
    "mock_target": "occbench.testing",
    "register_mock_dataset": "occbench.testing",
})
