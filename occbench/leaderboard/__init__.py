"""The leaderboard: ``submissions/<slug>/`` entries -> checked rows -> ``LEADERBOARD.md`` and the static site.

From the entries up to the pages:

* :mod:`.entries`: an entry's ``meta.json`` / ``reported.json`` (fields, checks);
* :mod:`.reproduced`: the entries this repository regenerates, and re-scoring a run against an entry;
* :mod:`.rows`: one row per entry, with every check that keeps a result off the board; ranking and grouping;
* :mod:`.comparisons`: the paired comparisons behind the claims (``submissions/comparisons.json``);
* :mod:`.collect`: reading all entries once (:func:`collect_entries`);
* :mod:`.markdown`, :mod:`.site`, :mod:`.svg`: ``LEADERBOARD.md``, the pages and their charts;
* :mod:`.publish`: both rendered (or checked) from one collection;
* :mod:`.submit`: ``occbench submit``, an entry written atomically and checked as CI checks it.

Rules: one table per (dataset, protocol), never ranking rows of different protocols together (details in
:mod:`.markdown`).
"""

from __future__ import annotations

from occbench._lazy import exports_on_first_use

#: the public names, each imported from its module on first use (a submodule import stays light)
_HOMES: dict[str, str] = {
    "CLASS_HEADERS": "occbench.leaderboard.rows",
    "Collected": "occbench.leaderboard.collect",
    "DATASET_TITLES": "occbench.leaderboard.rows",
    "RenderedBoard": "occbench.leaderboard.publish",
    "Row": "occbench.leaderboard.rows",
    "build_leaderboard": "occbench.leaderboard.markdown",
    "build_site": "occbench.leaderboard.site",
    "check_board": "occbench.leaderboard.publish",
    "check_leaderboard": "occbench.leaderboard.markdown",
    "check_site": "occbench.leaderboard.site",
    "collect_entries": "occbench.leaderboard.collect",
    "grouped_rows": "occbench.leaderboard.rows",
    "input_dirs": "occbench.leaderboard.collect",
    "read_leaderboard": "occbench.leaderboard.collect",
    "render_leaderboard": "occbench.leaderboard.markdown",
    "render_outputs": "occbench.leaderboard.publish",
    "render_site": "occbench.leaderboard.site",
    "reproduced_entries": "occbench.leaderboard.reproduced",
    "reproduced_here": "occbench.leaderboard.reproduced",
    "source_kind": "occbench.leaderboard.rows",
    "verify_reproduced": "occbench.leaderboard.reproduced",
    "write_site": "occbench.leaderboard.site",
}

#: names that moved out of this module in occbench 0.2: importable from here with a DeprecationWarning
#: naming the new home, until occbench 0.3
_MOVED: dict[str, str] = {
    "HEADER": "occbench.leaderboard.markdown",
    "MAX_LEADERBOARD_BYTES": "occbench.leaderboard.collect",
    "REPRODUCED_ENTRIES_FILE": "occbench.leaderboard.reproduced",
    "REPRODUCED_FIELDS": "occbench.leaderboard.reproduced",
    "RERUN_HINT": "occbench.leaderboard.reproduced",
    "RESCORED_FIELDS": "occbench.leaderboard.reproduced",
    "ReproducedEntry": "occbench.leaderboard.reproduced",
    "SUBMITTED_RESULT": "occbench.leaderboard.rows",
    "VERIFIED_FIELDS": "occbench.leaderboard.reproduced",
    "Verification": "occbench.leaderboard.reproduced",
    "check_result": "occbench.leaderboard.rows",
    "consistency_gap": "occbench.leaderboard.rows",
    "ground_truth_problems": "occbench.leaderboard.collect:entries_ground_truth_problems",
    "matches_reproduced_entry": "occbench.leaderboard.reproduced",
    "parse_reproduced_entries": "occbench.leaderboard.reproduced",
    "protocol_footnote": "occbench.leaderboard.rows",
    "reproducible_slugs": "occbench.leaderboard.reproduced",
}

__getattr__ = exports_on_first_use(__name__, _HOMES, deprecated=_MOVED)

__all__ = [
    "CLASS_HEADERS", "DATASET_TITLES", "Collected", "RenderedBoard", "Row", "build_leaderboard", "build_site",
    "check_board", "check_leaderboard", "check_site", "collect_entries", "grouped_rows", "input_dirs",
    "read_leaderboard", "render_leaderboard", "render_outputs", "render_site", "reproduced_entries",
    "reproduced_here", "source_kind", "verify_reproduced", "write_site",
]

