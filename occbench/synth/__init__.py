"""The embedded procedural synthetic indoor benchmark (``synth-occscannet``, ``synth-nyuv2``).

Rooms of varied size with floor, ceiling, walls, windows and composite furniture of the eight object
classes are ray-cast into RGB and metric depth and voxelised into labels, then written in exactly the
official Occ-ScanNet or NYUv2 layout (:mod:`occbench.synth.generator`), so that every reader, evaluator and
baseline runs on a fresh machine without a download.

* :func:`generate_dataset` / :class:`SynthConfig`: write a dataset (``occbench data synth``).
* :func:`default_root`: the default dataset of a registered synthetic name, generated on first use into
  ``$OCCBENCH_CACHE`` (default ``~/.cache/occbench``) ``/synth/<name>-v<version>-seed<seed>/``.
* :func:`data_identity`: what identifies generated data (generator version and configuration), not where it
  lies; ``run-baseline`` records it in a result's ``extra.data``.
"""

from __future__ import annotations

import fcntl
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

from occbench._lazy import forward_to
from occbench.errors import DataError, UsageError
from occbench.paths import default_cache_root
from occbench.synth.generator import (
    FORMATS,
    INFO_FILE,
    SYNTH_VERSION,
    SynthConfig,
    SynthSummary,
    generate_dataset,
    read_info,
)

#: the default configuration of each registered synthetic dataset; their protocol files state the counts
DEFAULT_CONFIGS: dict[str, SynthConfig] = {
    # 30 rooms x 10 views = 300 frames, 7/3 per room -> 210 train / 90 val
    "synth-occscannet": SynthConfig("occscannet", scenes=30, views_per_scene=10, seed=0),
    # 90 rooms x 1 view, 2/3 of the rooms in train -> 60 train / 30 test
    "synth-nyuv2": SynthConfig("nyuv2", scenes=90, views_per_scene=1, seed=0),
}


def cache_dir() -> Path:
    """``$OCCBENCH_CACHE`` or ``~/.cache/occbench`` (:func:`occbench.paths.default_cache_root`)."""
    return default_cache_root()


def default_root_path(name: str) -> Path:
    """Where the default dataset ``name`` lives, ``<cache>/synth/<name>-v<SYNTH_VERSION>-seed<seed>/``, whether
    generated yet or not.

    Raises:
        UsageError: ``name`` is not a synthetic dataset.
    """
    if name not in DEFAULT_CONFIGS:
        raise UsageError(f"no default synthetic dataset {name!r}; known: {', '.join(DEFAULT_CONFIGS)}")
    return cache_dir() / "synth" / default_data_name(name)


def default_root(name: str, *, generate: bool = True) -> Path:
    """Root of the default dataset ``name`` (``synth-occscannet`` or ``synth-nyuv2``), generated if missing.

    The directory is ``<cache>/synth/<name>-v<SYNTH_VERSION>-seed<seed>/``. Generation happens under an
    exclusive lock file beside it (a second process waits, then finds the data) and into a temporary
    directory renamed into place, so a crash never leaves a partial dataset behind.

    Raises:
        UsageError: ``name`` is not a synthetic dataset.
        DataError: ``generate`` is False and the data are not there yet.
    """
    root = default_root_path(name)
    config = DEFAULT_CONFIGS[name]
    if (root / INFO_FILE).is_file():
        return _checked(root, config)
    if not generate:
        raise DataError(f"{root}: default {name} data not generated yet (run `occbench data synth --default {name}`)")
    root.parent.mkdir(parents=True, exist_ok=True)
    with open(root.parent / f".{root.name}.lock", "a+b") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        try:
            if not (root / INFO_FILE).is_file():
                if root.exists():  # not ours to trust: no info file means not a completed generation
                    shutil.rmtree(root)
                # what a killed generation left (SIGKILL, power loss): every generation of this root runs
                # under this lock, so no other process is writing one of these now
                for stale in root.parent.glob(f".{root.name}.tmp-*"):
                    shutil.rmtree(stale, ignore_errors=True)
                generate_dataset(config, root)
        finally:
            fcntl.flock(lock.fileno(), fcntl.LOCK_UN)
    return _checked(root, config)


def _checked(root: Path, config: SynthConfig) -> Path:
    """``root`` if its ``synth.json`` records ``config`` and this generator version, else a DataError."""
    try:
        info = read_info(root)
    except (OSError, ValueError) as exc:
        raise DataError(f"{root / INFO_FILE}: unreadable ({exc}); delete {root} to regenerate") from None
    recorded = info.get("config")
    if info.get("version") != SYNTH_VERSION or recorded != asdict(config):
        raise DataError(f"{root}: holds generator v{info.get('version')} config {recorded}, expected "
                        f"v{SYNTH_VERSION} {asdict(config)}; delete it to regenerate")
    return root


def default_data_name(name: str, version: int = SYNTH_VERSION) -> str:
    """``<name>-v<version>-seed<seed>``: the name of the default data of synthetic dataset ``name`` made by
    generator ``version`` (its folder name under the cache, and what results record of it)."""
    return f"{name}-v{version}-seed{DEFAULT_CONFIGS[name].seed}"


def data_identity(root: str | Path) -> dict[str, Any] | None:
    """What identifies the synthetic data generated into ``root``, without saying where it lies.

    ``{"generator": "occbench.synth", "version": v, "config": {...}, "default": "<name>-v<v>-seed<s>" | None}``
    from the folder's ``synth.json``; ``default`` names the registered dataset whose default configuration
    made it (None for other configurations). None when ``root`` holds no readable ``synth.json`` (real data,
    whose ground truth the result's dataset, protocol and ``gt_digest`` identify). A result records this, not
    the absolute path of the root, which would publish its author's directory layout and means nothing on
    another machine.
    """
    try:
        info = read_info(root)
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict) or not isinstance(info.get("config"), dict):
        return None
    config, version = info["config"], info.get("version")
    default = next((name for name, c in DEFAULT_CONFIGS.items() if config == asdict(c)), None)
    return {"generator": "occbench.synth", "version": version, "config": config,
            "default": default_data_name(default, version) if default is not None and isinstance(version, int)
            else None}


__all__ = ["DEFAULT_CONFIGS", "FORMATS", "SYNTH_VERSION", "SynthConfig", "SynthSummary", "cache_dir",
           "data_identity", "default_data_name", "default_root", "default_root_path", "generate_dataset",
           "read_info"]


# names that moved out of this module in occbench 0.2: still importable from here, with a
# DeprecationWarning naming the new home, until occbench 0.3
__getattr__ = forward_to(__name__, {
    "render_frame_png": "occbench.reporting.preview:preview_frame_png",
})
