"""Commands of this group (placeholder until written)."""

from __future__ import annotations

import click


def register(cli: click.Group, data: click.Group) -> None:
    """Add this module's commands to the top-level group and the `data` group."""
