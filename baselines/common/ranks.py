"""CPU data parallelism of ``run-baseline``: the run starts its own ranks (as ``torchrun`` would) and joins them.

Why: on a machine whose cores are shared, intra-op threads meet at a barrier after every operator
(a few ms, shorter than the scheduler's time slice), so one descheduled thread stalls the others; and Linux
gives every runnable thread an equal share, so a run of k busy threads against one CPU-bound competitor on
2 cores gets 2k/(k+1) cores. A training step split into frames handled by separate single-threaded processes
(ranks) that meet once per step (the gradient all-reduce) loses nothing to the barrier and, with 4 ranks,
keeps 1.6 of the 2 cores against one competitor (docs/benchmarks.md, ``bench_contention.py``). The cpu-ranks
presets train with one frame per forward pass (``TrainConfig.micro_batch = 1``: BatchNorm statistics and the loss per
frame, gradients averaged over the step's frames), so the computation is the same for any number of ranks
(:func:`occbench_baselines.common.trainer.micro_batches`); only the float order of the gradient sum differs.

:func:`spawn_ranks` starts ``world`` processes (``multiprocessing`` spawn context, gloo over 127.0.0.1) that run
``target(*args)`` with ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``LOCAL_WORLD_SIZE``, ``MASTER_ADDR`` and
``MASTER_PORT`` set, as ``torchrun --standalone`` does, so the code inside is the ``torchrun`` code path. A rank
that fails reports its error (an :class:`occbench.errors.OccbenchError` keeps its class and lines; anything
else its traceback); the other ranks are then stopped and the error is raised in the calling process. A rank
that stopped because another failed (:class:`occbench.runs.RankStopped`, or its process ended by the failure
watch of :mod:`occbench_baselines.common.failures`) reports nothing of its own: the failing rank's report is
the one raised.
"""

from __future__ import annotations

import os
import queue as queue_module
import socket
import traceback
import zlib
from collections.abc import Callable
from typing import Any

import occbench.errors as occbench_errors
from occbench.errors import OccbenchError, UsageError
from occbench.runs import CpuSampler, RankStopped


def default_ranks(batch_size: int, micro_batch: int | None, requested: int | None) -> int:
    """Processes of a CPU run: ``requested`` (``--ranks``), else one per micro-batch of a step
    (``batch_size // micro_batch``) when the recipe has micro-batches, else 1.

    Raises:
        UsageError: a rank count that does not divide the batch into whole micro-batches per rank.
    """
    if requested is None:
        ranks = batch_size // micro_batch if micro_batch else 1
    else:
        ranks = int(requested)
    if ranks < 1:
        raise UsageError(f"--ranks {ranks}: must be >= 1")
    per_rank, rest = divmod(batch_size, ranks)
    if ranks > 1 and (rest or (micro_batch and per_rank % micro_batch)):
        unit = f" in micro-batches of {micro_batch}" if micro_batch else ""
        raise UsageError(f"--ranks {ranks}: the batch of {batch_size} frames does not split evenly over {ranks} "
                         f"ranks{unit}")
    return ranks


def under_launcher() -> bool:
    """True inside a rank (``torchrun``'s or :func:`spawn_ranks`'), where no further ranks are started."""
    return "WORLD_SIZE" in os.environ


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the rendezvous of the ranks)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _rank_entry(target: Callable[..., Any], rank: int, world: int, port: int, reports: Any,
                args: tuple[Any, ...]) -> None:
    """Body of one spawned rank: set the ``torchrun`` environment, run ``target``, report how it ended."""
    os.environ.update({"RANK": str(rank), "WORLD_SIZE": str(world), "LOCAL_RANK": str(rank),
                       "LOCAL_WORLD_SIZE": str(world), "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port),
                       "OCCBENCH_RANKS_SPAWNED": "1"})
    try:
        target(*args)
    except RankStopped:
        reports.put((rank, "stopped", "", []))
    except OccbenchError as exc:
        reports.put((rank, "error", type(exc).__name__, list(exc.problems)))
    except KeyboardInterrupt:
        reports.put((rank, "interrupted", "", []))
    except BaseException as exc:  # a bug: the caller shows where
        reports.put((rank, "crash", type(exc).__name__, [traceback.format_exc()]))
    else:
        reports.put((rank, "ok", "", []))
    finally:
        try:
            import torch.distributed as dist

            if dist.is_available() and dist.is_initialized():
                dist.destroy_process_group()
        except Exception:  # the process ends anyway; nothing to report
            pass


def _raise_report(rank: int, kind: str, name: str, lines: list[str]) -> None:
    if kind == "interrupted":
        raise KeyboardInterrupt
    if kind == "error":
        cls = getattr(occbench_errors, name, None)
        if not (isinstance(cls, type) and issubclass(cls, OccbenchError)):
            cls = OccbenchError
        raise cls(lines)
    raise RuntimeError(f"rank {rank} of the run failed with {name}:\n{''.join(lines)}")


def spawn_ranks(target: Callable[..., Any], world: int, args: tuple[Any, ...] = (), *,
                poll_s: float = 0.5, report_grace_s: float = 5.0) -> None:
    """Run ``target(*args)`` in ``world`` fresh processes as ranks ``0 .. world-1`` and wait for all of them.

    ``target`` must be importable by name (a module-level function); its return value is dropped (rank 0
    writes the run's files). Raises the first failing rank's error (see the module docstring) after stopping
    the others; a rank that dies without a report (killed, out of memory; or stopped by the failure watch, which
    ends a rank whose sibling failed) gives a RuntimeError naming its exit status unless another rank's error
    report arrives within ``report_grace_s``.
    """
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no fork of a process holding torch threads
    reports = ctx.Queue()
    port = free_port()
    procs = [ctx.Process(target=_rank_entry, args=(target, r, world, port, reports, args), name=f"rank{r}")
             for r in range(world)]
    finished: set[int] = set()
    stopped: set[int] = set()
    try:
        for p in procs:
            p.start()
        while len(finished) < world:
            try:
                rank, kind, name, lines = reports.get(timeout=poll_s)
            except queue_module.Empty:
                dead = [r for r, p in enumerate(procs)
                        if r not in finished and p.exitcode is not None]
                if dead:
                    # a report may still be in the pipe (the failing rank's, when this one was ended by the
                    # failure watch): give it a few more looks before calling the rank lost
                    try:
                        rank, kind, name, lines = reports.get(timeout=report_grace_s)
                    except queue_module.Empty:
                        r = dead[0]
                        raise RuntimeError(f"rank {r} of the run ended with exit status {procs[r].exitcode} "
                                           f"and no report (killed, or out of memory?)") from None
                else:
                    continue
            finished.add(rank)
            if kind == "stopped":
                stopped.add(rank)
                continue
            if kind != "ok":
                _raise_report(rank, kind, name, lines)
        if stopped:
            raise RuntimeError(f"rank {min(stopped)} of the run stopped for another rank's failure, and no rank "
                               f"reported one")
        for p in procs:
            p.join()
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            if p.pid is not None:
                p.join(timeout=10)
        reports.close()


def host_key() -> int:
    """A 31-bit key of this machine's host name (which ranks share a machine, in :func:`local_siblings`)."""
    return zlib.crc32(socket.gethostname().encode("utf-8", "replace")) & 0x7FFFFFFF


def local_siblings() -> tuple[int, ...]:
    """Process ids of the other ranks of the running process group on this machine (empty when not distributed).

    A collective: every rank must call it. Used so that the thread policy counts the sibling ranks' CPU time
    as the run's own (:class:`occbench.runs.threads.CpuSampler`), not as load from other processes.
    """
    import torch
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() < 2:
        return ()
    mine = torch.tensor([host_key(), os.getpid()], dtype=torch.int64)
    gathered = [torch.zeros(2, dtype=torch.int64) for _ in range(dist.get_world_size())]
    dist.all_gather(gathered, mine)
    return tuple(int(t[1]) for t in gathered if int(t[0]) == host_key() and int(t[1]) != os.getpid())


def rank_thread_sampler() -> tuple[CpuSampler, int]:
    """For a rank of a CPU run: a load sampler that counts the sibling ranks on this machine as the run's own,
    and the number of ranks that split the free cores (``ThreadGovernor(sampler=..., share=...)``). A collective
    (:func:`local_siblings`)."""
    siblings = local_siblings()
    return CpuSampler(siblings=siblings), len(siblings) + 1


__all__ = ["default_ranks", "free_port", "host_key", "local_siblings", "rank_thread_sampler", "spawn_ranks",
           "under_launcher"]
