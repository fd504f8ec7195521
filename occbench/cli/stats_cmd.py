"""``occbench compare`` (paired test of two results) and ``occbench breakdown`` (CI and breakdown tables)."""

from __future__ import annotations

from pathlib import Path

import click

from occbench.errors import ResultError
from occbench.result_schema import MAX_RESAMPLES, MAX_SEED


def _load_checked(path: str) -> dict:
    """Load a result file and refuse one whose numbers do not follow from its confusion matrices."""
    from occbench.results import load_result, verify_result

    result = load_result(path)
    problems = verify_result(result, origin=path)
    if problems:
        raise ResultError(problems)
    return result


def register(cli: click.Group, data: click.Group) -> None:
    """Add ``compare`` and ``breakdown`` to the top-level group."""

    @cli.command("compare")
    @click.argument("result_a", type=click.Path(dir_okay=False))
    @click.argument("result_b", type=click.Path(dir_okay=False))
    @click.option("--out", type=click.Path(), default=None,
                  help="Write the comparison as JSON (atomically) to this file (never one of the inputs).")
    @click.option("--n-resamples", type=click.IntRange(1, MAX_RESAMPLES), default=10000, show_default=True,
                  help="Bootstrap resamples / permutations.")
    @click.option("--seed", type=click.IntRange(0, MAX_SEED), default=0, show_default=True,
                  help="Random seed (0 to 2**63 - 1, the bound a result's ci.seed is read back with).")
    @click.option("--method", type=click.Choice(["bootstrap", "permutation"]), default="bootstrap",
                  show_default=True, help="Paired scene bootstrap or paired sign-flip permutation test.")
    @click.option("--level", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=0.95,
                  show_default=True, help="Coverage of the interval of the difference.")
    def compare_cmd(result_a: str, result_b: str, out: str | None, n_resamples: int, seed: int, method: str,
                    level: float) -> None:
        """Paired comparison of RESULT_A and RESULT_B (same protocol, same frames), resampling scenes.

        Prints A - B for mIoU, IoU, precision, recall and every class IoU with its interval and a two-sided
        p-value (x100, 2 decimals). Results of different protocols, datasets, frame sets or ground truth
        (``gt_digest``) are refused.
        """
        import json

        from occbench.io.outputs import atomic_write_text, check_output_path
        from occbench.reporting.text import format_comparison
        from occbench.stats import compare_results

        if out is not None:
            check_output_path(out, inputs=[result_a, result_b])
        a, b = _load_checked(result_a), _load_checked(result_b)
        comparison = compare_results(a, b, n_resamples=n_resamples, seed=seed, method=method, level=level,
                                     names=(result_a, result_b))
        click.echo(format_comparison(comparison))
        if out is not None:
            atomic_write_text(Path(out), json.dumps(comparison, indent=2, sort_keys=True, allow_nan=False) + "\n")
            click.echo(f"wrote {out}")

    @cli.command("breakdown")
    @click.argument("result", type=click.Path(dir_okay=False))
    @click.option("--ci", "compute_ci", is_flag=True,
                  help="Compute a scene bootstrap interval from the per-frame matrices when the result has none.")
    @click.option("--n-resamples", type=click.IntRange(1, MAX_RESAMPLES), default=10000, show_default=True)
    @click.option("--seed", type=click.IntRange(0, MAX_SEED), default=0, show_default=True)
    @click.option("--level", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=0.95,
                  show_default=True)
    def breakdown_cmd(result: str, compute_ci: bool, n_resamples: int, seed: int, level: float) -> None:
        """Print the axis-order check, confidence-interval and breakdown tables of RESULT (x100, 2 decimals)."""
        from occbench.reporting.text import format_axis_check, format_breakdowns, format_ci
        from occbench.stats import bootstrap_ci, result_frames

        res = _load_checked(result)
        if compute_ci and not res.get("ci"):
            _, scene_ids, cms = result_frames(res, result)
            res["ci"] = bootstrap_ci(cms, scene_ids, n_resamples=n_resamples, seed=seed, level=level)
        parts = [p for p in (format_axis_check(res), format_ci(res), format_breakdowns(res)) if p]
        if not parts:
            raise ResultError(f"{result}: holds neither a confidence interval nor breakdowns "
                              "(use --ci, or occbench eval with the breakdown options)")
        click.echo("\n\n".join(parts))
