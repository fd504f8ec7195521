"""A small generic name -> object registry with lazy ``"module:attr"`` targets.

Heavy targets (torch baselines) are registered as strings and imported only on first :meth:`Registry.get`,
so ``import occbench`` never pulls them in (the lazy-mapping idea of lm-evaluation-harness).
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Iterator
from typing import Generic, TypeVar

from occbench.errors import UsageError

T = TypeVar("T")


class Registry(Generic[T]):
    """Maps names to objects or to lazy ``"package.module:attribute"`` strings.

    Args:
        kind: what is registered ("dataset", "protocol", "baseline"), used in messages.
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, T | str] = {}

    def register(self, name: str, target: T | str, *, replace: bool = False) -> None:
        """Register ``target`` (an object or a lazy ``"module:attr"`` string) under ``name``."""
        if name in self._items and not replace:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        self._items[name] = target

    def get(self, name: str) -> T:
        """Return the object for ``name``, importing a lazy target on first use.

        Raises:
            UsageError: unknown name, with close matches and the available names.
        """
        if name not in self._items:
            close = difflib.get_close_matches(name, list(self._items), n=3)
            hint = f" Did you mean {', '.join(close)}?" if close else ""
            raise UsageError(f"unknown {self.kind} {name!r}.{hint} Available: {', '.join(sorted(self._items))}")
        target = self._items[name]
        if isinstance(target, str) and ":" in target:
            module_name, attr = target.split(":", 1)
            module = importlib.import_module(module_name)
            obj: T = getattr(module, attr)
            self._items[name] = obj
            return obj
        return target  # type: ignore[return-value]

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self._items)

    def __contains__(self, name: object) -> bool:
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())
