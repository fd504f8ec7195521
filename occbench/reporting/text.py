"""Plain-text renderings of scores for people: percentages, markdown cells, and the tables the CLI prints.

* :func:`pct`: a fraction as ``x100`` with two decimals, the one number format of tables and pages;
* :func:`escape_markdown_cell`: text from other people (``meta.json``) made safe inside a markdown table cell;
* :func:`format_ci`, :func:`format_comparison`, :func:`format_axis_check`, :func:`format_breakdowns`: the markdown
  tables of a result's confidence intervals, a paired comparison, the axis-order check and the breakdowns.

Pure functions: they return strings and never print.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from occbench.evaluation.breakdowns import VISIBILITY_GROUPS, band_names
from occbench.labels import CLASS_NAMES
from occbench.result_schema import Result
from occbench.stats import SCALAR_SCORES


def pct(x: float | None) -> str:
    """A fraction as a percentage with two decimals (``0.2936`` -> ``"29.36"``); ``"-"`` for None."""
    return "-" if x is None else f"{100.0 * float(x):.2f}"


def _class_order(per_class: dict[str, Any]) -> list[tuple[str, Any]]:
    """Items of a class-name dict in class-id order (a result file read back has its keys sorted)."""
    known = [(name, per_class[name]) for name in CLASS_NAMES if name in per_class]
    return known + sorted((k, v) for k, v in per_class.items() if k not in CLASS_NAMES)


def format_ci(result: Result) -> str:
    """Markdown table of a result's point estimates and ``result["ci"]`` intervals (x100, 2 decimals).

    Returns an empty string when the result has no ``ci``.
    """
    from tabulate import tabulate

    ci = result.get("ci")
    if not ci:
        return ""
    level = 100 * float(ci.get("level", 0.95))
    rows = [[key, pct(result.get(key)), pct(ci[key][0]), pct(ci[key][1])] for key in SCALAR_SCORES if key in ci]
    for name, (lo, hi) in _class_order(ci.get("per_class_iou") or {}):
        rows.append([f"IoU {name}", pct((result.get("per_class_iou") or {}).get(name)), pct(lo), pct(hi)])
    head = (f"{level:g}% percentile bootstrap over {ci.get('n_scenes')} {ci.get('unit', 'scene')}s "
            f"({ci.get('n_resamples')} resamples, seed {ci.get('seed')})")
    table = tabulate(rows, headers=["score", "value", "lower", "upper"], tablefmt="pipe", disable_numparse=True)
    return f"{head}\n\n{table}"


def format_comparison(comparison: dict[str, Any]) -> str:
    """Markdown table of a :func:`compare_results` output (scores x100, 2 decimals; p-values 4 decimals)."""
    from tabulate import tabulate

    name_a, name_b = comparison.get("names", ["A", "B"])
    level = 100 * float(comparison["level"])
    rows = []
    entries = [(k, comparison[k]) for k in SCALAR_SCORES]
    entries += [(f"IoU {name}", e) for name, e in _class_order(comparison.get("per_class_iou", {}))]
    for label, e in entries:
        rows.append([label, pct(e["a"]), pct(e["b"]), f"{100 * e['delta']:+.2f}",
                     f"[{100 * e['ci'][0]:+.2f}, {100 * e['ci'][1]:+.2f}]", f"{e['p_value']:.4f}"])
    head = (f"A = {name_a}\nB = {name_b}\npaired {comparison['method']} over {comparison['n_scenes']} scenes "
            f"({comparison['n_frames']} frames, {comparison['n_resamples']} resamples, "
            f"seed {comparison['seed']}); "
            f"delta = A - B, {level:g}% interval")
    table = tabulate(rows, headers=["score", "A", "B", "delta", "interval", "p"], tablefmt="pipe",
                     disable_numparse=True)
    return f"{head}\n\n{table}"


def format_axis_check(result: Result) -> str:
    """One line on ``result["axis_check"]`` (scores x100), with its warning if any; empty when absent."""
    check = result.get("axis_check") or {}
    if not check.get("n_frames"):
        return ""
    line = (f"axis-order check over {check['n_frames']} frames: mIoU {pct(check['miou_as_given'])} as given, "
            f"{pct(check['miou_axes_swapped'])} with axes 0 and 1 swapped")
    return f"{line}\nwarning: {check['warning']}" if check.get("warning") else line


def _share(part: int, whole: int) -> str:
    return "-" if whole == 0 else f"{100 * part / whole:.2f}"


def _group_table(title: str, groups: dict[str, Any], extra: str | None = None,
                 order: Sequence[str] | None = None) -> str:
    from tabulate import tabulate

    total = sum(int(g["voxels"]) for g in groups.values())
    if order is not None:  # a result read back from JSON has its keys sorted
        groups = {name: groups[name] for name in order if name in groups} | {
            name: g for name, g in groups.items() if name not in order}
    headers = ["group", "voxels %", "GT occ %", "pred occ %", "IoU", "P", "R", "mIoU"]
    if extra:
        headers.append(extra)
    rows = []
    for name, g in groups.items():
        voxels = int(g["voxels"])
        row = [name, _share(voxels, total), _share(int(g["gt_occupied"]), voxels),
               _share(int(g["pred_occupied"]), voxels), pct(g["iou"]), pct(g["precision"]),
               pct(g["recall"]), pct(g["miou"])]
        if extra:
            row.append(str(g.get(extra, "")))
        rows.append(row)
    return f"### {title}\n\n" + tabulate(rows, headers=headers, tablefmt="pipe", disable_numparse=True)


def format_breakdowns(result: Result) -> str:
    """Markdown tables of ``result["breakdowns"]`` (scores x100, 2 decimals). Empty string when absent.

    "voxels %" is the group's share of the scored voxels; "GT occ %" / "pred occ %" the share of the group's
    voxels that are occupied in the GT / the prediction (the useful figure where IoU is 0 by construction,
    e.g. observed free space).
    """
    from tabulate import tabulate

    b = result.get("breakdowns")
    if not b:
        return ""
    parts = [f"## Breakdowns ({b.get('n_frames')} frames)"]
    vis = b["visibility"]
    parts.append(_group_table(f"By visibility (surface tolerance {vis['tolerance_m']:.3f} m; "
                              f"{vis['n_frames_without_depth']} frames without depth)", vis["groups"],
                              order=VISIBILITY_GROUPS))
    parts.append(_group_table("By distance from the camera (Euclidean, m)", b["distance"]["groups"],
                              order=band_names(b["distance"]["edges_m"], "m")))
    parts.append(_group_table("By height above the grid bottom (m)", b["height"]["groups"],
                              order=band_names(b["height"]["edges_m"], "m")))
    parts.append(_group_table("By room size (floor area in the grid, m^2)", b["room_size"]["groups"],
                              extra="n_scenes", order=band_names(b["room_size"]["edges_m2"], "m2")))
    scenes = b["scenes"]
    rows = [[e["scene"], e["n_frames"], pct(e["miou_present"]), pct(e["miou"]), pct(e["iou"]),
             f"{e['floor_area_m2']:.2f}"] for e in scenes["worst"]]
    parts.append(f"### Worst scenes of {scenes['n_scenes']} (by mIoU over the classes present)\n\n"
                 + tabulate(rows, headers=["scene", "frames", "mIoU present", "mIoU", "IoU", "floor m^2"],
                            tablefmt="pipe", disable_numparse=True))
    return "\n\n".join(parts)


def escape_markdown_cell(text: str) -> str:
    """``text`` safe inside a markdown table cell: HTML metacharacters as entities (``&`` ``<`` ``>``),
    ``|`` and backslashes escaped, line breaks and other control characters as spaces."""
    out = str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    out = out.replace("\\", "\\\\").replace("|", "\\|")
    return "".join(" " if (ord(c) < 32 or ord(c) == 127) else c for c in out)
