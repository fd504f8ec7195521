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

from occbench.evaluation.breakdowns import BreakdownAccumulator, merge_breakdowns
from occbench.evaluation.choose import DatasetChoice, guess_dataset, infer_dataset, open_reader, resolve_protocols
from occbench.evaluation.diagnostics import AxisOrderCheck
from occbench.evaluation.merge import merge_results
from occbench.evaluation.score import evaluate
from occbench.evaluation.validate import validate
from occbench.evaluation.verify import load_protocol_for_result, result_ground_truth_problems

__all__ = [
    "AxisOrderCheck", "BreakdownAccumulator", "DatasetChoice", "evaluate", "guess_dataset", "infer_dataset",
    "load_protocol_for_result", "merge_breakdowns", "merge_results", "open_reader", "resolve_protocols",
    "result_ground_truth_problems", "validate",
]
