"""What the command modules share: the error and interrupt handling of every command group
(:class:`OccbenchGroup`), the ground-truth root of a command, the inputs an output may never replace, the
progress bar, and the result tables ``eval``, ``merge`` and ``run-baseline`` print.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from occbench.errors import DataError, OccbenchError, printable
from occbench.labels import CLASS_NAMES

if TYPE_CHECKING:  # every `occbench` start imports this module: the submission reader loads with a command
    from occbench.result_schema import Result
    from occbench.submissions.submission import Submission


def resolve_data_root(dataset: str, data_root: str | Path | None) -> Path:
    """``--data-root``, else the dataset's environment variable, else a synthetic dataset's default root
    (generated on first use; :func:`occbench.datasets.resolve_root`)."""
    from occbench.datasets import dataset_info, resolve_root

    root = resolve_root(dataset, data_root)
    if root is not None:
        return root
    info = dataset_info(dataset)
    raise DataError(f"no ground-truth root for dataset {dataset!r}: pass --data-root or set {info.root_env}")


def submission_inputs(sub: Submission) -> tuple[list[Path], list[Path]]:
    """``(input files, input folders)`` of a submission for the output-path check: an HDF5 file given
    directly is a file; a directory is a folder (everything in it is an input), its files listed as well
    so that a hard link elsewhere is caught without walking the folder."""
    root = Path(sub.root)
    if root.is_dir():
        files = sorted({Path(src.path) for src in sub.sources.values()})
        return files, [root]
    return [root], []


def protocol_files(protocol_option: str | None) -> list[Path]:
    """The protocol files a ``--protocol`` option names (``a.json,occscannet`` -> ``[a.json]``): inputs too."""
    names = [name.strip() for name in (protocol_option or "").split(",")]
    return [Path(name) for name in names if name.endswith(".json") and Path(name).exists()]


def score_rows(result: Result, label: str) -> tuple[list[str], list[list[str]]]:
    """Headers and the one row of the ISO-paper table: IoU, Prec, Rec, the 11 classes, mIoU (x100)."""
    from occbench.reporting.text import pct

    classes = [c for c in CLASS_NAMES[1:] if c in result["per_class_iou"]]
    headers = ["method", "IoU", "Prec", "Rec", *classes, "mIoU"]
    row = [printable(label), pct(result["iou"]), pct(result["precision"]), pct(result["recall"]),
           *(pct(result["per_class_iou"][c]) for c in classes), pct(result["miou"])]
    return headers, [row]


def describe(result: Result) -> str:
    """One header line: protocol, split, frames, completeness."""
    proto = result["protocol"]
    shard = result.get("shard")
    parts = [f"protocol {proto['name']} ({proto['id']})", f"dataset {result['dataset']}", f"split {result['split']}",
             f"{result['n_frames']}/{result['n_frames_expected']} frames"]
    if proto.get("registered") is False:  # a --protocol file: say so next to the name it claims
        parts[0] += " from an UNREGISTERED protocol file"
    if shard:
        parts.append(f"shard {shard['index']}/{shard['count']}")
    if not result["complete"]:
        parts.append("INCOMPLETE")
    masked = result["voxels_masked"] / max(1, result["voxels_scored"] + result["voxels_masked"])
    parts.append(f"{100 * masked:.2f}% voxels masked")
    return ", ".join(parts) + "; scores x100"


def render_results(results: list[Result], fmt: str, label: str) -> str:
    """Text of the results in ``fmt`` (table / markdown / csv / json)."""
    from tabulate import tabulate

    if fmt == "json":
        from occbench.results import dumps_result

        if len(results) == 1:
            return dumps_result(results[0]).rstrip("\n")
        return json.dumps(results, indent=2, sort_keys=True, allow_nan=False)
    blocks: list[str] = []
    if fmt == "csv":
        import csv
        import io

        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        for i, result in enumerate(results):
            headers, rows = score_rows(result, label)
            if i == 0:
                writer.writerow(["protocol", "split", "n_frames", *headers])
            for row in rows:
                writer.writerow([result["protocol"]["name"], result["split"], result["n_frames"], *row])
        return buf.getvalue().rstrip("\n")
    tablefmt = "pipe" if fmt == "markdown" else "simple"
    for result in results:
        headers, rows = score_rows(result, label)
        table = tabulate(rows, headers=headers, tablefmt=tablefmt, disable_numparse=True,
                         colalign=("left",) + ("right",) * (len(headers) - 1))
        blocks.append(f"{describe(result)}\n\n{table}" if fmt == "markdown" else f"{describe(result)}\n{table}")
        if result.get("ci"):
            try:
                from occbench.reporting.text import format_ci

                blocks.append(format_ci(result))
            except ImportError:
                pass
    return "\n\n".join(blocks)


class Progress:
    """A tqdm bar on stderr, shown only on a terminal and after two seconds."""

    def __init__(self, desc: str) -> None:
        self.desc = desc
        self.bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=self.desc, unit="frame", file=sys.stderr, disable=None, delay=2.0,
                            leave=False)
        self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def with_progress(desc: str, fn: Callable[[Progress], Any]) -> Any:
    bar = Progress(desc)
    try:
        return fn(bar)
    finally:
        bar.close()


def report_error(exc: OccbenchError) -> None:
    """Print every problem of ``exc`` as one line on stderr (control characters escaped: a name taken from a
    file can never start a line of its own, :func:`occbench.errors.printable`)."""
    for line in exc.problems:
        click.echo(f"error: {printable(line)}", err=True)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as an exception (:func:`main`) so that a killed command removes its temporary files
    (the ``finally`` and ``except BaseException`` clean-ups run) instead of dying where it stands."""


#: exit status of a command stopped by Ctrl-C (SIGINT) or SIGTERM: 128 + the signal number, as a shell reports
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143


class OccbenchGroup(click.Group):
    """A click group that turns :class:`OccbenchError` into one-line messages and its exit status (2 for bad
    input), and Ctrl-C (or SIGTERM) into the one line ``interrupted`` and exit status 130 (143), with no
    traceback."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except OccbenchError as exc:
            report_error(exc)
            ctx.exit(exc.exit_status)
        except KeyboardInterrupt as exc:
            terminated = isinstance(exc, Terminated)
            click.echo(f"\ninterrupted{' (SIGTERM)' if terminated else ''}", err=True)
            ctx.exit(EXIT_TERMINATED if terminated else EXIT_INTERRUPTED)
