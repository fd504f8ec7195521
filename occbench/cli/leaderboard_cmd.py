"""``occbench leaderboard render``, ``occbench report`` and ``occbench render`` (tables, plots, voxel views).

The commands only parse options, call the pure library functions (:mod:`occbench.leaderboard.markdown`,
:mod:`occbench.reporting.report`, :mod:`occbench.reporting.render`) and write their outputs atomically.
"""

from __future__ import annotations

from pathlib import Path

import click

from occbench.errors import ResultError, UsageError, printable
from occbench.io.outputs import atomic_write_text


def _parse_data_roots(pairs: tuple[str, ...]) -> dict[str, Path]:
    """``("synth-occscannet=/data/x", ...)`` -> ``{dataset: Path}`` (UsageError naming a malformed pair)."""
    roots: dict[str, Path] = {}
    for pair in pairs:
        name, sep, path = pair.partition("=")
        if not sep or not name or not path:
            raise UsageError(f"--data-root {pair!r}: expected DATASET=PATH, e.g. occscannet=/data/OccScanNet")
        roots[name] = Path(path)
    return roots


def register(cli: click.Group, data: click.Group) -> None:
    """Add ``leaderboard``, ``report`` and ``render`` to the top-level group."""
    from occbench.cli._shared import OccbenchGroup

    @cli.group(cls=OccbenchGroup)
    def leaderboard() -> None:
        """LEADERBOARD.md from the entries in submissions/."""

    @leaderboard.command("render")
    @click.option("--submissions", "submissions_dir", type=click.Path(path_type=Path), default=Path("submissions"),
                  show_default=True, help="Folder of submissions/<slug>/meta.json entries.")
    @click.option("--out", type=click.Path(path_type=Path), default=Path("LEADERBOARD.md"),
                  show_default=True, help="Markdown file to write (or to check).")
    @click.option("--check", is_flag=True,
                  help="Write nothing; exit 2 with one line per problem when the file is stale or an entry is "
                       "invalid (numbers not following from the confusion matrix, protocol changed, partial).")
    @click.option("--html", "html_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Also write the static site here (index.html + a page per reproduced entry; the folder is "
                       "replaced as a whole); with --check, also compare it page by page.")
    @click.option("--data-root", "data_roots", multiple=True, metavar="DATASET=PATH",
                  help="Ground truth of DATASET to check the entries' ground-truth digests against (repeatable; "
                       "default: the dataset's root variable, or the generated synthetic default if it exists).")
    def leaderboard_render(submissions_dir: Path, out: Path, check: bool, html_dir: Path | None = None,
                           data_roots: tuple[str, ...] = ()) -> None:
        """Render the leaderboard markdown (generated, do not edit by hand).

        \b
        Example:
          occbench leaderboard render
          occbench leaderboard render --html build/site   # and the static site
          occbench leaderboard render --check     # in CI
        """
        from occbench.io.outputs import check_output_path
        from occbench.leaderboard.collect import collect_entries, input_dirs
        from occbench.leaderboard.publish import check_board, render_outputs
        from occbench.leaderboard.site import check_site_dir, write_site

        roots = _parse_data_roots(data_roots)
        # what collect_entries reads: the entries and the ground truth their digests are checked against
        inputs = input_dirs(submissions_dir, roots)
        if not check:
            check_output_path(out, input_dirs=inputs)  # before any work
            if html_dir is not None:
                check_site_dir(html_dir, inputs=[*inputs, out])
        collected = collect_entries(submissions_dir, data_roots=roots)  # once: it runs the paired bootstraps
        if check:
            problems = check_board(collected, submissions_dir, out, html_dir)
            if problems:
                raise ResultError(problems)
            click.echo(f"{out}: up to date" + (f"; {html_dir}: up to date" if html_dir is not None else ""))
            return
        # all rendered (the folder was checked before any work) before anything is written
        rendered = render_outputs(collected, with_site=html_dir is not None)
        atomic_write_text(out, rendered.markdown)
        click.echo(f"wrote {out}")
        if rendered.site is not None and html_dir is not None:
            write_site(rendered.site, html_dir, inputs=[*inputs, out])
            click.echo(f"wrote {html_dir} ({len(rendered.site)} pages)")

    @leaderboard.command("verify")
    @click.option("--runs", "runs_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Folder holding <slug>/predictions for the entries (scripts/reproduce_submissions.sh: RUNS, "
                       "default runs/reproduce).")
    @click.option("--run", "named_runs", multiple=True, metavar="SLUG=DIR",
                  help="Check entry SLUG only, against the run in DIR (the --out folder of `occbench "
                       "run-baseline`, holding predictions/); repeatable; instead of --runs.")
    @click.option("--submissions", "submissions_dir", type=click.Path(path_type=Path), default=Path("submissions"),
                  show_default=True, help="Folder of submissions/<slug>/meta.json entries.")
    @click.option("--data-root", "data_roots", multiple=True, metavar="DATASET=PATH",
                  help="Ground truth of DATASET to re-score against (repeatable; default: the dataset's root "
                       "variable, or the synthetic default).")
    def leaderboard_verify(runs_dir: Path | None, named_runs: tuple[str, ...], submissions_dir: Path,
                           data_roots: tuple[str, ...]) -> None:
        """Re-score the predictions of result-file entries and check each entry's result against them.

        Predictions are not shipped, so `render --check` can only check that a result's scores follow from
        its own confusion matrices; this ties them to predictions. Exit 2 with one line per mismatch.

        \b
        Examples:
          scripts/reproduce_submissions.sh && occbench leaderboard verify --runs runs/reproduce
          occbench run-baseline iso --threads 1 --out runs/iso1 && occbench leaderboard verify --run synth-iso=runs/iso1
        """
        from occbench.cli._shared import Progress
        from occbench.leaderboard.reproduced import verify_reproduced

        bars: list[Progress] = []

        def bar_for(slug: str) -> Progress:
            """One bar per entry re-scored (as eval's: a terminal only, after 2 s), the previous one closed."""
            for bar in bars:
                bar.close()
            bars.append(Progress(f"verify {slug}"))
            return bars[-1]

        if (runs_dir is None) == (not named_runs):
            raise UsageError("leaderboard verify: give --runs DIR (every entry) or --run SLUG=DIR (named entries)")
        runs: dict[str, Path] = {}
        for pair in named_runs:
            slug, sep, path = pair.partition("=")
            if not sep or not slug or not path:
                raise UsageError(f"--run {pair!r}: expected SLUG=DIR, e.g. synth-iso=runs/iso1")
            if slug in runs:
                raise UsageError(f"--run {pair!r}: entry {slug!r} given twice")
            runs[slug] = Path(path)
        try:
            report = verify_reproduced(submissions_dir, runs_dir, runs=runs or None,
                                       data_roots=_parse_data_roots(data_roots), progress=bar_for)
        finally:
            for bar in bars:
                bar.close()
        for line in report.verified:
            click.echo(f"ok: {printable(line)}")
        for line in report.not_checked:
            click.echo(f"note: {printable(line)}", err=True)
        if report.problems:
            raise ResultError(report.problems)

    @leaderboard.command("reproduced-entries", hidden=True)
    def leaderboard_reproduced_entries() -> None:
        """Print the parsed lines of occbench/reproduced_entries.txt, fields trimmed and joined by '|'.

        For scripts/reproduce_submissions.sh: it runs what the leaderboard labels, read by the same parser
        (a malformed line is one error line, exit 2, before anything runs).
        """
        from occbench.leaderboard.reproduced import reproduced_entries

        for entry in reproduced_entries().values():
            click.echo("|".join(entry.fields))

    @cli.command("report")
    @click.argument("results", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
    @click.option("--format", "fmt", type=click.Choice(["markdown", "csv", "latex"]), default="markdown",
                  show_default=True)
    @click.option("--out", type=click.Path(path_type=Path), default=None,
                  help="Write the table here instead of standard output.")
    @click.option("--plot-dir", type=click.Path(path_type=Path), default=None,
                  help="Also write PNG plots here: per-class bars and, with several training fractions, the "
                       "data-scaling curve.")
    @click.option("--allow-mixed", is_flag=True,
                  help="Put results of different protocols in one table (each row marked with its protocol, "
                       "no best-per-column bold) instead of refusing.")
    def report(results: tuple[Path, ...], fmt: str, out: Path | None, plot_dir: Path | None,
               allow_mixed: bool) -> None:
        """Comparison table (markdown, CSV or LaTeX booktabs) of result files.

        \b
        Example:
          occbench report a/results.json b/results.json --format latex --out table.tex --plot-dir plots
        """
        from occbench.io.outputs import check_output_dir, check_output_path, check_output_paths
        from occbench.reporting import report as rep

        inputs = rep.report_inputs(results)  # the results and the meta.json beside each
        if out is not None:
            check_output_path(out, inputs=inputs)
        if plot_dir is not None:
            check_output_dir(plot_dir, inputs=inputs, label="--plot-dir")
            check_output_paths([plot_dir / name for name in rep.PLOT_FILES], inputs=[*inputs, *([out] if out else [])],
                               label="--plot-dir")
        entries = rep.load_report_entries(list(results))
        table = rep.comparison_table(entries, fmt=fmt, allow_mixed=allow_mixed)
        if out is None:
            click.echo(table, nl=False)
        else:
            atomic_write_text(out, table)
            click.echo(f"wrote {out}")
        if plot_dir is not None:
            for path in rep.write_plots(entries, plot_dir, allow_mixed=allow_mixed):
                click.echo(f"wrote {path}")

    @cli.command("render")
    @click.option("--pred", "pred_dir", type=click.Path(path_type=Path), default=None,
                  help="Submission, any layout `occbench eval` accepts (directory of per-frame files, one .h5, "
                       "official pickles).")
    @click.option("--frame", "frame_id", required=True, help="Frame id, e.g. scene0000_00/00000.")
    @click.option("--out", type=click.Path(path_type=Path), required=True, help="PNG to write.")
    @click.option("--dataset", default=None,
                  help="Dataset name (default: guessed from --pred as `occbench eval` does; synth-occscannet "
                       "without --pred).")
    @click.option("--protocol", "protocol_name", default=None, help="Default: the dataset's default protocol.")
    @click.option("--data-root", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Ground-truth root (default: the dataset's environment variable, or the synthetic cache).")
    @click.option("--show-ceiling", is_flag=True, help="Draw the ceiling class too (it hides the room from above).")
    def render(pred_dir: Path | None, frame_id: str, out: Path, dataset: str | None, protocol_name: str | None,
               data_root: Path | None, show_ceiling: bool) -> None:
        """Input image, prediction and ground truth side by side as 3D voxel views (paper colours).

        \b
        Example:
          occbench render --pred preds/ --frame scene0000_00/00000 --out frame.png
        """
        from occbench.cli._shared import submission_inputs
        from occbench.datasets import ground_truth_dirs
        from occbench.evaluation.choose import DatasetChoice, guess_dataset
        from occbench.io.outputs import atomic_write_bytes, check_output_path
        from occbench.reporting import render as rnd
        from occbench.submissions.scan import open_submission

        sub = open_submission(pred_dir) if pred_dir is not None else None
        choice = guess_dataset(sub, dataset) if sub is not None else DatasetChoice(dataset or "synth-occscannet")
        files, folders = submission_inputs(sub) if sub is not None else ([], [])
        check_output_path(out, inputs=files, input_dirs=folders + ground_truth_dirs(choice.name, data_root))
        if choice.note():
            click.echo(f"note: {choice.note()}", err=True)
        png = rnd.render_frame_png(dataset=choice.name, frame_id=frame_id, pred_dir=sub,
                                   data_root=data_root, protocol_name=protocol_name, show_ceiling=show_ceiling)
        atomic_write_bytes(out, png)
        click.echo(f"wrote {out}")
