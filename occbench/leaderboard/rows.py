"""The rows of the leaderboard: :class:`Row`, built from one entry (a reported row from ``reported.json``, with
its consistency check; a reproduced row from a result file, with every check that keeps a result off the board:
:func:`check_result`), and what both renderers (markdown and site) show of rows: their source, notes, ranking,
data-scaling rows and grouping into tables.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

from occbench.errors import OccbenchError
from occbench.leaderboard.entries import SEMANTIC_CLASSES, ReportedScores, SubmissionMeta, load_reported
from occbench.leaderboard.local_paths import local_path_problems
from occbench.leaderboard.reproduced import reproduced_here
from occbench.protocols import Protocol, load_protocol
from occbench.reporting.text import escape_markdown_cell
from occbench.result_schema import Result
from occbench.results import load_result, verify_result
from occbench.synth import DEFAULT_CONFIGS, SYNTH_VERSION, default_data_name

#: column headers of the per-class columns, as the papers abbreviate them
CLASS_HEADERS: dict[str, str] = {
    "ceiling": "ceil.", "floor": "floor", "wall": "wall", "window": "win.", "chair": "chair", "bed": "bed",
    "sofa": "sofa", "table": "table", "tvs": "tvs", "furniture": "furn.", "objects": "objs.",
}

DATASET_TITLES: dict[str, str] = {
    "nyuv2": "NYUv2", "occscannet": "Occ-ScanNet", "synth-occscannet": "synthetic Occ-ScanNet (embedded)",
    "synth-nyuv2": "synthetic NYUv2 (embedded)",
}


@dataclass(frozen=True)
class Row:
    """One table row. Numbers are in % as text: printed text for reported rows, ``100 * x`` to 2 decimals
    for reproduced rows (so that the table shows exactly what was printed or computed)."""

    meta: SubmissionMeta
    iou: str | None
    miou: str
    per_class: dict[str, str] | None
    miou_value: float
    #: set when the printed mIoU is not the mean of the printed per-class values
    inconsistency: str | None = None
    frames: int | None = None
    #: the loaded, checked result of a reproduced row (read once by collect_entries)
    result: Result | None = field(default=None, compare=False, repr=False)


def consistency_gap(reported: ReportedScores) -> tuple[float, float] | None:
    """``(mean of per-class - printed mIoU, rounding bound)`` of a reported row, or None without per-class.

    The bound is ``0.5 * 10**-d_mIoU + mean_i(0.5 * 10**-d_i)`` with ``d`` the printed decimals (per-class
    decimals capped by ``per_class_printed_decimals`` when the source printed fewer than transcribed).
    """
    if reported.per_class_iou is None:
        return None
    values = [reported.per_class_iou[c] for c in SEMANTIC_CLASSES]
    mean = sum(v.value for v in values) / len(values)
    printed = reported.per_class_printed_decimals
    decimals = [v.decimals if printed is None else min(v.decimals, printed) for v in values]
    bound = 0.5 * 10.0 ** -reported.miou.decimals + sum(0.5 * 10.0 ** -d for d in decimals) / len(values)
    return mean - reported.miou.value, bound


def reported_row(meta: SubmissionMeta, problems: list[str]) -> Row | None:
    try:
        rep = load_reported(meta)
    except OccbenchError as exc:
        problems.extend(exc.problems)
        return None
    flag = None
    gap = consistency_gap(rep)
    if gap is not None and abs(gap[0]) > gap[1] + 1e-9:
        mean = rep.miou.value + gap[0]
        flag = (f"printed mIoU {rep.miou.text} is not the mean of the printed per-class values ({mean:.3f}, "
                f"gap {gap[0]:+.3f}, rounding allows {gap[1]:.3f})")
    per_class = {c: v.text for c, v in rep.per_class_iou.items()} if rep.per_class_iou else None
    return Row(meta=meta, iou=rep.iou.text if rep.iou else None, miou=rep.miou.text, per_class=per_class,
               miou_value=rep.miou.value, inconsistency=flag)


def check_result(result: Result, meta: SubmissionMeta, origin: str) -> list[str]:
    """Problems that keep a reproduced result off the leaderboard (empty list = fine).

    Checks: numbers follow from the confusion matrix; the protocol is a registered one (not a
    ``--protocol path.json`` file: ``protocol.registered`` is absent or true); protocol and dataset match the
    meta; the protocol semantics hash equals the current protocol file's; the result is scored on the
    protocol's evaluation split, the one meta.json names; the result is complete and not a shard; no string
    of it holds an absolute local path (:mod:`occbench.leaderboard.local_paths`).
    """
    problems = list(verify_result(result, origin))
    problems.extend(local_path_problems(result, origin))
    proto_info = result.get("protocol") if isinstance(result.get("protocol"), dict) else {}
    name = proto_info.get("name")
    if proto_info.get("registered", True) is not True:
        # eval --protocol path.json: the rules came from a file, not from occbench's registry
        problems.append(f"{origin}: scored with an unregistered protocol file; only registered protocols "
                        "are ranked")
    if name != meta.protocol:
        problems.append(f"{origin}: protocol {name!r} differs from meta.json's {meta.protocol!r}")
    if result.get("dataset") != meta.dataset:
        problems.append(f"{origin}: dataset {result.get('dataset')!r} differs from meta.json's {meta.dataset!r}")
    try:
        protocol = load_protocol(str(name))
    except OccbenchError as exc:
        problems.append(f"{origin}: cannot load its protocol ({exc.problems[0]})")
    else:
        current = protocol.semantics_hash()
        if proto_info.get("semantics_hash") != current:
            problems.append(f"{origin}: protocol semantics hash {proto_info.get('semantics_hash')!r} does not "
                            f"match the current protocol file of {name!r} ({current}); re-evaluate")
        problems.extend(split_problems(result, meta, protocol, origin))
    if result.get("complete") is not True:
        problems.append(f"{origin}: incomplete result ({result.get('n_frames')} of "
                        f"{result.get('n_frames_expected')} expected frames); only complete results are ranked")
    if result.get("shard"):
        problems.append(f"{origin}: a partial (shard) result; merge the shards with `occbench merge` first")
    problems.extend(synthetic_data_drift(result, origin))
    return problems


def split_problems(result: Result, meta: SubmissionMeta, protocol: Protocol, origin: str) -> list[str]:
    """A ranked result is scored on its protocol's evaluation split (:attr:`Protocol.evaluation_split`), the split
    its meta.json names: a table ranks one split, and a result on the training frames must not enter it."""
    split = str(result.get("split"))
    ranked = protocol.canonical_split(protocol.evaluation_split)
    problems = []
    if protocol.canonical_split(split) != protocol.canonical_split(str(meta.split)):
        problems.append(f"{origin}: scored on split {split!r}, but meta.json says {meta.split!r}")
    if protocol.canonical_split(split) != ranked:
        problems.append(f"{origin}: scored on split {split!r}; protocol {protocol.name!r} ranks results on "
                        f"{protocol.evaluation_split!r} only")
    return problems


def synthetic_data_drift(result: Result, origin: str) -> list[str]:
    """A problem when a result was scored on synthetic data of another generator version than the current one.

    The protocol fingerprint covers the protocol and the frame ids, not the ground-truth content, and a new
    synthetic generator version keeps the frame ids. ``run-baseline`` records what identifies the data it
    scored on (``extra.data``, :func:`occbench.synth.data_identity`: generator version and configuration, never
    a path); its version must be the current generator's. Results without that record are not checked here;
    schema-2 results carry a ground-truth digest as well (:func:`entries_ground_truth_problems`).
    """
    dataset = result.get("dataset")
    extra = result.get("extra") or {}
    data = extra.get("data") if isinstance(extra, dict) else None
    if dataset not in DEFAULT_CONFIGS or not isinstance(data, dict) or data.get("generator") != "occbench.synth":
        return []
    version = data.get("version")
    if version == SYNTH_VERSION:
        return []
    used = (f"the default synthetic data {data['default']}" if isinstance(data.get("default"), str)
            else f"synthetic data of generator v{version}")
    return [f"{origin}: scored on {used}, the current generator makes {default_data_name(str(dataset))}; "
            "re-run it (scripts/reproduce_submissions.sh)"]


def reproduced_row(meta: SubmissionMeta, problems: list[str]) -> Row | None:
    path = meta.result_path
    try:
        result = load_result(path)
    except OccbenchError as exc:
        problems.extend(exc.problems)
        return None
    found = check_result(result, meta, str(path))
    if found:
        problems.extend(found)
        return None
    per_class = {c: f"{100.0 * float(result['per_class_iou'][c]):.2f}" for c in SEMANTIC_CLASSES}
    miou = 100.0 * float(result["miou"])
    return Row(meta=meta, iou=f"{100.0 * float(result['iou']):.2f}", miou=f"{miou:.2f}", per_class=per_class,
               miou_value=round(miou, 2), frames=result.get("n_frames"), result=result)


def protocol_or_none(name: str | None) -> Protocol | None:
    if name is None:
        return None
    try:
        return load_protocol(name)
    except OccbenchError:
        return None


def protocol_footnote(name: str) -> str:
    """One paragraph describing a protocol: id, unknown policy, grid and axis order, frame lists."""
    proto = protocol_or_none(name)
    if proto is None:
        return f"Protocol `{name}`: no protocol file of this name ships with this occbench."
    unknown = ("unknown (255) voxels are **ignored**" if proto.unknown_policy == "ignore"
               else "unknown (255) voxels are **scored as empty** (255 -> 0)")
    transform = (f", stored ground truth transposed by {tuple(proto.gt_axes_transform)}"
                 if proto.gt_axes_transform is not None else ", stored axis order used as it is")
    splits = []
    for split in proto.splits.values():
        spec = split.frames
        where = spec.get("dir") or spec.get("file") or spec.get("kind")
        head = f" (first {spec['head']} lines)" if spec.get("head") else ""
        count = f", {split.expected_frames} frames" if split.expected_frames is not None else ""
        splits.append(f"{split.name} = `{where}`{head}{count}")
    selected = "; checkpoints selected on the evaluation split" if proto.checkpoint_selected_on_eval_split else ""
    grid = "x".join(str(n) for n in proto.grid_shape)
    return (f"Protocol `{proto.name}` (`{proto.id}`, v{proto.version}, semantics hash `{proto.semantics_hash()}`): "
            f"{proto.title}. {unknown.capitalize()}; grid {grid} in axis order ({', '.join(proto.axis_order)})"
            f"{transform}; frame lists: {'; '.join(splits)}{selected}.")


#: the source label of a result-file row the project does not regenerate
SUBMITTED_RESULT = "submitted result file"


def source_kind(row: Row) -> str:
    """``reproduced here``, ``submitted result file`` or ``reported``: what a row's numbers are."""
    if row.meta.source != "reproduced":
        return "reported"
    return "reproduced here" if reproduced_here(row.meta, row.result) else SUBMITTED_RESULT


def source_cell(row: Row) -> str:
    kind = source_kind(row)
    if kind == "reported":
        return f"reported: {row.meta.reported_in}"
    frames = f", {row.frames} frames" if row.frames is not None else ""
    return f"{kind} (`submissions/{row.meta.slug}`{frames})"


class Notes:
    """Numbered footnotes of one table."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def add(self, text: str) -> str:
        if text not in self.lines:
            self.lines.append(text)
        return f"[{self.lines.index(text) + 1}]"

    def render(self) -> str:
        # the notes quote meta.json text (methods, flags): escaped like table cells
        return "".join(f"{i}. {escape_markdown_cell(line)}\n" for i, line in enumerate(self.lines, 1))


def row_notes(row: Row, notes: Notes) -> str:
    marks = []
    if row.inconsistency:
        marks.append("⚠ inconsistent " + notes.add(f"{row.meta.method}: {row.inconsistency}"))
    if row.meta.protocol is not None and not row.meta.protocol_verified:
        marks.append("? unverified protocol " + notes.add(
            "'?': the source does not state the protocol (or it is not verified); the row is shown under "
            "the protocol it most likely used and is not ranked"))
    if row.meta.cited_in_mixed_tables:
        marks.append("‡ " + notes.add(
            f"{row.meta.method}: also printed next to rows of another protocol in "
            f"{'; '.join(row.meta.cited_in_mixed_tables)} (mixed-protocol table)"))
    for flag in row.meta.flags:
        marks.append(notes.add(f"{row.meta.method}: {flag}"))
    extras = []
    if row.meta.pretrained_depth_prior:
        extras.append(f"depth prior: {row.meta.pretrained_depth_prior}")
    if row.meta.extra_data:
        extras.append("extra: " + ", ".join(row.meta.extra_data))
    return " ".join(marks + ([f"({'; '.join(extras)})"] if extras else []))


def ranked(rows: list[Row]) -> list[tuple[str, Row]]:
    """Rows sorted by mIoU (then IoU, then name); rank only for verified, learned rows; floor rows last."""
    def key(r: Row) -> tuple[float, float, str]:
        return (-r.miou_value, -(float(r.iou) if r.iou else -1.0), r.meta.method)

    main = sorted((r for r in rows if not r.meta.floor), key=key)
    floor = sorted((r for r in rows if r.meta.floor), key=key)
    out: list[tuple[str, Row]] = []
    rank = 0
    for r in main:
        rankable = r.meta.protocol is not None and r.meta.protocol_verified
        if rankable:
            rank += 1
        out.append((str(rank) if rankable else "-", r))
    out.extend(("floor", r) for r in floor)
    return out


def scaling_rows(rows: list[Row]) -> list[Row]:
    """All rows of the methods that have a row trained on less than 100 % (grouped by method name and
    source kind, sorted by fraction), so that a reduced-data row is always shown next to its full-data row."""
    by_method: dict[tuple[str, str], list[Row]] = defaultdict(list)
    for r in rows:
        by_method[(r.meta.method, r.meta.source)].append(r)
    out: list[Row] = []
    for key in sorted(by_method):
        group = by_method[key]
        if any(r.meta.training_data_fraction < 1.0 for r in group):
            out.extend(sorted(group, key=lambda r: (r.meta.training_data_fraction, r.meta.slug)))
    return out


def grouped_rows(rows: list[Row]) -> list[tuple[tuple[str, str | None, str], list[Row]]]:
    """The leaderboard's tables in page order: ``((dataset, protocol, split), rows)``, one per table.

    ``split`` is ``""`` for rows with a protocol; rows without a protocol are grouped by split as well, so
    that e.g. mini and full splits stay apart. Shared by the markdown and the HTML renderer
    (:mod:`occbench.leaderboard.site`), so both show the same tables.
    """
    groups: dict[tuple[str, str | None, str], list[Row]] = defaultdict(list)
    for r in rows:
        groups[(r.meta.dataset, r.meta.protocol, r.meta.split if r.meta.protocol is None else "")].append(r)
    dataset_order = ["nyuv2", "occscannet", "synth-occscannet", "synth-nyuv2"]

    def gkey(k: tuple[str, str | None, str]) -> tuple[int, str, int, str, str]:
        ds, proto, split = k
        return (dataset_order.index(ds) if ds in dataset_order else len(dataset_order), ds,
                1 if proto is None else 0, proto or "", split)

    return [(key, groups[key]) for key in sorted(groups, key=gkey)]
