"""The entries this repository regenerates itself (``reproduced_entries.txt``, the table
``scripts/reproduce_submissions.sh`` runs), which are labelled *reproduced here* (:func:`reproduced_here`), and
``occbench leaderboard verify`` (:func:`verify_reproduced`): re-scoring a run's predictions against an entry's
result file, which is what ties its confusion matrices to real predictions.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from occbench.datasets import resolve_root
from occbench.errors import OccbenchError, ResultError, SubmissionError, UsageError, printable
from occbench.evaluation.score import ProgressFn, evaluate
from occbench.leaderboard.entries import META_FILE, SubmissionMeta, list_entries, load_meta
from occbench.protocols import Protocol, load_protocol
from occbench.result_schema import MAX_SEED, Result, is_integer, is_number
from occbench.results import DERIVED_FIELDS, PER_CLASS_FIELDS, load_result

#: the entries scripts/reproduce_submissions.sh regenerates, one ``slug|baseline|...`` line each (data the
#: script reads too)
REPRODUCED_ENTRIES_FILE = Path(__file__).with_name("reproduced_entries.txt")


#: the fields of one line of :data:`REPRODUCED_ENTRIES_FILE`, in order
REPRODUCED_FIELDS: tuple[str, ...] = ("slug", "baseline", "train_fraction", "seed", "method", "input_modality",
                                      "depth_prior", "extra_data", "floor")


@dataclass(frozen=True)
class ReproducedEntry:
    """One line of :data:`REPRODUCED_ENTRIES_FILE`: the fields trimmed, in :data:`REPRODUCED_FIELDS` order."""

    fields: tuple[str, ...]

    @property
    def slug(self) -> str:
        return self.fields[0]

    @property
    def run(self) -> dict[str, Any]:
        """What ``run-baseline`` records of this run in a result's ``extra.run``."""
        return {"baseline": self.fields[1], "train_fraction": float(self.fields[2]), "seed": int(self.fields[3])}


def parse_reproduced_entries(text: str, origin: str) -> dict[str, ReproducedEntry]:
    """The entries table: slug -> entry; blank lines and ``#`` comments skipped, every field trimmed.

    Raises:
        SubmissionError: a line without 9 non-empty fields, a bad fraction, seed, floor or JSON field, a
            slug listed twice (one line each, naming ``origin`` and the line number).
    """
    import json

    out: dict[str, ReproducedEntry] = {}
    problems: list[str] = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        fields = tuple(f.strip() for f in line.split("|"))
        where = f"{origin}: line {number}"
        if len(fields) != len(REPRODUCED_FIELDS) or not all(fields):
            problems.append(f"{where}: needs {len(REPRODUCED_FIELDS)} non-empty fields separated by '|' "
                            f"({' | '.join(REPRODUCED_FIELDS)}), got {len(fields)}")
            continue
        try:
            fraction: Any = float(fields[2])
            seed: Any = int(fields[3])
            json.loads(fields[6]), json.loads(fields[7])
        except ValueError:
            fraction = seed = None
        if not (is_number(fraction, 0, 1) and fraction > 0 and is_integer(seed, 0, MAX_SEED)
                and fields[8] in ("true", "false")):
            problems.append(f"{where}: train fraction must be in (0, 1], seed an integer in [0, 2**63 - 1], "
                            "depth prior and extra data JSON, floor true or false")
        elif fields[0] in out:
            problems.append(f"{where}: slug {fields[0]!r} is listed twice")
        else:
            out[fields[0]] = ReproducedEntry(fields)
    if problems:
        raise SubmissionError(problems)
    return out


@functools.cache
def reproduced_entries() -> dict[str, ReproducedEntry]:
    """The entries scripts/reproduce_submissions.sh regenerates (:data:`REPRODUCED_ENTRIES_FILE`; the script
    reads them from ``occbench leaderboard reproduced-entries``, so both read the same parse)."""
    text = REPRODUCED_ENTRIES_FILE.read_text(encoding="utf-8")
    return parse_reproduced_entries(text, str(REPRODUCED_ENTRIES_FILE))


def reproducible_slugs() -> frozenset[str]:
    """The slugs of :func:`reproduced_entries`."""
    return frozenset(reproduced_entries())


def matches_reproduced_entry(slug: str, result: Result | None, *, method: Any, floor: Any) -> bool:
    """True when the entry is the one the entries table lists for ``slug``: the result's ``extra.run``
    (written by ``run-baseline``) has its baseline, train fraction and seed, and the meta.json its method shown
    and floor flag (as the script writes them: a listed run under another name is not that entry)."""
    entry = reproduced_entries().get(slug)
    extra = result.get("extra") if isinstance(result, Mapping) else None
    run = extra.get("run") if isinstance(extra, Mapping) else None
    if entry is None or not isinstance(run, Mapping):
        return False
    if method != entry.fields[4] or floor is not (entry.fields[8] == "true"):
        return False
    return all(run.get(key) == value and type(run.get(key)) is type(value) for key, value in entry.run.items())


def reproduced_here(meta: SubmissionMeta, result: Result | None) -> bool:
    """True for an entry the project itself regenerates: ``source`` "reproduced", listed in
    :data:`REPRODUCED_ENTRIES_FILE`, and its result and meta are that line's run (a result file sent in under a
    listed slug is not). A result file anyone else sends in proves only that its numbers follow from the
    confusion matrices it carries (predictions are not shipped), so it is not labelled so."""
    return meta.source == "reproduced" and matches_reproduced_entry(meta.slug, result, method=meta.method,
                                                                   floor=meta.floor)


#: result fields that depend only on the predictions, the ground truth and the protocol: a re-scoring of the
#: same predictions gives them again, bit for bit (``extra`` and ``ci`` record the run, not the scoring)
VERIFIED_FIELDS: tuple[str, ...] = ("predictions_digest", "gt_digest", "dataset", "split", "n_frames",
                                    "confusion_matrix", "per_frame")
#: scored fields a re-scoring gives again too, compared where the result records them (an older result may
#: lack some): every number a page shows, so none is shown that the predictions did not give
RESCORED_FIELDS: tuple[str, ...] = (*DERIVED_FIELDS, *PER_CLASS_FIELDS, "voxels_scored", "voxels_masked",
                                    "n_frames_expected", "complete")


@dataclass
class Verification:
    """What :func:`verify_reproduced` found: one line per entry checked, per entry not checked, per problem."""

    verified: list[str] = field(default_factory=list)
    not_checked: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def _registered_protocol(meta: SubmissionMeta) -> Protocol:
    """The registered protocol an entry's meta.json names: the files are untrusted, so never a protocol file,
    a comma list or ``all`` (what ``--protocol`` on the command line may be).

    Raises:
        ResultError: meta.json names no registered protocol.
    """
    name = meta.protocol
    try:
        # even a registry file's path is refused: a result records its protocol's name, never a path
        if not isinstance(name, str) or name == "all" or any(c in name for c in ",/\\") or name.endswith(".json"):
            raise UsageError(f"protocol {name!r} is not one registered protocol")
        return load_protocol(name)
    except UsageError:
        raise ResultError(f"{meta.folder / META_FILE}: protocol {printable(str(name))[:120]!r} is not a registered "
                          "protocol; an entry is re-scored under one registered protocol only") from None


#: what a mismatch of a reproduced entry most often means: a rerun matches only with the script's settings
RERUN_HINT = ("an entry's run matches only when made as scripts/reproduce_submissions.sh makes it (--threads 1, "
              "the entry's seed and train fraction): another thread or rank count sums floats in another order")


def verify_reproduced(submissions_dir: str | Path, runs_dir: str | Path | None = None, *,
                      runs: Mapping[str, str | Path] | None = None,
                      data_roots: Mapping[str, str | Path] | None = None,
                      progress: Callable[[str], ProgressFn] | None = None) -> Verification:
    """Re-score the predictions of each result-file entry and compare them with its result file.

    For every entry whose ``meta.json`` says source "reproduced", the predictions are looked for in
    ``runs_dir/<slug>/predictions`` (where ``scripts/reproduce_submissions.sh`` leaves them, ``RUNS``); with
    ``runs`` (slug -> the ``--out`` folder of one ``occbench run-baseline`` run) only those entries are
    checked, in ``<folder>/predictions``, and a slug that is no such entry, or a folder without predictions,
    is a problem. They are scored as ``occbench eval`` scores them, under the result's dataset and split and the
    registered
    protocol meta.json names (never a path, comma list or ``all``; the result must name the same one), on the
    ground truth of ``data_roots[dataset]`` (else the dataset's root variable, else the synthetic default),
    and the result must equal the re-scoring in :data:`VERIFIED_FIELDS`, :data:`RESCORED_FIELDS` (where it
    records them) and the protocol fingerprint. This
    is what ties an entry's confusion matrices to predictions: the render check cannot, since predictions
    are not shipped. Entries without predictions there are listed as not checked. ``progress(slug)`` gives
    the ``progress(done, total)`` callback of each entry's re-scoring (:func:`occbench.evaluation.score.evaluate`).
    """
    if (runs_dir is None) == (runs is None):
        raise UsageError("verify needs one of: the folder of the reproduction runs, or the runs of named entries")
    out = Verification()
    roots = dict(data_roots or {})
    named = {str(slug): Path(folder) for slug, folder in (runs or {}).items()}
    seen: set[str] = set()
    for folder in list_entries(submissions_dir):
        if runs is not None and folder.name not in named:
            continue
        try:
            meta = load_meta(folder, submissions_dir)  # refuses an entry folder symlinked out of submissions/
            if meta.source != "reproduced":
                continue
            seen.add(meta.slug)
            result = load_result(meta.result_path)
        except OccbenchError as exc:
            out.problems.extend(exc.problems)
            continue
        if runs is None:
            predictions = Path(runs_dir) / meta.slug / "predictions"  # type: ignore[arg-type]
            if not predictions.is_dir():
                out.not_checked.append(f"{meta.slug}: not checked (no predictions at {predictions})")
                continue
        else:
            predictions = named[meta.slug] / "predictions"
            if not predictions.is_dir():
                out.problems.append(f"{named[meta.slug]}: no predictions folder here to check against {meta.slug} "
                                    "(the --out folder of an occbench run-baseline run holds predictions/)")
                continue
        proto = result.get("protocol") if isinstance(result.get("protocol"), dict) else {}
        try:
            scoring = _registered_protocol(meta)
            if proto.get("name") != meta.protocol:
                raise ResultError(f"{meta.result_path}: protocol {printable(str(proto.get('name')))[:120]!r} "
                                  f"differs from meta.json's {meta.protocol!r}")
            root = resolve_root(str(result.get("dataset")), roots.get(str(result.get("dataset"))))
            if root is None:
                raise ResultError(f"{meta.result_path}: no ground truth of dataset {result.get('dataset')!r} "
                                  "here to re-score against (pass --data-root DATASET=PATH)")
            # a list of one registered name: resolve_protocols then never splits it, expands "all" or opens a path
            [fresh] = evaluate(predictions, split=str(result.get("split")), dataset=str(result.get("dataset")),
                               data_root=root, protocols=[scoring.name],
                               progress=progress(meta.slug) if progress is not None else None)
        except OccbenchError as exc:
            out.problems.extend(exc.problems)
            continue
        differ = [key for key in VERIFIED_FIELDS if result.get(key) != fresh.get(key)]
        differ += [key for key in RESCORED_FIELDS if key in result and result[key] != fresh.get(key)]
        if proto.get("fingerprint") != fresh["protocol"]["fingerprint"]:
            differ.append("protocol fingerprint")
        if differ:
            out.problems.append(f"{meta.result_path}: does not match the re-scoring of {predictions} "
                                f"({', '.join(differ)} differ); these predictions did not give this result; "
                                f"{RERUN_HINT}")
        else:
            out.verified.append(f"{meta.slug}: {fresh['n_frames']} frames of {predictions} re-scored; "
                                f"{meta.result_path} matches (predictions digest, per-frame confusion matrices, "
                                "ground-truth digest, protocol fingerprint)")
    for slug in sorted(set(named) - seen):
        out.problems.append(f"{slug}: no reproduced entry of that name in {submissions_dir} "
                            "(occbench/reproduced_entries.txt lists the entries)")
    if not out.verified and not out.problems:
        out.problems.append(f"{runs_dir}: no entry of {submissions_dir} has its predictions here "
                            "(<runs>/<slug>/predictions); nothing verified")
    return out
