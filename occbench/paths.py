"""Where occbench keeps what it makes on a machine: one cache root (``$OCCBENCH_CACHE``, else
``~/.cache/occbench``) holding the packed ground-truth cache (``<cache>/gt``) and the generated synthetic data sets
(``<cache>/synth``, :func:`occbench.synth.default_root_path`).
"""

from __future__ import annotations

import os
from pathlib import Path


def default_cache_root() -> Path:
    """``$OCCBENCH_CACHE`` (``~`` expanded) or ``~/.cache/occbench``: the one cache root of the packed ground
    truth and the synthetic data sets (:func:`occbench.synth.cache_dir`)."""
    env = os.environ.get("OCCBENCH_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "occbench"


def ground_truth_cache_dir(cache_dir: str | Path | None = None) -> Path:
    """The folder of the packed ground-truth cache (:mod:`occbench.datasets.cache`): ``<cache>/gt`` with
    ``<cache>`` = ``cache_dir``, else :func:`default_cache_root`."""
    return (Path(cache_dir) if cache_dir is not None else default_cache_root()) / "gt"


__all__ = [
    "default_cache_root", "ground_truth_cache_dir",
]
