"""Paired comparisons behind the claims the leaderboard and the docs make (``submissions/comparisons.json``).

The list of compared pairs is data: ``submissions/comparisons.json`` names, for each claim, two reproduced
entries A and B (their folder slugs) and the claim in words. ``occbench leaderboard render`` computes every
comparison from the two result files at render time with :func:`occbench.stats.compare_results`, the code
behind ``occbench compare`` (a paired scene bootstrap: both entries are resampled with the same scenes;
percentile interval of ``score(A*) - score(B*)``; two-sided p-value of the centred bootstrap distribution
with the ``+1`` correction, see :mod:`occbench.stats`). The seed is fixed in the file, so the numbers are a
deterministic function of the result files and ``--check`` can verify them byte for byte.

File format (unknown keys are refused; every problem is listed, one line each)::

    {
      "n_resamples": 10000,            # bootstrap resamples (integer in 1..100,000)
      "seed": 0,                       # numpy default_rng seed
      "method": "bootstrap",           # or "permutation" (paired sign-flip test, bootstrap interval)
      "level": 0.95,                   # coverage of the interval, in (0, 1)
      "comparisons": [
        {"a": "synth-iso", "b": "synth-monoscene", "claim": "ISO beats MonoScene ...", "score": "miou"}
      ]
    }

``score`` (optional, default ``miou``) is the score the claim is about: ``miou``, ``iou``, ``precision`` or
``recall``. A comparison's verdict (:attr:`ComparisonRow.verdict`) is ``A > B`` when the whole interval of
that score lies above 0, ``A < B`` when it lies below, else ``not separated``. The interval covers the
choice of evaluation scenes only: an entry trained once says nothing about its training randomness.

Pure layer: :func:`load_comparisons` reads and validates the file, :func:`collect_comparisons` /
:func:`comparison_rows` compute the rows (structured, for any renderer), :func:`render_comparisons` the
markdown section of one protocol.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from occbench.errors import OccbenchError, ResultError
from occbench.io.outputs import resolves_below
from occbench.io.safe_json import load_json_file
from occbench.leaderboard.rows import Row
from occbench.reporting.text import escape_markdown_cell, pct
from occbench.result_schema import MAX_SEED, describe_value, is_integer, is_number
from occbench.results import load_result
from occbench.stats import compare_results

#: the file name inside the submissions folder
COMPARISONS_FILE = "comparisons.json"

#: scores a claim can be about (those :func:`occbench.stats.compare_results` reports)
CLAIM_SCORES: tuple[str, ...] = ("miou", "iou", "precision", "recall")

#: scores shown for every comparison, the claim's own score first
SHOWN_SCORES: tuple[str, ...] = ("miou", "iou")

SCORE_LABELS: dict[str, str] = {"miou": "mIoU", "iou": "IoU", "precision": "precision", "recall": "recall"}

#: most resamples the file may ask for: every render and ``--check`` computes each pair again (100,000 with
#: 681 scenes take seconds per pair; the default is 10,000)
MAX_N_RESAMPLES = 100_000

_TOP_KEYS = {"n_resamples", "seed", "method", "level", "comparisons"}
_PAIR_KEYS = {"a", "b", "claim", "score"}
_METHODS = ("bootstrap", "permutation")


@dataclass(frozen=True)
class ComparisonSpec:
    """One claim: entry ``a`` against entry ``b`` (slugs) on ``score``."""

    a: str
    b: str
    claim: str
    score: str = "miou"


@dataclass(frozen=True)
class ComparisonsFile:
    """A validated ``comparisons.json``."""

    path: Path
    comparisons: tuple[ComparisonSpec, ...]
    n_resamples: int = 10000
    seed: int = 0
    method: str = "bootstrap"
    level: float = 0.95


@dataclass(frozen=True)
class ScoreDelta:
    """One score of a comparison, as fractions: ``delta = a - b`` with its interval and p-value."""

    a: float
    b: float
    delta: float
    ci_low: float
    ci_high: float
    p_value: float


@dataclass(frozen=True)
class ComparisonRow:
    """A computed comparison, ready for any renderer (markdown here, the HTML site elsewhere).

    Attributes:
        spec: the claim as the file states it.
        a_label, b_label: display names (method, and the training fraction when below 100 %).
        dataset, protocol: where both were measured (one protocol: :func:`compare_results` refuses others).
        scores: ``score name -> ScoreDelta`` for :data:`SHOWN_SCORES` and the claim's score.
        n_scenes, n_frames: the resampling units and the frames behind them.
        n_resamples, seed, method, level: the test's settings (from the file).
    """

    spec: ComparisonSpec
    a_label: str
    b_label: str
    dataset: str
    protocol: str
    scores: dict[str, ScoreDelta]
    n_scenes: int
    n_frames: int
    n_resamples: int
    seed: int
    method: str
    level: float

    @property
    def claim_score(self) -> ScoreDelta:
        """The :class:`ScoreDelta` of the score the claim is about."""
        return self.scores[self.spec.score]

    @property
    def verdict(self) -> str:
        """``A > B`` / ``A < B`` when the claim score's interval excludes 0, else ``not separated``."""
        s = self.claim_score
        if s.ci_low > 0:
            return "A > B"
        if s.ci_high < 0:
            return "A < B"
        return "not separated"


def _quoted(value: Any) -> str:
    """A string as written (the CLI escapes it), anything else by its JSON type (never a whole structure)."""
    return repr(value) if isinstance(value, str) and len(value) <= 80 else describe_value(value)


def load_comparisons(path: str | Path) -> ComparisonsFile | None:
    """Read and validate a comparisons file; None when it does not exist.

    Raises:
        ResultError: unreadable JSON or any invalid field (every problem listed, each naming the file).
    """
    path = Path(path)
    if not path.is_file() and not path.is_symlink():
        return None
    # nothing outside the submissions folder is read: a link leaving it is refused, never followed
    if not resolves_below(path, path.parent):
        raise ResultError(f"{path}: is a symlink to {os.path.realpath(path)}, outside the submissions folder "
                          f"{path.parent}")
    if not path.is_file():
        return None  # a dangling link inside the folder: no comparisons, as with no file
    data = load_json_file(path, ResultError, problem="not readable JSON", what="comparisons file",
                          max_bytes=1 << 20)
    if not isinstance(data, dict):
        raise ResultError(f"{path}: expected a JSON object with a 'comparisons' list")
    known = ", ".join(sorted(_TOP_KEYS))
    problems = [f"{path}: unknown key {k!r} (known: {known})" for k in sorted(set(data) - _TOP_KEYS)]
    n_resamples = data.get("n_resamples", 10000)
    if not is_integer(n_resamples, 1, MAX_N_RESAMPLES):
        problems.append(f"{path}: n_resamples must be a positive integer of at most {MAX_N_RESAMPLES}, "
                        f"got {describe_value(n_resamples)}")
    seed = data.get("seed", 0)
    if not is_integer(seed, 0, MAX_SEED):
        problems.append(f"{path}: seed must be an integer in [0, 2**63 - 1], got {describe_value(seed)}")
    method = data.get("method", "bootstrap")
    if not isinstance(method, str) or method not in _METHODS:
        problems.append(f"{path}: method must be one of {', '.join(_METHODS)}, got {_quoted(method)}")
    level = data.get("level", 0.95)
    if not is_number(level) or not 0.0 < float(level) < 1.0:
        problems.append(f"{path}: level must be a number in (0, 1), got {describe_value(level)}")
    items = data.get("comparisons")
    specs: list[ComparisonSpec] = []
    if not isinstance(items, list) or not items:
        problems.append(f"{path}: 'comparisons' must be a non-empty list")
        items = []
    seen: set[tuple[str, str, str]] = set()
    for i, item in enumerate(items):
        where = f"{path}: comparisons[{i}]"
        if not isinstance(item, dict):
            problems.append(f"{where}: expected an object with 'a', 'b' and 'claim'")
            continue
        problems.extend(f"{where}: unknown key {k!r} (known: {', '.join(sorted(_PAIR_KEYS))})"
                        for k in sorted(set(item) - _PAIR_KEYS))
        bad = [k for k in ("a", "b", "claim") if not isinstance(item.get(k), str) or not item.get(k, "").strip()]
        problems.extend(f"{where}: {k!r} must be a non-empty string" for k in bad)
        score = item.get("score", "miou")
        known_score = isinstance(score, str) and score in CLAIM_SCORES
        if not known_score:
            problems.append(f"{where}: score must be one of {', '.join(CLAIM_SCORES)}, got {_quoted(score)}")
        if bad or not known_score:
            continue
        if item["a"] == item["b"]:
            problems.append(f"{where}: compares {item['a']!r} with itself")
            continue
        key = (item["a"], item["b"], score)
        if key in seen:
            problems.append(f"{where}: {item['a']} vs {item['b']} on {score} is listed twice")
            continue
        seen.add(key)
        specs.append(ComparisonSpec(a=item["a"], b=item["b"], claim=item["claim"].strip(), score=score))
    if problems:
        raise ResultError(problems)
    return ComparisonsFile(path=path, comparisons=tuple(specs), n_resamples=int(n_resamples), seed=int(seed),
                           method=str(method), level=float(level))


def entry_label(method: str, fraction: float) -> str:
    """``ISO (re-implemented)`` or ``ISO (re-implemented), 10 % of the training data``."""
    return method if fraction >= 1.0 else f"{method}, {100.0 * fraction:g} % of the training data"


def collect_comparisons(rows: Sequence[Row], submissions_dir: str | Path | None
                        ) -> tuple[list[ComparisonRow], list[str]]:
    """Compute every comparison of ``<submissions_dir>/comparisons.json`` from the results of the collected
    leaderboard ``rows`` (:attr:`occbench.leaderboard.collect.Collected.rows`).

    A pair naming an entry that is not a reproduced row of ``rows`` (missing, reported, or refused by the
    leaderboard's checks) is a problem, as is any failure of the paired test (different protocols or frames).
    Returns ``(rows, problems)``; no folder or no file = no rows and no problems.
    """
    if submissions_dir is None:
        return [], []
    try:
        config = load_comparisons(Path(submissions_dir) / COMPARISONS_FILE)
    except OccbenchError as exc:
        return [], list(exc.problems)
    if config is None:
        return [], []
    by_slug = {r.meta.slug: r for r in rows if r.meta.source == "reproduced"}
    out_rows: list[ComparisonRow] = []
    problems: list[str] = []
    loaded: dict[str, dict[str, Any]] = {}
    for i, spec in enumerate(config.comparisons):
        where = f"{config.path}: comparisons[{i}]"
        missing = [s for s in (spec.a, spec.b) if s not in by_slug]
        if missing:
            problems.extend(f"{where}: {s!r} is not a reproduced leaderboard entry (no such folder, a reported "
                            f"row, or refused by the checks above)" for s in missing)
            continue
        ra, rb = by_slug[spec.a], by_slug[spec.b]
        try:
            for slug, row in ((spec.a, ra), (spec.b, rb)):
                if slug not in loaded:
                    loaded[slug] = row.result if row.result is not None else load_result(row.meta.result_path)
            out = compare_results(loaded[spec.a], loaded[spec.b], n_resamples=config.n_resamples, seed=config.seed,
                                  method=config.method, level=config.level, names=(spec.a, spec.b))
        except OccbenchError as exc:
            problems.extend(f"{where}: {p}" for p in exc.problems)
            continue
        wanted = dict.fromkeys((spec.score, *SHOWN_SCORES))
        scores = {k: ScoreDelta(a=float(out[k]["a"]), b=float(out[k]["b"]), delta=float(out[k]["delta"]),
                                ci_low=float(out[k]["ci"][0]), ci_high=float(out[k]["ci"][1]),
                                p_value=float(out[k]["p_value"])) for k in wanted}
        out_rows.append(ComparisonRow(
            spec=spec, a_label=entry_label(ra.meta.method, ra.meta.training_data_fraction),
            b_label=entry_label(rb.meta.method, rb.meta.training_data_fraction), dataset=ra.meta.dataset,
            protocol=str(ra.meta.protocol), scores=scores, n_scenes=int(out["n_scenes"]),
            n_frames=int(out["n_frames"]), n_resamples=config.n_resamples, seed=config.seed,
            method=config.method, level=config.level))
    return out_rows, problems


def comparison_rows(rows: Sequence[Row], submissions_dir: str | Path | None) -> list[ComparisonRow]:
    """:func:`collect_comparisons`, refusing (ResultError, one line per problem) when anything is wrong."""
    out_rows, problems = collect_comparisons(rows, submissions_dir)
    if problems:
        raise ResultError(problems)
    return out_rows


def _signed(x: float) -> str:
    return f"{100.0 * x:+.2f}"


def comparisons_intro(rows: Sequence[ComparisonRow]) -> str:
    """The explanation above one protocol's comparison table (markdown inline syntax; ``rows`` not empty)."""
    first = rows[0]
    test = ("paired scene bootstrap" if first.method == "bootstrap"
            else "paired sign-flip permutation test (bootstrap interval)")
    units = sorted({(r.n_scenes, r.n_frames) for r in rows})
    where = "; ".join(f"{s} scenes, {f} frames" for s, f in units)
    return (f"Each claim as a paired comparison of two entries scored from result files, on the same frames, "
            f"computed at render time by `occbench compare` ({test}, {first.n_resamples:,} resamples, seed {first.seed}; {where}): "
            f"delta = A - B in points, its {100.0 * first.level:g} % interval and two-sided p-value. *supported* "
            f"when the interval of the claim's score excludes 0. The intervals cover the choice of evaluation "
            f"scenes, not training randomness (each entry is one training run). Pairs: "
            f"`submissions/{COMPARISONS_FILE}`.")


def comparison_head(rows: Sequence[ComparisonRow]) -> list[str]:
    """The table's column names (``rows`` not empty)."""
    return ["claim", "A", "B", "score", "A", "B", "delta", f"{100.0 * rows[0].level:g} % interval", "p", "verdict"]


def score_lines(row: ComparisonRow) -> list[tuple[bool, str, list[str]]]:
    """One table line per shown score of a claim, the claim's own score first: (own score?, score name,
    [A, B, delta, interval, p, verdict] as text; the verdict only on the own score's line)."""
    out = []
    for name in dict.fromkeys((row.spec.score, *SHOWN_SCORES)):
        s = row.scores[name]
        own = name == row.spec.score
        verdict = ("supported" if row.verdict == "A > B" else
                   "contradicted (A < B)" if row.verdict == "A < B" else "not separated") if own else ""
        out.append((own, name, [pct(s.a), pct(s.b), _signed(s.delta), f"[{_signed(s.ci_low)}, {_signed(s.ci_high)}]",
                                f"{s.p_value:.4f}", verdict]))
    return out


def render_comparisons(rows: Sequence[ComparisonRow]) -> str:
    """The markdown of one protocol's comparisons: a short explanation and one table row per (claim, score)."""
    if not rows:
        return ""
    head = comparison_head(rows)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        for own, name, numbers in score_lines(row):
            cells = [row.spec.claim if own else "", f"`{row.spec.a}`" if own else "", f"`{row.spec.b}`" if own else "",
                     SCORE_LABELS[name], *numbers]
            lines.append("| " + " | ".join(escape_markdown_cell(c) for c in cells) + " |")
    return comparisons_intro(rows) + "\n\n" + "\n".join(lines) + "\n"


__all__ = ["CLAIM_SCORES", "COMPARISONS_FILE", "SHOWN_SCORES", "ComparisonRow", "ComparisonSpec", "ComparisonsFile",
           "ScoreDelta", "collect_comparisons", "comparison_head", "comparison_rows", "comparisons_intro", "entry_label",
           "load_comparisons", "render_comparisons", "score_lines"]
