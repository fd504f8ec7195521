"""``occbench data synth``: write the procedural synthetic benchmark in the official layouts."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from occbench.errors import UsageError


def register(cli: click.Group, data: click.Group) -> None:
    """Add ``synth`` and ``synth-preview`` to the ``data`` group."""

    @data.command("synth")
    @click.option("--format", "fmt", type=click.Choice(["occscannet", "nyuv2"]), default=None,
                  help="official layout to write (Occ-ScanNet as ISO reads it, or NYUv2 raw + preprocessed)")
    @click.option("--out", type=click.Path(path_type=Path), default=None,
                  help="output directory (must not exist or be empty)")
    @click.option("--scenes", type=int, default=None, help="number of rooms (default: 30 occscannet, 90 nyuv2)")
    @click.option("--views-per-scene", type=int, default=None,
                  help="camera views per room (default: 10 occscannet, 1 nyuv2)")
    @click.option("--seed", type=int, default=0, show_default=True, help="random seed (same seed, same bytes)")
    @click.option("--default", "default_name", type=click.Choice(["synth-occscannet", "synth-nyuv2"]),
                  default=None, help="instead: make sure the default dataset NAME exists in the cache; print its root")
    def synth_cmd(fmt: str | None, out: Path | None, scenes: int | None, views_per_scene: int | None, seed: int,
                  default_name: str | None) -> None:
        """Generate a synthetic indoor dataset (RGB, depth, labels) in the exact official file formats."""
        from occbench.synth import DEFAULT_CONFIGS, SynthConfig, default_root, generate_dataset
        from occbench.synth.generator import check_output_dir

        if default_name is not None:
            if any(v is not None for v in (fmt, out, scenes, views_per_scene)):
                raise UsageError("--default takes no --format/--out/--scenes/--views-per-scene")
            click.echo(str(default_root(default_name)))
            return
        if fmt is None or out is None:
            raise UsageError("give --format and --out (or --default NAME)")
        base = DEFAULT_CONFIGS["synth-occscannet" if fmt == "occscannet" else "synth-nyuv2"]
        config = SynthConfig(fmt, scenes if scenes is not None else base.scenes,
                             views_per_scene if views_per_scene is not None else base.views_per_scene, seed)
        config.validate()  # before the progress bar starts: errors come alone
        check_output_dir(out)  # empty or absent, not a file, and a place where files can be created
        with click.progressbar(length=config.scenes * config.views_per_scene, label="rendering",
                               file=sys.stderr) as bar:
            last = [0]

            def progress(done: int, total: int) -> None:
                bar.update(done - last[0])
                last[0] = done

            summary = generate_dataset(config, out, progress)
        counts = ", ".join(f"{k} {v}" for k, v in summary.frames.items())
        n = sum(summary.frames.values())
        click.echo(f"wrote {n} frames ({counts}) to {summary.root} in {summary.seconds:.1f} s "
                   f"({n / max(summary.seconds, 1e-9):.1f} frames/s)")

    @data.command("synth-preview")
    @click.option("--data-root", type=click.Path(path_type=Path), required=True, help="a dataset root")
    @click.option("--frame", "frame_id", required=True, help="frame id (scene0000_00/00000 or NYU0001_0000)")
    @click.option("--out", type=click.Path(path_type=Path), required=True, help="PNG to write")
    def synth_preview_cmd(data_root: Path, frame_id: str, out: Path) -> None:
        """Draw one frame: image | depth | labels seen from the camera | labels from the top."""
        from occbench.io.outputs import check_output_path
        from occbench.reporting.preview import preview_frame_png

        check_output_path(out, input_dirs=[data_root])  # the PNG never replaces a file of the dataset it draws
        click.echo(str(preview_frame_png(data_root, frame_id, out)))
