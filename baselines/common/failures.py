"""One rank's failure ends a multi-process run on every rank within seconds, its message printed once.

Why: a rank whose run raises (a broken frame, a non-finite loss, out of memory) leaves the others inside a
collective (the gradient all-reduce) that waits for it: NCCL until its timeout (30 minutes by default), while
the failing rank's process may itself hang at exit behind its NCCL communicator. gloo notices the closed
connection but raises a traceback on every other rank, drowning the one line that says what went wrong.

How (:class:`FailureWatch`, around everything a rank does after joining the process group): the c10d store
every rank of the group already shares (``torchrun``'s, or the ``env://`` store of the CPU ranks) is the
out-of-band channel.

* A rank whose run raises writes ``FAILURE_KEY = "<rank> <exit status>"`` (``compare_set``: the first failure
  wins) and lets its error go on to the CLI, which prints its lines and exits with its status.
* A rank whose run raises after another rank wrote the key (typically gloo's "connection closed" once the
  failing process is gone), and any later failing rank, raises :class:`occbench.runs.RankStopped` instead: the
  CLI exits with the failing rank's status without a word.
* Every rank runs a watch thread that polls the key every ``poll_s``. When another rank wrote it, the main
  thread is usually blocked in a collective that no Python code can interrupt; the watch gives it ``grace_s``
  to end on its own, then ends the process with the failing rank's exit status (``os._exit``, after flushing
  stdout and stderr; NCCL has no way to abort a blocked collective from another thread that works on every
  version, and gloo none at all).

A store that can no longer be reached (its host was the failing rank: rank 0 of the CPU ranks hosts the
``env://`` store) stops the watch: the process that started the ranks stops them then
(:func:`occbench_baselines.common.ranks.spawn_ranks`), as ``torchrun`` does when a rank exits with an error.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable
from types import TracebackType
from typing import Any

from occbench.errors import OccbenchError
from occbench.runs import RankStopped
from occbench_baselines.common.distributed import DistInfo

#: the store key a failing rank writes (``"<rank> <exit status>"``)
FAILURE_KEY = "occbench/failed-rank"


def exit_status_of(exc: BaseException) -> int:
    """The exit status the CLI gives ``exc``: an OccbenchError's own (2 bad input, 1 a failed run), 130 for
    Ctrl-C, 1 for anything else (a bug, out of memory)."""
    if isinstance(exc, OccbenchError):
        return int(exc.exit_status)
    if isinstance(exc, KeyboardInterrupt):
        return 130
    return 1


def parse_failure(value: bytes | str) -> tuple[int, int]:
    """``(rank, exit status)`` of a :data:`FAILURE_KEY` value."""
    text = value.decode() if isinstance(value, bytes) else value
    rank, status = text.split()
    return int(rank), int(status)


class FailureWatch:
    """A context manager around a rank's work after the process group is up (see the module docstring).

    Args:
        dist_info: this rank; with ``world == 1`` the watch does nothing.
        store: the shared store (default: the default process group's).
        poll_s: how often the watch thread looks at the store.
        grace_s: how long a rank whose sibling failed may take to end on its own before the watch ends it.
        end_process: how the watch ends the process (``os._exit``; replaced in tests).
    """

    def __init__(self, dist_info: DistInfo, *, store: Any = None, poll_s: float = 0.5, grace_s: float = 3.0,
                 end_process: Callable[[int], None] = os._exit) -> None:
        self.dist_info = dist_info
        self.store = store
        self.poll_s = poll_s
        self.grace_s = grace_s
        self.end_process = end_process
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def active(self) -> bool:
        return self.dist_info.world > 1

    def __enter__(self) -> FailureWatch:
        if not self.active:
            return self
        if self.store is None:
            from torch.distributed import distributed_c10d

            self.store = distributed_c10d._get_default_store()
        self._thread = threading.Thread(target=self._watch, name="occbench-failure-watch", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> bool:
        self._done.set()
        if not self.active or exc is None or isinstance(exc, RankStopped):
            return False
        other = self.failure()
        if other is None:
            first = self._publish(exit_status_of(exc))
            if first is None or first[0] == self.dist_info.rank:
                return False  # this rank failed first: its error goes on to the CLI, printed once
            other = first
        # another rank failed first and reports it; what reached this one is a consequence (a collective that
        # lost its peer) or a second failure: end quietly with the first one's status
        raise RankStopped(other[1], rank=other[0]) from None

    def failure(self) -> tuple[int, int] | None:
        """``(rank, exit status)`` of the failure some rank published, or None (also when the store is gone)."""
        try:
            if not self.store.check([FAILURE_KEY]):
                return None
            return parse_failure(self.store.get(FAILURE_KEY))
        except Exception:  # the store's host ended: nothing more to learn from it
            return None

    def _publish(self, status: int) -> tuple[int, int] | None:
        """Write this rank's failure unless another was first; the failure now stored (None: store gone)."""
        mine = f"{self.dist_info.rank} {status}"
        try:
            return parse_failure(self.store.compare_set(FAILURE_KEY, "", mine))
        except Exception:  # the store's host ended: the launcher sees this process fail anyway
            return None

    def _watch(self) -> None:
        while not self._done.wait(self.poll_s):
            try:
                if not self.store.check([FAILURE_KEY]):
                    continue
                rank, status = parse_failure(self.store.get(FAILURE_KEY))
            except Exception:  # the store's host ended: the process that started the ranks stops this one
                return
            if rank == self.dist_info.rank:
                return
            if self._done.wait(self.grace_s):
                return  # the main thread ended on its own (RankStopped)
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):
                    pass
            self.end_process(status)
            return


__all__ = ["FAILURE_KEY", "FailureWatch", "exit_status_of", "parse_failure"]
