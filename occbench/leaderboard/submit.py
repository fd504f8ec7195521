"""``occbench submit``: a new leaderboard entry ``submissions/<slug>/`` in one step, checked as CI checks it.

Two kinds of entry (fields: :mod:`occbench.leaderboard.entries`):

* **reproduced** — from a result file written by ``occbench eval`` / ``run-baseline`` (or predictions the
  CLI scores first, through :func:`occbench.evaluation.score.evaluate` like ``occbench eval``). ``dataset``,
  ``split`` and ``protocol`` come from the result; the training fraction from its ``extra`` record when
  there is one. Refused: an incomplete or sharded result, a protocol that is not one of the shipped
  protocols (a result marked ``protocol.registered: false``, an unknown name, or an id / version / semantics
  hash other than the shipped file's), numbers that do not follow from the confusion matrix
  (:func:`occbench.leaderboard.rows.check_result`, the same checks as ``leaderboard render --check``). Absolute
  local paths in the result's free-form ``extra`` (a ``--weights`` path, the data root of older versions) are
  removed, each with a warning line; anywhere else, in the result or the meta fields, they are refused;
* **reported** — the numbers a paper printed, kept as the decimal strings printed (``reported.json``);
  paper and table reference are required, the protocol is a shipped name or none ("not stated").

Pure part: :func:`prepare_reproduced` / :func:`prepare_reported` validate everything and return the files
of the entry (:class:`EntryFiles`) or raise with every problem. Disk part: :func:`submit_entry` builds the
folder in a temporary directory inside the submissions folder, swaps it into place (atomically, also with
``replace``: :func:`occbench.io.outputs.replace_dir`), re-renders LEADERBOARD.md (and a site directory when
asked), then runs :func:`occbench.leaderboard.markdown.check_leaderboard` — the function behind
``leaderboard render --check`` — and rolls everything back if it reports anything. The CLI prints
:func:`occbench.leaderboard.markdown.changed_rows`, the small diff of table rows.
"""

from __future__ import annotations

import csv
import io
import json
import re
import shutil
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from occbench.datasets import list_datasets
from occbench.errors import OccbenchError, SubmissionError, UsageError
from occbench.io.outputs import atomic_write_text, output_path_problems, replace_dir
from occbench.io.safe_json import loads_json
from occbench.leaderboard.collect import collect_entries, read_leaderboard
from occbench.leaderboard.collect import input_dirs as leaderboard_inputs
from occbench.leaderboard.entries import (
    META_FILE,
    REPORTED_FILE,
    SEMANTIC_CLASSES,
    parse_meta,
    parse_reported,
)
from occbench.leaderboard.local_paths import strip_local_paths
from occbench.leaderboard.markdown import changed_rows
from occbench.leaderboard.publish import render_outputs
from occbench.leaderboard.reproduced import REPRODUCED_ENTRIES_FILE, matches_reproduced_entry, reproducible_slugs
from occbench.leaderboard.rows import CLASS_HEADERS, check_result, consistency_gap
from occbench.leaderboard.site import site_dir_problems, write_site
from occbench.protocols import list_protocols, load_protocol
from occbench.result_schema import Result
from occbench.results import dumps_result

#: an entry folder name: lowercase letters and digits in words joined by single '-', '_' or '.'
SLUG_PATTERN = re.compile(r"^[a-z0-9]+(?:[-_.][a-z0-9]+)*$")
SLUG_MAX = 64

#: what ``none`` (any case) given for a nullable field means: null, or an empty list
NONE_WORDS = frozenset({"none", "null", "-"})

#: fields a submitter must give (prompted for on a terminal), by entry kind; ``none`` is an answer
REQUIRED_FIELDS: dict[str, tuple[str, ...]] = {
    "reproduced": ("method", "paper", "input_modality", "pretrained_depth_prior", "extra_data"),
    "reported": ("method", "paper", "input_modality", "pretrained_depth_prior", "extra_data", "reported_in",
                 "dataset", "split", "protocol"),
}

#: the question asked for each field, and the option that sets it
FIELD_PROMPTS: dict[str, tuple[str, str]] = {
    "method": ("Method name as shown in the table", "--method"),
    "paper": ("Paper (title or arXiv id; 'none' if unpublished)", "--paper"),
    "input_modality": ("Input at test time (rgb, rgb+predicted-depth, ...)", "--input-modality"),
    "pretrained_depth_prior": ("Pretrained depth network used (e.g. Depth-Anything; 'none')", "--depth-prior"),
    "extra_data": ("Training data or supervision beyond the train split, ';'-separated ('none')", "--extra-data"),
    "reported_in": ("Where the numbers are printed (paper and table, e.g. 'ISO paper Table 2')", "--table"),
    "dataset": ("Dataset (nyuv2, occscannet, ...)", "--dataset"),
    "split": ("Evaluated split (test, val, ...)", "--split"),
    "protocol": ("occbench protocol the numbers were measured with ('none' if the source does not say)",
                 "--protocol"),
}

# a header of a scores CSV -> reported.json key: the keys, the class names, the table's abbreviations
SCORE_ALIASES: dict[str, str] = {
    **{k: k for k in ("iou", "miou", "precision", "recall")}, "prec": "precision", "rec": "recall",
    **{c: c for c in SEMANTIC_CLASSES}, **{h.lower(): c for c, h in CLASS_HEADERS.items()},
}


@dataclass(frozen=True)
class EntryFiles:
    """The files of one entry folder, ready to be written: ``{file name: bytes}``."""

    slug: str
    source: str
    meta: dict[str, Any]
    files: dict[str, bytes]
    warnings: tuple[str, ...] = ()


@dataclass
class SubmitOutcome:
    """What :func:`submit_entry` did."""

    slug: str
    folder: Path
    replaced: bool
    changed_rows: list[str] = field(default_factory=list)
    site_pages: int | None = None


# ------------------------------------------------------------------------------------------ names


def slug_problems(slug: str) -> list[str]:
    """Why ``slug`` cannot name an entry folder (empty list: it can)."""
    if not SLUG_PATTERN.match(slug) or len(slug) > SLUG_MAX:
        return [f"slug {slug!r} is not a safe entry name: lowercase letters and digits in words joined by single "
                f"'-', '_' or '.', at most {SLUG_MAX} characters (e.g. nyuv2-my-method)"]
    return []


def derive_slug(dataset: str, method: str, training_fraction: float = 1.0) -> str:
    """``<dataset>-<method words>[-<pct>pct]``, lowercased, e.g. ``nyuv2-iso`` or ``synth-occscannet-iso-10pct``."""
    words = re.sub(r"[^a-z0-9]+", "-", f"{dataset}-{method}".lower()).strip("-")
    suffix = f"-{100.0 * training_fraction:g}pct".replace(".", "p") if training_fraction < 1.0 else ""
    return (words[: SLUG_MAX - len(suffix)].rstrip("-") + suffix) or "entry"


def is_none(value: str) -> bool:
    """True for the words that mean "none" in a nullable field."""
    return value.strip().lower() in NONE_WORDS


def missing_fields(source: str, given: Mapping[str, Any]) -> list[str]:
    """The required fields (:data:`REQUIRED_FIELDS`) of a ``source`` entry absent from ``given``."""
    return [name for name in REQUIRED_FIELDS[source] if given.get(name) is None]


def missing_message(source: str, missing: Sequence[str]) -> list[str]:
    """One line per missing field, naming its option (for a non-interactive run)."""
    return [f"missing {FIELD_PROMPTS[name][1]} ({FIELD_PROMPTS[name][0]}); standard input is not a terminal, so "
            "nothing is asked" for name in missing]


# ----------------------------------------------------------------------------------------- fields


def _nullable(value: str | None) -> str | None:
    if value is None or is_none(value):
        return None
    return value.strip()


def _list_field(values: Iterable[str] | None) -> list[str]:
    items = [v.strip() for v in (values or ()) if v.strip()]
    return [] if len(items) == 1 and is_none(items[0]) else items


def _common_meta(given: Mapping[str, Any], problems: list[str]) -> dict[str, Any]:
    """The descriptive meta.json fields shared by both kinds of entry, from the submitter's answers."""
    year = given.get("year")
    if isinstance(year, str):
        year = None if is_none(year) else year
        if year is not None:
            try:
                year = int(year)
            except ValueError:
                problems.append(f"--year {year!r}: not a year")
                year = None
    extra = given.get("extra_data")
    if isinstance(extra, str):
        extra = extra.split(";")
    return {
        "method": str(given.get("method") or "").strip(),
        "paper": _nullable(given.get("paper")),
        "venue": _nullable(given.get("venue")),
        "year": year,
        "code_url": _nullable(given.get("code_url")),
        "input_modality": str(given.get("input_modality") or "").strip(),
        "pretrained_depth_prior": _nullable(given.get("pretrained_depth_prior")),
        "extra_data": _list_field(extra),
    }


def _optional_meta(given: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if given.get("floor"):
        out["floor"] = True
    for key in ("cited_in_mixed_tables", "flags", "notes"):
        items = _list_field(given.get(key))
        if items:
            out[key] = items
    return out


def _dump_json(data: Any) -> bytes:
    return (json.dumps(data, indent=2, ensure_ascii=False) + "\n").encode("utf-8")


def _check_meta(meta: dict[str, Any], slug: str, problems: list[str]) -> Any:
    """Validate ``meta`` with the leaderboard's own parser, as if it were ``submissions/<slug>/meta.json``."""
    try:
        return parse_meta(meta, Path("submissions") / slug / META_FILE)
    except SubmissionError as exc:
        problems.extend(exc.problems)
        return None


# ------------------------------------------------------------------------------------ reproduced


def recorded_training_fraction(result: Result) -> float | None:
    """The training fraction a result records (``extra.run.train_fraction`` from ``run-baseline``, or
    ``extra.train_fraction``), or None."""
    extra = result.get("extra") if isinstance(result.get("extra"), dict) else {}
    run = extra.get("run") if isinstance(extra.get("run"), dict) else {}
    value = run.get("train_fraction", extra.get("train_fraction"))
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def protocol_registration_problems(result: Result, origin: str) -> list[str]:
    """Problems when a result was not scored under a protocol shipped with this occbench.

    Unregistered: ``protocol.registered`` is false (``occbench eval --protocol path.json``), the name is not a
    shipped protocol, or its id / version differ from the shipped file's (the semantics hash is compared by
    :func:`occbench.leaderboard.rows.check_result`).
    """
    info = result.get("protocol") if isinstance(result.get("protocol"), dict) else {}
    name = info.get("name")
    if info.get("registered") is False:
        return [f"{origin}: scored under an unregistered protocol ({name!r}, from a protocol file); only results "
                "of the protocols shipped with occbench can be submitted (`occbench list protocols`)"]
    if name not in list_protocols():
        return [f"{origin}: protocol {name!r} is not a registered protocol (known: {', '.join(list_protocols())})"]
    shipped = load_protocol(str(name))
    problems = []
    if info.get("id") != shipped.id:
        problems.append(f"{origin}: protocol id {info.get('id')!r} is not the registered {name!r} protocol's "
                        f"id {shipped.id!r}")
    if info.get("version") != shipped.version:
        problems.append(f"{origin}: protocol version {info.get('version')!r} is not the registered {name!r} "
                        f"protocol's version {shipped.version}; re-evaluate")
    return problems


def _result_disagreements(result: Result, given: Mapping[str, Any], origin: str) -> list[str]:
    """``--dataset`` / ``--split`` / ``--protocol`` given next to a result must say what the result says."""
    proto = result.get("protocol") if isinstance(result.get("protocol"), dict) else {}
    problems = []
    if given.get("dataset") is not None and given["dataset"] != result.get("dataset"):
        problems.append(f"{origin}: scored on dataset {result.get('dataset')!r}, not --dataset {given['dataset']!r}")
    if given.get("protocol") is not None and given["protocol"] != proto.get("name"):
        problems.append(f"{origin}: scored under protocol {proto.get('name')!r}, not --protocol {given['protocol']!r}")
    split = given.get("split")
    if split is not None:
        name = proto.get("name")
        aliases = load_protocol(str(name)).split_aliases if name in list_protocols() else {}
        if aliases.get(split, split) != result.get("split"):
            problems.append(f"{origin}: scored on split {result.get('split')!r}, not --split {split!r}")
    return problems


def _without_local_paths(result: Result) -> tuple[Result, list[str]]:
    """The result with the absolute local paths of its ``extra`` removed, and the fields removed.

    ``extra`` is free-form run metadata (``run-baseline`` settings, a ``--weights`` path as given, the data root
    older versions recorded); nothing in it is scored or checked, so removing a path changes no number, and the
    submitter need not edit the file by hand. A local path anywhere else (not a free-form field) is refused by
    :func:`occbench.leaderboard.rows.check_result`.
    """
    if not result.get("extra"):
        return result, []
    extra, stripped = strip_local_paths(result["extra"])
    if not stripped:
        return result, []
    cleaned = dict(result)
    cleaned["extra"] = extra
    return cleaned, stripped  # type: ignore[return-value]


def prepare_reproduced(result: Result, origin: str, given: Mapping[str, Any], *,
                       slug: str | None = None) -> EntryFiles:
    """Validate a reproduced entry: the result (complete, unsharded, registered protocol, numbers following
    from its confusion matrix) and the submitter's fields; return its files (meta.json + results.json).

    ``given`` holds the meta.json fields (``method``, ``paper``, ... as :data:`FIELD_PROMPTS`; nullable ones
    as text, ``none`` = null), plus optional ``training_data_fraction``, ``floor``, ``flags``, ``notes``,
    ``cited_in_mixed_tables``.

    Raises:
        SubmissionError: every problem found, one line each.
    """
    problems = [f"missing {FIELD_PROMPTS[n][1]}" for n in missing_fields("reproduced", given)]
    result, stripped = _without_local_paths(result)
    meta = _common_meta(given, problems)
    proto = result.get("protocol") if isinstance(result.get("protocol"), dict) else {}
    problems.extend(_result_disagreements(result, given, origin))
    recorded = recorded_training_fraction(result)
    fraction = given.get("training_data_fraction")
    if fraction is None:
        fraction = recorded if recorded is not None else 1.0
    elif recorded is not None and abs(float(fraction) - recorded) > 1e-12:
        problems.append(f"{origin}: the result records a training fraction of {recorded:g} (extra), but "
                        f"--training-fraction is {float(fraction):g}")
    meta.update({"training_data_fraction": float(fraction), "protocol": proto.get("name"),
                 "protocol_verified": True, "dataset": result.get("dataset"), "split": result.get("split"),
                 "source": "reproduced", **_optional_meta(given)})
    slug = slug or derive_slug(str(meta["dataset"]), meta["method"] or "entry", float(fraction))
    problems.extend(slug_problems(slug))
    registration = protocol_registration_problems(result, origin)
    problems.extend(registration)
    parsed = _check_meta(meta, slug, problems)
    if parsed is not None and not registration:
        problems.extend(check_result(result, parsed, origin))
    if problems:
        raise SubmissionError(problems)
    warnings = tuple(f"{origin}: removed {field}: an absolute local path, which the entry would publish and "
                     "which identifies nothing elsewhere" for field in stripped)
    return EntryFiles(slug=slug, source="reproduced", meta=meta,
                      files={META_FILE: _dump_json(meta), "results.json": dumps_result(result).encode("utf-8")},
                      warnings=warnings)


# -------------------------------------------------------------------------------------- reported


def parse_scores_text(text: str, origin: str) -> dict[str, Any]:
    """A small scores file -> the ``reported.json`` dict (values kept as the text printed).

    JSON: the ``reported.json`` object itself (``{"iou": "47.11", "miou": "31.25", "per_class_iou": {...}}``).
    CSV: a header line and one line of values; headers are ``iou``, ``miou``, ``precision``, ``recall`` and
    the class names or the table's abbreviations (``ceil.``, ``win.``, ``furn.``, ``objs.``), any case.

    Raises:
        SubmissionError: not JSON / CSV of that shape, unknown or repeated columns.
    """
    stripped = text.strip()
    if stripped.startswith("{"):
        data = loads_json(stripped, origin, SubmissionError, problem="not readable JSON")
        if not isinstance(data, dict):
            raise SubmissionError(f"{origin}: must hold a JSON object")
        return data
    rows = [r for r in csv.reader(io.StringIO(stripped)) if any(cell.strip() for cell in r)]
    if len(rows) != 2 or len(rows[0]) != len(rows[1]):
        raise SubmissionError(f"{origin}: a scores CSV has one header line and one line of values, as many "
                              "cells each")
    problems: list[str] = []
    values: dict[str, str] = {}
    for head, cell in zip(rows[0], rows[1], strict=True):
        key = SCORE_ALIASES.get(head.strip().lower())
        if key is None:
            problems.append(f"{origin}: unknown column {head.strip()!r} (iou, miou, precision, recall, "
                            f"{', '.join(SEMANTIC_CLASSES)})")
        elif key in values:
            problems.append(f"{origin}: column {head.strip()!r} given twice")
        else:
            values[key] = cell.strip()
    if problems:
        raise SubmissionError(problems)
    return reported_values(values)


def reported_values(values: Mapping[str, str | None]) -> dict[str, Any]:
    """Flat ``{iou, miou, precision, recall, <class>: text}`` -> the ``reported.json`` dict (per-class
    values nested under ``per_class_iou``; absent keys left out)."""
    out: dict[str, Any] = {k: values[k] for k in ("iou", "miou", "precision", "recall") if values.get(k) is not None}
    per_class = {c: values[c] for c in SEMANTIC_CLASSES if values.get(c) is not None}
    if per_class:
        out["per_class_iou"] = per_class
    return out


def prepare_reported(scores: dict[str, Any], given: Mapping[str, Any], *, slug: str | None = None,
                     origin: str = "scores") -> EntryFiles:
    """Validate a reported entry (the submitter's fields and the printed scores); return its files
    (meta.json + reported.json).

    ``scores`` is the ``reported.json`` dict (:func:`parse_scores_text`, :func:`reported_values`). The paper
    and ``reported_in`` (paper and table) are required; ``protocol`` is a shipped protocol name or None (not
    stated, then unranked); ``protocol_verified`` (default True when a protocol is named) False marks a
    protocol that is assumed. With a protocol, the dataset must be its dataset and the split one of its
    splits (aliases resolved).

    Raises:
        SubmissionError: every problem found, one line each.
    """
    problems = [f"missing {FIELD_PROMPTS[n][1]}" for n in missing_fields("reported", given)]
    meta = _common_meta(given, problems)
    if given.get("paper") is not None and meta["paper"] is None:
        problems.append("--paper: a reported entry names the paper its numbers come from")
    dataset = str(given.get("dataset") or "").strip()
    split = str(given.get("split") or "").strip()
    protocol = _nullable(given.get("protocol"))
    if dataset and dataset not in list_datasets():
        problems.append(f"--dataset {dataset!r} is not a registered dataset (known: {', '.join(list_datasets())})")
    if protocol is not None:
        if protocol not in list_protocols():
            problems.append(f"--protocol {protocol!r} is not a registered protocol (known: "
                            f"{', '.join(list_protocols())}; 'none' when the source does not state one)")
        else:
            shipped = load_protocol(protocol)
            if dataset and shipped.dataset != dataset:
                problems.append(f"--protocol {protocol!r} scores dataset {shipped.dataset!r}, not {dataset!r}")
            if split:
                try:
                    split = shipped.resolve_split(split).name
                except OccbenchError as exc:
                    problems.extend(exc.problems)
    verified = bool(given.get("protocol_verified", True)) and protocol is not None
    fraction = float(given.get("training_data_fraction") or 1.0)
    meta.update({"training_data_fraction": fraction, "protocol": protocol, "protocol_verified": verified,
                 "dataset": dataset, "split": split, "source": "reported",
                 "reported_in": _nullable(given.get("reported_in")), **_optional_meta(given)})
    slug = slug or derive_slug(dataset or "entry", meta["method"] or "entry", fraction)
    problems.extend(slug_problems(slug))
    _check_meta(meta, slug, problems)
    warnings: list[str] = []
    try:
        parsed = parse_reported(scores, Path(origin))
    except SubmissionError as exc:
        problems.extend(exc.problems)
    else:
        gap = consistency_gap(parsed)
        if gap is not None and abs(gap[0]) > gap[1] + 1e-9:
            warnings.append(f"the printed mIoU {parsed.miou.text} is not the mean of the printed per-class values "
                            f"(gap {gap[0]:+.3f}, rounding allows {gap[1]:.3f}); the row will be flagged ⚠ — check "
                            "the transcription")
    if problems:
        raise SubmissionError(problems)
    return EntryFiles(slug=slug, source="reported", meta=meta,
                      files={META_FILE: _dump_json(meta), REPORTED_FILE: _dump_json(scores)},
                      warnings=tuple(warnings))


# ------------------------------------------------------------------------------------------ disk


def output_problems(submissions_dir: str | Path, leaderboard: str | Path, html_dir: str | Path | None = None, *,
                    inputs: Sequence[str | Path] = (), input_dirs: Sequence[str | Path] = ()) -> list[str]:
    """Why ``submit`` must not write ``leaderboard`` (and replace ``html_dir``): empty list when it may.

    ``inputs`` / ``input_dirs``: what the command read besides the entries (the ``--result`` or ``--scores``
    file, the ``--pred`` submission, its ground-truth root). Neither output may be, or lie inside, any of
    them, the submissions folder or the ground truth the entries are checked against
    (:func:`occbench.leaderboard.collect.input_dirs`), through symlinks and hard links too
    (:func:`occbench.io.outputs.output_path_problems`); an existing ``leaderboard`` must be a leaderboard
    (UTF-8 text: it is read back to list the changed rows, and restored on failure).
    """
    dirs = [*leaderboard_inputs(submissions_dir), *input_dirs]
    problems = output_path_problems(leaderboard, inputs=inputs, input_dirs=dirs, label="--leaderboard")
    if html_dir is not None:
        problems.extend(site_dir_problems(html_dir, inputs=[*dirs, *inputs, leaderboard]))
    if not problems:
        try:
            read_leaderboard(leaderboard, UsageError, label="--leaderboard")
        except OccbenchError as exc:
            problems.extend(exc.problems)
    return problems


def check_outputs(submissions_dir: str | Path, leaderboard: str | Path, html_dir: str | Path | None = None, *,
                  inputs: Sequence[str | Path] = (), input_dirs: Sequence[str | Path] = ()) -> None:
    """Raise :class:`UsageError` (one line per reason) unless ``submit`` may write its outputs
    (:func:`output_problems`); the command calls it before it scores or writes anything."""
    problems = output_problems(submissions_dir, leaderboard, html_dir, inputs=inputs, input_dirs=input_dirs)
    if problems:
        raise UsageError(problems)


def _disk_problems(entry: EntryFiles, subs: Path, leaderboard: Path, replace: bool, html_dir: Path | None,
                   inputs: Sequence[str | Path], input_dirs: Sequence[str | Path]) -> list[str]:
    problems: list[str] = []
    if not subs.is_dir():
        return [f"{subs}: submissions directory not found"]
    target = subs / entry.slug
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        problems.append(f"{target}: exists and is not an entry folder")
    elif target.exists() and not replace:
        problems.append(f"{target}: an entry of this name exists; pass --replace to replace it, or choose another "
                        "--slug")
    problems.extend(output_problems(subs, leaderboard, html_dir, inputs=inputs, input_dirs=input_dirs))
    return problems


def _check_reserved_slug(entry: EntryFiles) -> None:
    """Refuse a slug of occbench/reproduced_entries.txt unless the entry is that line's run: otherwise
    ``--slug synth-iso --replace`` would put anyone's result where the project's reproduced entry was.

    Raises:
        SubmissionError: the slug is reserved and the entry does not record the listed run.
    """
    if entry.slug not in reproducible_slugs():
        return
    data = entry.files.get(str(entry.meta.get("result_file", "results.json")))
    result = json.loads(data) if entry.source == "reproduced" and data is not None else None
    if not matches_reproduced_entry(entry.slug, result, method=entry.meta.get("method"),
                                    floor=entry.meta.get("floor", False)):
        raise SubmissionError(f"--slug {entry.slug}: reserved for the project's reproduced entries "
                              f"({REPRODUCED_ENTRIES_FILE.name}); this entry is not its listed run, "
                              "choose another slug")


def submit_entry(entry: EntryFiles, submissions_dir: str | Path, leaderboard: str | Path, *,
                 replace: bool = False, html_dir: str | Path | None = None, inputs: Sequence[str | Path] = (),
                 input_dirs: Sequence[str | Path] = ()) -> SubmitOutcome:
    """Write ``entry`` as ``<submissions_dir>/<slug>/``, re-render the leaderboard, and check it as CI does.

    Steps: the folder is written in a temporary directory inside ``submissions_dir`` (nested one level
    deeper, so that no reader takes it for an entry) and checked alone with the leaderboard's entry checks;
    it is then renamed into place (with ``replace``, swapped with the old entry in one step); all entries
    are collected with the checks of ``leaderboard render --check`` and LEADERBOARD.md (and ``html_dir``,
    when given) is rendered from them, so the result passes that check. Any failure restores the previous
    entry and LEADERBOARD.md (the site is written last, and only on success). ``inputs`` / ``input_dirs``:
    what the caller read to make the entry; no output may replace them (:func:`output_problems`).

    Raises:
        SubmissionError / UsageError / ResultError: every problem, one line each; nothing is changed then.
    """
    _check_reserved_slug(entry)
    subs, md = Path(submissions_dir), Path(leaderboard)
    site_dir = Path(html_dir) if html_dir is not None else None
    problems = _disk_problems(entry, subs, md, replace, site_dir, inputs, input_dirs)
    if problems:
        raise UsageError(problems)
    old_md = read_leaderboard(md, UsageError, label="--leaderboard")  # before anything is written
    target = subs / entry.slug
    staging = Path(tempfile.mkdtemp(prefix=".occbench-submit-", dir=subs))
    swapped = existed = False
    try:
        folder = staging / entry.slug
        folder.mkdir()
        for name, data in entry.files.items():
            (folder / name).write_bytes(data)
        alone = collect_entries(staging)  # the same checks as --check, on the new entry alone
        if alone.problems:
            raise SubmissionError([p.replace(str(staging), str(subs)) for p in alone.problems])
        existed = replace_dir(folder, target)
        swapped = True
        # all entries with the new one: any problem refuses the submission
        rendered = render_outputs(collect_entries(subs), with_site=site_dir is not None)
        text = rendered.markdown
        atomic_write_text(md, text)
        pages = None
        if rendered.site is not None and site_dir is not None:
            write_site(rendered.site, site_dir, inputs=[*leaderboard_inputs(subs), *input_dirs, *inputs, md])
            pages = len(rendered.site)
    except BaseException:
        if swapped:
            if existed:
                replace_dir(staging / entry.slug, target)  # the old entry back in place
            else:
                target.rename(staging / entry.slug)
            if old_md is None:
                md.unlink(missing_ok=True)
            else:
                atomic_write_text(md, old_md)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return SubmitOutcome(slug=entry.slug, folder=target, replaced=existed,
                         changed_rows=changed_rows(old_md or "", text), site_pages=pages)
