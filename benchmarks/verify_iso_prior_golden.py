"""The official ISO depth prior at release size against the official code's golden outputs (prints a table).

Run: ``nice python benchmarks/verify_iso_prior_golden.py [--threads 2] [--device cpu] [--golden DIR]``

Builds :class:`occbench_baselines.iso.official_prior.architecture.OfficialDepthPrior` (Depth-Anything V1 ViT-L/14 + DPT
+
ZoeDepth metric head, 335.8 M parameters) with the golden weights regenerated from the key names
(``seeded_state_dict``, the rule of ``tests/data/reference/golden/iso/README.md``), runs it on the golden
480x640 image and prints, for every stored stage, ``max|ours - golden|``, that over ``max|golden|`` and
whether the arrays are bitwise equal; then the metric head alone (golden file a2). Also prints the time of
the weight generation and of the forward (wall and CPU) and the peak resident memory. On a CUDA device
TF32 is switched off so that float32 is float32. The same comparison runs in CI as
``tests/test_iso_golden.py::test_full_prior_reproduces_golden``.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np
import torch

from occbench_baselines.iso import official_prior as OP

DEFAULT_GOLDEN = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference" / "golden" / "iso"


def compare(name: str, ours: torch.Tensor, golden: np.ndarray) -> tuple[str, float]:
    """One table row: shape, max abs difference, relative to max|golden|, bitwise flag."""
    a = ours.detach().cpu().numpy()
    diff = float(np.abs(a.astype(np.float64) - golden).max())
    rel = diff / float(np.abs(golden.astype(np.float64)).max())
    bitwise = "yes" if np.array_equal(a, golden) else "no"
    return f"| {name} | {tuple(golden.shape)} | {diff:.3g} | {rel:.3g} | {bitwise} |", rel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads (the golden run used 2)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--golden", type=Path, default=DEFAULT_GOLDEN)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
    rules = json.loads((args.golden / "weights_rules.json").read_text())

    cpu0, wall0 = time.process_time(), time.perf_counter()
    state = OP.seeded_state_dict(rules, "net_depth.")
    prior = OP.OfficialDepthPrior.from_official_state(state, OP.VITL, source="golden weights").to(device)
    del state
    build_wall, build_cpu = time.perf_counter() - wall0, time.process_time() - cpu0

    with np.load(args.golden / "prior_depth_anything_vitl_zoedepth.npz") as z:
        golden = {k: z[k] for k in z.files}
    image = torch.from_numpy(golden["image_uint8"])[None].to(device)
    with torch.no_grad():
        prior.trace(image[:, :56, :70])  # warm-up (allocator, kernels) on a small crop
        if device.type == "cuda":
            torch.cuda.synchronize()
        cpu0, wall0 = time.process_time(), time.perf_counter()
        trace = prior.trace(image)
        if device.type == "cuda":
            torch.cuda.synchronize()
    fwd_wall, fwd_cpu = time.perf_counter() - wall0, time.process_time() - cpu0

    print(f"device {device}, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"weights (455 entries, seeded per key) + build: {build_wall:.1f} s wall, {build_cpu:.1f} s CPU")
    print(f"forward 480x640 -> 392x518 network input: {fwd_wall:.1f} s wall, {fwd_cpu:.1f} s CPU")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20:.2f} GiB")
    print("\n| stage | shape | max abs diff | / max abs golden | bitwise |\n|---|---|---|---|---|")
    worst = 0.0
    metric = trace.metric_depth[0, 0]
    rows = [("net_input", trace.net_input), ("vit_block23_normed_tokens", trace.tokens[3]),
            ("rel_depth", trace.rel_depth), ("metric_depth_net", trace.metric_depth_net), ("metric_depth", metric)]
    for name, ours in rows:
        line, rel = compare(name, ours, golden[name])
        worst = max(worst, rel)
        print(line)
    ours64 = metric.cpu().numpy().astype(np.float64)
    ref64 = golden["metric_depth"].astype(np.float64)
    line, _ = compare("metric_depth - mean (float64)", torch.from_numpy(ours64 - ours64.mean()), ref64 - ref64.mean())
    print(line)

    with np.load(args.golden / "zoedepth_metric_head.npz") as z:
        head_golden = {k: z[k] for k in z.files}
    feats = {k: torch.from_numpy(head_golden[k]).to(device) for k in ("out_conv", "l4_rn", "r4", "r3", "r2", "r1")}
    with torch.no_grad():
        head_out = prior.metric_head(torch.from_numpy(head_golden["rel_depth"]).to(device), feats)
    for name in ("metric_depth", "bin_centers", "probs"):
        line, rel = compare(f"(a2) {name}", head_out[name], head_golden[name])
        worst = max(worst, rel)
        print(line)
    print(f"\nworst relative difference {worst:.3g} (tolerance 1e-5): {'PASS' if worst <= 1e-5 else 'FAIL'}")


if __name__ == "__main__":
    main()
