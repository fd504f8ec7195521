"""Write the reproduced-baseline tables of docs/baseline-results.md from submissions/ (run by
scripts/reproduce_submissions.sh; CI runs ``--check``).

    python scripts/readme_tables.py [--submissions submissions] [--doc docs/baseline-results.md] [--check]

Replaces the text between ``<!-- reproduced-tables:begin -->`` and ``<!-- reproduced-tables:end -->`` with
(1) one row per reproduced-here ``synth-occscannet`` entry (``occbench.leaderboard.reproduced.reproduced_here``: one the
reproduction script regenerates): training data, step budget, IoU, mIoU with its
scene-bootstrap 95 % interval, and the 11 class IoUs, and (2) the paired comparisons of
``submissions/comparisons.json`` as ``occbench leaderboard render`` computes them. Everything comes from the
result files through occbench's leaderboard code, so the page and LEADERBOARD.md cannot disagree. The file
is written atomically; ``--check`` writes nothing and says whether it is up to date with ``submissions/``
(exit 1 if not). Problems are one line each, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from occbench.leaderboard.comparisons import SCORE_LABELS
from occbench.errors import OccbenchError
from occbench.io.outputs import atomic_write_text
from occbench.leaderboard.rows import CLASS_HEADERS
from occbench.leaderboard.collect import collect_entries
from occbench.leaderboard.reproduced import reproduced_here
from occbench.results import load_result
from occbench.leaderboard.entries import SEMANTIC_CLASSES

BEGIN = "<!-- reproduced-tables:begin (scripts/readme_tables.py writes this block; do not edit by hand) -->"
END = "<!-- reproduced-tables:end -->"
DATASET = "synth-occscannet"


def _pct(x: float) -> str:
    return f"{100.0 * x:.2f}"


def baseline_table(submissions: Path) -> tuple[str, object]:
    """(markdown, collected entries): the reproduced entries of the synthetic default, learned ones by
    fraction, prior last."""
    collected = collect_entries(submissions)
    if collected.problems:
        raise OccbenchError(collected.problems)
    rows = [r for r in collected.rows if reproduced_here(r.meta, r.result) and r.meta.dataset == DATASET]
    rows.sort(key=lambda r: (r.meta.floor, -r.meta.training_data_fraction, r.meta.method))
    head = ["command", "train data", "steps", "IoU", "mIoU [95 % CI]",
            *(CLASS_HEADERS[c] for c in SEMANTIC_CLASSES)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        result = load_result(r.meta.result_path)
        extra = result.get("extra") or {}
        run = extra.get("run") or {}
        baseline = run.get("baseline") or ("prior" if r.meta.floor else r.meta.slug)
        frac = r.meta.training_data_fraction
        seed = run.get("seed", 0)
        command = (f"`occbench run-baseline {baseline}"
                   + (f" --train-fraction {frac:g}" if frac < 1.0 else "")
                   + (f" --seed {seed}" if seed else "") + "`")
        training = extra.get("training") or {}
        n_frames = training.get("n_train_frames")
        steps = training.get("steps")
        ci = (result.get("ci") or {}).get("miou")
        miou = _pct(result["miou"]) + (f" [{_pct(ci[0])}, {_pct(ci[1])}]" if ci else "")
        cells = [command, f"{frac * 100:g} %" + (f" ({n_frames})" if n_frames else ""),
                 str(steps) if steps is not None else "-", _pct(result["iou"]), miou,
                 *(_pct(result["per_class_iou"][c]) for c in SEMANTIC_CLASSES)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n", collected


def comparison_table(collected) -> str:  # noqa: ANN001 - occbench.leaderboard.collect.Collected
    """Markdown: one row per claim of comparisons.json (claim score and IoU deltas, intervals, p-values)."""
    rows = [c for c in collected.comparisons if c.dataset == DATASET]
    if not rows:
        return ""
    first = rows[0]
    level = f"{100 * first.level:g} %"
    lines = [f"| claim (A vs B) | Δ mIoU [{level} CI] | p | Δ IoU [{level} CI] | p | verdict |",
             "|---|---|---|---|---|---|"]
    for c in rows:
        cells = [c.spec.claim]
        for key in ("miou", "iou"):
            s = c.scores[key]
            cells += [f"{100 * s.delta:+.2f} [{100 * s.ci_low:+.2f}, {100 * s.ci_high:+.2f}]", f"{s.p_value:.4f}"]
        verdict = {"A > B": "supported", "A < B": "contradicted"}.get(c.verdict, "not separated")
        if c.spec.score not in ("miou", "iou"):
            verdict += f" (on {SCORE_LABELS[c.spec.score]})"
        lines.append("| " + " | ".join(cells + [verdict]) + " |")
    note = (f"Paired scene bootstrap over {first.n_scenes} scenes ({first.n_frames} frames), {first.n_resamples:,} "
            f"resamples, seed {first.seed}, as `occbench compare`; the intervals cover the evaluation scenes, not "
            f"training randomness.\n\n")
    return note + "\n".join(lines) + "\n"


def block(submissions: Path) -> str:
    table, collected = baseline_table(submissions)
    parts = [BEGIN, "", table]
    comparisons = comparison_table(collected)
    if comparisons:
        parts += [comparisons]
    parts.append(END)
    return "\n".join(parts)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--submissions", type=Path, default=Path("submissions"))
    parser.add_argument("--doc", type=Path, default=Path("docs/baseline-results.md"),
                        help="the page holding the tables (default: docs/baseline-results.md)")
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args()
    try:
        text = args.doc.read_text(encoding="utf-8")
        if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
            raise OccbenchError(f"{args.doc}: needs exactly one '{BEGIN}' ... '{END}' block")
        start, stop = text.index(BEGIN), text.index(END) + len(END)
        new = text[:start] + block(args.submissions) + text[stop:]
    except (OSError, OccbenchError) as exc:
        for line in getattr(exc, "problems", [str(exc)]):
            print(f"error: {line}", file=sys.stderr)
        return 2
    if args.check:
        print(f"{args.doc}: {'up to date' if new == text else 'stale'}")
        return 0 if new == text else 1
    if new != text:
        atomic_write_text(args.doc, new)
    print(f"wrote the reproduced tables of {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
