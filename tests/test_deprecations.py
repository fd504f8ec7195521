"""Old import paths of occbench 0.1 keep working for one release, each with a DeprecationWarning naming the new
home, and give the very object the new path gives (timm's pattern when ``timm.models.layers`` became
``timm.layers``)."""

from __future__ import annotations

import importlib
import re
import warnings

import pytest

#: (old module, name, new module, new name): the documented names of the issue, and one name of every other
#: moved module
MOVED: list[tuple[str, str, str, str]] = [
    ("occbench.submission", "write_submission", "occbench.submissions.writer", "write_submission"),
    ("occbench.submission", "open_submission", "occbench.submissions.scan", "open_submission"),
    ("occbench.submission", "predictions_digest", "occbench.digests", "predictions_digest"),
    ("occbench.evaluate", "evaluate", "occbench.evaluation.score", "evaluate"),
    ("occbench.evaluate", "merge_results", "occbench.evaluation.merge", "merge_results"),
    ("occbench.evaluate", "ground_truth_problems", "occbench.evaluation.verify", "result_ground_truth_problems"),
    ("occbench.protocol", "load_protocol", "occbench.protocols.registry", "load_protocol"),
    ("occbench.protocol", "Protocol", "occbench.protocols.spec", "Protocol"),
    ("occbench.baseline_api", "RunOptions", "occbench.runs.api", "RunOptions"),
    ("occbench.threads", "ThreadGovernor", "occbench.runs.threads", "ThreadGovernor"),
    ("occbench.mocks", "make_mock_benchmark", "occbench.testing.mocks", "make_mock_benchmark"),
    ("occbench.safe_pickle", "safe_load", "occbench.io.safe_pickle", "safe_load"),
    ("occbench.safe_json", "load_json_file", "occbench.io.safe_json", "load_json_file"),
    ("occbench.safe_io", "read_regular", "occbench.io.safe_io", "read_regular"),
    ("occbench.io_utils", "atomic_write_text", "occbench.io.outputs", "atomic_write_text"),
    ("occbench.breakdowns", "BreakdownAccumulator", "occbench.evaluation.breakdowns", "BreakdownAccumulator"),
    ("occbench.breakdowns", "format_breakdowns", "occbench.reporting.text", "format_breakdowns"),
    ("occbench.comparisons", "load_comparisons", "occbench.leaderboard.comparisons", "load_comparisons"),
    ("occbench.report", "escape_markdown_cell", "occbench.reporting.text", "escape_markdown_cell"),
    ("occbench.render", "render_voxels", "occbench.reporting.render", "render_voxels"),
    ("occbench.submission_meta", "load_meta", "occbench.leaderboard.entries", "load_meta"),
    ("occbench.submit", "submit_entry", "occbench.leaderboard.submit", "submit_entry"),
    ("occbench.hdf5_extent", "read_layout", "occbench.submissions.hdf5_extent", "read_layout"),
    ("occbench.leaderboard_html", "render_site", "occbench.leaderboard.site", "render_site"),
    ("occbench.leaderboard_svg", "per_class_bars_svg", "occbench.reporting.svg", "per_class_bars_svg"),
    ("occbench.stats", "AxisOrderCheck", "occbench.evaluation.diagnostics", "AxisOrderCheck"),
    ("occbench.stats", "format_ci", "occbench.reporting.text", "format_ci"),
    ("occbench.datasets", "default_cache_root", "occbench.paths", "default_cache_root"),
    ("occbench.leaderboard", "parse_reproduced_entries", "occbench.leaderboard.reproduced", "parse_reproduced_entries"),
    ("occbench.leaderboard", "ground_truth_problems", "occbench.leaderboard.collect",
     "entries_ground_truth_problems"),
    ("occbench.synth", "render_frame_png", "occbench.reporting.preview", "preview_frame_png"),
    ("occbench.synth.preview", "render_frame_png", "occbench.reporting.preview", "preview_frame_png"),
]


@pytest.mark.parametrize("old, name, new, new_name", MOVED)
def test_old_path_forwards_with_a_warning_naming_the_new_one(old: str, name: str, new: str, new_name: str) -> None:
    module = importlib.import_module(old)  # importing the old module itself does not warn
    with pytest.warns(DeprecationWarning) as record:
        obj = getattr(module, name)
    assert obj is getattr(importlib.import_module(new), new_name)
    [warning] = [w for w in record if issubclass(w.category, DeprecationWarning)]
    message = str(warning.message)
    assert message.startswith(f"{old}.{name} is deprecated and will be removed in occbench 0.3")
    # the new home is named, as a path one can import
    named = re.search(r"(?:import it from|use) ([\w.]+)$", message)
    assert named is not None, message
    home = named.group(1)
    if new_name != name:
        assert home == f"{new}.{new_name}"
    else:
        assert getattr(importlib.import_module(home), name) is obj


def test_from_import_of_an_old_path_works_and_warns() -> None:
    pytest.importorskip("torch")
    from occbench.integrations.torchmetrics import SSCMetric as new_metric

    with pytest.warns(DeprecationWarning, match="occbench.torchmetrics.SSCMetric is deprecated"):
        from occbench.torchmetrics import SSCMetric
    assert SSCMetric is new_metric
    with pytest.warns(DeprecationWarning, match=r"import it from occbench\.submissions$"):
        from occbench.submission import write_submission
    import occbench

    assert write_submission is occbench.write_submission


def test_unknown_names_of_an_old_path_are_attribute_errors() -> None:
    module = importlib.import_module("occbench.submission")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning for a name that never existed there
        with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
            module.no_such_name  # noqa: B018
    current = importlib.import_module("occbench.stats")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # names that stayed are plain attributes, no warning
        assert callable(current.bootstrap_ci)


def test_every_moved_name_has_a_home_and_no_old_module_is_a_file() -> None:
    """The table of moved modules is data: each entry names a module and a name that exist, and the old path
    is answered by the finder, not by a file left behind (the folder tree shows only the new layout)."""
    from pathlib import Path

    from occbench._moved import MOVED_MODULES

    root = Path(__file__).resolve().parents[1]
    for old, homes in MOVED_MODULES.items():
        assert not (root / (old.replace(".", "/") + ".py")).exists(), old
        for name, home in homes.items():
            module, _, new_name = home.partition(":")
            assert hasattr(importlib.import_module(module), new_name or name), (old, name, home)
