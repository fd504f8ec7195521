"""Fixtures shared by the test files.

* ``private_cache``: ``$OCCBENCH_CACHE`` in the test's own folder, so that the ground-truth cache of its mock
  roots never lands in the user's cache (modules that want it for every test use
  ``pytestmark = pytest.mark.usefixtures("private_cache")``; not autouse, because the tests of the synthetic
  default data share one generated copy through the session's cache);
* ``mock_submission``: ``make(like, n_frames=..., seed=...)`` -> ``(bench, pred_dir)``, a mock dataset registered
  for the test (:func:`occbench.testing.mock_dataset_registered`) and noisy predictions of its frames with a
  ``submission.json`` naming the dataset (and ``method`` when given).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from occbench import write_submission
from occbench.testing import MockBenchmark, make_mock_benchmark, mock_dataset_registered, mock_predictions

MockSubmission = Callable[..., tuple[MockBenchmark, Path]]


@pytest.fixture()
def private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The test's own ``$OCCBENCH_CACHE`` (``<tmp_path>/cache``, created on first use)."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("OCCBENCH_CACHE", str(cache))
    return cache


@pytest.fixture()
def mock_submission(tmp_path: Path) -> Iterator[MockSubmission]:
    """A factory of registered mock datasets with a noisy submission each (module docstring)."""
    with contextlib.ExitStack() as registered:
        def make(like: str, *, n_frames: int, seed: int, method: str | None = None) -> tuple[MockBenchmark, Path]:
            bench = make_mock_benchmark(tmp_path / "gt", like, n_frames=n_frames, seed=seed)  # type: ignore[arg-type]
            registered.enter_context(mock_dataset_registered(bench))
            manifest = {"dataset": bench.name, **({"method": method} if method else {})}
            return bench, write_submission(tmp_path / "pred", mock_predictions(bench), manifest)

        yield make
