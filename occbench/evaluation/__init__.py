"""Scoring a submission against the ground truth of a split, under one or several protocols. Prints nothing.

* :mod:`.choose`: which dataset, protocols and ground-truth root (the person running it chooses; a manifest
  only declares);
* :mod:`.score`: :func:`evaluate`, one pass over the predictions and targets, one result per protocol;
* :mod:`.validate`: :func:`validate`, the same checks without scoring;
* :mod:`.merge`: :func:`merge_results`, shard results into the unsharded result, byte for byte;
* :mod:`.verify`: a result against the ground truth it claims (``gt_digest``);
* :mod:`.breakdowns`: scores by visibility, distance, height, room size and scene;
* :mod:`.diagnostics`: the axis-order check.
"""

from __future__ import annotations

from occbench._lazy import exports_on_first_use

#: the public names, each imported from its module on first use (a submodule import stays light)
_HOMES: dict[str, str] = {
    "AxisOrderCheck": "occbench.evaluation.diagnostics",
    "BreakdownAccumulator": "occbench.evaluation.breakdowns",
    "DatasetChoice": "occbench.evaluation.choose",
    "evaluate": "occbench.evaluation.score",
    "guess_dataset": "occbench.evaluation.choose",
    "infer_dataset": "occbench.evaluation.choose",
    "load_protocol_for_result": "occbench.evaluation.verify",
    "merge_breakdowns": "occbench.evaluation.breakdowns",
    "merge_results": "occbench.evaluation.merge",
    "open_reader": "occbench.evaluation.choose",
    "resolve_protocols": "occbench.evaluation.choose",
    "result_ground_truth_problems": "occbench.evaluation.verify",
    "validate": "occbench.evaluation.validate",
}

__getattr__ = exports_on_first_use(__name__, _HOMES)

__all__ = [
    "AxisOrderCheck", "BreakdownAccumulator", "DatasetChoice", "evaluate", "guess_dataset", "infer_dataset",
    "load_protocol_for_result", "merge_breakdowns", "merge_results", "open_reader", "resolve_protocols",
    "result_ground_truth_problems", "validate",
]
