"""Weight I/O of ISO's official depth prior: the key map between the official layouts and the module (data:
``keymap.json``), strict loading of the released ISO state dict's ``net_depth.*`` entries and of the standalone
Depth-Anything metric-indoor file (``weights_only=True``), and the seeded weights the golden outputs were made with
(every entry from its key name: ``randn(shape, seed=crc32(key)) * 0.02``, norms ``1 + r``, running variances
``1 + |r|``)."""

from __future__ import annotations

import functools
import json
import zlib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn

from occbench.errors import DataError, UsageError
from occbench_baselines.common.checkpoints import check_torch_file, layout_diff
from occbench_baselines.iso.official_prior.config import METRIC_INDOOR_FILENAME

KEY_MAP_PATH = Path(__file__).with_name("keymap.json")

T = TypeVar("T")


# ----------------------------------------------------------------------------------------------- key map
@functools.lru_cache(maxsize=1)
def _key_map() -> dict[str, Any]:
    """``official_prior_keymap.json`` (read once; treat as read-only)."""
    return json.loads(KEY_MAP_PATH.read_text())


def _rename(keys: Iterable[str], rules: Sequence[Sequence[str]]) -> dict[str, str]:
    """Each key -> the key with the prefix of its first matching rule replaced (unmatched keys unchanged)."""
    out = {}
    for key in keys:
        for old, new in rules:
            if key.startswith(old):
                out[key] = new + key[len(old):]
                break
        else:
            out[key] = key
    return out


def official_to_module(state: Mapping[str, T]) -> dict[str, T]:
    """Official ZoeDepth names (``core.core.pretrained.blocks.0.attn.qkv.weight``, ...) -> this module's names.

    The rules are the ``official_to_module`` prefix pairs of ``official_prior_keymap.json``; a key matching none
    is kept as it is, so the strict check names it as unexpected. Order is preserved.
    """
    names = _rename(state, _key_map()["official_to_module"])
    return {names[k]: v for k, v in state.items()}


def module_to_official(state: Mapping[str, T]) -> dict[str, T]:
    """The inverse of :func:`official_to_module` (the same prefix pairs, read right to left)."""
    rules = [(new, old) for old, new in _key_map()["official_to_module"]]
    names = _rename(state, rules)
    return {names[k]: v for k, v in state.items()}


def check_state_dict(module: nn.Module, state: Mapping[str, torch.Tensor], source: str) -> None:
    """Raise :class:`DataError` (one line) unless ``state`` has exactly ``module``'s keys and shapes."""
    own = {k: tuple(v.shape) for k, v in module.state_dict().items()}
    missing, unexpected, mis_shaped = layout_diff(own, state)
    shapes = [f"{k} {got} (expected {want})" for k, got, want in mis_shaped]
    parts = []
    for label, items in (("missing", missing), ("unexpected", unexpected), ("mis-shaped", shapes)):
        if items:
            more = f" and {len(items) - 3} more" if len(items) > 3 else ""
            parts.append(f"{len(items)} {label}: {', '.join(items[:3])}{more}")
    if parts:
        raise DataError(f"{source}: depth prior weights do not match the official layout "
                        f"({len(own)} entries expected): {'; '.join(parts)}")


def release_prior_entries(release_state: Mapping[str, T]) -> dict[str, T]:
    """The prior's entries of an ISO state dict (``net_depth.*``), prefix removed, in checkpoint order."""
    prefix = _key_map()["iso_release"]["prefix"]
    return {k[len(prefix):]: v for k, v in release_state.items() if k.startswith(prefix)}


def load_release_prior(prior: nn.Module, release_state: Mapping[str, torch.Tensor], *,
                       source: str) -> None:
    """Load the 455 ``net_depth.*`` entries of a released ISO state dict into ``prior`` (strict).

    ``release_state`` is the whole ISO ``state_dict`` (other prefixes are ignored) or its ``net_depth.*`` part.

    Raises:
        DataError: no ``net_depth.*`` entry, or missing / unexpected / mis-shaped entries (one line).
    """
    entries = release_prior_entries(release_state)
    if not entries:
        raise DataError(f"{source}: no {_key_map()['iso_release']['prefix']}* entries (not an ISO checkpoint "
                        "with the official depth prior)")
    prior.load_official_state_dict(entries, source=source)


def load_torch_file(path: Path) -> Any:
    """``torch.load(path, weights_only=True)`` on CPU (nothing executed); unreadable -> :class:`DataError`.

    Declared sizes are checked first (:func:`~occbench_baselines.common.checkpoints.check_torch_file`): torch
    allocates a storage, or a compressed record, at the size the file declares before reading it.
    """
    if not path.is_file():
        raise UsageError(f"{path}: depth prior weights file does not exist (occbench never downloads weights)")
    try:
        check_torch_file(path)
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file; show the whole reason
        reason = " ".join(str(exc).split())
        raise DataError(f"{path}: not a loadable weights file ({type(exc).__name__}: {reason})") from None


def metric_indoor_state(blob: Any, source: str) -> dict[str, torch.Tensor]:
    """The official-layout state dict inside a ZoeDepth-format file (see ``official_prior_keymap.json``).

    ZoeDepth's trainer saves ``{"model": state_dict, "optimizer": None, "epoch": n}``, keys prefixed
    ``module.`` when trained with DistributedDataParallel; its loader (``model_io.load_state_dict``) also takes a
    bare state dict and strips ``module.``. Both are accepted here.
    """
    layout = _key_map()["metric_indoor"]
    container = layout["container_key"]
    state = blob.get(container, blob) if isinstance(blob, Mapping) else blob
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise DataError(f"{source}: not a ZoeDepth-format weights file (expected a state dict or "
                        f"{{'{container}': state dict, ...}})")
    strip = layout["strip_prefix"]
    return {(k[len(strip):] if k.startswith(strip) else k): v for k, v in state.items()}


def read_metric_indoor_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], str]:
    """(official-layout state dict, file name) of the standalone metric-indoor file or its directory.

    Read with ``weights_only=True`` (nothing executed), layout as :func:`metric_indoor_state`.

    Raises:
        UsageError: the file does not exist. DataError: unreadable or not in the ZoeDepth layout.
    """
    file = Path(path).expanduser()
    if file.is_dir():
        file = file / METRIC_INDOOR_FILENAME
    return metric_indoor_state(load_torch_file(file), str(file)), str(file)


def load_metric_indoor_checkpoint(prior: nn.Module, path: str | Path) -> None:
    """Load the standalone Depth-Anything V1 metric-indoor file (``depth_anything_metric_depth_indoor.pt``).

    ``path`` is the file or a directory holding it; it is read with ``weights_only=True`` and loaded strictly.

    Raises:
        UsageError: the file does not exist. DataError: unreadable, wrong layout, wrong keys or shapes.
    """
    state, source = read_metric_indoor_checkpoint(path)
    prior.load_official_state_dict(state, source=source)


def seeded_state_dict(entries: Iterable[Mapping[str, Any]], prefix: str = "") -> dict[str, torch.Tensor]:
    """Deterministic weights from key names: the rule of ``tests/data/reference/golden/iso/README.md``.

    For each entry ``{key, shape, dtype, rule[, value]}`` whose key starts with ``prefix`` (removed in the
    output): ``r = 0.02 * randn(shape)`` from a generator seeded with ``crc32(key)``, and the value is ``r``
    ("randn"), ``1 + r`` ("1+randn"), ``1 + |r|`` ("1+abs(randn)"), zeros ("zero") or the stored ``value``
    ("official"). Used by the golden tests and to build release-layout random checkpoints.
    """
    out: dict[str, torch.Tensor] = {}
    for entry in entries:
        key, shape, dtype, rule = entry["key"], tuple(entry["shape"]), entry["dtype"], entry["rule"]
        if not key.startswith(prefix):
            continue
        if rule == "zero":
            tensor = torch.zeros(shape, dtype=getattr(torch, dtype))
        elif rule == "official":
            tensor = torch.tensor(entry["value"], dtype=getattr(torch, dtype)).reshape(shape)
        else:
            gen = torch.Generator().manual_seed(zlib.crc32(key.encode()))
            r = torch.randn(shape, generator=gen, dtype=torch.float32) * 0.02
            if rule == "randn":
                tensor = r
            elif rule == "1+randn":
                tensor = 1 + r
            elif rule == "1+abs(randn)":
                tensor = 1 + r.abs()
            else:
                raise ValueError(f"{key}: unknown weight rule {rule!r}")
        out[key[len(prefix):]] = tensor
    return out


__all__ = [
    "KEY_MAP_PATH", "check_state_dict", "load_torch_file", "load_metric_indoor_checkpoint", "load_release_prior",
    "metric_indoor_state",
    "module_to_official", "official_to_module", "read_metric_indoor_checkpoint", "release_prior_entries",
    "seeded_state_dict",
]
