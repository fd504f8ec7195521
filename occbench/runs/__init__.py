"""The contract a baseline builds on to run under ``occbench run-baseline`` (torch-free).

A baseline package declares an entry point in the group ``occbench.baselines`` (:data:`BASELINES`) whose target
fulfils :class:`BaselineSpec`; its ``run(options)`` uses what this package exports, and nothing else of
occbench beyond ``occbench.__all__``, :mod:`occbench.errors`, :mod:`occbench.labels`, :mod:`occbench.geometry`
and, for torch code, :mod:`occbench.integrations` (``tests/test_import_graph.py`` holds the baselines to it):

* :mod:`occbench.runs.api`: :class:`RunOptions`, :class:`ExtraOption`, :class:`BaselineSpec`, the registry;
* :mod:`occbench.runs.threads`: the thread policy (:class:`ThreadGovernor`, :class:`CpuSampler`);
* :mod:`occbench.runs.frames`: the data of a run (:func:`open_data`), its training frames
  (:func:`select_fraction`, :func:`find_empty_frames`) and their digest;
* :mod:`occbench.runs.folders`: the run folder (:func:`run_folder_lock`, ``.predictions.partial``);
* :mod:`occbench.runs.scoring`: :func:`score_run`, scoring the predictions as ``occbench eval --ci`` does;
* the writers a run uses: :class:`SubmissionWriter` (predictions), :func:`atomic_write_bytes` (checkpoints),
  :func:`replace_dir`.
"""

from __future__ import annotations

from occbench.io.outputs import atomic_write_bytes, replace_dir
from occbench.runs.api import (
    BASELINES,
    ENTRY_POINT_GROUP,
    BaselineSpec,
    ExtraOption,
    RunOptions,
    available_baselines,
    check_overrides,
    load_baseline,
    parse_overrides,
)
from occbench.runs.folders import (
    PARTIAL_PREDICTIONS,
    RUN_LOCK_FILE,
    prepare_run_folder,
    publish_predictions,
    run_folder_lock,
)
from occbench.runs.frames import (
    FRACTION_UNITS,
    find_empty_frames,
    frame_is_empty,
    open_data,
    select_fraction,
    training_data_digest,
)
from occbench.runs.scoring import RESULT_FILE, score_run
from occbench.runs.threads import CpuSampler, ThreadGovernor, explicit_threads
from occbench.submissions.writer import SubmissionWriter

__all__ = [
    "BASELINES", "ENTRY_POINT_GROUP", "FRACTION_UNITS", "PARTIAL_PREDICTIONS", "RESULT_FILE", "RUN_LOCK_FILE",
    "BaselineSpec", "CpuSampler", "ExtraOption", "RunOptions", "SubmissionWriter", "ThreadGovernor",
    "atomic_write_bytes", "available_baselines", "check_overrides", "explicit_threads", "find_empty_frames",
    "frame_is_empty", "load_baseline", "open_data", "parse_overrides", "prepare_run_folder", "publish_predictions",
    "replace_dir", "run_folder_lock", "score_run", "select_fraction", "training_data_digest",
]
