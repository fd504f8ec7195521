"""Ctrl-C (SIGINT) and SIGTERM during a command: one line, exit status 130 / 143, temporary files removed."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def _interrupt_generation(tmp_path: Path, sig: signal.Signals) -> tuple[subprocess.CompletedProcess, Path]:
    """Start ``occbench data synth`` (large enough to take a while), send ``sig`` once its temporary folder
    exists, and return the finished process and the --out it was writing."""
    out = tmp_path / "synth"
    proc = subprocess.Popen([sys.executable, "-m", "occbench", "data", "synth", "--format", "occscannet",
                             "--scenes", "200", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            # as from a terminal: a shell's background job would start it with SIGINT ignored
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".synth.tmp-*")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr), out


@pytest.mark.parametrize(("sig", "status", "line"), [(signal.SIGINT, 130, "interrupted"),
                                                      (signal.SIGTERM, 143, "interrupted (SIGTERM)")])
def test_interrupted_synth_exits_with_one_line_and_leaves_nothing(tmp_path: Path, sig: signal.Signals,
                                                                  status: int, line: str) -> None:
    """Old code: Ctrl-C printed click's "Aborted!" with exit status 1, and SIGTERM killed the process where it
    stood, leaving its 50 MB temporary dataset folder beside --out for good."""
    proc, out = _interrupt_generation(tmp_path, sig)
    # -2: CPython re-raises SIGINT at exit when a KeyboardInterrupt passed through C-level code it evaluates
    # (a race with the moment of the signal); a shell shows that as 130 too
    assert proc.returncode in (status, -signal.SIGINT if sig == signal.SIGINT else status), (proc.returncode,
                                                                                           proc.stderr)
    assert proc.stderr.strip().splitlines()[-1] == line and "Traceback" not in proc.stderr
    assert not out.exists() and not list(tmp_path.glob(".synth.tmp-*"))


def test_keyboard_interrupt_in_any_command_is_exit_130(monkeypatch) -> None:
    from click.testing import CliRunner

    import occbench.synth as synth
    from occbench.cli import cli

    def stop(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(synth, "default_root", stop)
    res = CliRunner().invoke(cli, ["data", "synth", "--default", "synth-nyuv2"])
    assert res.exit_code == 130 and "interrupted" in res.output and "Aborted" not in res.output
