"""Fixtures and session hooks shared by the test files.

Fixtures:

* ``private_cache``: ``$OCCBENCH_CACHE`` in the test's own folder, so that the ground-truth cache of its mock
  roots never lands in the user's cache (modules that want it for every test use
  ``pytestmark = pytest.mark.usefixtures("private_cache")``; not autouse, because the tests of the synthetic
  default data share one generated copy through the session's cache);
* ``mock_submission``: ``make(like, n_frames=..., seed=...)`` -> ``(bench, pred_dir)``, a mock dataset registered
  for the test (:func:`occbench.testing.mock_dataset_registered`) and noisy predictions of its frames with a
  ``submission.json`` naming the dataset (and ``method`` when given);
* ``tiny_occscannet_root``: one synthetic root in Occ-ScanNet's layout (2 rooms, 2 views each, seed 0), made
  once per session for the tiny end-to-end runs; read only (no test may write into it).

Hooks: golden tests (``@pytest.mark.golden``: they read ``tests/data/reference/``) must run in CI: under
``CI=true`` a session in which one of them was skipped fails (exit status 1), and the skipped ones are listed
in the terminal summary. Locally they may skip; the summary lists them too.
"""

from __future__ import annotations

import contextlib
import os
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


@pytest.fixture(scope="session")
def tiny_occscannet_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 2-room synthetic root the tiny ``run-baseline`` tests read (``synth-occscannet``, or ``occscannet``)."""
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("synth") / "occscannet"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=2, seed=0), root)
    return root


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


# ------------------------------------------------------------------------------- golden tests never skip in CI

_SKIPPED_GOLDEN = pytest.StashKey[list]()


def pytest_configure(config: pytest.Config) -> None:
    config.stash[_SKIPPED_GOLDEN] = []


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    outcome = yield
    report = outcome.get_result()
    if report.skipped and not hasattr(report, "wasxfail") and item.get_closest_marker("golden"):
        item.config.stash[_SKIPPED_GOLDEN].append(item.nodeid)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if os.environ.get("CI") == "true" and session.config.stash.get(_SKIPPED_GOLDEN, []) and exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    skipped = config.stash.get(_SKIPPED_GOLDEN, [])
    if not skipped:
        return
    ci = os.environ.get("CI") == "true"
    terminalreporter.section("golden tests skipped" + (" (CI=true: the session fails)" if ci else ""),
                             red=ci, yellow=not ci)
    for nodeid in skipped:
        terminalreporter.line(nodeid)
