"""Presets of the torch baselines (torch-free): :class:`Preset` (model, data and train settings) and the generic
``--set model.FIELD=V / data.FIELD=V / train.FIELD=V`` overrides, parsed after each field's current type.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from occbench.errors import UsageError

GENERIC_PREFIXES = ("model", "data", "train")


@dataclass(frozen=True)
class Preset:
    """One named configuration: model, data and training settings.

    ``eval_batch_size`` is the inference batch.
    """

    name: str
    model: Any
    data: Any
    train: Any
    eval_batch_size: int = 1


def parse_value(text: str, current: Any, where: str) -> Any:
    """Parse ``text`` to the type of ``current`` (bool, int, float, str, Path, tuple, None)."""
    low = text.strip().lower()
    try:
        if low in ("none", "null"):
            return None
        if isinstance(current, bool):
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
        if isinstance(current, tuple):
            parts = [p for p in text.replace("x", ",").split(",") if p.strip()]
            if not current:  # an empty default says nothing about the element type: numbers if they parse
                return tuple(_guess(p.strip()) for p in parts)
            elem = current[0]
            return tuple(type(elem)(p) for p in parts) if isinstance(elem, (int, float)) else tuple(parts)
        if current is None:
            return _guess(text)
        if isinstance(current, Path):
            return Path(text)
        return text
    except ValueError:
        raise UsageError(f"--set {where}={text}: cannot parse as {type(current).__name__}") from None


def _guess(text: str) -> Any:
    """A value for a field whose default is None: int, float, a path (has ``/`` or a suffix), else text."""
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return Path(text) if "/" in text or Path(text).suffix else text


def apply_overrides(preset: Preset, overrides: Mapping[str, str]) -> Preset:
    """The preset with every dotted ``--set`` override applied (unknown fields refused, all listed).

    A field whose metadata holds ``verbatim: True`` takes the text as it is (``model.encoder_weights=none`` is the
    word ``none``, not None); every other field is parsed after its current value's type (:func:`parse_value`).
    """
    parts = {"model": preset.model, "data": preset.data, "train": preset.train}
    problems = []
    top: dict[str, Any] = {}
    for key, text in overrides.items():
        prefix, _, name = key.partition(".")
        if not name:
            continue
        if prefix == "preset" and name == "eval_batch_size":
            top[name] = parse_value(text, preset.eval_batch_size, key)
            continue
        obj = parts.get(prefix)
        by_name = {f.name: f for f in fields(obj)} if obj is not None else {}
        if obj is None or name not in by_name:
            known = ", ".join(f"{prefix}.{f.name}" for f in fields(obj)) if obj is not None else "model., data., train."
            problems.append(f"--set {key}: unknown setting (known: {known})")
            continue
        value = text.strip() if by_name[name].metadata.get("verbatim") else parse_value(text, getattr(obj, name), key)
        parts[prefix] = replace(obj, **{name: value})
    if problems:
        raise UsageError(problems)
    return replace(preset, model=parts["model"], data=parts["data"], train=parts["train"], **top)


def settings_dict(preset: Preset) -> dict[str, Any]:
    """Plain-JSON view of a preset (paths as strings)."""
    def plain(obj: Any) -> Any:
        d = dataclasses.asdict(obj)
        return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    return {"name": preset.name, "model": plain(preset.model), "data": plain(preset.data),
            "train": plain(preset.train), "eval_batch_size": preset.eval_batch_size}
