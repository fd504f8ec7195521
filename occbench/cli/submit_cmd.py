"""``occbench submit``: add a leaderboard entry (``submissions/<slug>/``) and re-render LEADERBOARD.md.

The command gathers the fields (options; on a terminal it asks for the required ones that are missing,
otherwise it refuses, listing them), scores predictions when given ``--pred`` (as ``occbench eval`` does),
and hands over to :mod:`occbench.leaderboard.submit`, which validates, writes atomically and checks like CI.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from occbench.errors import SubmissionError, UsageError

if TYPE_CHECKING:
    from occbench.submissions.submission import Submission

#: at most this many bytes of a --scores file are read (a few numbers; anything larger is not one)
MAX_SCORES_BYTES = 64 * 1024


def _read_scores_file(path: Path) -> dict[str, Any]:
    from occbench.io.safe_io import read_regular
    from occbench.leaderboard.submit import parse_scores_text

    # a regular file only (never a FIFO or device), at most a few kB, read with a bound
    data = read_regular(path, str(path), SubmissionError, max_bytes=MAX_SCORES_BYTES, what="scores file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SubmissionError(f"{path}: cannot read the scores file (not UTF-8 text at offset {exc.start})") from None
    return parse_scores_text(text, str(path))


def _reported_scores(values: dict[str, str | None], classes: tuple[str, ...], scores_file: Path | None,
                     printed_decimals: int | None) -> dict[str, Any]:
    """The reported.json dict from --iou/--miou/... and --class NAME=VALUE options and/or a --scores file."""
    from occbench.leaderboard.submit import SCORE_ALIASES, reported_values

    problems: list[str] = []
    flat: dict[str, str | None] = dict(values)
    for item in classes:
        name, sep, value = item.partition("=")
        key = SCORE_ALIASES.get(name.strip().lower())
        if not sep or key is None:
            problems.append(f"--class {item!r}: expected CLASS=VALUE with a class name (e.g. ceiling=14.21)")
        elif flat.get(key) is not None:
            problems.append(f"--class {item!r}: {key} given twice")
        else:
            flat[key] = value.strip()
    scores = reported_values(flat)
    if scores_file is not None:
        from_file = _read_scores_file(scores_file)
        for key in sorted(set(from_file) & set(scores)):
            problems.append(f"{scores_file}: {key} is also given as an option; give each value once")
        scores = {**from_file, **scores}
    if printed_decimals is not None:
        scores["per_class_printed_decimals"] = printed_decimals
    if problems:
        raise UsageError(problems)
    return scores


def stdin_is_terminal() -> bool:
    """Whether to ask for missing fields: only when a person can answer (standard input is a terminal)."""
    return sys.stdin.isatty()


def _ask_missing(source: str, given: dict[str, Any]) -> None:
    """Prompt for the missing required fields on a terminal; refuse (listing them all) otherwise."""
    from occbench.leaderboard.submit import FIELD_PROMPTS, missing_fields, missing_message

    missing = missing_fields(source, given)
    if not missing:
        return
    if not stdin_is_terminal():
        raise UsageError(missing_message(source, missing))
    for name in missing:
        answer = click.prompt(FIELD_PROMPTS[name][0], type=str).strip()
        given[name] = answer.split(";") if name == "extra_data" else answer


def _score_predictions(sub: Submission, name: str, split: str, data_root: str | None, protocol: str | None,
                       workers: int) -> dict[str, Any]:
    """Score ``sub`` against dataset ``name`` exactly as ``occbench eval`` does (same functions, no --partial,
    no --shard)."""
    from occbench.cli._shared import resolve_data_root, with_progress
    from occbench.evaluation.score import evaluate

    root = resolve_data_root(name, data_root)
    results = with_progress("eval", lambda bar: evaluate(sub, split=split, dataset=name, data_root=root,
                                                          protocols=protocol, workers=workers, progress=bar))
    if len(results) != 1:
        raise UsageError(f"--protocol {protocol!r} gives {len(results)} results; submit one protocol at a time")
    return results[0]


def register(cli: click.Group, data: click.Group) -> None:
    """Add ``submit`` to the top-level group."""

    @cli.command("submit")
    @click.option("--result", "result_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
                  help="Reproduced entry from this result file (occbench eval / run-baseline --out).")
    @click.option("--pred", type=click.Path(path_type=Path), default=None,
                  help="Reproduced entry from these predictions, scored first as `occbench eval` does.")
    @click.option("--reported", is_flag=True, help="Reported entry: the numbers a paper printed.")
    @click.option("--dataset", default=None, help="Dataset (--pred, --reported; with --result it must match).")
    @click.option("--split", default=None, help="Split (--pred, --reported; with --result it must match).")
    @click.option("--protocol", default=None,
                  help="Protocol name (--pred: default the dataset's; --reported: 'none' when not stated).")
    @click.option("--data-root", default=None, help="--pred: ground-truth root (default: as occbench eval).")
    @click.option("--workers", default=1, show_default=True, type=click.IntRange(1, 64),
                  help="--pred: threads reading predictions.")
    @click.option("--slug", default=None, help="Entry folder name (default: <dataset>-<method>[-<pct>pct]).")
    @click.option("--method", default=None, help="Method name shown in the table.")
    @click.option("--paper", default=None, help="Paper (title or arXiv id); 'none' if unpublished.")
    @click.option("--venue", default=None, help="Venue short name (ECCV, arXiv).")
    @click.option("--year", default=None, help="Publication year.")
    @click.option("--code", "code_url", default=None, help="URL of the method's code.")
    @click.option("--input-modality", default=None, help="Input at test time: rgb, rgb+predicted-depth, ...")
    @click.option("--depth-prior", "pretrained_depth_prior", default=None,
                  help="Pretrained depth network used (Depth-Anything), or 'none'.")
    @click.option("--extra-data", multiple=True,
                  help="Training data / supervision beyond the train split (repeatable), or 'none'.")
    @click.option("--training-fraction", "training_data_fraction", type=click.FloatRange(0, 1, min_open=True),
                  default=None, help="Fraction of the train split used (default: the result's record, else 1).")
    @click.option("--floor", is_flag=True, help="The non-learned prior: drawn as the floor row, unranked.")
    @click.option("--flag", "flags", multiple=True, help="A warning shown as a footnote (repeatable).")
    @click.option("--note", "notes", multiple=True, help="Free text kept in meta.json, not rendered (repeatable).")
    @click.option("--cited-in", "cited_in_mixed_tables", multiple=True,
                  help="A paper table printing this row next to rows of another protocol (repeatable).")
    @click.option("--table", "reported_in", default=None,
                  help="--reported: where the numbers are printed (paper and table).")
    @click.option("--protocol-unverified", is_flag=True,
                  help="--reported: the protocol is assumed, not stated ('?'; shown, not ranked).")
    @click.option("--iou", default=None, help="--reported: completion IoU in %, as printed.")
    @click.option("--miou", default=None, help="--reported: mIoU in %, as printed.")
    @click.option("--precision", default=None, help="--reported: completion precision in %, as printed.")
    @click.option("--recall", default=None, help="--reported: completion recall in %, as printed.")
    @click.option("--class", "classes", multiple=True, metavar="CLASS=VALUE",
                  help="--reported: a per-class IoU as printed, e.g. ceiling=14.21 (repeatable).")
    @click.option("--scores", "scores_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
                  help="--reported: the scores as reported.json-style JSON, or a CSV header line + value line.")
    @click.option("--per-class-printed-decimals", type=click.IntRange(0), default=None,
                  help="--reported: the source printed fewer per-class decimals than transcribed.")
    @click.option("--submissions", "submissions_dir", type=click.Path(file_okay=False, path_type=Path),
                  default=Path("submissions"), show_default=True, help="Folder of entries.")
    @click.option("--leaderboard", type=click.Path(dir_okay=False, path_type=Path), default=Path("LEADERBOARD.md"),
                  show_default=True, help="Markdown leaderboard to re-render.")
    @click.option("--html", "html_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Also re-render the static site in this folder.")
    @click.option("--replace", is_flag=True, help="Replace an existing entry of the same slug (swapped atomically).")
    def submit(result_file: Path | None, pred: Path | None, reported: bool, dataset: str | None,
               split: str | None, protocol: str | None, data_root: str | None, workers: int, slug: str | None,
               reported_in: str | None, protocol_unverified: bool, iou: str | None, miou: str | None,
               precision: str | None, recall: str | None, classes: tuple[str, ...], scores_file: Path | None,
               per_class_printed_decimals: int | None, submissions_dir: Path, leaderboard: Path,
               html_dir: Path | None, replace: bool, **fields: Any) -> None:
        """Add an entry to submissions/, re-render LEADERBOARD.md and print the rows that changed.

        \b
        Reproduced (from a result, or predictions scored first):
          occbench submit --result results.json --method "My method" --paper "arXiv 2501.01234" \\
              --input-modality rgb --depth-prior none --extra-data none
          occbench submit --pred preds/ --dataset nyuv2 --split test --method ... (same fields)
        Reported (the numbers a paper printed):
          occbench submit --reported --dataset nyuv2 --split test --protocol nyuv2 --method X \\
              --paper "X (CVPR 2025)" --table "X paper Table 2" --input-modality rgb --depth-prior none \\
              --extra-data none --iou 45.10 --miou 30.02 --scores per_class.csv
        Required fields that are missing are asked for on a terminal; otherwise the command lists them.
        """
        from occbench.leaderboard import submit as sb

        sources = [name for name, on in (("--result", result_file is not None), ("--pred", pred is not None),
                                         ("--reported", reported)) if on]
        if len(sources) != 1:
            raise UsageError("give exactly one of --result FILE, --pred DIR (with --dataset/--split), --reported"
                             + (f" (got {', '.join(sources)})" if sources else ""))
        given: dict[str, Any] = {k: v for k, v in fields.items() if v not in (None, (), False)}
        if fields.get("extra_data"):
            given["extra_data"] = list(fields["extra_data"])
        reported_only = [opt for opt, value in (("--table", reported_in), ("--iou", iou), ("--miou", miou),
                                                ("--precision", precision), ("--recall", recall),
                                                ("--class", classes), ("--scores", scores_file),
                                                ("--per-class-printed-decimals", per_class_printed_decimals),
                                                ("--protocol-unverified", protocol_unverified))
                         if value not in (None, (), False)]
        if not reported and reported_only:
            raise UsageError(f"{', '.join(reported_only)}: only for reported entries (--reported)")
        if result_file is not None and data_root is not None:
            raise UsageError("--data-root is for --pred (a result file is already scored)")
        if pred is not None and split is None:
            raise UsageError("--pred needs --split (the split the predictions are for)")

        # what this command reads besides the entries; checked against the outputs before any work
        inputs: list[Path] = [p for p in (result_file, scores_file) if p is not None]
        input_dirs: list[Path] = []
        sub, pred_dataset = None, None
        if pred is not None:
            from occbench.cli._shared import protocol_files, submission_inputs
            from occbench.datasets import ground_truth_dirs
            from occbench.evaluation.choose import infer_dataset
            from occbench.submissions.scan import open_submission

            sub = open_submission(pred)
            pred_dataset = infer_dataset(sub, dataset)
            files, folders = submission_inputs(sub)
            inputs += [*files, *protocol_files(protocol)]
            input_dirs += [*folders, *ground_truth_dirs(pred_dataset, data_root)]
        sb.check_outputs(submissions_dir, leaderboard, html_dir, inputs=inputs, input_dirs=input_dirs)

        if reported:
            scores = _reported_scores({"iou": iou, "miou": miou, "precision": precision, "recall": recall},
                                      classes, scores_file, per_class_printed_decimals)
            given.update({k: v for k, v in (("dataset", dataset), ("split", split), ("protocol", protocol),
                                            ("reported_in", reported_in)) if v is not None})
            given["protocol_verified"] = not protocol_unverified
            _ask_missing("reported", given)
            entry = sb.prepare_reported(scores, given, slug=slug, origin=str(scores_file or "the score options"))
        else:
            if result_file is not None:
                from occbench.results import load_result

                result, origin = load_result(result_file), str(result_file)
                given.update({k: v for k, v in (("dataset", dataset), ("split", split), ("protocol", protocol))
                              if v is not None})
            else:
                assert sub is not None and pred_dataset is not None and split is not None
                result = _score_predictions(sub, pred_dataset, split, data_root, protocol, workers)
                origin = f"{pred} (scored)"
            _ask_missing("reproduced", given)
            entry = sb.prepare_reproduced(result, origin, given, slug=slug)

        for line in entry.warnings:
            click.echo(f"warning: {line}", err=True)
        outcome = sb.submit_entry(entry, submissions_dir, leaderboard, replace=replace, html_dir=html_dir,
                                  inputs=inputs, input_dirs=input_dirs)
        what = "replaced" if outcome.replaced else "added"
        kind = "result-file" if entry.source == "reproduced" else entry.source  # its label: the table's source cell
        click.echo(f"{what} {outcome.folder}/ ({kind} entry); wrote {leaderboard}"
                   + (f" and {html_dir} ({outcome.site_pages} pages)" if outcome.site_pages is not None else ""))
        if outcome.changed_rows:
            click.echo("rows changed:")
            for line in outcome.changed_rows:
                click.echo(f"  {line}")
        else:
            click.echo("no table row changed")
        click.echo(f"checked: `occbench leaderboard render --check` passes. Commit {outcome.folder}/ and "
                   f"{leaderboard} in one pull request.")
