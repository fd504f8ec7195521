"""The reference data of the golden tests: ``tests/data/reference/`` (what each file is: README.md there).

Tests ask for a file with :func:`reference_file` at test time. A missing file skips the test locally and
fails it under ``CI=true`` (a golden test must not pass CI by skipping). Tests that read reference data carry
``@pytest.mark.golden``; ``tests/conftest.py`` fails a ``CI=true`` session in which one of them was skipped.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REFERENCE_DIR = Path(__file__).parent / "data" / "reference"


def in_ci() -> bool:
    """``CI=true`` (as ``.ci/run`` and most CI services set it)."""
    return os.environ.get("CI") == "true"


def reference_file(relpath: str | Path) -> Path:
    """``REFERENCE_DIR / relpath`` when it is a file; otherwise skip the test, or fail it under ``CI=true``.

    ``relpath`` is relative to ``tests/data/reference/`` (a path already under it is taken as is).
    """
    path = REFERENCE_DIR / relpath
    if not path.is_file():
        reason = f"reference file missing: {path} (tests/data/reference/README.md)"
        if in_ci():
            pytest.fail(f"{reason}; CI=true: a golden test fails instead of skipping", pytrace=False)
        pytest.skip(reason)
    return path

