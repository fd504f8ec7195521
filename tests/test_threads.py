"""Tests of the thread policy (occbench.runs.threads): a pure function of cores, load and environment."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from occbench.errors import UsageError
from occbench.runs.threads import (
    CpuSampler,
    ThreadGovernor,
    auto_threads,
    choose_threads,
    explicit_threads,
    others_busy_from_samples,
    parse_thread_count,
    process_cpu_s,
    read_proc_stat,
)


@pytest.mark.parametrize(("cores", "others", "expected"), [
    (2, 0.0, 2), (2, 0.4, 2), (2, 0.5, 2), (2, 0.6, 1), (2, 1.0, 1), (2, 1.6, 1), (2, 3.0, 1),  # never below 1
    (1, 0.0, 1), (16, 3.2, 13), (16, 3.5, 13), (16, 0.0, 16), (4, -1.0, 4),  # a negative estimate counts as 0
    (2, None, 2), (8, float("nan"), 8),  # load unknown: every core
])
def test_auto_threads(cores: int, others: float | None, expected: int) -> None:
    assert auto_threads(cores, others) == expected


@pytest.mark.parametrize(("cores", "others", "share", "expected"), [
    (2, 0.0, 4, 1), (2, 1.0, 4, 1), (2, 3.0, 4, 1),  # the cpu presets' 4 ranks on 2 cores: one thread each
    (16, 0.0, 4, 4), (16, 2.0, 4, 4), (16, 3.0, 4, 3), (16, 0.0, 3, 5), (8, None, 2, 4), (3, 0.0, 2, 2),
])
def test_auto_threads_shares_the_free_cores_among_the_ranks(cores: int, others: float | None, share: int,
                                                           expected: int) -> None:
    # floor((cores - others) / share + 1/2), at least 1: (16 - 3) / 4 = 3.25 -> 3; 16 / 3 = 5.33 -> 5; 3 / 2 -> 2
    assert auto_threads(cores, others, share) == expected
    assert choose_threads(cores=cores, others_busy=others, share=share).threads == expected


def test_process_cpu_s_parses_names_with_spaces_and_parentheses(tmp_path: Path) -> None:
    (tmp_path / "42").mkdir()
    # fields: pid (comm) state ppid pgrp session tty tpgid flags minflt cminflt majflt cmajflt utime stime ...
    (tmp_path / "42" / "stat").write_text("42 (a b) (c)) S 1 1 1 0 -1 0 0 0 0 0 250 50 0 0 20 0 1 0\n")
    assert process_cpu_s(42, 100.0, proc=str(tmp_path)) == pytest.approx(3.0)  # (250 + 50) / 100
    assert process_cpu_s(43, 100.0, proc=str(tmp_path)) == 0.0  # gone: no time, no error
    (tmp_path / "44").mkdir()
    (tmp_path / "44" / "stat").write_text("44 (x) S 1")
    assert process_cpu_s(44, 100.0, proc=str(tmp_path)) == 0.0  # truncated


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_a_sibling_rank_is_the_runs_own_load_not_the_others() -> None:
    """A busy sibling process counts as load without ``siblings`` and as the run's own with it: over the same
    window the two estimates differ by the sibling's CPU time per second (whatever else runs on the machine)."""
    import time

    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.2)
        ticks = float(os.sysconf("SC_CLK_TCK"))
        plain = CpuSampler()
        aware = CpuSampler(siblings=(spinner.pid,))
        t0, cpu0 = time.monotonic(), process_cpu_s(spinner.pid, ticks)
        time.sleep(1.0)
        seen_plain = plain.others_busy(min_window_s=0.0)
        seen_aware = aware.others_busy(min_window_s=0.0)
        rate = (process_cpu_s(spinner.pid, ticks) - cpu0) / (time.monotonic() - t0)
    finally:
        spinner.kill()
        spinner.wait()
    assert seen_plain is not None and seen_aware is not None
    assert rate > 0.2  # the spinner ran (a full core on an idle machine, its share on a busy one)
    assert seen_plain - seen_aware == pytest.approx(rate, abs=0.15)


def test_explicit_settings_win_in_order() -> None:
    env = {"OCCBENCH_THREADS": "3", "OMP_NUM_THREADS": "5", "MKL_NUM_THREADS": "7"}
    assert explicit_threads(2, env) == (2, "--threads")
    assert explicit_threads(None, env) == (3, "OCCBENCH_THREADS")
    assert explicit_threads(None, {"OMP_NUM_THREADS": "5", "MKL_NUM_THREADS": "7"}) == (5, "OMP_NUM_THREADS")
    assert explicit_threads(None, {"MKL_NUM_THREADS": "7"}) == (7, "MKL_NUM_THREADS")
    assert explicit_threads(None, {"OMP_NUM_THREADS": " 4,2 "}) == (4, "OMP_NUM_THREADS")  # OpenMP nested list
    assert explicit_threads(None, {"OMP_NUM_THREADS": ""}) is None  # empty = not set
    assert explicit_threads(None, {}) is None


@pytest.mark.parametrize("bad", ["abc", "0", "-2", ",4"])
def test_bad_thread_settings_are_one_line_errors(bad: str) -> None:
    with pytest.raises(UsageError) as err:
        explicit_threads(None, {"OMP_NUM_THREADS": bad})
    assert len(err.value.problems) == 1 and err.value.problems[0].startswith("OMP_NUM_THREADS=")
    with pytest.raises(UsageError, match="--threads 0"):
        explicit_threads(0, {})
    with pytest.raises(UsageError):
        parse_thread_count(bad, "X")


def test_choose_threads_records_why() -> None:
    auto = choose_threads(cores=2, others_busy=1.02, env={})
    assert (auto.threads, auto.source, auto.cores, auto.others_busy, auto.dynamic) == (1, "auto", 2, 1.02, True)
    fixed = choose_threads(cores=2, others_busy=1.5, env={"OMP_NUM_THREADS": "2"})
    assert (fixed.threads, fixed.source, fixed.others_busy, fixed.dynamic) == (2, "OMP_NUM_THREADS", None, False)
    assert choose_threads(cores=2, others_busy=0.0, requested=1, env={"OMP_NUM_THREADS": "2"}).threads == 1


def test_others_busy_from_samples_hand_computed() -> None:
    # 10 s window, 100 ticks/s: 1,500 busy ticks = 15 core-seconds; we used 5 -> others kept 1 core busy
    assert others_busy_from_samples(1500, 100, 5.0, 10.0) == pytest.approx(1.0)
    assert others_busy_from_samples(1000, 100, 10.2, 10.0) == 0.0  # tick rounding below our own share
    assert others_busy_from_samples(1000, 100, 0.0, 0.0) == 0.0


def test_read_proc_stat(tmp_path: Path) -> None:
    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  100 5 20 800 10 1 2 3 50 0\ncpu0 50 2 10 400 5 0 1 1 25 0\n")
    assert read_proc_stat(str(stat)) == (131.0, 941.0)  # guest is inside user already: not added
    stat.write_text("intr 1 2 3\n")
    assert read_proc_stat(str(stat)) is None
    assert read_proc_stat(str(tmp_path / "missing")) is None


class _FakeSampler(CpuSampler):
    """Returns a scripted sequence of 'cores busy with other processes'."""

    def __init__(self, values: list[float]) -> None:
        self.values = list(values)

    def others_busy(self, *, own_threads: int = 1, min_window_s: float = 0.0) -> float | None:
        return self.values.pop(0)


def test_governor_follows_the_load_when_automatic() -> None:
    applied: list[int] = []
    gov = ThreadGovernor(apply=applied.append, env={}, cores=2, interval_s=0.0,
                         sampler=_FakeSampler([1.0, 1.1, 0.1, 0.2, 3.0]), wait_policy="PASSIVE")
    assert gov.start().threads == 1
    for _ in range(4):
        gov.tick()
    assert applied == [1, 2, 1]  # 1 competitor, still, gone (2 threads), then 3 competitors
    summary = gov.summary()
    assert summary["source"] == "auto" and summary["initial"] == 1 and summary["final"] == 1
    assert summary["others_busy_at_start"] == 1.0 and summary["omp_wait_policy"] == "PASSIVE"
    assert summary["steps_at"] == {"1": 2, "2": 2} and [c["to"] for c in summary["changes"]] == [2, 1]


def test_governor_never_overrides_an_explicit_count() -> None:
    applied: list[int] = []
    gov = ThreadGovernor(apply=applied.append, requested=None, env={"OMP_NUM_THREADS": "2"}, cores=2,
                         interval_s=0.0, sampler=_FakeSampler([3.0, 3.0, 3.0]))
    assert gov.start().threads == 2
    for _ in range(3):
        gov.tick()
    assert applied == [2] and gov.summary()["source"] == "OMP_NUM_THREADS" and gov.summary()["changes"] == []


def test_real_sampler_sees_a_busy_core() -> None:
    """A competing CPU-bound process shows up as (about) one busy core; our own work does not count."""
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        sampler = CpuSampler()
        x = 0
        for i in range(2_000_000):  # keep ourselves busy too: it must be subtracted
            x += i
        others = sampler.others_busy(min_window_s=0.5)
    finally:
        spinner.kill()
        spinner.wait()
    assert others is not None and others > 0.5  # the spinner (other engineers' jobs may add to it)


def test_run_baseline_refuses_bad_thread_settings(tmp_path: Path) -> None:
    exe = [sys.executable, "-m", "occbench", "run-baseline", "prior", "--out", str(tmp_path / "o")]
    bad = subprocess.run(exe + ["--threads", "0"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--threads" in bad.stderr and "Traceback" not in bad.stderr
    env = {**os.environ, "OMP_NUM_THREADS": "many"}
    bad = subprocess.run(exe, capture_output=True, text=True, timeout=120, env=env)
    assert bad.returncode == 2 and "OMP_NUM_THREADS='many'" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "o").exists()
