"""The end of every baseline run: score its predictions as ``occbench eval --ci`` does and write ``results.json``.

A baseline writes its predictions of the evaluation split into ``<out>/.predictions.partial`` (a
:class:`occbench.submissions.SubmissionWriter`), then calls :func:`score_run`, which publishes them as
``<out>/predictions`` (:func:`occbench.runs.folders.publish_predictions`), scores them under the run's protocol
(:func:`occbench.evaluation.score.evaluate`, ``partial=True``: a small root scores what it holds, the result
says so), adds the scene bootstrap intervals (:func:`occbench.stats.add_confidence_intervals`, 10,000
resamples, seed 0) when the split has two scenes at least, records the run under ``extra`` and writes
``<out>/results.json`` atomically.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from occbench.evaluation.score import evaluate
from occbench.protocols import Protocol
from occbench.result_schema import Result
from occbench.results import write_result
from occbench.runs.folders import publish_predictions
from occbench.stats import add_confidence_intervals

#: the file a run writes its result to, inside its ``--out`` folder
RESULT_FILE = "results.json"


def score_run(out_dir: Path, *, dataset: str, split: str, data_root: Path, protocol: Protocol,
              extra: Callable[[], Mapping[str, Any]]) -> Result:
    """Publish, score and record the predictions of one run (module docstring); returns the result.

    ``extra()`` gives the result's ``extra`` field (the run's settings, training report, timings), called once
    the predictions are scored, so that its timings include the scoring.
    """
    pred_dir = publish_predictions(out_dir)
    result = evaluate(pred_dir, split=split, dataset=dataset, data_root=data_root, protocols=protocol.name,
                      partial=True)[0]
    # scene-level intervals need two scenes at least (a one-frame NYUv2 test set has one)
    if len(set(result["per_frame"]["scene_ids"])) >= 2:
        add_confidence_intervals(result)
    result["extra"] = dict(extra())
    write_result(result, out_dir / RESULT_FILE)
    return result


__all__ = ["RESULT_FILE", "score_run"]
