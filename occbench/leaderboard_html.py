"""Deprecated since occbench 0.2 (removed in 0.3): this module's names moved to :mod:`occbench.leaderboard`,
:mod:`occbench.leaderboard.site`.

Every name still works from here, with a :class:`DeprecationWarning` naming its new home
(:func:`occbench._lazy.forward_to`).
"""

from __future__ import annotations

from occbench._lazy import forward_to

__getattr__ = forward_to(__name__, {
    "GENERATOR": "occbench.leaderboard.site",
    "SAFE_NAME": "occbench.leaderboard.site",
    "build_site": "occbench.leaderboard",
    "check_site": "occbench.leaderboard",
    "check_site_dir": "occbench.leaderboard.site",
    "entry_page_path": "occbench.leaderboard.site",
    "render_site": "occbench.leaderboard",
    "site_dir_problems": "occbench.leaderboard.site",
    "write_site": "occbench.leaderboard",
})
