"""Reading ``submissions/``: :func:`collect_entries` reads and checks every entry into :class:`Collected` (the rows
that can be rendered, every problem, the paired comparisons), including the identity of the ground truth the
reproduced results were scored against (:func:`entries_ground_truth_problems`).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from occbench.datasets import ground_truth_dirs, list_datasets, resolve_root
from occbench.errors import OccbenchError, ResultError
from occbench.evaluation.verify import result_ground_truth_problems as check_against_data
from occbench.io.safe_io import read_regular
from occbench.leaderboard.comparisons import ComparisonRow, collect_comparisons
from occbench.leaderboard.entries import SubmissionMeta, list_entries, load_meta
from occbench.leaderboard.rows import Row, reported_row, reproduced_row


@dataclass
class Collected:
    """The rows that can be rendered and the problems found while reading the entries."""

    rows: list[Row] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    #: where the entries were read from (``comparisons.json`` lies there)
    submissions_dir: Path | None = None
    #: the paired comparisons of ``comparisons.json`` (:mod:`occbench.leaderboard.comparisons`), computed from the rows
    comparisons: list[ComparisonRow] = field(default_factory=list)


def collect_entries(submissions_dir: str | Path, *, data_roots: Mapping[str, str | Path] | None = None) -> Collected:
    """Read every entry under ``submissions_dir``; rows that pass their checks, and all problems found
    (ground-truth identity: :func:`entries_ground_truth_problems`, with ``data_roots`` as given there)."""
    out = Collected(submissions_dir=Path(submissions_dir))
    reproduced: list[tuple[SubmissionMeta, dict[str, Any]]] = []
    for folder in list_entries(submissions_dir):
        try:
            meta = load_meta(folder, submissions_dir)  # refuses an entry whose files lie outside it
        except OccbenchError as exc:
            out.problems.extend(exc.problems)
            continue
        row = (reported_row if meta.source == "reported" else reproduced_row)(meta, out.problems)
        if row is not None:
            out.rows.append(row)
            if row.result is not None:
                reproduced.append((meta, row.result))
    out.problems.extend(entries_ground_truth_problems(reproduced, data_roots))
    out.comparisons, comparison_problems = collect_comparisons(out.rows, out.submissions_dir)
    out.problems.extend(comparison_problems)
    return out


def input_dirs(submissions_dir: str | Path, data_roots: Mapping[str, str | Path] | None = None) -> list[Path]:
    """Every folder :func:`collect_entries` may read, for the output-path checks of the commands that write a
    leaderboard (:func:`occbench.io.outputs.check_output_path`): the submissions folder and, for every
    registered dataset and every dataset of ``data_roots``, its ground-truth root and the ground-truth cache
    (:func:`occbench.datasets.ground_truth_dirs`; which datasets the entries use is only known once they are
    read, and the check comes before that)."""
    roots = dict(data_roots or {})
    dirs = [Path(submissions_dir)]
    for name in sorted(set(list_datasets()) | set(roots)):
        dirs.extend(d for d in ground_truth_dirs(name, roots.get(name)) if d not in dirs)
    return dirs


#: largest LEADERBOARD.md read back (``--check``, ``submit``); today's is about 30 kB
MAX_LEADERBOARD_BYTES = 16 * 1024 * 1024


def read_leaderboard(path: str | Path, error: type[OccbenchError] = ResultError,
                     label: str | None = None) -> str | None:
    """The text of an existing leaderboard file, or None when there is none.

    Read as any input (:func:`occbench.io.safe_io.read_regular`: a regular file only, bounded) and refused with
    one line naming it (``label`` before the path, e.g. ``--leaderboard``) when it is not UTF-8 text: such a
    file is not a leaderboard, and it is never overwritten.
    """
    path = Path(path)
    where = f"{label} {path}" if label else str(path)
    if not path.exists():  # absent (or a dangling link, which writing replaces): nothing to read back
        return None
    data = read_regular(path, where, error, max_bytes=MAX_LEADERBOARD_BYTES, what="leaderboard")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{where}: not a leaderboard (not UTF-8 text at byte offset {exc.start})") from None
    # newlines as a text-mode read gives them (a CRLF checkout is not stale)
    return text.replace("\r\n", "\n").replace("\r", "\n")


def entries_ground_truth_problems(entries: Sequence[tuple[SubmissionMeta, dict[str, Any]]],
                          data_roots: Mapping[str, str | Path] | None = None) -> list[str]:
    """Problems with the ground truth reproduced results were scored against (empty list = none found).

    The frame ids of a protocol do not pin its ground truth (a regenerated or edited data set keeps them),
    so results carry a ``gt_digest`` (schema 2). Here: (1) every result of one dataset, protocol and frame
    list must carry the same digest; (2) when that dataset's ground truth is here (``data_roots[dataset]``,
    else its root variable, else the generated synthetic default, never generated for this), the digest is
    recomputed from it (:func:`occbench.evaluation.verify.result_ground_truth_problems`, through the cache) and must
    match.
    Schema-1 results carry no digest and are not checked here (``_synthetic_data_drift`` still applies).
    """
    groups: dict[tuple[str, str, str], list[tuple[SubmissionMeta, dict[str, Any]]]] = defaultdict(list)
    for meta, result in entries:
        if isinstance(result.get("gt_digest"), str):
            key = (str(result.get("dataset")), str(result["protocol"].get("name")),
                   str(result["protocol"].get("frames_hash")))
            groups[key].append((meta, result))
    problems: list[str] = []
    roots = dict(data_roots or {})
    for (dataset, protocol, _), members in sorted(groups.items()):
        first_meta, first = members[0]
        for meta, result in members[1:]:
            if result["gt_digest"] != first["gt_digest"]:
                problems.append(f"{meta.result_path}: scored against other ground truth than {first_meta.result_path} "
                                f"(protocol {protocol}, same frames, gt_digest differs); re-run one of them on the "
                                "current data")
        try:
            root = resolve_root(dataset, roots.get(dataset), generate=False)
        except OccbenchError:
            root = None
        if root is None or not Path(root).is_dir():
            continue
        seen: set[str] = set()
        for meta, result in members:  # one recomputation per distinct digest
            if result["gt_digest"] not in seen:
                seen.add(result["gt_digest"])
                try:
                    problems.extend(check_against_data(result, str(meta.result_path), root))
                except OccbenchError as exc:
                    problems.extend(f"{meta.result_path}: {p}" for p in exc.problems)
    return problems
