"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to
:mod:`occbench.leaderboard.comparisons`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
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
})
