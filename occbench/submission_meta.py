"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.leaderboard.entries`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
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
})
