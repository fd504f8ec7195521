"""``occbench leaderboard render``, ``occbench report`` and ``occbench render`` (tables, plots, voxel views).

The commands only parse options, call the pure library functions (:mod:`occbench.leaderboard`,
:mod:`occbench.report`, :mod:`occbench.render`) and write their outputs atomically.
"""

from __future__ import annotations

from pathlib import Path

import click

from occbench.errors import ResultError
from occbench.io_utils import atomic_write_text


def register(cli: click.Group, data: click.Group) -> None:
    """Add ``leaderboard``, ``report`` and ``render`` to the top-level group."""
    from occbench.cli import OccbenchGroup

    @cli.group(cls=OccbenchGroup)
    def leaderboard() -> None:
        """LEADERBOARD.md from the entries in submissions/."""

    @leaderboard.command("render")
    @click.option("--submissions", "submissions_dir", type=click.Path(path_type=Path), default=Path("submissions"),
                  show_default=True, help="Folder of submissions/<slug>/meta.json entries.")
    @click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=Path("LEADERBOARD.md"),
                  show_default=True, help="Markdown file to write (or to check).")
    @click.option("--check", is_flag=True,
                  help="Write nothing; exit 2 with one line per problem when the file is stale or an entry is "
                       "invalid (numbers not following from the confusion matrix, protocol changed, partial).")
    def leaderboard_render(submissions_dir: Path, out: Path, check: bool) -> None:
        """Render the leaderboard markdown (generated, do not edit by hand).

        \b
        Example:
          occbench leaderboard render
          occbench leaderboard render --check     # in CI
        """
        from occbench.leaderboard import build_leaderboard, check_leaderboard

        if check:
            problems = check_leaderboard(submissions_dir, out)
            if problems:
                raise ResultError(problems)
            click.echo(f"{out}: up to date")
            return
        atomic_write_text(out, build_leaderboard(submissions_dir))
        click.echo(f"wrote {out}")

    @cli.command("report")
    @click.argument("results", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
    @click.option("--format", "fmt", type=click.Choice(["markdown", "csv", "latex"]), default="markdown",
                  show_default=True)
    @click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
                  help="Write the table here instead of standard output.")
    @click.option("--plot-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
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
        from occbench import report as rep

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
    @click.option("--pred", "pred_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Prediction directory (one <frame_id>.npy per frame, the protocol's grid).")
    @click.option("--frame", "frame_id", required=True, help="Frame id, e.g. scene0000_00/00000.")
    @click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True, help="PNG to write.")
    @click.option("--dataset", default="synth-occscannet", show_default=True)
    @click.option("--protocol", "protocol_name", default=None, help="Default: the dataset's default protocol.")
    @click.option("--data-root", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Ground-truth root (default: the dataset's environment variable, or the synthetic cache).")
    @click.option("--show-ceiling", is_flag=True, help="Draw the ceiling class too (it hides the room from above).")
    def render(pred_dir: Path | None, frame_id: str, out: Path, dataset: str, protocol_name: str | None,
               data_root: Path | None, show_ceiling: bool) -> None:
        """Input image, prediction and ground truth side by side as 3D voxel views (paper colours).

        \b
        Example:
          occbench render --pred preds/ --frame scene0000_00/00000 --out frame.png
        """
        from occbench import render as rnd

        png = rnd.render_frame_png(dataset=dataset, frame_id=frame_id, pred_dir=pred_dir,
                                   data_root=data_root, protocol_name=protocol_name, show_ceiling=show_ceiling)
        from occbench.io_utils import atomic_write_bytes

        atomic_write_bytes(out, png)
        click.echo(f"wrote {out}")
