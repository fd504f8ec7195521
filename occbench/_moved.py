"""The module paths of occbench 0.1 that moved in 0.2, importable for one release (removed in occbench 0.3).

occbench 0.2 moved its flat modules into subpackages (``occbench.submission`` -> :mod:`occbench.submissions`,
``occbench.evaluate`` -> :mod:`occbench.evaluation`, ``occbench.protocol`` -> :mod:`occbench.protocols`,
``occbench.torchmetrics`` -> :mod:`occbench.integrations.torchmetrics`, ...). :data:`MOVED_MODULES` lists, for
every old module, where each of its public names lives now; ``import occbench`` installs a finder
(:func:`install`) after the regular ones, so that ``import occbench.submission`` (a path no file answers any
more) gives a module whose every name forwards to its new home with a :class:`DeprecationWarning` naming it
(:func:`occbench._lazy.forward_to`; timm's pattern when ``timm.models.layers`` became ``timm.layers``).
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from types import ModuleType

from occbench._lazy import REMOVED_IN, forward_to

#: old module -> {public name: its new home ("module", or "module:new_name" for a renamed one)}
MOVED_MODULES: dict[str, dict[str, str]] = {
    "occbench.baseline_api": {
        "BaselineSpec": "occbench.runs",
        "ENTRY_POINT_GROUP": "occbench.runs",
        "ExtraOption": "occbench.runs",
        "RunOptions": "occbench.runs",
        "available_baselines": "occbench.runs",
        "check_overrides": "occbench.runs",
        "load_baseline": "occbench.runs",
        "parse_overrides": "occbench.runs",
    },
    "occbench.breakdowns": {
        "BreakdownAccumulator": "occbench.evaluation",
        "DEFAULT_DISTANCE_EDGES_M": "occbench.evaluation.breakdowns",
        "DEFAULT_HEIGHT_EDGES_M": "occbench.evaluation.breakdowns",
        "DEFAULT_ROOM_EDGES_M2": "occbench.evaluation.breakdowns",
        "VISIBILITY_GROUPS": "occbench.evaluation.breakdowns",
        "band_names": "occbench.evaluation.breakdowns",
        "format_breakdowns": "occbench.reporting.text",
        "merge_breakdowns": "occbench.evaluation",
        "miou_present": "occbench.evaluation.breakdowns",
    },
    "occbench.comparisons": {
        "CLAIM_SCORES": "occbench.leaderboard.comparisons",
        "COMPARISONS_FILE": "occbench.leaderboard.comparisons",
        "ComparisonRow": "occbench.leaderboard.comparisons",
        "ComparisonSpec": "occbench.leaderboard.comparisons",
        "ComparisonsFile": "occbench.leaderboard.comparisons",
        "MAX_N_RESAMPLES": "occbench.leaderboard.comparisons",
        "SCORE_LABELS": "occbench.leaderboard.comparisons",
        "SHOWN_SCORES": "occbench.leaderboard.comparisons",
        "ScoreDelta": "occbench.leaderboard.comparisons",
        "collect_comparisons": "occbench.leaderboard.comparisons",
        "comparison_head": "occbench.leaderboard.comparisons",
        "comparison_rows": "occbench.leaderboard.comparisons",
        "comparisons_intro": "occbench.leaderboard.comparisons",
        "entry_label": "occbench.leaderboard.comparisons",
        "load_comparisons": "occbench.leaderboard.comparisons",
        "render_comparisons": "occbench.leaderboard.comparisons",
        "score_lines": "occbench.leaderboard.comparisons",
    },
    "occbench.evaluate": {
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
    },
    "occbench.hdf5_extent": {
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
    },
    "occbench.io_utils": {
        "atomic_write_bytes": "occbench.io.outputs",
        "atomic_write_text": "occbench.io.outputs",
        "check_output_dir": "occbench.io.outputs",
        "check_output_path": "occbench.io.outputs",
        "check_output_paths": "occbench.io.outputs",
        "default_dir_mode": "occbench.io.outputs",
        "default_file_mode": "occbench.io.outputs",
        "is_inside": "occbench.io.outputs",
        "output_path_problems": "occbench.io.outputs",
        "replace_dir": "occbench.io.outputs",
        "resolves_below": "occbench.io.outputs",
    },
    "occbench.leaderboard_html": {
        "GENERATOR": "occbench.leaderboard.site",
        "SAFE_NAME": "occbench.leaderboard.site",
        "build_site": "occbench.leaderboard",
        "check_site": "occbench.leaderboard",
        "check_site_dir": "occbench.leaderboard.site",
        "entry_page_path": "occbench.leaderboard.site",
        "render_site": "occbench.leaderboard",
        "site_dir_problems": "occbench.leaderboard.site",
        "write_site": "occbench.leaderboard",
    },
    "occbench.leaderboard_svg": {
        "SERIES_COLOURS": "occbench.reporting.charts",
        "class_colour": "occbench.reporting.svg",
        "confusion_heatmap_svg": "occbench.reporting.svg",
        "data_scaling_svg": "occbench.reporting.svg",
        "hex_colour": "occbench.reporting.svg",
        "per_class_bars_svg": "occbench.reporting.svg",
    },
    "occbench.mocks": {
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
    },
    "occbench.protocol": {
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
    },
    "occbench.render": {
        "BACKGROUND": "occbench.reporting.render",
        "EDGE_SHADE": "occbench.reporting.render",
        "EDGE_WIDTH": "occbench.reporting.render",
        "FACE_SHADE": "occbench.reporting.render",
        "PALETTE": "occbench.reporting.render",
        "camera_basis": "occbench.reporting.render",
        "camera_facing_azimuth": "occbench.reporting.render",
        "compose_png": "occbench.reporting.render",
        "render_frame_png": "occbench.reporting.render",
        "render_grids_png": "occbench.reporting.render",
        "render_voxels": "occbench.reporting.render",
        "to_world_order": "occbench.reporting.render",
        "visible_voxels": "occbench.reporting.render",
    },
    "occbench.report": {
        "COLUMNS": "occbench.reporting.report",
        "PLOT_FILES": "occbench.reporting.report",
        "ReportEntry": "occbench.reporting.report",
        "SEMANTIC": "occbench.reporting.report",
        "check_comparable": "occbench.reporting.report",
        "comparison_table": "occbench.reporting.report",
        "data_scaling_png": "occbench.reporting.report",
        "escape_markdown_cell": "occbench.reporting.text",
        "load_report_entries": "occbench.reporting.report",
        "meta_beside": "occbench.reporting.report",
        "per_class_bars_png": "occbench.reporting.report",
        "report_inputs": "occbench.reporting.report",
        "scaling_series": "occbench.reporting.report",
        "write_plots": "occbench.reporting.report",
    },
    "occbench.safe_io": {
        "file_kind": "occbench.io.safe_io",
        "open_regular": "occbench.io.safe_io",
        "os_reason": "occbench.io.safe_io",
        "read_fd": "occbench.io.safe_io",
        "read_regular": "occbench.io.safe_io",
        "require_regular": "occbench.io.safe_io",
    },
    "occbench.safe_json": {
        "MAX_JSON_BYTES": "occbench.io.safe_json",
        "MAX_JSON_DEPTH": "occbench.io.safe_json",
        "load_json_file": "occbench.io.safe_json",
        "loads_json": "occbench.io.safe_json",
    },
    "occbench.safe_pickle": {
        "DEFAULT_BUDGET": "occbench.io.safe_pickle",
        "PickleBudget": "occbench.io.safe_pickle",
        "safe_load": "occbench.io.safe_pickle",
        "safe_loads": "occbench.io.safe_pickle",
    },
    "occbench.submission": {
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
    },
    "occbench.submission_meta": {
        "MAX_META_BYTES": "occbench.leaderboard.entries",
        "META_FILE": "occbench.leaderboard.entries",
        "REPORTED_FILE": "occbench.leaderboard.entries",
        "ReportedScores": "occbench.leaderboard.entries",
        "ReportedValue": "occbench.leaderboard.entries",
        "SEMANTIC_CLASSES": "occbench.leaderboard.entries",
        "SubmissionMeta": "occbench.leaderboard.entries",
        "list_entries": "occbench.leaderboard.entries",
        "load_meta": "occbench.leaderboard.entries",
        "load_reported": "occbench.leaderboard.entries",
        "parse_meta": "occbench.leaderboard.entries",
        "parse_reported": "occbench.leaderboard.entries",
    },
    "occbench.submit": {
        "EntryFiles": "occbench.leaderboard.submit",
        "FIELD_PROMPTS": "occbench.leaderboard.submit",
        "NONE_WORDS": "occbench.leaderboard.submit",
        "REQUIRED_FIELDS": "occbench.leaderboard.submit",
        "SLUG_MAX": "occbench.leaderboard.submit",
        "SLUG_PATTERN": "occbench.leaderboard.submit",
        "SubmitOutcome": "occbench.leaderboard.submit",
        "changed_rows": "occbench.leaderboard.markdown",
        "check_outputs": "occbench.leaderboard.submit",
        "derive_slug": "occbench.leaderboard.submit",
        "is_none": "occbench.leaderboard.submit",
        "missing_fields": "occbench.leaderboard.submit",
        "missing_message": "occbench.leaderboard.submit",
        "output_problems": "occbench.leaderboard.submit",
        "parse_scores_text": "occbench.leaderboard.submit",
        "prepare_reported": "occbench.leaderboard.submit",
        "prepare_reproduced": "occbench.leaderboard.submit",
        "protocol_registration_problems": "occbench.leaderboard.submit",
        "recorded_training_fraction": "occbench.leaderboard.submit",
        "reported_values": "occbench.leaderboard.submit",
        "slug_problems": "occbench.leaderboard.submit",
        "submit_entry": "occbench.leaderboard.submit",
    },
    "occbench.synth.preview": {
        "PANEL_H": "occbench.reporting.preview",
        "PANEL_W": "occbench.reporting.preview",
        "camera_label_view": "occbench.reporting.preview",
        "detect_dataset": "occbench.reporting.preview",
        "render_frame": "occbench.reporting.preview",
        "render_frame_png": "occbench.reporting.preview:preview_frame_png",
    },
    "occbench.threads": {
        "CpuSampler": "occbench.runs",
        "MIN_SAMPLE_S": "occbench.runs.threads",
        "THREAD_ENV_VARS": "occbench.runs.threads",
        "ThreadChoice": "occbench.runs.threads",
        "ThreadGovernor": "occbench.runs",
        "auto_threads": "occbench.runs.threads",
        "choose_threads": "occbench.runs.threads",
        "explicit_threads": "occbench.runs",
        "others_busy_from_samples": "occbench.runs.threads",
        "parse_thread_count": "occbench.runs.threads",
        "process_cpu_s": "occbench.runs.threads",
        "read_proc_stat": "occbench.runs.threads",
        "usable_cores": "occbench.runs.threads",
    },
    "occbench.torch_compat": {
        "import_beside_cpu_torch": "occbench.integrations.torch_compat",
    },
    "occbench.torchmetrics": {
        "Histogram": "occbench.integrations.torchmetrics",
        "MetricInputError": "occbench.integrations.torchmetrics",
        "SSCMetric": "occbench.integrations.torchmetrics",
        "SSCMetrics": "occbench.integrations.torchmetrics",
        "TargetGrid": "occbench.integrations.torchmetrics",
        "confusion_counts": "occbench.integrations.torchmetrics",
        "to_protocol_grid": "occbench.integrations.torchmetrics",
    },
}


class MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Answers the old module paths of :data:`MOVED_MODULES` (and nothing else) with forwarding modules."""

    def find_spec(self, fullname: str, path: object = None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED_MODULES:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return None  # the default module object

    def exec_module(self, module: ModuleType) -> None:
        homes = MOVED_MODULES[module.__name__]
        targets = ", ".join(sorted({home.partition(":")[0] for home in homes.values()}))
        module.__doc__ = (f"Deprecated since occbench 0.2 (removed in {REMOVED_IN}): the names of "
                          f"{module.__name__} moved to {targets}.")
        module.__getattr__ = forward_to(module.__name__, homes)  # type: ignore[method-assign]


def install() -> None:
    """Add :class:`MovedModuleFinder` after the regular finders, once (``import occbench`` calls it)."""
    if not any(isinstance(finder, MovedModuleFinder) for finder in sys.meta_path):
        sys.meta_path.append(MovedModuleFinder())


__all__ = ["MOVED_MODULES", "MovedModuleFinder", "install"]
