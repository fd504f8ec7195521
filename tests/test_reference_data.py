"""The reference-data guard: a missing reference file skips locally and fails under ``CI=true``
(``tests/reference_data.py``), and a ``CI=true`` session in which a ``golden`` test was skipped fails
(``tests/conftest.py``; checked here on planted tests in a separate pytest process)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from reference_data import REFERENCE_DIR, reference_file

CONFTEST = Path(__file__).with_name("conftest.py")

PLANTED = '''
import pytest

@pytest.mark.golden
def test_golden_skipped():
    pytest.skip("planted: golden data missing")

@pytest.mark.golden
def test_golden_passes():
    pass

@pytest.mark.golden
@pytest.mark.xfail(reason="planted: an expected failure is not a skip")
def test_golden_xfail():
    raise AssertionError

def test_plain_skipped():
    pytest.skip("planted: not golden")
'''


@pytest.mark.golden
def test_reference_file_is_the_in_repo_path() -> None:
    assert REFERENCE_DIR == Path(__file__).resolve().parent / "data" / "reference"
    path = reference_file("golden/golden_nyu_synthetic.npz")
    assert path == REFERENCE_DIR / "golden" / "golden_nyu_synthetic.npz" and path.is_file()
    assert reference_file(path) == path  # a path already under the folder is taken as is


def test_a_missing_reference_file_skips_locally(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="reference file missing: .*no/such.npz"):
        reference_file("no/such.npz")


def test_a_missing_reference_file_fails_in_ci(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true: a golden test fails instead of skipping"):
        reference_file("no/such.npz")


def _run_planted(tmp_path: Path, ci: bool, *args: str) -> subprocess.CompletedProcess:
    """pytest in a fresh process on the planted tests, with this suite's conftest and marker."""
    (tmp_path / "conftest.py").write_text(CONFTEST.read_text())
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    golden: reads reference data\n")
    (tmp_path / "test_planted.py").write_text(PLANTED)
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "PYTEST_ADDOPTS")}
    if ci:
        env["CI"] = "true"
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)


def test_a_skipped_golden_test_fails_a_ci_session(tmp_path: Path) -> None:
    proc = _run_planted(tmp_path, ci=True)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "golden tests skipped (CI=true: the session fails)" in proc.stdout
    section = proc.stdout.split("golden tests skipped", 1)[1]
    assert "test_planted.py::test_golden_skipped" in section
    assert "test_plain_skipped" not in section and "test_golden_xfail" not in section
    # no test failed: the session's exit status alone says a golden test did not run
    assert "1 passed, 2 skipped, 1 xfailed" in proc.stdout.splitlines()[-1], proc.stdout


def test_the_same_skip_is_only_listed_locally(tmp_path: Path) -> None:
    proc = _run_planted(tmp_path, ci=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "golden tests skipped" in proc.stdout and "test_planted.py::test_golden_skipped" in proc.stdout


def test_a_ci_session_without_golden_skips_passes(tmp_path: Path) -> None:
    proc = _run_planted(tmp_path, True, "-k", "not test_golden_skipped")
    assert proc.returncode == 0, proc.stdout + proc.stderr  # an ordinary skip and an xfail are fine
    assert "golden tests skipped" not in proc.stdout
