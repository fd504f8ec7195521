"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.evaluation`,
:mod:`occbench.evaluation.choose`, :mod:`occbench.evaluation.score`, :mod:`occbench.evaluation.verify`,
:mod:`occbench.stats`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "AXIS_CHECK_FRAMES": "occbench.evaluation.score",
    "DatasetChoice": "occbench.evaluation",
    "ProgressFn": "occbench.evaluation.score",
    "add_confidence_intervals": "occbench.stats",
    "check_declared_dataset": "occbench.evaluation.choose",
    "check_declared_protocols": "occbench.evaluation.choose",
    "declared_where": "occbench.evaluation.choose",
    "evaluate": "occbench.evaluation",
    "ground_truth_problems": "occbench.evaluation.verify:result_ground_truth_problems",
    "guess_dataset": "occbench.evaluation",
    "infer_dataset": "occbench.evaluation",
    "load_protocol_for_result": "occbench.evaluation",
    "merge_results": "occbench.evaluation",
    "ordered_map": "occbench.evaluation.score",
    "resolve_protocols": "occbench.evaluation",
    "validate": "occbench.evaluation",
})
