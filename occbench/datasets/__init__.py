"""Dataset registry: one entry per dataset, each a lazy ``"module:Class"`` reader plus metadata.

Adding a dataset = one :func:`register_dataset` call here (and its reader module).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from occbench.datasets.base import DatasetReader, Frame
from occbench.errors import UsageError
from occbench.registry import Registry


@dataclass(frozen=True)
class DatasetInfo:
    """Metadata of a registered dataset.

    Attributes:
        name: registry name (``nyuv2``, ``occscannet``, ``synth-occscannet`` ...).
        reader: lazy ``"module:Class"`` of its :class:`DatasetReader`.
        default_protocol: protocol used when ``--protocol`` is not given.
        protocols: every protocol that can score this dataset.
        root_env: environment variable that gives the ground-truth root.
        synthetic: True for the embedded procedural benchmark (generated on first use).
    """

    name: str
    reader: str
    default_protocol: str
    protocols: tuple[str, ...]
    root_env: str
    synthetic: bool = False


DATASETS: Registry[DatasetInfo] = Registry("dataset")


def register_dataset(info: DatasetInfo) -> None:
    """Add a dataset to the registry."""
    DATASETS.register(info.name, info)


register_dataset(DatasetInfo("nyuv2", "occbench.datasets.nyuv2:NYUv2Reader", "nyuv2", ("nyuv2",),
                             "OCCBENCH_NYUV2_ROOT"))
register_dataset(DatasetInfo("occscannet", "occbench.datasets.occscannet:OccScanNetReader", "occscannet",
                             ("occscannet", "occscannet-mini", "occscannet-embodiedocc",
                              "occscannet-embodiedocc-mini"), "OCCBENCH_OCCSCANNET_ROOT"))
register_dataset(DatasetInfo("synth-occscannet", "occbench.datasets.occscannet:OccScanNetReader",
                             "synth-occscannet", ("synth-occscannet",), "OCCBENCH_SYNTH_OCCSCANNET_ROOT",
                             synthetic=True))
register_dataset(DatasetInfo("synth-nyuv2", "occbench.datasets.nyuv2:NYUv2Reader", "synth-nyuv2",
                             ("synth-nyuv2",), "OCCBENCH_SYNTH_NYUV2_ROOT", synthetic=True))


def dataset_info(name: str) -> DatasetInfo:
    """Registry entry of ``name`` (UsageError with suggestions when unknown)."""
    return DATASETS.get(name)


def list_datasets() -> list[str]:
    """Registered dataset names."""
    return DATASETS.names()


def resolve_root(name: str, data_root: str | Path | None, *, generate: bool = True) -> Path | None:
    """The ground-truth root: ``data_root`` if given, else the dataset's environment variable, else (for a
    synthetic dataset) its default data (:func:`occbench.synth.default_root`), generated on first use
    unless ``generate`` is False (then None while it does not exist yet), else None."""
    if data_root is not None:
        return Path(data_root)
    info = dataset_info(name)
    env = os.environ.get(info.root_env)
    if env:
        return Path(env)
    if info.synthetic:
        from occbench.errors import DataError
        from occbench.synth import default_root  # lazy: the generator is only needed for synthetic data

        try:
            return default_root(name, generate=generate)
        except DataError:
            if generate:
                raise
            return None
    return None


def default_cache_root() -> Path:
    """``$OCCBENCH_CACHE`` (``~`` expanded) or ``~/.cache/occbench``: the one cache root of the packed ground
    truth and the synthetic data sets (:func:`occbench.synth.cache_dir`)."""
    env = os.environ.get("OCCBENCH_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "occbench"


def ground_truth_cache_dir(cache_dir: str | Path | None = None) -> Path:
    """The folder of the packed ground-truth cache (:mod:`occbench.datasets.cache`): ``<cache>/gt`` with
    ``<cache>`` = ``cache_dir``, else :func:`default_cache_root`."""
    return (Path(cache_dir) if cache_dir is not None else default_cache_root()) / "gt"


def ground_truth_dirs(name: str, data_root: str | Path | None = None) -> list[Path]:
    """Every folder that scoring against dataset ``name`` reads ground truth from, for the output-path checks
    (:func:`occbench.io.outputs.check_output_path`): the root :func:`resolve_root` finds (never generated here;
    for a synthetic dataset whose default data are not there yet, the folder they will be generated in) and
    the ground-truth cache (:func:`ground_truth_cache_dir`). An unregistered ``name`` gives ``data_root``
    (when given) and the cache."""
    dirs: list[Path] = []
    if name not in DATASETS.names():
        root = Path(data_root) if data_root is not None else None
    else:
        root = resolve_root(name, data_root, generate=False)
        if root is None and dataset_info(name).synthetic:
            from occbench.synth import default_root_path

            root = default_root_path(name)
    if root is not None:
        dirs.append(root)
    dirs.append(ground_truth_cache_dir())
    return dirs


def open_dataset(name: str, root: str | Path) -> DatasetReader:
    """Instantiate the reader of dataset ``name`` on ``root``."""
    info = dataset_info(name)
    module_name, cls_name = info.reader.split(":")
    import importlib

    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:  # reader not written yet / optional dependency missing
        raise UsageError(f"dataset {name!r}: reader {info.reader} unavailable ({exc})") from None
    reader_cls: type[DatasetReader] = getattr(module, cls_name)
    return reader_cls(Path(root))


__all__ = ["DATASETS", "DatasetInfo", "DatasetReader", "Frame", "dataset_info", "default_cache_root",
           "ground_truth_cache_dir", "ground_truth_dirs", "list_datasets", "open_dataset", "register_dataset",
           "resolve_root"]
