"""Module attributes imported on first use (PEP 562 module ``__getattr__``), for two kinds of names:

* a package facade's re-exports (:func:`exports_on_first_use`): ``occbench.evaluate`` or
  ``occbench.evaluation.evaluate`` import the scorer only when asked for, so ``import occbench`` and
  ``occbench --help`` stay light;
* the old import paths of occbench 0.1, kept for one release (:func:`forward_to`): occbench 0.2 moved its flat
  modules into subpackages (``occbench.submission`` -> :mod:`occbench.submissions`, ...); each old module is a
  shim whose names still work, with a :class:`DeprecationWarning` naming the new home (timm's pattern when it
  moved ``timm.models.layers`` to ``timm.layers``). The shims go in occbench 0.3.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Mapping
from typing import Any

#: the release that removes the old paths
REMOVED_IN = "0.3"


def exports_on_first_use(module_name: str, homes: Mapping[str, str], *,
                         deprecated: Mapping[str, str] | None = None) -> Callable[[str], Any]:
    """A module ``__getattr__`` giving ``name`` from the module ``homes[name]``, imported on first use; a name of
    ``deprecated`` (an old name of this module, :func:`forward_to`) with a DeprecationWarning; any other name is an
    :class:`AttributeError`."""
    old = forward_to(module_name, deprecated or {})

    def __getattr__(name: str) -> Any:
        home = homes.get(name)
        if home is None:
            return old(name)
        return getattr(importlib.import_module(home), name)

    return __getattr__


def forward_to(old_module: str, new_homes: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``old_module``: ``name`` is looked up in its new home ``new_homes[name]`` (a
    module path, or ``"module:new_name"`` for a name that was renamed too) after a :class:`DeprecationWarning`
    naming it; any other name is an :class:`AttributeError`."""

    def __getattr__(name: str) -> Any:
        home = new_homes.get(name)
        if home is None:
            raise AttributeError(f"module {old_module!r} has no attribute {name!r}")
        module, _, new_name = home.partition(":")
        advice = f"use {module}.{new_name}" if new_name else f"import it from {module}"
        warnings.warn(f"{old_module}.{name} is deprecated and will be removed in occbench {REMOVED_IN}; {advice}",
                      DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(module), new_name or name)

    return __getattr__


__all__ = ["REMOVED_IN", "exports_on_first_use", "forward_to"]
