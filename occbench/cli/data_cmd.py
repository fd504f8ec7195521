"""``occbench data prepare nyuv2``, ``occbench data check``, ``occbench data info``, ``occbench data cache``
(``data synth`` lives in synth_cmd)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from occbench.cli._shared import resolve_data_root


def _frame_bar(desc: str) -> Any:
    """A frame-counting progress bar on stderr (shown only on a terminal)."""
    from tqdm import tqdm

    return tqdm(desc=desc, unit="frame", file=sys.stderr, disable=None, leave=False)


def register(cli: click.Group, data: click.Group) -> None:
    """Add the ``prepare``, ``check``, ``info`` and ``cache`` commands to the ``data`` group."""

    @data.group("prepare")
    def prepare() -> None:
        """Convert raw official data into the preprocessed layout the official code reads."""

    @prepare.command("nyuv2")
    @click.option("--raw", "raw", required=True, type=click.Path(path_type=Path),
                  help="raw NYU root holding NYUtrain/ and NYUtest/ (*.bin)")
    @click.option("--out", "out", required=True, type=click.Path(path_type=Path),
                  help="output root; pickles go to OUT/base/NYU{train,test}/<name>.pkl")
    @click.option("--overwrite", is_flag=True, help="rewrite pickles that already exist (default: skip them)")
    def prepare_nyuv2_cmd(raw: Path, out: Path, overwrite: bool) -> None:
        """MonoScene's preprocess.py: x4 / x16 block-downsampled targets with the 36->11 class map."""
        from occbench.datasets.nyuv2 import prepare_nyuv2
        from occbench.io.outputs import check_output_dir

        # --out may be the raw root itself (the usual setup): the pickles go to OUT/base/, beside the inputs
        check_output_dir(out)
        check_output_dir(out / "base")
        with _frame_bar("preparing") as bar:
            summary = prepare_nyuv2(raw, out, overwrite=overwrite, on_frame=bar.update)
        for sub in summary.written:
            click.echo(f"{sub}: {summary.written[sub]} written, {summary.skipped[sub]} already present (skipped)"
                       f" -> {out / 'base' / sub}")

    @data.command("check")
    @click.option("--dataset", required=True, help="dataset name (nyuv2, occscannet, synth-occscannet, ...)")
    @click.option("--data-root", type=click.Path(path_type=Path), default=None,
                  help="ground-truth root (default: the dataset's environment variable)")
    @click.option("--protocol", default=None, help="protocol whose splits and counts are checked")
    @click.option("--targets-only", is_flag=True, help="do not require images and depth (enough to score)")
    @click.option("--deep", is_flag=True,
                  help="also re-read every frame the ground-truth cache holds for this root and compare its "
                       "content with the cache (the cache trusts file metadata); stale entries are removed")
    def check_cmd(dataset: str, data_root: Path | None, protocol: str | None, targets_only: bool,
                  deep: bool) -> None:
        """Check frame counts, target shapes, dtypes and labels, images and depth; exit 2 on problems."""
        from occbench.datasets.check import check_dataset, deep_check

        root = resolve_data_root(dataset, data_root)
        with _frame_bar("checking") as bar:
            report = check_dataset(dataset, root, protocol, media=not targets_only, on_frame=bar.update)
        if deep and root.is_dir():
            with _frame_bar("re-hashing") as bar:
                deep_check(report, dataset, root, on_frame=bar.update)
        for line in report.lines():
            click.echo(line)
        report.raise_if_problems()

    @data.command("info")
    @click.option("--dataset", required=True, help="dataset name")
    @click.option("--data-root", type=click.Path(path_type=Path), default=None, help="ground-truth root")
    def info_cmd(dataset: str, data_root: Path | None) -> None:
        """Show the reader, stored grid and the frames found per protocol split."""
        from occbench.datasets.check import dataset_summary

        for line in dataset_summary(dataset, resolve_data_root(dataset, data_root)):
            click.echo(line)

    @data.command("cache")
    @click.option("--cache-dir", type=click.Path(path_type=Path), default=None,
                  help="cache root (default: $OCCBENCH_CACHE, else ~/.cache/occbench), as run-baseline --cache-dir")
    @click.option("--prune", is_flag=True,
                  help="remove the least recently used derived-tensor entries until the cache fits --max-size")
    @click.option("--max-size", default=None, metavar="SIZE",
                  help="the size bound --prune applies, e.g. 5G (default: run-baseline's default bound, 20G)")
    def cache_cmd(cache_dir: Path | None, prune: bool, max_size: str | None) -> None:
        """Show the size of the derived-tensor cache of run-baseline; --prune bounds it (least recently used
        entries first). The packed ground truth (<cache>/gt) is left alone."""
        from occbench.errors import UsageError
        from occbench.runs.cache import DEFAULT_MAX_BYTES, derived_cache_dir, entries, format_size, parse_size
        from occbench.runs.cache import prune as prune_cache

        if max_size is not None and not prune:
            raise UsageError("--max-size is the bound --prune applies: give --prune too")
        root = derived_cache_dir(cache_dir)
        bound = parse_size(max_size, "--max-size") if max_size is not None else DEFAULT_MAX_BYTES
        found = entries(root)
        click.echo(f"{root}: {len(found):,} entries, {format_size(sum(e.size for e in found))}")
        if prune:
            report = prune_cache(root, bound)
            click.echo(f"pruned to {format_size(bound)}: removed {report.removed:,} entries "
                       f"({format_size(report.freed)}), kept {report.kept:,} ({format_size(report.kept_bytes)})")
