"""The contract a baseline fulfils so that ``occbench run-baseline NAME`` can run it (torch-free).

occbench never imports a baseline by name: a baseline package declares an entry point in the group
``occbench.baselines`` whose target is an object satisfying :class:`BaselineSpec` (the ``SPEC`` of
``occbench_baselines.prior`` / ``.monoscene`` / ``.iso``). The CLI lists the entry points, loads the one
asked for, builds a :class:`RunOptions` and calls ``spec.run(options)``, which returns the result dict
(the schema of :mod:`occbench.results`) after writing ``<out>/results.json``.

Baseline-specific switches (ISO's ``--depth-source``, ``--fusion``, ...) travel in
``RunOptions.overrides`` as ``key -> value`` strings, given on the command line as ``--set key=value``.
A spec declares the keys it understands in :attr:`BaselineSpec.options` (name -> :class:`ExtraOption`),
so that unknown keys are refused with a one-line error before any work starts (:func:`check_overrides`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from occbench.errors import UsageError
from occbench.registry import Registry
from occbench.result_schema import Result

if TYPE_CHECKING:
    from importlib.metadata import EntryPoint

#: the entry-point group baselines register under (pyproject.toml)
ENTRY_POINT_GROUP = "occbench.baselines"


@dataclass(frozen=True)
class ExtraOption:
    """A baseline-specific switch accepted through ``--set key=value``.

    Attributes:
        help: one line shown by ``occbench run-baseline NAME --help-options``.
        default: the value used when the key is not given (as a string, parsed by the baseline).
        choices: allowed values, or empty for free text.
    """

    help: str
    default: str | None = None
    choices: tuple[str, ...] = ()


@dataclass
class RunOptions:
    """Everything one ``run-baseline`` invocation asks for.

    Attributes:
        dataset: dataset registry name (default ``synth-occscannet``, generated on first use).
        data_root: ground-truth root; None = the dataset's environment variable / synthetic default.
        preset: ``cpu`` (small, minutes on 2 cores) or ``paper`` (the published configuration).
        train_fraction: fraction in (0, 1] of the training data, a seeded deterministic subset.
        epochs: number of training epochs; None = the preset's.
        weights: a checkpoint to load instead of training: the official release (a Lightning 1.x/2.x
            ``.ckpt``, read by a restricted unpickler, keys strictly matched) or one this package wrote.
        out: output directory (``results.json``, ``predictions/``, ``checkpoints/``); None = the default
            ``runs/<name>-<dataset>-<preset>-seed<seed>``.
        device: ``cpu`` or ``cuda``.
        seed: the seed of every random choice (subset, initialisation, shuffling, augmentation).
        overrides: baseline-specific ``key -> value`` strings (``--set key=value``).
        threads: intra-op threads (``--threads``); None = :mod:`occbench.threads` decides (environment
            variables, else the cores actually free, re-evaluated during the run).
        fraction_unit: what ``train_fraction`` counts: ``scene`` (a seeded subset of the training scenes,
            all their frames) or ``frame`` (a seeded, scene-stratified subset of the frames).
        ranks: processes of a CPU run (``--ranks``), each training on its share of every step's frames and
            predicting its share of the evaluation frames; None = one per micro-batch of a step when the preset
            has micro-batches (``cpu-ranks``: 4), else 1. Ignored under ``torchrun``, which sets the world itself.
        cache_dir: the cache root of the run (``--cache-dir``): derived tensors in ``<cache_dir>/derived``, the
            packed ground truth in ``<cache_dir>/gt``; None = occbench's cache root (:mod:`occbench.runs.cache`),
            never the data root.
        no_cache: compute every frame's derived tensors when read instead of caching them (``--no-cache``).
        cache_max: the derived-tensor cache's size bound in bytes (``--cache-max``); None = the default
            (:data:`occbench.runs.cache.DEFAULT_MAX_BYTES`).
        protocol: the protocol the run trains and scores under (``--protocol``: its splits and scoring rules,
            e.g. ``occscannet-mini``); None = the dataset's default (:func:`occbench.runs.frames.run_protocol`).
    """

    dataset: str = "synth-occscannet"
    data_root: Path | None = None
    preset: str = "cpu"
    train_fraction: float = 1.0
    epochs: int | None = None
    weights: Path | None = None
    out: Path | None = None
    device: str = "cpu"
    seed: int = 0
    overrides: dict[str, str] = field(default_factory=dict)
    threads: int | None = None
    fraction_unit: str = "scene"
    ranks: int | None = None
    cache_dir: Path | None = None
    no_cache: bool = False
    cache_max: int | None = None
    protocol: str | None = None

    def output_dir(self, baseline: str) -> Path:
        """``out`` if given, else ``runs/<baseline>-<dataset>[-<protocol>]-<preset>-seed<seed>`` (the protocol
        when one is given, the train fraction if < 1)."""
        if self.out is not None:
            return Path(self.out)
        frac = "" if self.train_fraction >= 1.0 else f"-frac{self.train_fraction:g}"
        proto = f"-{Path(self.protocol).stem}" if self.protocol else ""
        return Path("runs") / f"{baseline}-{self.dataset}{proto}-{self.preset}{frac}-seed{self.seed}"

    def validate(self) -> None:
        """Raise :class:`UsageError` listing every inconsistent option."""
        problems = []
        if not 0.0 < self.train_fraction <= 1.0:
            problems.append(f"--train-fraction must be in (0, 1], got {self.train_fraction}")
        if self.epochs is not None and self.epochs < 0:
            problems.append(f"--epochs must be >= 0, got {self.epochs}")
        if self.device != "cpu" and re.fullmatch(r"cuda(:\d+)?", self.device) is None:
            problems.append(f"--device must be cpu or cuda (cuda:N for GPU N), got {self.device!r}")
        if self.fraction_unit not in ("scene", "frame"):
            problems.append(f"--fraction-unit must be scene or frame, got {self.fraction_unit!r}")
        if self.threads is not None and self.threads < 1:
            problems.append(f"--threads must be >= 1, got {self.threads}")
        if self.ranks is not None and self.ranks < 1:
            problems.append(f"--ranks must be >= 1, got {self.ranks}")
        if self.cache_max is not None and self.cache_max < 1:
            problems.append(f"--cache-max must be at least one byte, got {self.cache_max}")
        if self.weights is not None and not Path(self.weights).is_file():
            # a directory, FIFO or device exists: "not found" would send the user looking for the wrong thing
            what = "is not a regular file" if Path(self.weights).exists() else "weights file not found"
            problems.append(f"{self.weights}: {what}")
        if problems:
            raise UsageError(problems)


@runtime_checkable
class BaselineSpec(Protocol):
    """What an ``occbench.baselines`` entry point must provide.

    Attributes:
        name: the name used on the command line (``monoscene``).
        description: one line for ``occbench run-baseline --list``.
        presets: preset names the baseline accepts (the first is the default).
        options: the ``--set`` keys it accepts.
        requires_torch: True when ``run`` needs the ``baselines`` extra.
    """

    name: str
    description: str
    presets: tuple[str, ...]
    options: Mapping[str, ExtraOption]
    requires_torch: bool

    def run(self, options: RunOptions) -> Result:
        """Train (or load ``options.weights``), predict the eval split, score it, write ``results.json``.

        Returns the result dict (schema of :mod:`occbench.results`). Raises :class:`OccbenchError`
        subclasses for bad input; never prints (progress bars go to stderr through tqdm).
        """
        ...


class RankStopped(Exception):
    """This rank of a multi-process run stops because another rank failed and reports the error itself.

    The CLI exits with ``exit_status`` and prints nothing, so the failing rank's message appears once
    (``occbench_baselines.common.failures``). Not an :class:`occbench.errors.OccbenchError`: there is nothing to
    tell the user that the failing rank does not.
    """

    def __init__(self, exit_status: int = 1, rank: int | None = None) -> None:
        self.exit_status = int(exit_status) or 1
        self.rank = rank
        super().__init__(f"stopped: rank {rank} of the run failed" if rank is not None else "stopped")


def parse_overrides(pairs: list[str] | tuple[str, ...]) -> dict[str, str]:
    """Parse ``["key=value", ...]`` (``--set`` arguments) into a dict; later keys win.

    Raises:
        UsageError: an item without ``=`` or with an empty key (all such items listed).
    """
    out: dict[str, str] = {}
    problems = []
    for item in pairs:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            problems.append(f"--set {item!r}: expected key=value")
            continue
        out[key] = value.strip()
    if problems:
        raise UsageError(problems)
    return out


def check_overrides(spec: BaselineSpec, overrides: Mapping[str, str]) -> None:
    """Refuse keys the spec does not declare and values outside declared choices (one line each)."""
    problems = []
    for key, value in overrides.items():
        opt = spec.options.get(key)
        if opt is None:
            known = ", ".join(sorted(spec.options)) or "none"
            problems.append(f"--set {key}={value}: unknown option for baseline {spec.name!r} (known: {known})")
        elif opt.choices and value not in opt.choices:
            problems.append(f"--set {key}={value}: must be one of {', '.join(opt.choices)}")
    if problems:
        raise UsageError(problems)


def _installed_baselines() -> dict[str, EntryPoint]:
    """The ``occbench.baselines`` entry points of the installed packages (not loaded: loading may import torch)."""
    # imported here: importlib.metadata costs every `occbench` start ~15 ms, and only a baseline lookup needs it
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def _unknown_baseline(kind: str, name: str, names: list[str]) -> str:
    known = ", ".join(sorted(names)) or "none (install occbench[baselines])"
    return f"unknown {kind} {name!r}; installed: {known}"


#: the installed baselines: entry points found on first use (the plug-in door for third-party baselines), and
#: any registered in code (``BASELINES.register(name, "package.module:SPEC")``)
BASELINES: Registry[BaselineSpec] = Registry("baseline", discover=_installed_baselines, unknown=_unknown_baseline)


def available_baselines() -> dict[str, Any]:
    """Installed baselines, ``name -> registered target`` (an entry point or a ``"module:attr"`` string; not
    loaded: loading may import torch)."""
    return {name: BASELINES.target(name) for name in BASELINES.names()}


def load_baseline(name: str) -> BaselineSpec:
    """Load the ``SPEC`` of baseline ``name`` (:data:`BASELINES`).

    Raises:
        UsageError: unknown name (listing the installed ones), or the baseline's dependencies (torch)
            are not installed ("install occbench[baselines]").
    """
    target = BASELINES.target(name)
    try:
        spec = BASELINES.get(name)
    except ModuleNotFoundError as exc:
        missing = exc.name or str(exc)
        raise UsageError(f"baseline {name!r} needs {missing!r}: install occbench[baselines]") from None
    if not isinstance(spec, BaselineSpec):
        where = getattr(target, "value", target)
        raise UsageError(f"baseline {name!r}: entry point {where} is not a BaselineSpec")
    return spec


__all__ = ["BASELINES", "ENTRY_POINT_GROUP", "BaselineSpec", "ExtraOption", "RankStopped", "RunOptions",
           "available_baselines", "check_overrides", "load_baseline", "parse_overrides"]
