"""Every field of ``TrainConfig`` is read by the training code (a setting that ``--set`` accepts and nothing
reads, as ``train.num_workers`` was, fails here)."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

pytest.importorskip("torch")

from occbench_baselines.common.trainer import TrainConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def config_reads(source: str) -> set[str]:
    """Attribute names read from a train config: ``config.X``, ``<...>.train.X`` and ``setup.config.X``."""
    reads = set()
    for node in ast.walk(ast.parse(source)):
        if not (isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load)):
            continue
        owner = node.value
        if (isinstance(owner, ast.Name) and owner.id == "config") or \
                (isinstance(owner, ast.Attribute) and owner.attr in ("train", "config")):
            reads.add(node.attr)
    return reads


def test_every_train_config_field_is_read() -> None:
    reads: set[str] = set()
    for path in sorted((ROOT / "baselines").rglob("*.py")):
        reads |= config_reads(path.read_text())
    unread = [f.name for f in dataclasses.fields(TrainConfig) if f.name not in reads]
    assert unread == [], f"TrainConfig fields nothing reads: {unread} (use them or remove them)"


def test_the_check_sees_an_unread_field() -> None:
    assert config_reads("def f(config, preset):\n    return config.lr, preset.train.epochs\n") == {"lr", "epochs"}
    assert "num_workers" not in config_reads("x = TrainConfig(num_workers=3)\nconfig = 1\n")
