"""Thread policy of the compute-heavy commands (``run-baseline``: training and prediction), torch-free.

Why: on a machine whose cores are shared, intra-op threads collapse when another process holds one of
the cores: an OpenMP parallel region ends only when its slowest thread does, and a thread that lost its
core stalls its partners, which spin while they wait (measured here: 1.82 s per training step idle, 5.68 s with
one competing CPU-bound process at 2 threads but 2.33 s at 1 thread; over 20 s with two competitors). The
policy: **intra-op threads from the cores actually free**. :func:`auto_threads` is a pure function,
``threads = clamp(floor(cores - others + 1/2), 1, cores)``, where ``cores`` is the number of cores this
process may run on (``os.sched_getaffinity``) and ``others`` the cores busy with *other* processes,
measured by :class:`CpuSampler` over a window: ``others = busy(/proc/stat) - own CPU time (os.times)``,
both per second of wall time. Subtracting the own share makes the estimate independent of how many
threads this process runs, so :class:`ThreadGovernor` re-evaluates it during a run (every ``interval_s``)
and follows the load up and down.

A run split into ranks (the ``cpu-ranks`` preset's one rank per frame of a step, ``occbench_baselines.common.ranks``)
counts the sibling ranks' CPU time as its own (``CpuSampler(siblings=...)``) and shares the free cores among
them: ``threads = clamp(floor((cores - others) / ranks + 1/2), 1, cores)`` per rank (one each for 4 ranks on
2 cores, 4 each on 16 idle cores). Coarse-grained ranks that meet once per step are what holds up on a shared
machine: a single process's threads meet after every operator, and Linux gives each runnable thread an
equal share, so one process of k busy threads against one CPU-bound competitor on 2 cores gets 2k/(k+1)
cores, at most 1.33 of them for two threads (docs/benchmarks.md).

The OpenMP wait policy is left to the runtime (or to the user's ``OMP_WAIT_POLICY``). ``PASSIVE`` (idle
workers sleep at once) was measured and rejected as a default: on two idle cores it made the default ISO
step 1.3x slower (0.98-1.04 s vs 0.75-0.78 s, ``benchmarks/bench_contention.py``), while under contention
the governor runs one thread, where the wait policy does not matter (docs/benchmarks.md).

Explicit settings always win, in this order (:func:`explicit_threads`): ``--threads N``, then the
environment variables ``OCCBENCH_THREADS``, ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``; an explicit count is
used as it is for the whole run (no re-evaluation). The numba kernels of occbench (confusion matrix,
synthetic ray casting, NYUv2 block rule) are single-threaded, so ``data synth`` and ``data prepare`` need
no thread setting; ``NUMBA_NUM_THREADS`` keeps its usual meaning.

Nothing here imports torch: the baselines apply the choice (``torch.set_num_threads``) through the
``apply`` callback of :class:`ThreadGovernor`.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from occbench.errors import UsageError

#: environment variables that fix the thread count, in the order they are consulted (after ``--threads``)
THREAD_ENV_VARS: tuple[str, ...] = ("OCCBENCH_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

#: shortest sampling window worth trusting (seconds of wall time); shorter windows are extended by sleeping
MIN_SAMPLE_S = 0.25


def usable_cores() -> int:
    """Cores this process may run on (``os.sched_getaffinity``; ``os.cpu_count`` where that is missing)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def parse_thread_count(text: str, where: str) -> int:
    """A positive thread count from ``text`` (OpenMP lists such as ``4,2`` give their first, outer level).

    Raises:
        UsageError: not a positive integer (one line naming ``where``).
    """
    head = str(text).strip().split(",")[0].strip()
    try:
        value = int(head)
    except ValueError:
        value = 0
    if value < 1:
        raise UsageError(f"{where}={text!r}: the thread count must be a positive integer")
    return value


def explicit_threads(requested: int | None, env: Mapping[str, str]) -> tuple[int, str] | None:
    """``(threads, source)`` from ``--threads`` or the first set variable of :data:`THREAD_ENV_VARS`, else None.

    Raises:
        UsageError: a non-positive ``requested`` or an unparsable variable.
    """
    if requested is not None:
        if int(requested) < 1:
            raise UsageError(f"--threads {requested}: the thread count must be a positive integer")
        return int(requested), "--threads"
    for name in THREAD_ENV_VARS:
        value = env.get(name)
        if value is not None and value.strip():
            return parse_thread_count(value, name), name
    return None


def auto_threads(cores: int, others_busy: float | None, share: int = 1) -> int:
    """Intra-op threads of one of ``share`` processes of a run that split ``cores`` usable cores, of which
    ``others_busy`` are busy with processes outside the run.

    ``clamp(floor((cores - others_busy) / share + 1/2), 1, cores)``: a core counts as free when at least half
    of it is; None (load unknown) counts every core as free.
    """
    cores = max(1, int(cores))
    share = max(1, int(share))
    busy = 0.0 if others_busy is None or not math.isfinite(others_busy) else max(0.0, float(others_busy))
    free = (cores - busy) / share
    return int(min(cores, max(1, math.floor(free + 0.5))))


@dataclass(frozen=True)
class ThreadChoice:
    """One decision of the policy (what a result's ``extra.threads`` records).

    Attributes:
        threads: intra-op threads to use.
        source: ``--threads``, an environment variable name, or ``auto``.
        cores: usable cores.
        others_busy: cores busy with other processes when decided (None: explicit, or not measurable).
    """

    threads: int
    source: str
    cores: int
    others_busy: float | None = None

    @property
    def dynamic(self) -> bool:
        """True when the count follows the load during the run (no explicit setting)."""
        return self.source == "auto"


def choose_threads(*, cores: int, others_busy: float | None, requested: int | None = None,
                   env: Mapping[str, str] | None = None, share: int = 1) -> ThreadChoice:
    """The policy as a pure function: explicit settings first (:func:`explicit_threads`), else :func:`auto_threads`
    (``share``: processes of the run on this machine that split the free cores)."""
    fixed = explicit_threads(requested, {} if env is None else env)
    if fixed is not None:
        return ThreadChoice(threads=fixed[0], source=fixed[1], cores=cores)
    return ThreadChoice(threads=auto_threads(cores, others_busy, share), source="auto", cores=cores,
                        others_busy=None if others_busy is None else round(float(others_busy), 3))


#: most DataLoader workers a CPU run starts (the official count per GPU)
MAX_CPU_LOADER_WORKERS = 3


def cpu_loader_workers(cores: int, others_busy: float | None, threads: int, share: int = 1) -> int:
    """DataLoader worker processes of one of ``share`` ranks of a CPU run whose compute uses ``threads`` intra-op
    threads each: the cores that neither other processes nor the run's compute threads use,
    ``clamp(floor((cores - others_busy - share * threads) / share + 1/2), 0, 3)``.

    Loading then runs beside the compute on cores that would otherwise idle (``--threads 1`` on two idle cores:
    one worker), and never takes a core from the compute threads: where they hold every free core (the default
    policy on an idle machine), 0 workers load in the training process, between steps, as before. The count
    never changes a result (each frame's randomness is its own), only the time.
    """
    cores = max(1, int(cores))
    share = max(1, int(share))
    busy = 0.0 if others_busy is None or not math.isfinite(others_busy) else max(0.0, float(others_busy))
    spare = (cores - busy - share * max(1, int(threads))) / share
    return int(min(MAX_CPU_LOADER_WORKERS, max(0, math.floor(spare + 0.5))))


# ----------------------------------------------------------------------------------------------- sampling


def read_proc_stat(path: str = "/proc/stat") -> tuple[float, float] | None:
    """``(busy, total)`` clock ticks of all cores from the aggregate ``cpu`` line, or None if unreadable.

    busy = user + nice + system + irq + softirq + steal; total adds idle and iowait (guest time is already
    counted in user/nice, so it is left out).
    """
    try:
        with open(path, encoding="ascii") as fh:
            first = fh.readline().split()
    except OSError:
        return None
    if not first or first[0] != "cpu" or len(first) < 5:
        return None
    ticks = [float(v) for v in first[1:9]] + [0.0] * max(0, 9 - len(first))
    user, nice, system, idle, iowait, irq, softirq, steal = ticks[:8]
    busy = user + nice + system + irq + softirq + steal
    return busy, busy + idle + iowait


def others_busy_from_samples(busy_ticks: float, ticks_per_s: float, own_cpu_s: float, wall_s: float) -> float:
    """Cores busy with other processes over a window: ``(busy_ticks / ticks_per_s - own_cpu_s) / wall_s``,
    never below 0 (tick granularity can make the own share exceed the total by a little)."""
    if wall_s <= 0:
        return 0.0
    return max(0.0, (busy_ticks / ticks_per_s - own_cpu_s) / wall_s)


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def process_cpu_s(pid: int, ticks_per_s: float, proc: str = "/proc") -> float:
    """CPU seconds (user + system, fields 14 and 15 of ``/proc/PID/stat``) of process ``pid``; 0 if unreadable
    (the process ended, or no ``/proc``). The command name in field 2 may hold spaces and parentheses, so
    fields are counted after its last ``)``."""
    try:
        with open(f"{proc}/{int(pid)}/stat", encoding="ascii", errors="replace") as fh:
            text = fh.read()
    except OSError:
        return 0.0
    rest = text[text.rfind(")") + 1:].split()
    try:  # rest[0] is field 3 (state): utime and stime are rest[11] and rest[12]
        return (float(rest[11]) + float(rest[12])) / ticks_per_s
    except (IndexError, ValueError):
        return 0.0


class CpuSampler:
    """Measures how many cores other processes keep busy, between two calls (see the module docstring).

    ``siblings``: the other processes of the same run (ranks on this machine); their CPU time counts as the
    run's own, not as load. Where ``/proc/stat`` is missing (not Linux), falls back to the 1-minute load
    average minus the own threads' share, which reacts slowly but is better than nothing.
    """

    def __init__(self, stat_path: str = "/proc/stat", siblings: tuple[int, ...] = ()) -> None:
        self.stat_path = stat_path
        self.siblings = tuple(int(p) for p in siblings)
        try:
            self.ticks_per_s = float(os.sysconf("SC_CLK_TCK"))
        except (AttributeError, ValueError, OSError):
            self.ticks_per_s = 100.0
        self._mark = self._snapshot()

    def _snapshot(self) -> tuple[float, float, tuple[float, float] | None]:
        own = _own_cpu_s() + sum(process_cpu_s(pid, self.ticks_per_s) for pid in self.siblings)
        return time.monotonic(), own, read_proc_stat(self.stat_path)

    def others_busy(self, *, own_threads: int = 1, min_window_s: float = MIN_SAMPLE_S) -> float | None:
        """Cores busy with other processes since the previous call (or construction); starts a new window."""
        wall0, own0, stat0 = self._mark
        waited = time.monotonic() - wall0
        if waited < min_window_s:
            time.sleep(min_window_s - waited)
        now = self._snapshot()
        self._mark = now
        wall1, own1, stat1 = now
        if stat0 is None or stat1 is None:
            try:
                load = os.getloadavg()[0]
            except (AttributeError, OSError):
                return None
            return max(0.0, load - own_threads)
        return others_busy_from_samples(stat1[0] - stat0[0], self.ticks_per_s, own1 - own0, wall1 - wall0)


@dataclass
class ThreadGovernor:
    """Applies :func:`choose_threads` at the start of a run and, when automatic, every ``interval_s``.

    ``apply(n)`` sets the thread count (the baselines pass ``torch.set_num_threads``). Call :meth:`start`
    once before the work and :meth:`tick` between steps (cheap: it only reads a clock until the interval
    has passed). :meth:`summary` is what a result records under ``extra.threads``.
    """

    apply: Callable[[int], None]
    requested: int | None = None
    env: Mapping[str, str] = field(default_factory=dict)
    interval_s: float = 5.0
    cores: int = field(default_factory=usable_cores)
    sampler: CpuSampler | None = None
    wait_policy: str | None = None
    share: int = 1
    choice: ThreadChoice | None = None
    initial: ThreadChoice | None = None
    changes: list[dict[str, Any]] = field(default_factory=list)
    _last: float = 0.0
    _ticks_at: dict[int, int] = field(default_factory=dict)
    _ticks: int = 0

    def start(self) -> ThreadChoice:
        """Decide and apply the initial thread count (measuring the load since the sampler was made)."""
        if explicit_threads(self.requested, self.env) is None and self.sampler is None:
            self.sampler = CpuSampler()
        others = self.sampler.others_busy() if self.sampler is not None else None
        self.choice = choose_threads(cores=self.cores, others_busy=others, requested=self.requested, env=self.env,
                                     share=self.share)
        self.initial = self.choice
        self.apply(self.choice.threads)
        self._last = time.monotonic()
        return self.choice

    @property
    def threads(self) -> int:
        """The thread count in effect."""
        return self.choice.threads if self.choice is not None else 0

    def tick(self) -> None:
        """Count one unit of work; every ``interval_s`` re-measure and re-apply when the choice is automatic."""
        if self.choice is None:
            self.start()
        assert self.choice is not None
        self._ticks_at[self.choice.threads] = self._ticks_at.get(self.choice.threads, 0) + 1
        self._ticks += 1
        if not self.choice.dynamic or self.sampler is None or time.monotonic() - self._last < self.interval_s:
            return
        self._last = time.monotonic()
        others = self.sampler.others_busy(own_threads=self.choice.threads, min_window_s=0.0)
        new = choose_threads(cores=self.cores, others_busy=others, share=self.share)
        if new.threads != self.choice.threads:
            self.changes.append({"after": self._ticks, "from": self.choice.threads, "to": new.threads,
                                 "others_busy": new.others_busy})
            self.apply(new.threads)
        self.choice = new

    def summary(self) -> dict[str, Any]:
        """``{"source", "cores", "initial", "final", "steps_at", "changes", "others_busy_at_start",
        "omp_wait_policy"}``: ``steps_at`` counts the ticks (training steps, prediction batches) at each thread count."""
        initial = self.initial
        return {"source": initial.source if initial else None, "cores": self.cores,
                "initial": initial.threads if initial else None, "final": self.threads,
                "others_busy_at_start": initial.others_busy if initial else None,
                "steps_at": {str(k): v for k, v in sorted(self._ticks_at.items())},
                "changes": list(self.changes[:50]), "omp_wait_policy": self.wait_policy, "share": self.share}


__all__ = ["MAX_CPU_LOADER_WORKERS", "THREAD_ENV_VARS", "CpuSampler", "ThreadChoice", "ThreadGovernor",
           "auto_threads", "choose_threads", "cpu_loader_workers", "explicit_threads",
           "others_busy_from_samples", "parse_thread_count", "process_cpu_s", "read_proc_stat", "usable_cores"]
