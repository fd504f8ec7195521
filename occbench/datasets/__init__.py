"""Dataset registry: one entry per dataset, each a lazy ``"module:Class"`` reader plus metadata.

Adding a dataset = one :func:`register_dataset` call here (and its reader module; its protocol files ship in
``occbench/protocols/``, or are registered with it: ``register_dataset(info, protocol_files=[...])``).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from occbench._lazy import forward_to
from occbench.datasets.base import DatasetReader, Frame
from occbench.errors import DataError, UsageError
from occbench.paths import ground_truth_cache_dir
from occbench.protocols import register_protocol_file
from occbench.registry import Registry, import_target


@dataclass(frozen=True)
class DatasetInfo:
    """Metadata of a registered dataset.

    Attributes:
        name: registry name (``nyuv2``, ``occscannet``, ``synth-occscannet`` ...).
        reader: lazy ``"module:Class"`` of its :class:`DatasetReader`.
        default_protocol: protocol used when ``--protocol`` is not given.
        protocols: every protocol that can score this dataset.
        root_env: environment variable that gives the ground-truth root.
        default_data: for a dataset with embedded default data (the procedural benchmark, generated on first
            use), the module that provides it, imported on first use: its ``default_root(name, *, generate)``
            gives the root and ``default_root_path(name)`` where it lives (:mod:`occbench.synth`); None for a
            dataset whose root must be given.
    """

    name: str
    reader: str
    default_protocol: str
    protocols: tuple[str, ...]
    root_env: str
    default_data: str | None = None

    @property
    def synthetic(self) -> bool:
        """True for a dataset with embedded default data (the synthetic benchmark)."""
        return self.default_data is not None


DATASETS: Registry[DatasetInfo] = Registry("dataset")


def register_dataset(info: DatasetInfo, *, protocol_files: Sequence[str | Path] = (), replace: bool = False) -> None:
    """Add a dataset to the registry, with the protocol files it brings (registered first,
    :func:`occbench.protocols.register_protocol_file`)."""
    for path in protocol_files:
        register_protocol_file(path, replace=True)
    DATASETS.register(info.name, info, replace=replace)


register_dataset(DatasetInfo("nyuv2", "occbench.datasets.nyuv2:NYUv2Reader", "nyuv2", ("nyuv2",),
                             "OCCBENCH_NYUV2_ROOT"))
register_dataset(DatasetInfo("occscannet", "occbench.datasets.occscannet:OccScanNetReader", "occscannet",
                             ("occscannet", "occscannet-mini", "occscannet-embodiedocc",
                              "occscannet-embodiedocc-mini"), "OCCBENCH_OCCSCANNET_ROOT"))
register_dataset(DatasetInfo("synth-occscannet", "occbench.datasets.occscannet:OccScanNetReader",
                             "synth-occscannet", ("synth-occscannet",), "OCCBENCH_SYNTH_OCCSCANNET_ROOT",
                             default_data="occbench.synth"))
register_dataset(DatasetInfo("synth-nyuv2", "occbench.datasets.nyuv2:NYUv2Reader", "synth-nyuv2",
                             ("synth-nyuv2",), "OCCBENCH_SYNTH_NYUV2_ROOT", default_data="occbench.synth"))


def dataset_info(name: str) -> DatasetInfo:
    """Registry entry of ``name`` (UsageError with suggestions when unknown)."""
    return DATASETS.get(name)


def list_datasets() -> list[str]:
    """Registered dataset names."""
    return DATASETS.names()


def _default_data(name: str) -> ModuleType:
    """The module providing the embedded default data of ``name`` (UsageError when it has none)."""
    info = dataset_info(name)
    if info.default_data is None:
        raise UsageError(f"dataset {name!r} has no embedded default data; pass its root")
    return importlib.import_module(info.default_data)  # lazy: the generator is only needed for synthetic data


def default_data_root(name: str, *, generate: bool = True) -> Path:
    """The root of the embedded default data of ``name``, generated on first use (``generate``).

    Raises:
        UsageError: ``name`` has no default data.
        DataError: ``generate`` is False and the data are not there yet, or they are not the current ones.
    """
    return Path(_default_data(name).default_root(name, generate=generate))


def default_data_path(name: str) -> Path:
    """Where the embedded default data of ``name`` live, generated or not."""
    return Path(_default_data(name).default_root_path(name))


def default_data_exists(name: str) -> bool:
    """True for a dataset whose embedded default data are there already (never generates)."""
    if not dataset_info(name).synthetic:
        return False
    try:
        default_data_root(name, generate=False)
    except DataError:
        return False
    return True


def resolve_root(name: str, data_root: str | Path | None, *, generate: bool = True) -> Path | None:
    """The ground-truth root: ``data_root`` if given, else the dataset's environment variable, else (for a
    synthetic dataset) its default data (:func:`default_data_root`), generated on first use unless ``generate``
    is False (then None while it does not exist yet), else None."""
    if data_root is not None:
        return Path(data_root)
    info = dataset_info(name)
    env = os.environ.get(info.root_env)
    if env:
        return Path(env)
    if info.synthetic:
        try:
            return default_data_root(name, generate=generate)
        except DataError:
            if generate:
                raise
            return None
    return None


def ground_truth_dirs(name: str, data_root: str | Path | None = None) -> list[Path]:
    """Every folder that scoring against dataset ``name`` reads ground truth from, for the output-path checks
    (:func:`occbench.io.outputs.check_output_path`): the root :func:`resolve_root` finds (never generated here;
    for a synthetic dataset whose default data are not there yet, the folder they will be generated in) and
    the ground-truth cache (:func:`occbench.paths.ground_truth_cache_dir`). An unregistered ``name`` gives
    ``data_root`` (when given) and the cache."""
    dirs: list[Path] = []
    if name not in DATASETS.names():
        root = Path(data_root) if data_root is not None else None
    else:
        root = resolve_root(name, data_root, generate=False)
        if root is None and dataset_info(name).synthetic:
            root = default_data_path(name)
    if root is not None:
        dirs.append(root)
    dirs.append(ground_truth_cache_dir())
    return dirs


def open_dataset(name: str, root: str | Path) -> DatasetReader:
    """Instantiate the reader of dataset ``name`` on ``root``."""
    info = dataset_info(name)
    try:
        reader_cls: type[DatasetReader] = import_target(info.reader)
    except ModuleNotFoundError as exc:  # reader not written yet / optional dependency missing
        raise UsageError(f"dataset {name!r}: reader {info.reader} unavailable ({exc})") from None
    return reader_cls(Path(root))


__all__ = [
    "DATASETS", "DatasetInfo", "DatasetReader", "Frame", "dataset_info", "default_data_exists", "default_data_path",
    "default_data_root", "ground_truth_dirs", "list_datasets", "open_dataset", "register_dataset", "resolve_root",
]


# names that moved out of this module in occbench 0.2: still importable from here, with a
# DeprecationWarning naming the new home, until occbench 0.3
__getattr__ = forward_to(__name__, {
    "default_cache_root": "occbench.paths",
})
