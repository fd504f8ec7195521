"""Metadata of a leaderboard entry: ``submissions/<slug>/meta.json`` (and ``reported.json``).

Every entry is one folder. Its ``meta.json`` describes the method and where the numbers come from; unknown
fields are refused, so a typo cannot silently drop information (as MTEB's ``extra="forbid"`` metadata).

``meta.json`` fields (all required unless marked optional):

==========================  ==========================================================================
``method``                  display name of the method (variant included, e.g. ``EmbodiedOcc (version B)``)
``paper``                   the method's paper (title or arXiv id), or null (e.g. the non-learned prior)
``venue``                   venue short name (``ECCV``, ``arXiv``), or null
``year``                    publication year, or null
``code_url``                URL of the method's code, or null
``input_modality``          what the method sees at test time (``rgb``, ``rgb+predicted-depth``, ...)
``pretrained_depth_prior``  name of a pretrained depth network used (``Depth-Anything``), or null
``extra_data``              list of training data / supervision beyond the benchmark's train split
                            (``["GT-depth supervision"]``); empty list = none
``training_data_fraction``  fraction of the training split used, in (0, 1]
``protocol``                occbench protocol name it was measured with, or null when not stated
``protocol_verified``       false when the protocol is assumed (the source does not say how it scored)
``dataset``                 dataset registry name (``nyuv2``, ``occscannet``, ``synth-occscannet``)
``split``                   evaluated split (``test``, ``val``)
``source``                  ``reproduced`` (numbers computed here by ``occbench eval`` from predictions;
                            the result file lies next to meta.json) or ``reported`` (copied from a paper;
                            values in ``reported.json``)
``reported_in``             reported only: where the numbers are printed, e.g. ``ISO paper Table 2``
``result_file``             optional, reproduced only: result file name (default ``results.json``), a
                            relative path inside the entry folder (no ``..``)
``floor``                   optional: true for the non-learned prior, drawn as the floor row, unranked
``cited_in_mixed_tables``   optional: paper tables that print this row next to rows of another protocol
``flags``                   optional: warnings shown as footnotes (``trained with GT-depth supervision``)
``notes``                   optional: free text, not rendered
==========================  ==========================================================================

``reported.json`` holds the values exactly as printed, as decimal *strings* in % (so that ``27.0`` and
``27.00`` stay distinguishable; the number of decimals sets the rounding tolerance of the consistency
check), each a percentage in [0, 100] (at most 3 integer digits and 6 decimals, no sign or exponent):
``{"iou": "47.11", "miou": "31.25", "per_class_iou": {"ceiling": "14.21", ...}}``;
``per_class_iou``, ``precision`` and ``recall`` are optional. ``per_class_printed_decimals`` (optional int)
states that the original source printed fewer per-class decimals than the transcription shows (a table printing
``40.9`` copied as ``40.90``); the consistency check then allows that coarser rounding.

No string of a ``meta.json`` (nor of a result file, :func:`occbench.leaderboard.rows.check_result`) may hold an
absolute local path (:mod:`occbench.leaderboard.local_paths`).

Nothing outside an entry is read: :func:`load_meta` refuses, with one line naming the ``meta.json``, an entry
folder that resolves outside the submissions folder, and a ``meta.json``, ``reported.json`` or result file that
resolves (symlinks followed) outside its entry folder; the readers accept regular files only
(:mod:`occbench.io.safe_io`).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from occbench.errors import SubmissionError, printable
from occbench.io.outputs import resolves_below
from occbench.io.safe_json import load_json_file
from occbench.labels import CLASS_NAMES
from occbench.leaderboard.local_paths import local_path_problems
from occbench.result_schema import describe_value, is_number

META_FILE = "meta.json"
REPORTED_FILE = "reported.json"

#: the semantic classes, in the paper's column order (mIoU is their mean)
SEMANTIC_CLASSES: tuple[str, ...] = CLASS_NAMES[1:]

#: a percentage as a paper prints it: at most 3 integer digits and 6 decimals, no sign, no exponent (so always
#: finite); its value must also lie in [0, 100] (:func:`_value`)
_PERCENT = re.compile(r"^\d{1,3}(\.\d{1,6})?$")

#: field -> (accepted types, required)
_META_FIELDS: dict[str, tuple[tuple[type, ...], bool]] = {
    "method": ((str,), True),
    "paper": ((str, type(None)), True),
    "venue": ((str, type(None)), True),
    "year": ((int, type(None)), True),
    "code_url": ((str, type(None)), True),
    "input_modality": ((str,), True),
    "pretrained_depth_prior": ((str, type(None)), True),
    "extra_data": ((list,), True),
    "training_data_fraction": ((int, float), True),
    "protocol": ((str, type(None)), True),
    "protocol_verified": ((bool,), True),
    "dataset": ((str,), True),
    "split": ((str,), True),
    "source": ((str,), True),
    "reported_in": ((str, type(None)), False),
    "result_file": ((str,), False),
    "floor": ((bool,), False),
    "cited_in_mixed_tables": ((list,), False),
    "flags": ((list,), False),
    "notes": ((list, str), False),
}

#: meta.json fields the local-path scan leaves to their own, more precise check (an absolute result_file)
_OWN_RULES = frozenset({"result_file"})

_REPORTED_FIELDS = ("iou", "miou", "per_class_iou", "precision", "recall", "per_class_printed_decimals")


@dataclass(frozen=True)
class ReportedValue:
    """A number as printed in a paper: its text (``"29.03"``) and value; ``decimals`` = digits after the point."""

    text: str

    @property
    def value(self) -> float:
        """The printed number as a float (in %)."""
        return float(self.text)

    @property
    def decimals(self) -> int:
        """Number of digits after the decimal point as printed."""
        return len(self.text.split(".", 1)[1]) if "." in self.text else 0


@dataclass(frozen=True)
class ReportedScores:
    """The values of ``reported.json`` (in %, exactly as printed)."""

    iou: ReportedValue | None
    miou: ReportedValue
    per_class_iou: dict[str, ReportedValue] | None
    precision: ReportedValue | None = None
    recall: ReportedValue | None = None
    per_class_printed_decimals: int | None = None


@dataclass(frozen=True)
class SubmissionMeta:
    """A validated ``meta.json`` (see the module docstring for each field)."""

    slug: str
    folder: Path
    method: str
    paper: str | None
    venue: str | None
    year: int | None
    code_url: str | None
    input_modality: str
    pretrained_depth_prior: str | None
    extra_data: tuple[str, ...]
    training_data_fraction: float
    protocol: str | None
    protocol_verified: bool
    dataset: str
    split: str
    source: str
    reported_in: str | None = None
    result_file: str = "results.json"
    floor: bool = False
    cited_in_mixed_tables: tuple[str, ...] = ()
    flags: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default=(), compare=False)

    @property
    def result_path(self) -> Path:
        """Where a reproduced entry's result file is."""
        return self.folder / self.result_file

    @property
    def reported_path(self) -> Path:
        """Where a reported entry's values are."""
        return self.folder / REPORTED_FILE


def parse_meta(data: Any, origin: Path) -> SubmissionMeta:
    """Validate a ``meta.json`` dict read from ``origin`` (the file's path).

    Raises:
        SubmissionError: one line per problem (unknown field, missing field, wrong type, bad value).
    """
    if not isinstance(data, dict):
        raise SubmissionError(f"{origin}: must hold a JSON object")
    problems: list[str] = []
    for key in sorted(set(data) - set(_META_FIELDS)):
        problems.append(f"{origin}: unknown field {key!r} (known: {', '.join(sorted(_META_FIELDS))})")
    # an entry is published: no machine's paths in its free text (the named fields have their own rules)
    problems.extend(local_path_problems({k: v for k, v in data.items() if k not in _OWN_RULES}, str(origin)))
    for key, (types, required) in _META_FIELDS.items():
        if key not in data:
            if required:
                problems.append(f"{origin}: missing field {key!r}")
            continue
        value = data[key]
        # bool is an int subclass: refuse true/false where a number is expected
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            names = "/".join("null" if t is type(None) else t.__name__ for t in types)
            problems.append(f"{origin}: field {key!r} must be {names}, got {value!r}")
    if problems:
        raise SubmissionError(problems)

    for key in ("extra_data", "cited_in_mixed_tables", "flags"):
        if not all(isinstance(v, str) for v in data.get(key, [])):
            problems.append(f"{origin}: field {key!r} must be a list of strings")
    raw_fraction = data["training_data_fraction"]
    # is_number first: float() of an integer like 10**400 raises OverflowError
    fraction = float(raw_fraction) if is_number(raw_fraction, 0, 1) else math.nan
    if not 0.0 < fraction <= 1.0:
        problems.append(f"{origin}: training_data_fraction must be in (0, 1], got {describe_value(raw_fraction)}")
    source = data["source"]
    if source not in ("reproduced", "reported"):
        problems.append(f"{origin}: source must be 'reproduced' or 'reported', got {source!r}")
    if source == "reported" and not data.get("reported_in"):
        problems.append(f"{origin}: a reported entry needs 'reported_in' (paper and table)")
    if source == "reported" and "result_file" in data:
        problems.append(f"{origin}: 'result_file' is only for reproduced entries")
    if "result_file" in data:
        problems.extend(_result_file_problems(data["result_file"], origin))
    if source == "reproduced" and data["protocol"] is None:
        problems.append(f"{origin}: a reproduced entry must name its protocol")
    if source == "reproduced" and not data["protocol_verified"]:
        problems.append(f"{origin}: a reproduced entry's protocol is verified by construction (set true)")
    if data["protocol"] is None and data["protocol_verified"]:
        problems.append(f"{origin}: protocol_verified is true but protocol is null")
    if problems:
        raise SubmissionError(problems)

    notes = data.get("notes", ())
    return SubmissionMeta(
        slug=origin.parent.name, folder=origin.parent, method=data["method"], paper=data["paper"],
        venue=data["venue"], year=data["year"], code_url=data["code_url"],
        input_modality=data["input_modality"], pretrained_depth_prior=data["pretrained_depth_prior"],
        extra_data=tuple(data["extra_data"]), training_data_fraction=fraction, protocol=data["protocol"],
        protocol_verified=data["protocol_verified"], dataset=data["dataset"], split=data["split"],
        source=source, reported_in=data.get("reported_in"), result_file=data.get("result_file", "results.json"),
        floor=data.get("floor", False), cited_in_mixed_tables=tuple(data.get("cited_in_mixed_tables", ())),
        flags=tuple(data.get("flags", ())), notes=(notes,) if isinstance(notes, str) else tuple(notes),
    )


def _result_file_problems(name: str, origin: Path) -> list[str]:
    """Why ``result_file`` does not name a file inside the entry folder (empty list: it does)."""
    if os.path.isabs(name):
        return [f"{origin}: result_file {name!r} is an absolute path; name a file inside the entry folder"]
    if ".." in name.split("/"):
        return [f"{origin}: result_file {name!r} goes up with '..'; name a file inside the entry folder"]
    if "\0" in name or name.split("/")[-1] in ("", "."):
        return [f"{origin}: result_file {name!r} does not name a file inside the entry folder"]
    return []


def _outside(path: Path, folder: Path, meta_path: Path, what: str) -> str | None:
    """A problem line when ``path`` (symlinks followed, whether it exists or not) does not lie inside
    ``folder``, else None; ``what`` names the file in the message."""
    if resolves_below(path, folder):
        return None
    how = "is a symlink to" if os.path.islink(path) else "resolves to"
    return (f"{meta_path}: {what} {how} {os.path.realpath(path)}, outside the entry folder {folder}; an entry's "
            "files must lie inside its folder")


#: largest meta.json / reported.json
MAX_META_BYTES = 1 << 20


def _read_json(path: Path) -> Any:
    """A bounded JSON read (:mod:`occbench.io.safe_json`: regular file, size and nesting capped, no NaN)."""
    if not path.exists() and not path.is_symlink():
        raise SubmissionError(f"{path}: file not found")
    return load_json_file(path, SubmissionError, problem="not readable JSON", what="meta file",
                          max_bytes=MAX_META_BYTES)


def load_meta(folder: str | Path, submissions_dir: str | Path | None = None) -> SubmissionMeta:
    """Read and validate ``<folder>/meta.json``; nothing outside the entry is read.

    Refused, one line naming the meta.json, before the file in question is opened: (with ``submissions_dir``)
    an entry folder that resolves outside that folder (a symlinked entry); a ``meta.json``, and then the data
    file of the entry (the result file of a reproduced entry, ``reported.json`` of a reported one), that
    resolves (``os.path.realpath``: symlinks followed, dangling ones too) outside the entry folder.

    Raises:
        SubmissionError: one line per problem.
    """
    folder = Path(folder)
    path = folder / META_FILE
    if submissions_dir is not None:
        if not resolves_below(folder, submissions_dir):
            raise SubmissionError(f"{path}: the entry folder {folder.name} resolves to {os.path.realpath(folder)}, "
                                  f"outside the submissions folder {submissions_dir}; an entry's files must lie "
                                  "inside it")
    outside = _outside(path, folder, path, META_FILE)
    if outside is not None:
        raise SubmissionError(outside)
    meta = parse_meta(_read_json(path), path)
    data_file, what = ((meta.result_path, f"result file {meta.result_file}") if meta.source == "reproduced"
                       else (meta.reported_path, REPORTED_FILE))
    outside = _outside(data_file, folder, path, what)
    if outside is not None:
        raise SubmissionError(outside)
    return meta


def _value(raw: Any, where: str, problems: list[str]) -> ReportedValue | None:
    """A reported percentage, or None with the problem appended: a decimal string (as printed) in [0, 100]."""
    if not isinstance(raw, str) or not _PERCENT.match(raw) or float(raw) > 100.0:
        shown = printable(repr(raw))
        shown = shown if len(shown) <= 40 else shown[:40] + "..."
        problems.append(f"{where} must be a percentage in [0, 100] written as a decimal string as printed "
                        f"(e.g. \"31.25\"), got {shown}")
        return None
    return ReportedValue(raw)


def parse_reported(data: Any, origin: Path) -> ReportedScores:
    """Validate a ``reported.json`` dict read from ``origin``.

    Raises:
        SubmissionError: unknown or missing fields, values not written as decimal strings, unknown classes.
    """
    if not isinstance(data, dict):
        raise SubmissionError(f"{origin}: must hold a JSON object")
    problems: list[str] = []
    for key in sorted(set(data) - set(_REPORTED_FIELDS)):
        problems.append(f"{origin}: unknown field {key!r} (known: {', '.join(_REPORTED_FIELDS)})")
    if "miou" not in data:
        problems.append(f"{origin}: missing field 'miou'")
    values: dict[str, ReportedValue | None] = {}
    for key in ("iou", "miou", "precision", "recall"):
        if data.get(key) is not None:
            values[key] = _value(data[key], f"{origin}: {key}", problems)
    per_class: dict[str, ReportedValue] | None = None
    if data.get("per_class_iou") is not None:
        raw = data["per_class_iou"]
        if not isinstance(raw, dict) or set(raw) != set(SEMANTIC_CLASSES):
            problems.append(f"{origin}: per_class_iou must have exactly the 11 classes "
                            f"{', '.join(SEMANTIC_CLASSES)}")
        else:
            per_class = {}
            for name in SEMANTIC_CLASSES:
                v = _value(raw[name], f"{origin}: per_class_iou[{name}]", problems)
                if v is not None:
                    per_class[name] = v
    printed = data.get("per_class_printed_decimals")
    if printed is not None and (not isinstance(printed, int) or isinstance(printed, bool) or printed < 0):
        problems.append(f"{origin}: per_class_printed_decimals must be a non-negative integer, got {printed!r}")
    if problems:
        raise SubmissionError(problems)
    miou = values["miou"]
    assert miou is not None
    return ReportedScores(iou=values.get("iou"), miou=miou, per_class_iou=per_class,
                          precision=values.get("precision"), recall=values.get("recall"),
                          per_class_printed_decimals=printed)


def load_reported(meta: SubmissionMeta) -> ReportedScores:
    """Read and validate the ``reported.json`` of a reported entry."""
    return parse_reported(_read_json(meta.reported_path), meta.reported_path)


def list_entries(submissions_dir: str | Path) -> list[Path]:
    """The entry folders under ``submissions_dir`` (those holding a meta.json), sorted by name.

    Raises:
        SubmissionError: the directory does not exist.
    """
    root = Path(submissions_dir)
    if not root.is_dir():
        raise SubmissionError(f"{root}: submissions directory not found")
    return sorted(p.parent for p in root.glob(f"*/{META_FILE}"))
