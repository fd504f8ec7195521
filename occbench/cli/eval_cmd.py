"""``occbench eval``, ``validate``, ``merge`` and ``list``: the evaluator's commands.

They parse options, resolve the ground-truth root (``--data-root``, else the dataset's environment variable,
else for synthetic datasets :func:`occbench.synth.default_root`), call :mod:`occbench.evaluation.score`, and print.

``--out results.json`` writes the result atomically. With several protocols (``--protocol all`` or a comma
list) one file per protocol is written, the protocol name inserted before the suffix:
``results.json`` -> ``results.occscannet.json``, ``results.occscannet-embodiedocc.json``. Every output path
is checked before any work starts (:func:`occbench.io.outputs.check_output_paths`): not a directory, writable,
and never one of the inputs (the submission and anything in it, anything in the data root or the
ground-truth cache, a protocol file; for ``merge`` the shard results), also through symlinks and hard links.

When the dataset was guessed from the frame ids, the first line on stderr says which one and why. The dataset
and protocol are the options' (or the guess / the dataset's default protocol), never the submission's:
what its ``submission.json`` declares is checked against them (:mod:`occbench.evaluation.score`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from occbench.cli._shared import protocol_files, render_results, resolve_data_root, submission_inputs, with_progress
from occbench.errors import UsageError, printable
from occbench.result_schema import MAX_RESAMPLES, MAX_SEED, MAX_SHARD_COUNT, Result

if TYPE_CHECKING:
    from occbench.submissions.submission import Submission

FORMATS = ("table", "json", "markdown", "csv")


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``"i/N"`` -> ``(i, N)`` (UsageError when malformed)."""
    if text is None:
        return None
    try:
        index_text, count_text = text.split("/")
        index, count = int(index_text), int(count_text)
    except ValueError:
        raise UsageError(f"--shard {text!r}: expected i/N, e.g. 0/4") from None
    if count < 1 or not 0 <= index < count:
        raise UsageError(f"--shard {text!r}: need 0 <= i < N")
    if count > MAX_SHARD_COUNT:
        raise UsageError(f"--shard {text!r}: N is at most {MAX_SHARD_COUNT}")
    return index, count


def check_eval_outputs(out: Path | None, protocol_names: list[str], sub: Submission, dataset: str,
                       data_root: str | Path | None, protocol_option: str | None) -> list[Path]:
    """The files ``eval --out`` will write, checked before anything is scored (UsageError otherwise):
    never the submission or anything in it, the ground-truth root or cache of ``dataset``
    (:func:`occbench.datasets.ground_truth_dirs`), or a protocol file."""
    from occbench.datasets import ground_truth_dirs
    from occbench.io.outputs import check_output_paths

    if out is None:
        return []
    paths = out_paths(out, protocol_names)
    files, folders = submission_inputs(sub)
    check_output_paths(paths, inputs=[*files, *protocol_files(protocol_option)],
                       input_dirs=[*folders, *ground_truth_dirs(dataset, data_root)])
    return paths


def out_paths(out: Path, protocol_names: list[str]) -> list[Path]:
    """One output file per protocol (``results.json`` -> ``results.<protocol>.json`` when several)."""
    if len(protocol_names) == 1:
        return [out]
    return [out.with_name(f"{out.stem}.{name}{out.suffix or '.json'}") for name in protocol_names]


def warnings_of(results: list[Result]) -> list[str]:
    """Warning lines about results (incomplete, axis order, checkpoint selection)."""
    lines: list[str] = []
    for result in results:
        name = result["protocol"]["name"]
        shard = result.get("shard")
        if shard and result["n_frames"] == 0:
            # kept, not refused: `occbench merge` needs every shard of a count, empty ones included
            lines.append(f"{name}: shard {shard['index']}/{shard['count']} holds none of the frames (the list has "
                         f"fewer than {shard['count']}); its scores are zeros, not a measurement; merge it with "
                         "the other shards")
        if not result["complete"] and not result.get("shard"):
            lines.append(f"{name}: only {result['n_frames']} of {result['n_frames_expected']} frames scored "
                         "(--partial); not comparable with full-split numbers")
        axis = result.get("axis_check") or {}
        if axis.get("warning"):
            lines.append(f"{name}: {axis['warning']}")
    return lines


def register(cli: click.Group, data: click.Group) -> None:
    """Add ``eval``, ``validate``, ``merge`` and ``list`` to the top-level group."""

    @cli.command("eval")
    @click.option("--pred", "pred", required=True, type=click.Path(path_type=Path),
                  help="Submission: directory of per-frame .npy/.npz/.pkl files, or one .h5 file.")
    @click.option("--split", required=True, help="Split to score (val, test, train; aliases allowed).")
    @click.option("--dataset", default=None,
                  help="Dataset name (default: guessed from the frame ids; submission.json's must match).")
    @click.option("--data-root", default=None, help="Ground-truth root (default: the dataset's env variable).")
    @click.option("--protocol", "protocol", default=None,
                  help="Protocol name, 'all' (every protocol of the dataset, one pass), or a comma list (default: "
                       "the dataset's; submission.json's must be among them).")
    @click.option("--partial", is_flag=True, help="Score a root with fewer frames than expected (incomplete).")
    @click.option("--out", default=None, type=click.Path(path_type=Path),
                  help="Write the result JSON here (several protocols: <stem>.<protocol>.json).")
    @click.option("--format", "fmt", type=click.Choice(FORMATS), default="table", show_default=True)
    @click.option("--workers", default=1, show_default=True, type=click.IntRange(1, 64),
                  help="Threads reading predictions.")
    @click.option("--shard", default=None, help="Score frames i::N only (i/N); merge with 'occbench merge'.")
    @click.option("--ci", is_flag=True, help="Add scene-clustered bootstrap confidence intervals.")
    @click.option("--n-resamples", default=10000, show_default=True, type=click.IntRange(1, MAX_RESAMPLES),
                  help="Bootstrap resamples for --ci.")
    @click.option("--seed", default=0, show_default=True, type=click.IntRange(0, MAX_SEED),
                  help="Bootstrap seed for --ci (0 to 2**63 - 1).")
    @click.option("--breakdowns", is_flag=True, help="Add per-distance / per-visibility breakdowns.")
    def eval_command(pred: Path, split: str, dataset: str | None, data_root: str | None, protocol: str | None,
                     partial: bool, out: Path | None, fmt: str, workers: int, shard: str | None, ci: bool,
                     n_resamples: int, seed: int, breakdowns: bool) -> None:
        """Score a submission against the ground truth of a split; prints the per-class table."""
        from occbench.evaluation.choose import guess_dataset, resolve_protocols
        from occbench.evaluation.score import evaluate
        from occbench.results import write_result
        from occbench.stats import add_confidence_intervals
        from occbench.submissions.scan import open_submission

        shard_spec = parse_shard(shard)
        sub = open_submission(pred)
        choice = guess_dataset(sub, dataset)
        names = [p.name for p in resolve_protocols(choice.name, protocol, sub)]
        # outputs first: a bad --out must fail before any data is generated or anything is scored
        paths = check_eval_outputs(out, names, sub, choice.name, data_root, protocol)
        if choice.note():  # a guessed dataset is the first thing said
            click.echo(f"note: {choice.note()}", err=True)
        for line in sub.warnings:  # e.g. ignored dotfiles
            click.echo(f"warning: {printable(line)}", err=True)
        root = resolve_data_root(choice.name, data_root)
        results = with_progress("eval", lambda bar: evaluate(
            sub, split=split, dataset=choice, data_root=root, protocols=protocol, partial=partial,
            workers=workers, shard=shard_spec, progress=bar, breakdowns=breakdowns,
            warn=lambda line: click.echo(f"warning: {printable(line)}", err=True)))
        if ci:
            for result in results:
                add_confidence_intervals(result, n_resamples=n_resamples, seed=seed)
        label = str((sub.manifest or {}).get("method") or Path(pred).name)
        if paths:  # checked above; one per protocol, in the order evaluate() returns them
            for result, path in zip(results, paths, strict=True):
                write_result(result, path)
        for line in warnings_of(results):
            click.echo(f"warning: {printable(line)}", err=True)
        click.echo(render_results(results, fmt, label))
        if breakdowns and fmt in ("table", "markdown"):
            from occbench.reporting.text import format_breakdowns

            for result in results:
                text = format_breakdowns(result)
                if text:
                    click.echo(f"\nbreakdowns, protocol {result['protocol']['name']}:\n\n{text}")
        if paths and fmt != "json":
            for path in paths:
                click.echo(f"wrote {path}", err=True)

    @cli.command("validate")
    @click.option("--pred", "pred", required=True, type=click.Path(path_type=Path))
    @click.option("--dataset", default=None,
                  help="Dataset name (default: guessed from the frame ids; submission.json's must match).")
    @click.option("--split", default=None, help="Also check the frames against this split's list.")
    @click.option("--data-root", default=None,
                  help="Ground-truth root for --split (default: the dataset's root variable, or the synthetic "
                       "default).")
    @click.option("--protocol", "protocol", default=None, help="Protocol name, 'all' or a comma list.")
    @click.option("--workers", default=1, show_default=True, type=click.IntRange(1, 64))
    def validate_command(pred: Path, dataset: str | None, split: str | None, data_root: str | None,
                         protocol: str | None, workers: int) -> None:
        """Check a submission without scoring it (exit 0 when valid, 2 with every problem listed)."""
        from occbench.evaluation.choose import guess_dataset
        from occbench.evaluation.validate import validate
        from occbench.submissions.scan import open_submission

        sub = open_submission(pred)
        choice = guess_dataset(sub, dataset)
        if choice.note():  # a guessed dataset is the first thing said
            click.echo(f"note: {choice.note()}", err=True)
        for line in sub.warnings:
            click.echo(f"warning: {printable(line)}", err=True)
        root = resolve_data_root(choice.name, data_root) if split is not None else None
        summary = with_progress("validate", lambda bar: validate(
            sub, split=split, dataset=choice, data_root=root, protocols=protocol, workers=workers, progress=bar))
        click.echo(f"ok: {printable(pred)}: {summary['n_frames']} valid frames for dataset {summary['dataset']} "
                   f"(grid {tuple(summary['grid_shape'])}); coverage: {summary['coverage']}")

    @cli.command("merge")
    @click.argument("shards", nargs=-1, required=True, type=click.Path(path_type=Path))
    @click.option("--out", required=True, type=click.Path(path_type=Path), help="Merged result file.")
    @click.option("--format", "fmt", type=click.Choice(FORMATS), default="table", show_default=True)
    @click.option("--data-root", default=None, type=click.Path(path_type=Path),
                  help="Ground-truth root to check the shards' ground-truth digests against (default: the "
                       "dataset's root variable, or the generated synthetic default when it exists).")
    def merge_command(shards: tuple[Path, ...], out: Path, fmt: str, data_root: Path | None) -> None:
        """Merge the shard results of one evaluation (occbench eval --shard i/N) into one result.

        Shards cover disjoint frames, so whether they were all scored against the same ground truth is
        checked against the data when it is there (each shard's per-frame ground-truth digests are
        recomputed); otherwise a note says it was not checked.
        """
        from occbench.datasets import ground_truth_dirs, resolve_root
        from occbench.errors import OccbenchError, ResultError
        from occbench.evaluation.merge import merge_results
        from occbench.evaluation.verify import result_ground_truth_problems
        from occbench.io.outputs import check_output_path
        from occbench.paths import ground_truth_cache_dir
        from occbench.results import load_result, write_result

        given_root = [data_root] if data_root is not None else []
        check_output_path(out, inputs=shards, input_dirs=[*given_root, ground_truth_cache_dir()])
        loaded = [load_result(p) for p in shards]
        merged = merge_results(loaded, [str(p) for p in shards])
        # the shards name the dataset: its ground truth (read below to re-check the digests) is an input too
        check_output_path(out, inputs=shards, input_dirs=ground_truth_dirs(str(merged["dataset"]), data_root))
        try:
            root = resolve_root(str(merged["dataset"]), data_root, generate=False)
        except OccbenchError:  # a dataset this installation does not register: nothing to check against
            root = None
        if root is not None and (data_root is not None or root.is_dir()):  # a given root must be there
            problems = [line for res, path in zip(loaded, shards, strict=True)
                        for line in result_ground_truth_problems(res, str(path), root)]
            if problems:
                raise ResultError(problems)
        else:
            click.echo(f"note: no ground truth of dataset {merged['dataset']} here (pass --data-root): the "
                       "shards' ground-truth digests were not checked against the data", err=True)
        write_result(merged, out)
        click.echo(render_results([merged], fmt, out.stem))
        if fmt != "json":
            click.echo(f"wrote {out}", err=True)

    @cli.command("list")
    @click.argument("what", type=click.Choice(["protocols", "datasets"]))
    def list_command(what: str) -> None:
        """List the shipped protocols or the registered datasets."""
        from tabulate import tabulate

        from occbench.datasets import dataset_info, list_datasets
        from occbench.protocols import list_protocols, load_protocol

        if what == "protocols":
            rows = []
            for name in list_protocols():
                p = load_protocol(name)
                splits = ", ".join(f"{s} {spec.expected_frames}" for s, spec in p.splits.items())
                rows.append([p.name, p.id, p.dataset, p.unknown_policy, "x".join(map(str, p.grid_shape)),
                             "none" if p.gt_axes_transform is None else str(tuple(p.gt_axes_transform)), splits])
            click.echo(tabulate(rows, headers=["name", "id", "dataset", "unknown (255)", "grid", "GT axes",
                                               "splits (frames)"], tablefmt="simple"))
        else:
            rows = []
            for name in list_datasets():
                info = dataset_info(name)
                rows.append([info.name, info.default_protocol, ", ".join(info.protocols), info.root_env,
                             "yes" if info.synthetic else "no"])
            click.echo(tabulate(rows, headers=["name", "default protocol", "protocols", "root variable",
                                               "synthetic"], tablefmt="simple"))
