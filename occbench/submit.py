"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.leaderboard.submit`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "EntryFiles": "occbench.leaderboard.submit",
    "FIELD_PROMPTS": "occbench.leaderboard.submit",
    "NONE_WORDS": "occbench.leaderboard.submit",
    "REQUIRED_FIELDS": "occbench.leaderboard.submit",
    "SLUG_MAX": "occbench.leaderboard.submit",
    "SLUG_PATTERN": "occbench.leaderboard.submit",
    "SubmitOutcome": "occbench.leaderboard.submit",
    "changed_rows": "occbench.leaderboard.submit",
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
})
