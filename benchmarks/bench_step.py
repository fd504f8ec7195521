"""One-frame training step of the ISO cpu preset: :class:`OneDNNConv3d` against plain ``nn.Conv3d``.

Run: ``nice python benchmarks/bench_step.py [--repeats 8]``. A ``cpu-ranks`` rank trains one frame per pass
on one thread. torch sends a one-frame 3D conv with ``C * D * H <= 20480`` to its slow unfold path. In the
cpu presets these are the CRP's 64-channel ASPP convs at 1/16 (15x15x9). :class:`OneDNNConv3d` keeps them on
oneDNN by convolving the frame next to a zero frame. In one process this script times:

* the ASPP conv alone, forward + backward: plain at batch 1, padded at batch 1, and plain at batch 2;
* the whole training step (forward, losses, backward, AdamW), with the two conv classes alternating step by
  step on the same model, so the machine's load falls on both equally.

It prints the medians and the ratios. The default data set is generated on first use.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))


def conv_times(repeats: int) -> dict[str, float]:
    """Median ms of forward + backward of the 64-channel 3x3x3 conv at 15x15x9, by variant."""
    from occbench_baselines.common.unet3d import OneDNNConv3d

    torch.manual_seed(0)
    plain = torch.nn.Conv3d(64, 64, 3, padding=1, bias=False)
    fast = OneDNNConv3d(64, 64, 3, padding=1, bias=False)
    fast.load_state_dict(plain.state_dict())
    variants = {"plain, 1 frame": (plain, 1), "OneDNNConv3d, 1 frame": (fast, 1), "plain, 2 frames": (plain, 2)}
    out = {}
    for name, (conv, n) in variants.items():
        x = torch.randn(n, 64, 15, 15, 9, requires_grad=True)
        times = []
        for i in range(repeats + 2):
            start = time.perf_counter()
            conv(x).sum().backward()
            if i >= 2:
                times.append(time.perf_counter() - start)
        out[name] = 1000 * statistics.median(times)
    return out


def step_times(repeats: int) -> dict[str, float]:
    """Median s of one ISO cpu-preset training step on one frame, OneDNNConv3d on and off (alternating)."""
    from bench_contention import train_dataset
    from occbench_baselines.common import unet3d
    from occbench_baselines.common.data import collate
    from occbench_baselines.iso import SPEC

    reader, preset, dataset = train_dataset(4)
    torch.manual_seed(0)
    model = SPEC.build_model(preset, tuple(reader.stored_grid), {})
    model.train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    batches = [collate([dataset[i]]) for i in range(len(dataset))]
    padded_forward = unet3d.OneDNNConv3d.forward

    def step(i: int) -> float:
        start = time.perf_counter()
        batch = batches[i % len(batches)]
        model.losses(model(batch), batch)["total"].backward()
        optimizer.step()
        optimizer.zero_grad()
        return time.perf_counter() - start

    for i in range(2):
        step(i)
    times: dict[str, list[float]] = {"plain nn.Conv3d": [], "OneDNNConv3d": []}
    try:
        for i in range(repeats):
            for name in times:
                unet3d.OneDNNConv3d.forward = torch.nn.Conv3d.forward if name == "plain nn.Conv3d" else padded_forward
                times[name].append(step(i))
    finally:
        unet3d.OneDNNConv3d.forward = padded_forward
    return {name: statistics.median(v) for name, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1, help="intra-op threads (a cpu-ranks rank has 1)")
    args = parser.parse_args()
    if args.repeats < 1 or args.threads < 1:
        parser.error("--repeats and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    convs = conv_times(args.repeats)
    print("| 64-channel ASPP conv at 15x15x9, forward + backward | median |")
    print("|---|---|")
    for name, ms in convs.items():
        print(f"| {name} | {ms:.1f} ms |")
    steps = step_times(args.repeats)
    print("\n| ISO cpu preset, one-frame training step | median |")
    print("|---|---|")
    for name, s in steps.items():
        print(f"| {name} | {s:.3f} s |")
    print(f"\nconv: {convs['plain, 1 frame'] / convs['OneDNNConv3d, 1 frame']:.2f}x faster; "
          f"step: {steps['plain nn.Conv3d'] / steps['OneDNNConv3d']:.3f}x faster "
          f"({args.threads} thread(s), {args.repeats} repeats, alternating)")


if __name__ == "__main__":
    main()
