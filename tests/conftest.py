"""Session-wide pytest hooks.

Golden tests (``@pytest.mark.golden``: they read ``tests/data/reference/``) must run in CI: under
``CI=true`` a session in which one of them was skipped fails (exit status 1), and the skipped ones are
listed in the terminal summary. Locally they may skip; the summary lists them too.
"""

from __future__ import annotations

import os

import pytest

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
