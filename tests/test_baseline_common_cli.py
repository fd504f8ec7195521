"""``occbench run-baseline``: generic CLI over the entry points, clear errors without torch."""

from __future__ import annotations

import subprocess
import sys

NO_TORCH = ("import sys; sys.modules['torch'] = None; from occbench.cli import main; "
            "sys.argv = ['occbench'] + sys.argv[1:]; main()")


def _occbench(*args: str, no_torch: bool = False) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-c", NO_TORCH, *args] if no_torch else [sys.executable, "-m", "occbench", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def test_list_shows_registered_baselines() -> None:
    proc = _occbench("run-baseline", "--list")
    assert proc.returncode == 0
    for name in ("prior", "monoscene", "iso"):
        assert name in proc.stdout


def test_missing_torch_is_a_one_line_install_hint() -> None:
    proc = _occbench("run-baseline", "monoscene", no_torch=True)
    assert proc.returncode == 2
    assert "install occbench[baselines]" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_prior_runs_without_torch_options_listing() -> None:
    proc = _occbench("run-baseline", "prior", "--show-options", no_torch=True)
    assert proc.returncode == 0, proc.stderr


def test_bad_set_and_preset_are_usage_errors() -> None:
    proc = _occbench("run-baseline", "monoscene", "--set", "oops")
    assert proc.returncode == 2 and "expected key=value" in proc.stderr
    proc = _occbench("run-baseline", "monoscene", "--preset", "huge")
    assert proc.returncode == 2 and "unknown preset" in proc.stderr
