"""The contract a baseline builds on to run under ``occbench run-baseline`` (torch-free).

A baseline package declares an entry point in the group ``occbench.baselines`` (:data:`BASELINES`) whose target
fulfils :class:`BaselineSpec`; its ``run(options)`` uses what this package exports, and nothing else of
occbench beyond ``occbench.__all__``, :mod:`occbench.errors`, :mod:`occbench.labels`, :mod:`occbench.geometry`
and, for torch code, :mod:`occbench.integrations` (``tests/test_import_graph.py`` holds the baselines to it):

* :mod:`occbench.runs.api`: :class:`RunOptions`, :class:`ExtraOption`, :class:`BaselineSpec`, the registry,
  :class:`RankStopped` (a rank that ends quietly because another failed);
* :mod:`occbench.runs.threads`: the thread policy (:class:`ThreadGovernor`, :class:`CpuSampler`) and the CPU
  DataLoader workers it leaves room for (:func:`cpu_loader_workers`);
* :mod:`occbench.runs.frames`: the data of a run (:func:`open_data`, under ``--protocol``), its training frames
  (:func:`select_fraction`, :func:`find_empty_frames`) and their digest;
* :mod:`occbench.runs.folders`: the run folder (:func:`run_folder_lock`, ``.predictions.partial``);
* :mod:`occbench.runs.scoring`: :func:`score_run`, scoring the predictions as ``occbench eval --ci`` does;
* :mod:`occbench.runs.cache`: the derived-tensor cache's folder, size bound and least-recently-used pruning
  (``occbench data cache --prune``), the estimate a run announces;
* the writers a run uses: :class:`SubmissionWriter` (predictions), :func:`atomic_write_bytes` (checkpoints),
  :func:`replace_dir`.
"""

from __future__ import annotations

from occbench._lazy import exports_on_first_use

#: the contract's names, each imported from its module on first use (``occbench run-baseline --help`` stays light)
__getattr__ = exports_on_first_use(__name__, {
    "BASELINES": "occbench.runs.api",
    "BaselineSpec": "occbench.runs.api",
    "CpuSampler": "occbench.runs.threads",
    "ENTRY_POINT_GROUP": "occbench.runs.api",
    "ExtraOption": "occbench.runs.api",
    "FRACTION_UNITS": "occbench.runs.frames",
    "PARTIAL_PREDICTIONS": "occbench.runs.folders",
    "RESULT_FILE": "occbench.runs.scoring",
    "RUN_LOCK_FILE": "occbench.runs.folders",
    "RankStopped": "occbench.runs.api",
    "RunOptions": "occbench.runs.api",
    "SubmissionWriter": "occbench.submissions.writer",
    "ThreadGovernor": "occbench.runs.threads",
    "atomic_write_bytes": "occbench.io.outputs",
    "available_baselines": "occbench.runs.api",
    "check_overrides": "occbench.runs.api",
    "cpu_loader_workers": "occbench.runs.threads",
    "explicit_threads": "occbench.runs.threads",
    "find_empty_frames": "occbench.runs.frames",
    "frame_is_empty": "occbench.runs.frames",
    "load_baseline": "occbench.runs.api",
    "open_data": "occbench.runs.frames",
    "parse_overrides": "occbench.runs.api",
    "prepare_run_folder": "occbench.runs.folders",
    "publish_predictions": "occbench.runs.folders",
    "replace_dir": "occbench.io.outputs",
    "run_folder_lock": "occbench.runs.folders",
    "score_run": "occbench.runs.scoring",
    "select_fraction": "occbench.runs.frames",
    "training_data_digest": "occbench.runs.frames",
})

__all__ = [
    "BASELINES", "ENTRY_POINT_GROUP", "FRACTION_UNITS", "PARTIAL_PREDICTIONS", "RESULT_FILE", "RUN_LOCK_FILE",
    "BaselineSpec", "CpuSampler", "ExtraOption", "RankStopped", "RunOptions", "SubmissionWriter", "ThreadGovernor",
    "atomic_write_bytes", "available_baselines", "check_overrides", "cpu_loader_workers", "explicit_threads",
    "find_empty_frames",
    "frame_is_empty", "load_baseline", "open_data", "parse_overrides", "prepare_run_folder", "publish_predictions",
    "replace_dir", "run_folder_lock", "score_run", "select_fraction", "training_data_digest",
]
