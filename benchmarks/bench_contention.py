"""Training-step time of the default ISO run on a busy machine: idle and with competing CPU-bound processes.

    nice python benchmarks/bench_contention.py [--steps 6] [--warmup 2] [--competitors 0,1,3] [--policies new,ranks,old]
                                               [--competitor-sessions same|own]

Each configuration is a fresh Python process (the OpenMP wait policy is read once, when torch loads) that
builds an ISO cpu preset on the default ``synth-occscannet`` data (derived-tensor cache warmed first, so no
step computes projections) and runs ``warmup + steps`` optimisation steps through the real trainer
(``occbench_baselines.common.trainer.train``); the step time is the median of the timed steps' wall-clock
durations. Competitors are ``python -c "while True: pass"`` processes started a second before the measured
process and killed after it, by default in this script's session (``--competitor-sessions same``); ``own``
starts each in a session of its own (``setsid``), as a job from another terminal, another ssh login or
another CI runner is. That matters because Linux with ``sched_autogroup_enabled = 1`` (the header prints
it) shares the CPU first between sessions and only then between the threads of one session: against
competitors in their own sessions a run gets ``cores / (sessions busy)`` whatever its number of threads or
processes, while inside one session each runnable thread gets an equal share. Policies:

* ``new``: what ``occbench run-baseline iso`` does by default (``cpu`` preset, batch 2, one process): intra-op
  threads from the cores not busy with other processes, re-evaluated every 5 s (:mod:`occbench.runs.threads`);
  the OpenMP runtime's default wait policy;
* ``new-passive``: the same with ``OMP_WAIT_POLICY=PASSIVE`` (idle workers sleep at once), for contrast;
* ``ranks``: ``run-baseline iso --preset cpu-ranks``: batch 4 in one-frame passes, one single-threaded rank per
  frame (4 processes, started as run-baseline starts them, ``occbench_baselines.common.ranks``; threads per
  rank from the free cores shared among the ranks: 1 each here);
* ``old``: the behaviour before the thread policy: the ``cpu`` preset, as many intra-op threads as cores (torch's
  default, 2 here) and OpenMP's default wait policy;
* ``old-active``: 2 threads with ``OMP_WAIT_POLICY=ACTIVE`` (workers always spin);
* ``ranks3``: ``cpu-ranks`` in 3 ranks (batch 3, lr 1.5e-3, as ``--set train.batch_size=3 --set
  train.lr=0.0015``), the fewest ranks that beat the 1.5x bound (baselines/README.md);
* ``ranks3x2``: ``cpu-ranks`` in 3 ranks of 2-frame passes (batch 6, BatchNorm over 2 frames as in the default,
  lr 1.7e-3, as ``--set train.batch_size=6 --set train.micro_batch=2 --set train.lr=0.0017``).

A ``cpu`` step is 2 frames and a ``cpu-ranks`` step 4 (both presets see 600 frames in a run), so the table
also gives the time per frame. Goals: with 1 competitor at most 1.5x the idle step time, with 3 at
most 3.5x (each ratio against the same policy's idle time, all in the same run). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

GOALS = {1: 1.5, 3: 3.5}
SPINNER = "while True: pass"
_CLEAR = {"OMP_NUM_THREADS": None, "MKL_NUM_THREADS": None, "OCCBENCH_THREADS": None, "GOMP_SPINCOUNT": None}
#: policy -> (ISO preset and its ``--set`` overrides, space-separated; thread rule: "auto" = occbench.runs.threads
#: in one process, "ranks" = run-baseline's ranks, "cores" = one process fixed at torch's default; environment)
POLICIES: dict[str, tuple[str, str, dict[str, str | None]]] = {
    "new": ("cpu", "auto", {**_CLEAR, "OMP_WAIT_POLICY": None}),
    "new-passive": ("cpu", "auto", {**_CLEAR, "OMP_WAIT_POLICY": "PASSIVE"}),
    "ranks": ("cpu-ranks", "ranks", {**_CLEAR, "OMP_WAIT_POLICY": None}),
    "old": ("cpu", "cores", {**_CLEAR, "OMP_WAIT_POLICY": None}),
    "old-active": ("cpu", "cores", {**_CLEAR, "OMP_WAIT_POLICY": "ACTIVE"}),
    "ranks3": ("cpu-ranks train.batch_size=3 train.lr=0.0015", "ranks", {**_CLEAR, "OMP_WAIT_POLICY": None}),
    "ranks3x2": ("cpu-ranks train.batch_size=6 train.micro_batch=2 train.lr=0.0017", "ranks",
                 {**_CLEAR, "OMP_WAIT_POLICY": None}),
}


def load_preset(spec: str) -> Any:
    """The ISO preset of ``spec`` ("NAME [key=value ...]", the ``--set`` overrides) for the default data."""
    from occbench.runs.api import parse_overrides
    from occbench_baselines.common.presets import apply_overrides
    from occbench_baselines.iso import SPEC

    name, *sets = spec.split()
    return apply_overrides(SPEC.preset(name, "synth-occscannet"), parse_overrides(sets))


def train_steps(steps: int, warmup: int, preset_name: str, rule: str, n_frames: int) -> dict | None:
    """Train ``warmup + steps`` steps of the ISO preset ``preset_name`` in this process (a rank when ``rule``
    is ``ranks``) and time each; the timing dict on rank 0 (None on the other ranks)."""
    from occbench.runs.threads import CpuSampler, ThreadGovernor

    sampler = CpuSampler()  # as run-baseline: the others' load is measured over the setup below
    import tempfile
    from dataclasses import replace

    import torch

    from occbench_baselines.common import trainer as T
    from occbench_baselines.common.distributed import init_distributed
    from occbench_baselines.common.ranks import rank_thread_sampler
    from occbench_baselines.iso import SPEC

    dist_info = init_distributed("cpu")
    share = 1
    if dist_info.world > 1:  # as run-baseline: the sibling ranks are the run's own load and split the cores
        sampler, share = rank_thread_sampler()
    reader, preset, dataset = train_dataset(n_frames, preset_name)
    torch.manual_seed(0)
    model = SPEC.build_model(preset, tuple(reader.stored_grid), {})
    if rule in ("auto", "ranks"):
        governor = ThreadGovernor(apply=torch.set_num_threads, env=os.environ, sampler=sampler,
                                  wait_policy=os.environ.get("OMP_WAIT_POLICY"), share=share)
    else:  # the old behaviour: torch's default thread count, fixed
        governor = ThreadGovernor(apply=torch.set_num_threads, requested=torch.get_num_threads(), env={},
                                  wait_policy=os.environ.get("OMP_WAIT_POLICY"))
    governor.start()
    stamps: list[float] = []
    cpu: list[float] = []

    def on_step() -> None:
        stamps.append(time.perf_counter())
        cpu.append(time.process_time())
        governor.tick()

    config = replace(preset.train, steps=warmup + steps, decay_at=(), checkpoint_every=0, max_steps=None)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        T.train(model, dataset, config, Path(out), device=torch.device("cpu"), seed=0, dist_info=dist_info,
                meta={"config_hash": "bench"}, show_progress=False, on_step=on_step)
    if not dist_info.is_main:
        return None
    # duration of step i = stamp[i] - stamp[i-1] (the first step starts at ``start``); warm-up steps dropped
    times = [b - a for a, b in zip(([start] + stamps)[warmup:-1], stamps[warmup:], strict=True)]
    cpu_times = [b - a for a, b in zip(cpu[warmup - 1:-1], cpu[warmup:], strict=True)] if warmup >= 1 else []
    return {"median_s": statistics.median(times), "mean_s": statistics.fmean(times), "steps": len(times),
            "cpu_per_step_s": statistics.fmean(cpu_times) if cpu_times else None,
            "ranks": dist_info.world, "frames_per_step": preset.train.batch_size, "threads": governor.summary()}


def rank_child(steps: int, warmup: int, preset_name: str, n_frames: int, report: str) -> None:
    """One spawned rank of the ``ranks`` policy; rank 0 writes the timings to ``report``."""
    timing = train_steps(steps, warmup, preset_name, "ranks", n_frames)
    if timing is not None:
        Path(report).write_text(json.dumps(timing))


def child(steps: int, warmup: int, policy: str, n_frames: int) -> dict:
    """Run in the measured process: the policy's training steps, timed."""
    preset_name, rule, _ = POLICIES[policy]
    if rule != "ranks":
        timing = train_steps(steps, warmup, preset_name, rule, n_frames)
        assert timing is not None
        return timing
    import tempfile

    from occbench_baselines.common.ranks import default_ranks, spawn_ranks

    train = load_preset(preset_name).train
    with tempfile.TemporaryDirectory() as tmp:
        report = str(Path(tmp) / "rank0.json")
        spawn_ranks(rank_child, default_ranks(train.batch_size, train.micro_batch, None),
                    (steps, warmup, preset_name, n_frames, report))
        return json.loads(Path(report).read_text())


def _env_for(policy: str) -> dict[str, str]:
    env = dict(os.environ)
    for key, value in POLICIES[policy][2].items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def measure(policy: str, competitors: int, args: argparse.Namespace) -> dict:
    """One configuration in a fresh process, with ``competitors`` spinners running (each in a session of its
    own when ``args.competitor_sessions`` is ``own``)."""
    own = args.competitor_sessions == "own"
    spinners = [subprocess.Popen([sys.executable, "-c", SPINNER], start_new_session=own) for _ in range(competitors)]
    try:
        time.sleep(1.0 if competitors else 0.0)
        proc = subprocess.run([sys.executable, __file__, "--child", policy, "--steps", str(args.steps),
                               "--warmup", str(args.warmup), "--frames", str(args.frames)],
                              env=_env_for(policy), capture_output=True, text=True, timeout=3600)
    finally:
        for s in spinners:
            s.kill()
        for s in spinners:
            s.wait()
    if proc.returncode != 0:
        raise SystemExit(f"{policy} with {competitors} competitors failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def train_dataset(n_frames: int, preset_name: str = "cpu") -> tuple[Any, Any, Any]:
    """(reader, ISO cpu preset, training dataset of the first ``n_frames`` train frames) of the default data,
    as ``run-baseline iso`` builds them; generates the data on first use."""
    from dataclasses import replace

    from occbench_baselines.common.data import SSCDataset
    from occbench.runs.frames import open_data

    reader, root, protocol = open_data("synth-occscannet", None)
    preset = load_preset(preset_name)
    preset = replace(preset, data=replace(preset.data, unknown_as_empty=True))
    frames = reader.frame_ids(protocol.resolve_split("train"))[:n_frames]
    dataset = SSCDataset(reader, frames, preset.data, train=True, cache_dir=Path(root) / ".occbench-cache", seed=0)
    return reader, preset, dataset


def warm_cache(n_frames: int) -> None:
    """Generate the default data if needed and fill the derived-tensor cache of the frames used."""
    dataset = train_dataset(n_frames)[2]
    for i in range(len(dataset)):
        dataset[i]


def autogroup_setting() -> str:
    """The kernel's ``sched_autogroup_enabled`` (1: the CPU is shared between sessions first), or "unknown"."""
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip()
    except OSError:
        return "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=6, help="timed steps per configuration")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first")
    parser.add_argument("--frames", type=int, default=16, help="training frames cycled through")
    parser.add_argument("--competitors", default="0,1,3", help="comma list of competing process counts")
    parser.add_argument("--policies", default="new,ranks,old", help=f"comma list of: {', '.join(POLICIES)}")
    parser.add_argument("--competitor-sessions", choices=("same", "own"), default="same",
                        help="competitors in this script's session, or each in a session of its own (setsid)")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.steps, args.warmup, args.child, args.frames)))
        return
    counts = [int(c) for c in args.competitors.split(",")]
    policies = args.policies.split(",")
    unknown = [p for p in policies if p not in POLICIES]
    if unknown:
        parser.error(f"unknown policy {unknown[0]!r}; known: {', '.join(POLICIES)}")
    warm_cache(args.frames)
    load = os.getloadavg()
    print(f"cores usable: {len(os.sched_getaffinity(0))}; load average before: {load[0]:.2f} {load[1]:.2f} "
          f"{load[2]:.2f}; {args.steps} timed steps after {args.warmup} warm-up steps, median per configuration; "
          f"competitors in {'their own sessions' if args.competitor_sessions == 'own' else 'this session'} "
          f"(sched_autogroup_enabled: {autogroup_setting()})", flush=True)
    results: dict[tuple[str, int], dict] = {}
    for policy in policies:
        for k in counts:
            results[(policy, k)] = measure(policy, k, args)
            r = results[(policy, k)]
            print(f"  measured {policy:>10} with {k} competitors: {r['median_s']:.2f} s/step "
                  f"({r['ranks']} process(es), threads of rank 0 {r['threads']['steps_at']})", flush=True)
    base_old = results.get(("old", 0), {}).get("median_s")
    print()
    print("| policy (preset) | competitors | step time (median) | per frame | x idle, same policy | "
          "x idle, old policy (per frame) | CPU s / step (rank 0) | processes | threads used (steps) |")
    print("|---|---|---|---|---|---|---|---|---|")
    per_frame_old = base_old / results[("old", 0)]["frames_per_step"] if base_old else None
    for (policy, k), r in results.items():
        own = results.get((policy, 0), {}).get("median_s")
        per_frame = r["median_s"] / r["frames_per_step"]
        x_own = f"{r['median_s'] / own:.2f}x" if own else "-"
        x_old = f"{per_frame / per_frame_old:.2f}x" if per_frame_old else "-"
        cpu = f"{r['cpu_per_step_s']:.2f}" if r["cpu_per_step_s"] is not None else "-"
        used = ", ".join(f"{n}: {c}" for n, c in r["threads"]["steps_at"].items())
        print(f"| {policy} ({POLICIES[policy][0]}) | {k} | {r['median_s']:.2f} s | {per_frame:.2f} s | {x_own} | "
              f"{x_old} | {cpu} | {r['ranks']} | {used} |")
    print()
    for policy in policies:
        base = results.get((policy, 0), {}).get("median_s")
        if not base or policy.startswith("old"):
            continue
        for k, goal in GOALS.items():
            if (policy, k) in results:
                ratio = results[(policy, k)]["median_s"] / base
                print(f"goal, {k} competitor(s): {policy} ({POLICIES[policy][0]}) {ratio:.2f}x its idle step "
                      f"(goal <= {goal}x): {'met' if ratio <= goal else 'NOT met'}")
    if ("new", 1) in results and ("new", 0) in results and results[("new", 1)]["threads"]["steps_at"].keys() == {"1"}:
        print(f"one process against 1 competitor: one thread on its fair share of one core, "
              f"{results[('new', 1)]['median_s'] / results[('new', 0)]['median_s']:.2f}x the 2-thread idle step "
              f"(= the single-thread / 2-thread ratio)")
    load = os.getloadavg()
    print(f"load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
