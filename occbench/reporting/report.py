"""Comparison tables (markdown, CSV, LaTeX booktabs) and PNG plots from any set of result files.

Pure functions: :func:`comparison_table` returns text; :func:`per_class_bars_png` and
:func:`data_scaling_png` return PNG bytes (matplotlib, headless Agg canvas); only :func:`write_plots`
writes files (atomically). Tables follow the ISO paper's layout: method, IoU, the 11 class IoUs, mIoU,
all x100 with 2 decimals, the best value of each column in bold.

Results are comparable only when they were scored under one protocol (id, dataset, scoring semantics) on one
frame list (:func:`occbench.results.comparison_key`, the inputs of the protocol fingerprint, the same for every
result schema) and, where both carry one, against the same ground truth (``gt_digest``). A set of results
that is not is refused, one line per other protocol naming a file of each, as ``occbench compare`` refuses a
pair, unless ``allow_mixed`` is set; then every row names its protocol and nothing is set in bold (a
"best" across protocols would be meaningless). Incomplete results (``--partial``) and shards are marked
``(partial ...)`` and never set in bold. Labels are escaped for the target format (markdown: ``|``, ``<``,
``>``, ``&``, backslashes and line breaks, :func:`escape_markdown_cell`).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from occbench.errors import ResultError
from occbench.io.outputs import atomic_write_bytes
from occbench.io.safe_json import load_json_file
from occbench.labels import CLASS_NAMES
from occbench.reporting.charts import ClassBarsChart, ScalingChart, to_png
from occbench.reporting.text import escape_markdown_cell
from occbench.result_schema import Result
from occbench.results import comparison_key, load_result, verify_result

SEMANTIC = CLASS_NAMES[1:]
#: (key, header) of the numeric columns, in table order
COLUMNS: tuple[tuple[str, str], ...] = (("iou", "IoU"), *((c, c) for c in SEMANTIC), ("miou", "mIoU"))
#: the files :func:`write_plots` may write into its folder
PLOT_FILES: tuple[str, str] = ("per_class_iou.png", "data_scaling.png")


@dataclass(frozen=True)
class ReportEntry:
    """One result file with the label it is shown under.

    ``label`` is the ``method`` of a ``meta.json`` next to the file, else ``extra.method`` or
    ``extra.run.baseline`` (written by ``run-baseline``) of the result, else the file name (its folder's name
    for ``results.json``). Incomplete results are marked ``(partial)``. ``training_fraction`` comes from the same places
    (``training_data_fraction`` / ``extra.train_fraction`` / ``extra.run.train_fraction``), default 1.
    """

    path: Path
    result: Result
    label: str
    training_fraction: float

    @property
    def protocol_name(self) -> str:
        """Name of the protocol the result was scored with."""
        return str(self.result["protocol"]["name"])

    @property
    def fingerprint(self) -> str:
        """Protocol fingerprint as recorded (schema 2: identity hash + frame-list hash)."""
        return str(self.result["protocol"].get("fingerprint"))

    @property
    def ranked(self) -> bool:
        """True for a complete, unsharded result: only those can hold the best value of a column."""
        return self.result.get("complete") is True and not self.result.get("shard")

    def describe(self) -> str:
        """``path (protocol P, dataset D, n frames)`` for messages."""
        return (f"{self.path} (protocol {self.protocol_name}, dataset {self.result.get('dataset')}, "
                f"{self.result.get('n_frames')} frames)")

    def percent(self, key: str) -> float:
        """A score x100: ``iou``, ``miou``, ``precision``, ``recall`` or a class name."""
        if key in ("iou", "miou", "precision", "recall"):
            return 100.0 * float(self.result[key])
        return 100.0 * float(self.result["per_class_iou"][key])


def meta_beside(result_path: str | Path) -> Path:
    """The ``meta.json`` a result's row label and training fraction are read from: the one in its folder."""
    return Path(result_path).parent / "meta.json"


def report_inputs(paths: Sequence[str | Path]) -> list[Path]:
    """Every file :func:`load_report_entries` reads for ``paths``: the result files and the ``meta.json``
    beside each (whether there or not), for the output-path checks of ``report --out`` / ``--plot-dir``."""
    files = [Path(p) for p in paths]
    return files + list(dict.fromkeys(meta_beside(p) for p in files))


def _describe(path: Path, result: Result) -> tuple[str, float]:
    # ``extra`` is free-form (an object or null, result_schema): only a string names the row
    extra = result.get("extra") if isinstance(result.get("extra"), dict) else {}
    run = extra.get("run") if isinstance(extra.get("run"), dict) else {}  # what run-baseline records
    named = [v for v in (extra.get("method"), run.get("baseline")) if isinstance(v, str) and v]
    # a generic file name (results.json) says nothing: its folder names the run
    label: str = named[0] if named else (path.parent.resolve().name if path.stem == "results" else path.stem)
    fraction = extra.get("train_fraction", run.get("train_fraction", extra.get("training_data_fraction", 1.0)))
    meta_path = meta_beside(path)
    if meta_path.is_file():
        try:
            meta = load_json_file(meta_path, ResultError, max_bytes=1 << 20)  # bounded (occbench.io.safe_json)
            if isinstance(meta, dict):
                label = meta.get("method", label) if isinstance(meta.get("method", label), str) else label
                fraction = meta.get("training_data_fraction", fraction)
        except ResultError:
            pass  # a broken meta.json is the leaderboard's business; the result itself is still usable
    try:
        fraction = float(fraction)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer too large for a float
        fraction = 1.0
    return label, fraction


def load_report_entries(paths: Sequence[str | Path]) -> list[ReportEntry]:
    """Load and verify result files.

    Raises:
        ResultError: one line per problem over all files (unreadable, numbers not following from the
            confusion matrix).
    """
    problems: list[str] = []
    entries: list[ReportEntry] = []
    for raw in paths:
        path = Path(raw)
        try:
            result = load_result(path)
        except ResultError as exc:
            problems.extend(exc.problems)
            continue
        found = verify_result(result, str(path))
        if not isinstance(result.get("protocol"), dict) or "name" not in result["protocol"]:
            found.append(f"{path}: no protocol name")
        if found:
            problems.extend(found)
            continue
        label, fraction = _describe(path, result)
        shard = result.get("shard")
        if isinstance(shard, dict):
            label += (f" (partial: shard {shard.get('index')}/{shard.get('count')}, {result.get('n_frames')}/"
                      f"{result.get('n_frames_expected')} frames, not ranked)")
        elif result.get("complete") is not True:
            label += f" (partial: {result.get('n_frames')}/{result.get('n_frames_expected')} frames, not ranked)"
        entries.append(ReportEntry(path=path, result=result, label=label, training_fraction=fraction))
    if problems:
        raise ResultError(problems)
    return entries


_MIXED_HINT = "pass --allow-mixed to tabulate them anyway (rows marked with their protocol, no bold)"


def check_comparable(entries: Sequence[ReportEntry]) -> list[str]:
    """Problems when ``entries`` are not comparable (empty = comparable): one line for each further
    (protocol, dataset, frame list) naming a file of it and the first file, then one per ground-truth
    digest that differs from the first one's among results of one protocol."""
    if not entries:
        return []
    first = entries[0]
    groups: dict[tuple[Any, ...], ReportEntry] = {comparison_key(first.result): first}
    problems: list[str] = []
    for e in entries[1:]:
        key = comparison_key(e.result)
        if key not in groups:
            groups[key] = e
            problems.append(f"{first.describe()} and {e.describe()} were scored under different protocols, "
                            f"datasets or frame lists; they are not comparable; {_MIXED_HINT}")
    if problems:
        return problems
    digests: dict[str, ReportEntry] = {}
    for e in entries:
        digest = e.result.get("gt_digest")
        if isinstance(digest, str) and digest not in digests:
            digests[digest] = e
    if len(digests) > 1:
        (_, a), *others = digests.items()
        problems.extend(f"{a.path} and {b.path} were scored against different ground truth (gt_digest differs); "
                        f"they are not comparable; {_MIXED_HINT}" for _, b in others)
    return problems


def _best(entries: Sequence[ReportEntry], key: str) -> set[int]:
    """Indices of the ranked rows (complete, unsharded) holding the best value of a column at the displayed
    rounding (ties all bold); none when fewer than two rows are ranked."""
    shown = {i: round(e.percent(key), 2) for i, e in enumerate(entries) if e.ranked}
    if len(shown) < 2:
        return set()
    top = max(shown.values())
    return {i for i, v in shown.items() if v == top}


_LATEX_SPECIALS: dict[str, str] = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "_": r"\_", "#": r"\#", "$": r"\$", "{": r"\{",
    "}": r"\}", "^": r"\^{}", "~": r"\~{}", "<": r"\textless{}", ">": r"\textgreater{}",
}


def _latex_escape(text: str) -> str:
    """LaTeX text-mode escape in one pass (so the braces of ``\textbackslash{}`` are not escaped again);
    control characters become spaces."""
    return "".join(_LATEX_SPECIALS.get(c, " " if (ord(c) < 32 or ord(c) == 127) else c) for c in text)


def comparison_table(entries: Sequence[ReportEntry], *, fmt: str = "markdown", allow_mixed: bool = False) -> str:
    """The comparison table of ``entries`` as ``markdown``, ``csv`` or ``latex`` (booktabs).

    Raises:
        ResultError: different protocol fingerprints without ``allow_mixed``; unknown format.
    """
    if not entries:
        raise ResultError("no results to tabulate")
    problems = check_comparable(entries)
    mixed = bool(problems)
    if mixed and not allow_mixed:
        raise ResultError(problems)
    if fmt == "csv":
        return _csv(entries)
    bold = {key: (set() if mixed else _best(entries, key)) for key, _ in COLUMNS}
    if fmt == "markdown":
        return _markdown(entries, bold, mixed)
    if fmt == "latex":
        return _latex(entries, bold, mixed)
    raise ResultError(f"unknown table format {fmt!r} (markdown, csv, latex)")


def _markdown(entries: Sequence[ReportEntry], bold: dict[str, set[int]], mixed: bool) -> str:
    head = ["method", *(["protocol"] if mixed else []), *(h for _, h in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" + "---|" * (len(head) - 1)]
    for i, e in enumerate(entries):
        cells = [escape_markdown_cell(e.label)] + ([f"{escape_markdown_cell(e.protocol_name)} ⚠"] if mixed else [])
        for key, _ in COLUMNS:
            v = f"{e.percent(key):.2f}"
            cells.append(f"**{v}**" if i in bold[key] else v)
        lines.append("| " + " | ".join(cells) + " |")
    protos = sorted({(e.protocol_name, e.fingerprint) for e in entries})
    note = ("\n⚠ rows scored under different protocols or frame lists: not comparable, not ranked "
            f"({'; '.join(f'{escape_markdown_cell(n)} {f}' for n, f in protos)}).\n" if mixed
            else f"\nAll rows: protocol `{protos[0][0]}`, fingerprint `{protos[0][1]}`; values x100.\n")
    if any(not e.ranked for e in entries):
        note += "Rows marked *partial* (incomplete or a shard) are never set in bold.\n"
    return "\n".join(lines) + "\n" + note


def _latex(entries: Sequence[ReportEntry], bold: dict[str, set[int]], mixed: bool) -> str:
    ncols = len(COLUMNS)
    spec = "l" + ("l" if mixed else "") + "c" * ncols
    head = ["Method", *(["Protocol"] if mixed else []), "IoU",
            *(rf"\rotatebox{{90}}{{{c}}}" for c in SEMANTIC), "mIoU"]
    lines = [rf"\begin{{tabular}}{{{spec}}}", r"\toprule", " & ".join(head) + r" \\", r"\midrule"]
    for i, e in enumerate(entries):
        cells = [_latex_escape(e.label)] + ([_latex_escape(e.protocol_name)] if mixed else [])
        for key, _ in COLUMNS:
            v = f"{e.percent(key):.2f}"
            cells.append(rf"\textbf{{{v}}}" if i in bold[key] else v)
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    if mixed:
        lines.append("% WARNING: rows scored under different protocols; not comparable")
    return "\n".join(lines) + "\n"


def _csv(entries: Sequence[ReportEntry]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["method", "result_file", "protocol", "fingerprint", "n_frames", "complete",
                     "training_fraction", "iou", "precision", "recall", *SEMANTIC, "miou"])
    for e in entries:
        writer.writerow([e.label, str(e.path), e.protocol_name, e.fingerprint, e.result.get("n_frames"),
                         e.result.get("complete"), e.training_fraction,
                         *(f"{e.percent(k):.4f}" for k in ("iou", "precision", "recall", *SEMANTIC, "miou"))])
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------ plots


def class_bars_chart(entries: Sequence[ReportEntry]) -> ClassBarsChart:
    """Per-class IoU and mIoU of every entry, side by side (``label (protocol)``)."""
    keys = (*SEMANTIC, "miou")
    return ClassBarsChart(title="Per-class IoU", categories=keys,
                          labels=tuple(k if k != "miou" else "mIoU" for k in keys),
                          entries=tuple((f"{e.label} ({e.protocol_name})", {k: e.percent(k) for k in keys})
                                        for e in entries))


def per_class_bars_png(entries: Sequence[ReportEntry]) -> bytes:
    """Grouped bars: per-class IoU (and mIoU) in %, one bar colour per method; class names in their colour."""
    return to_png(class_bars_chart(entries))


def scaling_series(entries: Sequence[ReportEntry]) -> dict[str, list[tuple[float, float, float]]]:
    """``label -> [(training fraction, IoU %, mIoU %), ...]`` sorted by fraction, for labels with >1 fraction."""
    by_label: dict[str, list[tuple[float, float, float]]] = {}
    for e in entries:
        by_label.setdefault(e.label, []).append((e.training_fraction, e.percent("iou"), e.percent("miou")))
    return {k: sorted(v) for k, v in sorted(by_label.items()) if len({f for f, _, _ in v}) > 1}


def data_scaling_png(series: dict[str, list[tuple[float, float, float]]]) -> bytes:
    """Training fraction (%) against IoU (dashed) and mIoU (solid), one colour per method."""
    return to_png(ScalingChart(title="Data scaling", series=series))


def write_plots(entries: Sequence[ReportEntry], plot_dir: str | Path, *, allow_mixed: bool = False) -> list[Path]:
    """Write ``per_class_iou.png`` and, when some method has several training fractions, ``data_scaling.png``.

    Raises:
        ResultError: different protocols without ``allow_mixed``.
    """
    problems = check_comparable(entries)
    if problems and not allow_mixed:
        raise ResultError(problems)
    out_dir = Path(plot_dir)
    written = [out_dir / PLOT_FILES[0]]
    atomic_write_bytes(written[0], per_class_bars_png(entries))
    series = scaling_series(entries)
    if series:
        written.append(out_dir / PLOT_FILES[1])
        atomic_write_bytes(written[-1], data_scaling_png(series))
    return written
