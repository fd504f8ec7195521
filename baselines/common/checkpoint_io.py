"""The run's own checkpoints (``<out>/checkpoints/last.ckpt``, ``best.ckpt``: model, optimiser, position, written
atomically) and ``--weights``: a checkpoint of this package or an official release (Lightning ``.ckpt``, read by
the restricted reader of :mod:`occbench_baselines.common.checkpoints`) loaded strictly into a model.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from occbench.errors import UsageError
from occbench.runs import atomic_write_bytes
from occbench_baselines.common.distributed import unwrap


def save_checkpoint(path: Path, model: nn.Module, optimizer: torch.optim.Optimizer | None,
                    scheduler: Any, position: dict[str, int], meta: dict[str, Any]) -> None:
    """Write a Lightning-style checkpoint (``state_dict`` + training state) atomically.

    Everything stored is a tensor or a plain container, so it loads with ``torch.load(weights_only=True)``.
    """
    blob: dict[str, Any] = {"state_dict": unwrap(model).state_dict(), "position": dict(position),
                            "meta": meta, "rng_cpu": torch.get_rng_state()}
    if optimizer is not None:
        blob["optimizer"] = optimizer.state_dict()
    if scheduler is not None:
        blob["scheduler"] = scheduler.state_dict()
    buf = io.BytesIO()
    torch.save(blob, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint safely (:func:`occbench_baselines.common.checkpoints.read_checkpoint`: nothing is
    executed; tensors, plain containers and inert stand-ins for Lightning's training state only).

    Raises:
        UsageError: unreadable, or without a ``state_dict`` (one line naming the file).
    """
    from occbench_baselines.common.checkpoints import read_checkpoint

    blob = read_checkpoint(Path(path))
    if not isinstance(blob, dict) or "state_dict" not in blob:
        raise UsageError(f"{path}: not a checkpoint with a 'state_dict' entry")
    return blob


def load_weights(model: nn.Module, path: Path, key_map: Callable[[str], str] | None = None) -> Any:
    """Load ``path``'s state dict strictly into ``model`` (every key and shape must match); returns its
    :class:`~occbench_baselines.common.checkpoints.CheckpointInfo`.

    ``path`` is an occbench or Lightning 1.x / 2.x checkpoint (its ``state_dict``) or a bare state dict.
    A model whose module names differ from the released file's may define ``checkpoint_layout()`` (the
    file's key -> shape, in order) and ``from_checkpoint_layout(state)`` (file layout -> its own); the file
    is checked against the former, so errors name the file's keys.

    Raises:
        UsageError: one line naming the first missing, unexpected and mis-shaped keys, entries whose dtype
        is of another kind than the model's (integer weights would be truncated into a float model), or
        entries holding NaN or infinity (a diverged run's checkpoint).
    """
    from occbench_baselines.common.checkpoints import dtype_problem, layout_problem, nonfinite_problem, read_state_dict

    state, info = read_state_dict(Path(path))
    if key_map is not None:
        state = {key_map(k): v for k, v in state.items()}
    base = unwrap(model)
    layout = getattr(base, "checkpoint_layout", None)
    expected = layout() if callable(layout) else {k: tuple(v.shape) for k, v in base.state_dict().items()}
    problem = layout_problem(expected, state, path, f"the {type(base).__name__} model (wrong --preset?)")
    if problem:
        raise UsageError(problem)
    convert = getattr(base, "from_checkpoint_layout", None)
    own_state = convert(state) if callable(convert) else state
    problem = (dtype_problem(base.state_dict(), own_state, path, f"the {type(base).__name__} model")
               or nonfinite_problem(own_state, path))
    if problem:
        raise UsageError(problem)
    base.load_state_dict(own_state, strict=True)
    return info


__all__ = [
    "load_checkpoint", "load_weights", "save_checkpoint",
]
