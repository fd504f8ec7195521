"""The leaderboard's outputs from the collected entries, rendered and checked in one place.

``occbench leaderboard render`` and ``occbench submit`` both collect the entries once
(:func:`occbench.leaderboard.collect.collect_entries`: it runs the paired bootstraps), then render
``LEADERBOARD.md`` and, when asked, the static site from them (:func:`render_outputs`: everything rendered before
anything is written), or compare both with what is on disk (:func:`check_board`, ``render --check``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from occbench.errors import ResultError
from occbench.leaderboard.collect import Collected
from occbench.leaderboard.markdown import check_leaderboard, render_leaderboard
from occbench.leaderboard.site import check_site, render_site


@dataclass(frozen=True)
class RenderedBoard:
    """``LEADERBOARD.md``'s text and, when asked for, the site's pages (relative path -> bytes)."""

    markdown: str
    site: dict[str, bytes] | None = None


def render_outputs(collected: Collected, *, with_site: bool) -> RenderedBoard:
    """The markdown (and, ``with_site``, the site) of the collected entries.

    Raises:
        ResultError: any entry has a problem (one line each): nothing is rendered from a board that fails
            ``render --check``.
    """
    if collected.problems:
        raise ResultError(collected.problems)
    site = render_site(collected.rows, collected.comparisons) if with_site else None
    return RenderedBoard(render_leaderboard(collected.rows, collected.comparisons), site)


def check_board(collected: Collected, submissions_dir: str | Path, leaderboard: str | Path,
                    site_dir: str | Path | None = None) -> list[str]:
    """Every problem ``leaderboard render --check`` reports: the entries', a stale or missing ``leaderboard``,
    and (``site_dir``) missing, stale or unexpected pages (empty list = up to date)."""
    problems = check_leaderboard(submissions_dir, leaderboard, collected=collected)
    if site_dir is not None:
        problems += check_site(submissions_dir, site_dir, collected=collected)
    return problems


__all__ = ["RenderedBoard", "check_board", "render_outputs"]
