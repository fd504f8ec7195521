"""ISO and MonoScene training-step time and peak memory, paper presets, random weights (for a GPU machine).

    python benchmarks/bench_iso_gpu.py                 # paper presets, NYUv2 grid, 640x480, batch 2, CUDA
    python benchmarks/bench_iso_gpu.py --batch 1 --steps 10
    python benchmarks/bench_iso_gpu.py --tiny          # tiny models on CPU (checks that the script runs)

ISO is built from ``occbench_baselines.iso.paper_preset("nyuv2")``, i.e. the release's configuration and
training semantics: EfficientNet-B7 2D UNet, 200 features, the 3D UNet + CRP on (60, 36, 60),
DepthNet(201, 256, 200, 64) called once per frame (``depthnet_batching=per_sample``), official D-FLoSP
fusion, and the official prior (:mod:`occbench_baselines.iso.official_prior.architecture`: Depth-Anything V1 ViT-L/14
with
the DPT head on the last four blocks, DINOv2's position-embedding interpolation, the ZoeDepth metric head and
``infer_pil``'s preprocessing) frozen and run without gradients. ``--prior-weights FILE`` loads the
metric-indoor checkpoint; by default the weights are PyTorch's initialisation (the step time does not depend
on them). MonoScene is ``occbench_baselines.monoscene.paper_preset("nyuv2")`` on the same batch.

Each step is forward + losses + backward + AdamW (ISO's DepthNet group at lr x 0.05) on one random batch
with NYU-like camera geometry, as the trainer does. Prints per model the median / min step time over
``--steps`` after ``--warmup`` steps and the peak memory (``torch.cuda.max_memory_allocated``, reset
between the models; on CPU the process's peak RSS so far), then the ISO / MonoScene ratios. ``--tiny``
shrinks both (EfficientNet-B0, 8 features, 64x48) and uses the official prior's tiny configuration.
"""

from __future__ import annotations

import argparse
import gc
import resource
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from occbench.geometry import vox2pix

NYU_K = np.array([[518.8579, 0.0, 320.0], [0.0, 519.4696, 240.0], [0.0, 0.0, 1.0]])
GRID = (60, 36, 60)


def make_batch(width: int, height: int, grid: tuple[int, int, int], batch_size: int, device: torch.device) -> dict:
    """One random batch with every key ISO, MonoScene and their losses read; a NYU-like camera."""
    k = NYU_K.copy()
    k[0] *= width / 640
    k[1] *= height / 480
    pose = np.eye(4, dtype=np.float32)
    origin = np.array([-2.4, -1.44, 0.2])
    proj = vox2pix(pose, k, origin, image_size=(width, height))

    def stored(a: np.ndarray) -> np.ndarray:  # world (X, Y, Z) -> NYU stored (X, Z, Y)
        vol = a.reshape((60, 60, 36) + a.shape[1:])
        return np.ascontiguousarray(np.swapaxes(vol, 1, 2)).reshape(a.shape)

    b = batch_size
    rng = np.random.default_rng(0)
    target = rng.integers(0, 12, size=(b, *grid))
    target[:, :, :, :5] = 255
    size_1_16 = tuple((s + 3) // 4 for s in grid)
    n16 = int(np.prod(size_1_16))
    m = int(np.prod([s // 2 for s in size_1_16]))

    def rep(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a))[None].repeat(b, *([1] * a.ndim))

    batch = {
        "frame_id": [f"bench{i}" for i in range(b)],
        "img": torch.randn(b, 3, height, width),
        "raw_img": torch.from_numpy(rng.integers(0, 256, (b, height, width, 3), dtype=np.uint8)),
        "depth": torch.from_numpy(rng.uniform(0.5, 8.0, (b, height, width)).astype(np.float32)),
        "cam_k": rep(k.astype(np.float32)),
        "cam_pose": rep(pose),
        "vox_origin": rep(origin.astype(np.float32)),
        "projected_pix": rep(stored(proj.projected_pix)),
        "fov_mask": rep(stored(proj.fov_mask)),
        "pix_z": rep(stored(proj.pix_z)),
        "target": torch.from_numpy(target),
        "cp_matrix": torch.from_numpy(rng.integers(0, 2, (b, 4, n16, m), dtype=np.uint8)),
        "frustum_index": torch.from_numpy(rng.integers(-1, 64, (b, *grid))),
        "frustum_dists": torch.from_numpy(rng.uniform(0, 50, (b, 64, 12)).astype(np.float32)),
    }
    return {key: (v.to(device) if torch.is_tensor(v) else v) for key, v in batch.items()}


TINY_NET = dict(encoder="efficientnet_b0", decoder_features=64, feature=8, head_dilations=(1,), crp_dilations=(1,))


def build_iso(tiny: bool, prior_weights: Path | None) -> torch.nn.Module:
    """The paper preset's ISO (official prior, frozen; DepthNet per sample), or its tiny version."""
    from occbench_baselines.iso import paper_preset
    from occbench_baselines.iso.model import ISO
    from occbench_baselines.iso.official_prior.architecture import build_official_prior

    cfg = paper_preset("nyuv2").model
    assert (cfg.depth_source, cfg.depth_learned, cfg.depthnet_batching) == ("official", False, "per_sample")
    if not tiny:
        return ISO(replace(cfg, depth_model_dir=prior_weights), GRID)
    # the same semantics at toy size: build without the ViT-L, then put the official prior's tiny size in
    model = ISO(replace(cfg, depthnet_mid=16, depth_source="gt", **TINY_NET), GRID)
    model.net_depth = build_official_prior("tiny", weights=prior_weights, frozen=True)
    return model


def build_monoscene(tiny: bool) -> torch.nn.Module:
    """The paper preset's MonoScene, or its tiny version."""
    from occbench_baselines.monoscene import paper_preset
    from occbench_baselines.monoscene.model import MonoScene

    cfg = paper_preset("nyuv2").model
    return MonoScene(replace(cfg, **TINY_NET) if tiny else cfg, GRID)


def time_training_steps(model: torch.nn.Module, batch: dict, steps: int, warmup: int,
                        device: torch.device) -> tuple[list[float], float, float]:
    """(step times, peak memory GiB, last loss) of ``warmup + steps`` trainer-like steps."""
    optimizer = torch.optim.AdamW(model.param_groups(1e-4), lr=1e-4, weight_decay=1e-4)
    model.train()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times, loss = [], torch.zeros(())
    for i in range(warmup + steps):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0 = time.perf_counter()
        out = model(batch)
        loss = model.losses(out, batch, training=True)["total"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device) / 2**30
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return times, peak, float(loss.detach())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tiny", action="store_true", help="tiny models and image, CPU allowed (a smoke run)")
    parser.add_argument("--device", default=None, help="cuda (default when available) or cpu")
    parser.add_argument("--batch", type=int, default=None,
                        help="frames per step (default 2: the release's 4 over 2 GPUs; tiny 2)")
    parser.add_argument("--steps", type=int, default=None, help="timed steps (default 5, tiny 2)")
    parser.add_argument("--warmup", type=int, default=None, help="untimed steps first (default 2, tiny 1)")
    parser.add_argument("--prior-weights", type=Path, default=None,
                        help="the Depth-Anything V1 metric-indoor checkpoint (default: random weights)")
    parser.add_argument("--only", choices=("iso", "monoscene"), default=None, help="time one model only")
    args = parser.parse_args(argv)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    steps = args.steps if args.steps is not None else (2 if args.tiny else 5)
    warmup = args.warmup if args.warmup is not None else (1 if args.tiny else 2)
    batch_size = args.batch or 2
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
        torch.set_float32_matmul_precision("high")  # as the official train_iso.py
    width, height = (64, 48) if args.tiny else (640, 480)
    batch = make_batch(width, height, GRID, batch_size, device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    peak_what = "torch.cuda.max_memory_allocated" if device.type == "cuda" else "process peak RSS so far"
    size = "tiny" if args.tiny else "paper"
    print(f"paper presets ({size}), {width}x{height}, batch {batch_size}, grid {GRID}, device {name}, "
          f"torch {torch.__version__}")
    results = {}
    for which in ("iso", "monoscene"):
        if args.only and which != args.only:
            continue
        torch.manual_seed(0)
        model = (build_iso(args.tiny, args.prior_weights) if which == "iso" else build_monoscene(args.tiny)).to(device)
        n_params = sum(p.numel() for p in model.parameters())
        n_train = sum(p.numel() for p in model.parameters() if p.requires_grad)
        times, peak, loss = time_training_steps(model, batch, steps, warmup, device)
        label = "ISO" if which == "iso" else "MonoScene"
        print(f"{label}: parameters {n_params:,} total, {n_train:,} trainable; loss (last step) {loss:.4f}")
        print(f"{label}: train step (forward + losses + backward + AdamW): median {statistics.median(times):.3f} s, "
              f"min {min(times):.3f} s over {len(times)} steps after {warmup} warm-up")
        print(f"{label}: peak memory {peak:.2f} GiB ({peak_what})")
        results[which] = (statistics.median(times), peak)
        del model
        gc.collect()
        if device.type == "cuda":
            torch.cuda.empty_cache()
    if len(results) == 2:
        (t_iso, m_iso), (t_mono, m_mono) = results["iso"], results["monoscene"]
        memory = f"{m_iso / m_mono:.2f}x" if device.type == "cuda" else "n/a on CPU (RSS is cumulative)"
        print(f"ISO / MonoScene: step time {t_iso / t_mono:.2f}x, peak memory {memory}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
