"""``occbench run-baseline NAME``: train (or load weights), predict, score; generic over installed baselines.

Baselines are found through the ``occbench.baselines`` entry points (:mod:`occbench.runs.api`); this
module never imports one by name, and imports torch only through the baseline it runs.
"""

from __future__ import annotations

from pathlib import Path

import click

from occbench.errors import UsageError
from occbench.result_schema import Result
from occbench.runs.api import RankStopped, RunOptions, available_baselines, load_baseline, parse_overrides


def format_result_table(result: Result, label: str = "result") -> str:
    """The per-class table like the ISO paper's (the same one ``occbench eval`` prints) and the headline."""
    from occbench.cli._shared import render_results

    table = render_results([result], "table", label)
    head = (f"IoU {100 * result['iou']:.2f}  mIoU {100 * result['miou']:.2f}  "
            f"precision {100 * result['precision']:.2f}  recall {100 * result['recall']:.2f}  "
            f"({result.get('n_frames')} frames, {result['protocol']['name']}"
            f"{'' if result.get('complete', True) else ', incomplete'})")
    return f"{table}\n{head}"


def training_warnings(result: Result) -> list[str]:
    """Warning lines about what a run trained on: a training split with fewer frames than its protocol expects
    (an interrupted copy or download) is trained on as it is, so the user must hear of it."""
    extra = result.get("extra") or {}
    training = extra.get("training") or {}
    available, expected = training.get("n_train_frames_available"), training.get("n_train_frames_expected")
    if isinstance(available, int) and isinstance(expected, int) and available < expected:
        return [f"warning: {result.get('dataset')}: the training split holds {available} of the {expected} frames "
                f"protocol {result['protocol']['name']} expects (an incomplete copy?); trained on those"]
    return []


def register(cli: click.Group, data: click.Group) -> None:
    """Add ``run-baseline`` to the top-level group."""

    @cli.command("run-baseline")
    @click.argument("name", required=False)
    @click.option("--list", "list_only", is_flag=True, help="List the installed baselines and exit.")
    @click.option("--dataset", default="synth-occscannet", show_default=True, help="Dataset registry name.")
    @click.option("--data-root", type=click.Path(path_type=Path), default=None,
                  help="Ground-truth root (default: the dataset's environment variable / synthetic default).")
    @click.option("--protocol", default=None,
                  help="Protocol to train and score under (its splits and rules), any of the dataset's: e.g. "
                       "occscannet-mini (ISO's Table 5); default: the dataset's.")
    @click.option("--preset", default=None,
                  help="cpu (default), paper, or cpu-ranks (the cpu preset in 4 ranks: holds up against "
                       "competitors of its own session, not against other sessions).")
    @click.option("--train-fraction", type=float, default=1.0, show_default=True,
                  help="Seeded fraction of the training data (of its scenes, all their frames; see --fraction-unit).")
    @click.option("--fraction-unit", type=click.Choice(["scene", "frame"]), default="scene", show_default=True,
                  help="What --train-fraction counts: scenes (rooms, all their frames) or frames (scene-stratified).")
    @click.option("--epochs", type=int, default=None,
                  help="Train this many epochs instead of the preset's budget (epochs, or a fixed number of steps).")
    @click.option("--weights", type=click.Path(path_type=Path), default=None,
                  help="Checkpoint to load instead of training (e.g. the released monoscene_nyu.ckpt).")
    @click.option("--out", type=click.Path(path_type=Path), default=None,
                  help="Output directory (default runs/<name>-<dataset>-<preset>[-frac<F>]-seed<seed>).")
    @click.option("--device", default="cpu", show_default=True,
                  help="cpu, cuda (under torchrun each rank's LOCAL_RANK GPU) or cuda:N.")
    @click.option("--seed", type=int, default=0, show_default=True)
    @click.option("--set", "set_pairs", multiple=True, metavar="KEY=VALUE",
                  help="Baseline option or preset field (model.*, data.*, train.*); repeatable.")
    @click.option("--show-options", is_flag=True, help="List the --set keys of NAME and exit.")
    @click.option("--threads", type=int, default=None,
                  help="Intra-op threads of each rank (default: OCCBENCH_THREADS / OMP_NUM_THREADS / "
                       "MKL_NUM_THREADS, else the cores not busy with other processes, shared among the ranks and "
                       "re-checked during the run). --threads 1 gives bit-identical reruns.")
    @click.option("--cache-dir", type=click.Path(path_type=Path), default=None,
                  help="Cache root of the run: derived tensors in DIR/derived, packed ground truth in DIR/gt "
                       "(default: $OCCBENCH_CACHE, else ~/.cache/occbench; never the data root).")
    @click.option("--no-cache", is_flag=True,
                  help="Compute every frame's derived tensors when it is read instead of caching them.")
    @click.option("--cache-max", "cache_max", default=None, metavar="SIZE",
                  help="Size bound of the derived-tensor cache, e.g. 50G (default 20G; least recently used "
                       "entries go first; `occbench data cache --prune` applies it).")
    @click.option("--ranks", type=int, default=None,
                  help="Processes of a CPU run, each with its share of every step's frames (default: one per "
                       "micro-batch of a step, 4 for --preset cpu-ranks, else 1). Same --ranks and --threads 1: "
                       "bit-identical reruns.")
    def run_baseline(name: str | None, list_only: bool, dataset: str, data_root: Path | None, preset: str | None,
                     train_fraction: float, epochs: int | None, weights: Path | None, out: Path | None,
                     device: str, seed: int, set_pairs: tuple[str, ...], show_options: bool,
                     threads: int | None, ranks: int | None, fraction_unit: str = "scene",
                     cache_dir: Path | None = None, no_cache: bool = False, cache_max: str | None = None,
                     protocol: str | None = None) -> None:
        """Run baseline NAME end to end: data -> train (or --weights) -> predict -> DIR/results.json."""
        import os

        from occbench.runs.cache import parse_size
        from occbench.runs.threads import explicit_threads
        if list_only or name is None:
            eps = available_baselines()
            if not eps:
                raise UsageError("no baseline installed: install occbench[baselines]")
            for ep_name in sorted(eps):
                click.echo(f"{ep_name}\t{getattr(eps[ep_name], 'value', eps[ep_name])}")
            return
        explicit_threads(threads, os.environ)  # a bad --threads / OMP_NUM_THREADS fails before any work
        spec = load_baseline(name)
        if show_options:
            for key, opt in sorted(spec.options.items()):
                choices = f" [{'|'.join(opt.choices)}]" if opt.choices else ""
                click.echo(f"{key}={opt.default}{choices}\t{opt.help}")
            return
        options = RunOptions(dataset=dataset, data_root=data_root, preset=preset or spec.presets[0],
                             train_fraction=train_fraction, epochs=epochs, weights=weights, out=out,
                             device=device, seed=seed, overrides=parse_overrides(list(set_pairs)),
                             threads=threads, fraction_unit=fraction_unit, ranks=ranks, cache_dir=cache_dir,
                             no_cache=no_cache, cache_max=parse_size(cache_max) if cache_max is not None else None,
                             protocol=protocol)
        if options.preset not in spec.presets:
            raise UsageError(f"unknown preset {options.preset!r} for {name}; known: {', '.join(spec.presets)}")
        from occbench.datasets import dataset_info, ground_truth_dirs
        from occbench.io.outputs import check_output_dir

        dataset_info(dataset)  # an unknown dataset is refused here, before anything else
        from occbench.cli._shared import protocol_files
        from occbench.runs.frames import run_protocol

        run_protocol(dataset, protocol)  # so is a protocol of another dataset

        # before any training: the run folder must be writable and outside the ground truth it reads (root
        # and cache), and not the checkpoint it loads
        caches = [cache_dir / "gt", cache_dir / "derived"] if cache_dir is not None else []
        inputs = [*([weights] if weights is not None else []), *protocol_files(protocol)]
        check_output_dir(options.output_dir(spec.name), inputs=inputs,
                         input_dirs=[*ground_truth_dirs(dataset, data_root), *caches])
        plan = getattr(spec, "cache_plan", None)
        if callable(plan) and os.environ.get("RANK", "0") == "0":  # torchrun: rank 0 says it once
            notice = plan(options)
            if notice is not None and notice.notice():
                click.echo(notice.notice(), err=True)
        try:
            result = spec.run(options)
        except RankStopped as stopped:  # another rank failed and printed why: this one ends without a word
            raise click.exceptions.Exit(stopped.exit_status) from None
        if not result:  # a non-main rank of a distributed run
            return
        click.echo(format_result_table(result, spec.name))
        for line in training_warnings(result):
            click.echo(line, err=True)
        click.echo(f"wrote {options.output_dir(spec.name) / 'results.json'}")
