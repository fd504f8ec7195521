"""The one registration mechanism of occbench: a name -> object registry with lazy targets.

Datasets (:data:`occbench.datasets.DATASETS`), protocols (:data:`occbench.protocols.PROTOCOLS`) and baselines
(:data:`occbench.runs.BASELINES`) are each a :class:`Registry`. What differs is only where their entries come
from:

* entries registered in code (``register``): the shipped datasets;
* entries found on first use (``discover``): the protocol files shipped in ``occbench/protocols/``, the
  ``occbench.baselines`` entry points of installed packages (the plug-in door for third-party baselines).

Heavy targets are lazy, imported only on first :meth:`Registry.get`, so ``import occbench`` never pulls them in
(the lazy-mapping idea of lm-evaluation-harness): a ``"package.module:attribute"`` string, or an object with a
``load()`` method (an :class:`importlib.metadata.EntryPoint`).
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any, Generic, TypeVar

from occbench.errors import UsageError

T = TypeVar("T")

#: builds the message of an unknown name from ``(kind, name, registered names)``
UnknownMessage = Callable[[str, str, list[str]], str]


def import_target(spec: str) -> Any:
    """The object a lazy ``"package.module:attribute"`` string names (the module imported on this call)."""
    module_name, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def is_lazy(target: object) -> bool:
    """True for a target :meth:`Registry.get` loads on first use: a ``"module:attr"`` string or an entry point."""
    return (isinstance(target, str) and ":" in target) or callable(getattr(target, "load", None))


def suggest_unknown(kind: str, name: str, names: list[str]) -> str:
    """``unknown dataset 'x'. Did you mean ...? Available: ...`` (close matches by :mod:`difflib`)."""
    close = difflib.get_close_matches(name, names, n=3)
    hint = f" Did you mean {', '.join(close)}?" if close else ""
    return f"unknown {kind} {name!r}.{hint} Available: {', '.join(sorted(names))}"


class Registry(Generic[T]):
    """Maps names to objects or to lazy targets (:func:`is_lazy`), loaded and kept on first :meth:`get`.

    Args:
        kind: what is registered (``dataset``, ``protocol``, ``baseline``), used in messages.
        discover: called once, on first use, for the entries that are found rather than registered in code
            (``{name: target}``); an entry registered in code under the same name wins.
        unknown: the message of :meth:`get` for an unknown name (default :func:`suggest_unknown`).
    """

    def __init__(self, kind: str, *, discover: Callable[[], Mapping[str, T | Any]] | None = None,
                 unknown: UnknownMessage = suggest_unknown) -> None:
        self.kind = kind
        self._discover = discover
        self._unknown = unknown
        self._items: dict[str, T | Any] = {}
        #: the objects lazy targets gave (the registered targets stay as registered: :meth:`target`)
        self._loaded: dict[str, T] = {}

    def _entries(self) -> dict[str, T | Any]:
        if self._discover is not None:
            discover, self._discover = self._discover, None
            for name, target in discover().items():
                self._items.setdefault(name, target)
        return self._items

    def register(self, name: str, target: T | str, *, replace: bool = False) -> None:
        """Register ``target`` (an object or a lazy target) under ``name``.

        Raises:
            ValueError: ``name`` is registered already and ``replace`` is False.
        """
        items = self._entries()
        if name in items and not replace:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        items[name] = target
        self._loaded.pop(name, None)

    def unregister(self, name: str) -> None:
        """Remove ``name`` (nothing happens when it is not registered)."""
        self._entries().pop(name, None)
        self._loaded.pop(name, None)

    @contextmanager
    def registered(self, name: str, target: T | str) -> Iterator[None]:
        """``name`` registered for the duration of a ``with`` block, then what was there before put back."""
        items = self._entries()
        missing = object()
        previous = items.get(name, missing)
        items[name] = target
        self._loaded.pop(name, None)
        try:
            yield
        finally:
            self._loaded.pop(name, None)
            if previous is missing:
                items.pop(name, None)
            else:
                items[name] = previous

    def target(self, name: str) -> T | Any:
        """What is registered under ``name``, lazy targets not loaded (:meth:`get` loads them)."""
        items = self._entries()
        if name not in items:
            raise UsageError(self._unknown(self.kind, name, list(items)))
        return items[name]

    def get(self, name: str) -> T:
        """The object for ``name``, a lazy target imported (and kept) on first use.

        Raises:
            UsageError: unknown name (the registry's ``unknown`` message).
        """
        target = self.target(name)
        if not is_lazy(target):
            return target  # type: ignore[return-value]
        if name not in self._loaded:
            self._loaded[name] = import_target(target) if isinstance(target, str) else target.load()
        return self._loaded[name]

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self._entries())

    def __contains__(self, name: object) -> bool:
        return name in self._entries()

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())


__all__ = ["Registry", "UnknownMessage", "import_target", "is_lazy", "suggest_unknown"]
