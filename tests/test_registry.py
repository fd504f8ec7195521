"""The generic registry: lazy targets, close-match suggestions."""

from __future__ import annotations

import pytest

from occbench.errors import UsageError
from occbench.registry import Registry


def test_lazy_target_is_imported_on_get() -> None:
    reg: Registry[object] = Registry("thing")
    reg.register("join", "os.path:join")
    import os.path

    assert reg.get("join") is os.path.join
    assert "join" in reg and reg.names() == ["join"]


def test_unknown_name_suggests() -> None:
    reg: Registry[int] = Registry("dataset")
    reg.register("occscannet", 1)
    with pytest.raises(UsageError, match="Did you mean occscannet"):
        reg.get("occscanet")


def test_duplicate_registration_refused() -> None:
    reg: Registry[int] = Registry("x")
    reg.register("a", 1)
    with pytest.raises(ValueError):
        reg.register("a", 2)
