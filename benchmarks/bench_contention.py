"""Training-step time of the default ISO run on a busy machine: idle and with competing CPU-bound processes.

    nice python benchmarks/bench_contention.py [--steps 6] [--warmup 2] [--competitors 0,1,3] [--policies new,old]

Each configuration is a fresh Python process (the OpenMP wait policy is read once, when torch loads) that
builds the default ISO cpu preset on the default ``synth-occscannet`` data (derived-tensor cache warmed
first, so no step computes projections) and runs ``warmup + steps`` optimisation steps through the real
trainer (``occbench_baselines.common.trainer.train``); the step time is the median of the timed steps'
wall-clock durations. Competitors are ``python -c "while True: pass"`` processes started a second before
the measured process and killed after it. Policies:

* ``new``: what ``occbench run-baseline`` does now (:mod:`occbench.threads`): intra-op threads from the
  cores not busy with other processes, re-evaluated every 5 s; the OpenMP runtime's default wait policy;
* ``new-passive``: the same with ``OMP_WAIT_POLICY=PASSIVE`` (idle workers sleep at once), for contrast;
* ``old``: the behaviour before issue 11: as many intra-op threads as cores (torch's default, 2 here) and
  OpenMP's default wait policy (workers spin a while before they sleep);
* ``old-active``: 2 threads with ``OMP_WAIT_POLICY=ACTIVE`` (workers always spin).

Goals (issue 11): with 1 competitor at most 1.5x the idle step time, with 3 at most 3.5x (new policy, each
ratio against the new policy's idle time, all in the same run). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any
from pathlib import Path

GOALS = {1: 1.5, 3: 3.5}
SPINNER = "while True: pass"
_CLEAR = {"OMP_NUM_THREADS": None, "MKL_NUM_THREADS": None, "OCCBENCH_THREADS": None, "GOMP_SPINCOUNT": None}
#: policy -> (thread rule: "auto" = occbench.threads, "cores" = fixed at torch's default; environment)
POLICIES: dict[str, tuple[str, dict[str, str | None]]] = {
    "new": ("auto", {**_CLEAR, "OMP_WAIT_POLICY": None}),
    "new-passive": ("auto", {**_CLEAR, "OMP_WAIT_POLICY": "PASSIVE"}),
    "old": ("cores", {**_CLEAR, "OMP_WAIT_POLICY": None}),
    "old-active": ("cores", {**_CLEAR, "OMP_WAIT_POLICY": "ACTIVE"}),
}


def child(steps: int, warmup: int, policy: str, n_frames: int) -> dict:
    """Run in the measured process: train ``warmup + steps`` steps of the default ISO preset, time each."""
    from occbench.threads import CpuSampler, ThreadGovernor

    sampler = CpuSampler()  # as run-baseline: the others' load is measured over the setup below
    import tempfile
    from dataclasses import replace

    import torch

    from occbench_baselines.common import trainer as T
    from occbench_baselines.iso import SPEC

    reader, preset, dataset = train_dataset(n_frames)
    torch.manual_seed(0)
    model = SPEC.build_model(preset, tuple(reader.stored_grid), {})
    if POLICIES[policy][0] == "auto":
        governor = ThreadGovernor(apply=torch.set_num_threads, env=os.environ, sampler=sampler,
                                  wait_policy=os.environ.get("OMP_WAIT_POLICY"))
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
        T.train(model, dataset, config, Path(out), device=torch.device("cpu"), seed=0, dist_info=T.DistInfo(),
                meta={"config_hash": "bench"}, show_progress=False, on_step=on_step)
    # duration of step i = stamp[i] - stamp[i-1] (the first step starts at ``start``); warm-up steps dropped
    times = [b - a for a, b in zip(([start] + stamps)[warmup:-1], stamps[warmup:], strict=True)]
    cpu_times = [b - a for a, b in zip(cpu[warmup - 1:-1], cpu[warmup:], strict=True)] if warmup >= 1 else []
    return {"median_s": statistics.median(times), "mean_s": statistics.fmean(times), "steps": len(times),
            "cpu_per_step_s": statistics.fmean(cpu_times) if cpu_times else None,
            "threads": governor.summary()}


def _env_for(policy: str) -> dict[str, str]:
    env = dict(os.environ)
    for key, value in POLICIES[policy][1].items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def measure(policy: str, competitors: int, args: argparse.Namespace) -> dict:
    """One configuration in a fresh process, with ``competitors`` spinners running."""
    spinners = [subprocess.Popen([sys.executable, "-c", SPINNER]) for _ in range(competitors)]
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


def train_dataset(n_frames: int) -> tuple[Any, Any, Any]:
    """(reader, ISO cpu preset, training dataset of the first ``n_frames`` train frames) of the default data,
    as ``run-baseline iso`` builds them; generates the data on first use."""
    from dataclasses import replace

    from occbench_baselines.common.data import SSCDataset
    from occbench_baselines.common.runner import open_data
    from occbench_baselines.iso import SPEC

    reader, root, protocol = open_data("synth-occscannet", None)
    preset = SPEC.preset("cpu", "synth-occscannet")
    preset = replace(preset, data=replace(preset.data, unknown_as_empty=True))
    frames = reader.frame_ids(protocol.resolve_split("train"))[:n_frames]
    dataset = SSCDataset(reader, frames, preset.data, train=True, cache_dir=Path(root) / ".occbench-cache", seed=0)
    return reader, preset, dataset


def warm_cache(n_frames: int) -> None:
    """Generate the default data if needed and fill the derived-tensor cache of the frames used."""
    dataset = train_dataset(n_frames)[2]
    for i in range(len(dataset)):
        dataset[i]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=6, help="timed steps per configuration")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first")
    parser.add_argument("--frames", type=int, default=16, help="training frames cycled through")
    parser.add_argument("--competitors", default="0,1,3", help="comma list of competing process counts")
    parser.add_argument("--policies", default="new,new-passive,old", help=f"comma list of: {', '.join(POLICIES)}")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.steps, args.warmup, args.child, args.frames)))
        return
    counts = [int(c) for c in args.competitors.split(",")]
    policies = args.policies.split(",")
    unknown = [p for p in policies if p not in POLICIES]
    if unknown:
        raise SystemExit(f"unknown policy {unknown[0]!r}; known: {', '.join(POLICIES)}")
    warm_cache(args.frames)
    load = os.getloadavg()
    print(f"cores usable: {len(os.sched_getaffinity(0))}; load average before: {load[0]:.2f} {load[1]:.2f} "
          f"{load[2]:.2f}; {args.steps} timed steps after {args.warmup} warm-up steps, median per configuration",
          flush=True)
    results: dict[tuple[str, int], dict] = {}
    for policy in policies:
        for k in counts:
            results[(policy, k)] = measure(policy, k, args)
            r = results[(policy, k)]
            print(f"  measured {policy:>10} with {k} competitors: {r['median_s']:.2f} s/step "
                  f"(threads {r['threads']['steps_at']})", flush=True)
    base_new = results.get(("new", 0), {}).get("median_s")
    base_old = results.get(("old", 0), {}).get("median_s")
    print()
    print("| policy | competitors | step time (median) | x idle, same policy | x idle, old policy | "
          "CPU s / step | threads used (steps) |")
    print("|---|---|---|---|---|---|---|")
    for (policy, k), r in results.items():
        own = results.get((policy, 0), {}).get("median_s")
        x_own = f"{r['median_s'] / own:.2f}x" if own else "-"
        x_new = f"{r['median_s'] / base_old:.2f}x" if base_old else "-"
        cpu = f"{r['cpu_per_step_s']:.2f}" if r["cpu_per_step_s"] is not None else "-"
        used = ", ".join(f"{n}: {c}" for n, c in r["threads"]["steps_at"].items())
        print(f"| {policy} | {k} | {r['median_s']:.2f} s | {x_own} | {x_new} | {cpu} | {used} |")
    print()
    if base_new:
        for k, goal in GOALS.items():
            if ("new", k) in results:
                ratio = results[("new", k)]["median_s"] / base_new
                print(f"goal, {k} competitor(s): new policy {ratio:.2f}x idle (goal <= {goal}x): "
                      f"{'met' if ratio <= goal else 'NOT met'}")
    for policy in policies:
        if base_old and (policy, 0) in results and policy != "old":
            print(f"idle: {policy} / old step time = {results[(policy, 0)]['median_s'] / base_old:.2f}")
    if base_new and ("new", 1) in results and results[("new", 1)]["threads"]["steps_at"].keys() == {"1"}:
        print(f"fair-share bound with 1 competitor: one thread on its own core, "
              f"{results[('new', 1)]['median_s'] / base_new:.2f}x the 2-thread idle step (= the single-thread / 2-thread ratio)")
    load = os.getloadavg()
    print(f"load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
