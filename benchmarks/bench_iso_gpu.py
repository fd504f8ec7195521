"""ISO and MonoScene training-step time and peak memory, paper presets, random weights (for a GPU machine).

    python benchmarks/bench_iso_gpu.py                 # paper presets, NYUv2 grid, 640x480, batch 2 per GPU, CUDA
    python benchmarks/bench_iso_gpu.py --batch 1 --steps 10 --workers 3
    python benchmarks/bench_iso_gpu.py --tiny          # tiny models on CPU (checks that the script runs)

The models come from ``<baseline>.SPEC.build_model`` on the paper preset of ``synth-nyuv2`` (ISO: the release's
configuration and training semantics: EfficientNet-B7 2D UNet, 200 features, the 3D UNet + CRP on (60, 36, 60),
DepthNet(201, 256, 200, 64) once per frame, official D-FLoSP fusion, the official Depth-Anything V1 ViT-L prior
frozen without gradients; ``--prior-weights FILE`` loads the metric-indoor checkpoint, by default the prior has
PyTorch's initialisation: the step time does not depend on it). Optimiser and step are the trainer's own
(:func:`occbench_baselines.common.trainer.setup_training` and ``train_step``): the script sets no flag of its
own, so cudnn and matmul precision are what ``run-baseline`` runs with (the paper presets' TF32 matmuls,
``train.matmul_precision=high``; cudnn benchmark off, as the official Lightning runs).

Figures, per model: the median / min step time over ``--steps`` after ``--warmup`` steps on one random batch of
``--batch`` frames with NYU-like camera geometry (no data loading), peak reserved and peak allocated CUDA memory
(``max_memory_reserved`` is what the run needs from the card; ``max_memory_allocated`` understates it by the
caching allocator's blocks; on CPU the process's peak RSS), then the ISO / MonoScene ratios. Last, a short real
``occbench run-baseline --preset paper`` on synthetic NYUv2 data (``--real-steps`` steps at ``--batch`` frames
per GPU through the DataLoader with ``--workers`` workers, derived-tensor cache off): its training time per
step, data loading included. ISO's run needs ``--prior-weights`` (a paper run refuses to train the official
prior without its weights); without them only MonoScene's is run. ``--tiny`` shrinks everything (EfficientNet-B0,
8 features, 64x48; the official prior's tiny configuration).
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from occbench.geometry import vox2pix
from occbench.runs import load_baseline

NYU_K = np.array([[518.8579, 0.0, 320.0], [0.0, 519.4696, 240.0], [0.0, 0.0, 1.0]])
GRID = (60, 36, 60)


def make_batch(width: int, height: int, grid: tuple[int, int, int], batch_size: int) -> dict:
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

    return {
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


#: the tiny sizes of ``--tiny`` (a smoke run on CPU): model fields, then as ``--set`` overrides of a real run
TINY_NET = dict(encoder="efficientnet_b0", decoder_features=64, feature=8, head_dilations=(1,), crp_dilations=(1,))
TINY_SET = ["--set", "model.encoder=efficientnet_b0", "--set", "model.decoder_features=64", "--set", "model.feature=8",
            "--set", "model.head_dilations=1", "--set", "model.crp_dilations=1", "--set", "data.image_size=64x48"]


def paper_preset(which: str):  # noqa: ANN201
    """(spec, paper preset on synth-nyuv2) of ``which``; the encoder randomly initialised (memory and time do
    not depend on the weights)."""
    spec = load_baseline(which)
    preset = spec.preset("paper", "synth-nyuv2")
    return spec, replace(preset, model=replace(preset.model, encoder_weights="none"))


def build(which: str, tiny: bool, prior_weights: Path | None) -> torch.nn.Module:
    """The paper preset's model (ISO: official prior, frozen; DepthNet per frame), or its tiny version."""
    spec, preset = paper_preset(which)
    cfg = preset.model
    if which == "iso":
        assert (cfg.depth_source, cfg.depth_learned, cfg.depthnet_batching) == ("official", False, "per_sample")
        if tiny:
            from occbench_baselines.iso.model import ISO
            from occbench_baselines.iso.official_prior.architecture import build_official_prior

            # the same semantics at toy size: build without the ViT-L, then put the official prior's tiny size in
            model = ISO(replace(cfg, depthnet_mid=16, depth_source="gt", **TINY_NET), GRID)
            model.net_depth = build_official_prior("tiny", weights=prior_weights, frozen=True)
            return model
        cfg = replace(cfg, depth_model_dir=prior_weights)
    elif tiny:
        cfg = replace(cfg, **TINY_NET)
    return spec.build_model(replace(preset, model=cfg), GRID, {})


def peak_memory(device: torch.device) -> tuple[float, float]:
    """(peak reserved, peak allocated) GiB on CUDA; on CPU the process's peak RSS twice."""
    if device.type == "cuda":
        return torch.cuda.max_memory_reserved(device) / 2**30, torch.cuda.max_memory_allocated(device) / 2**30
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return rss, rss


def time_training_steps(which: str, model: torch.nn.Module, batch: dict, steps: int, warmup: int,
                        device: torch.device) -> tuple[list[float], float]:
    """(step times, last loss) of ``warmup + steps`` steps of the trainer's own setup and step."""
    from occbench_baselines.common import trainer as T
    from occbench_baselines.common.distributed import DistInfo

    _, preset = paper_preset(which)
    setup = T.setup_training(model, replace(preset.train, batch_size=len(batch["frame_id"])), device=device,
                             dist_info=DistInfo())
    model.train()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times, loss = [], float("nan")
    for i in range(warmup + steps):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0 = time.perf_counter()
        loss = T.train_step(setup, [batch])["total"]
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return times, loss


def real_run(which: str, args: argparse.Namespace, device: torch.device, tmp: Path) -> str:
    """A short ``run-baseline --preset paper`` on synthetic NYUv2 data; its training seconds per step."""
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp / "nyu"
    if not root.exists():
        n = max(2, args.batch * (args.real_steps + 1))  # training frames for every step, then some
        generate_dataset(SynthConfig("nyuv2", scenes=n, views_per_scene=1, seed=0), root)
    out = tmp / f"run-{which}"
    cmd = [sys.executable, "-m", "occbench", "run-baseline", which, "--dataset", "synth-nyuv2", "--data-root",
           str(root), "--preset", "paper", "--device", device.type, "--out", str(out), "--no-cache", "--epochs", "1",
           "--set", "model.encoder_weights=none", "--set", f"train.batch_size={args.batch}",
           "--set", f"train.max_steps={args.real_steps}", "--set", f"train.num_workers={args.workers}",
           "--set", "train.validate_every=0", *(TINY_SET if args.tiny else [])]
    if which == "iso":
        # the official prior from its weights; a tiny smoke run uses the simulated prior instead
        cmd += (["--set", "depth_source=simulated", "--set", "model.depthnet_mid=16"] if args.tiny and
                args.prior_weights is None else ["--set", f"depth_model_dir={args.prior_weights}"])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        return f"failed ({proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else proc.returncode})"
    extra = json.loads((out / "results.json").read_text())["extra"]
    steps = extra["training"]["steps"]
    per_step = extra["timings_s"]["train"] / max(1, steps)
    return (f"{per_step:.3f} s per step ({steps} steps of {args.batch} frames, {extra['loader']['workers']} loader "
            f"workers, first step and worker start included; run {time.perf_counter() - t0:.0f} s in all)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tiny", action="store_true", help="tiny models and image, CPU allowed (a smoke run)")
    parser.add_argument("--device", default=None, help="cuda (default when available) or cpu")
    parser.add_argument("--batch", type=int, default=2,
                        help="frames per GPU per step (default 2: the release's 4 over 2 GPUs)")
    parser.add_argument("--workers", type=int, default=3,
                        help="DataLoader workers of the real run (default 3: the official count per GPU)")
    parser.add_argument("--steps", type=int, default=None, help="timed steps (default 5, tiny 2)")
    parser.add_argument("--warmup", type=int, default=None, help="untimed steps first (default 2, tiny 1)")
    parser.add_argument("--real-steps", type=int, default=None,
                        help="steps of the real run-baseline (default 10, tiny 2; 0 skips it)")
    parser.add_argument("--prior-weights", type=Path, default=None,
                        help="the Depth-Anything V1 metric-indoor checkpoint (default: random weights; needed for "
                             "ISO's real run)")
    parser.add_argument("--only", choices=("iso", "monoscene"), default=None, help="time one model only")
    args = parser.parse_args(argv)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    steps = args.steps if args.steps is not None else (2 if args.tiny else 5)
    warmup = args.warmup if args.warmup is not None else (1 if args.tiny else 2)
    args.real_steps = args.real_steps if args.real_steps is not None else (2 if args.tiny else 10)
    width, height = (64, 48) if args.tiny else (640, 480)
    batch = make_batch(width, height, GRID, args.batch)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    memory_what = ("torch.cuda.max_memory_reserved / max_memory_allocated" if device.type == "cuda"
                   else "process peak RSS so far")
    size = "tiny" if args.tiny else "paper"
    print(f"paper presets ({size}), {width}x{height}, batch {args.batch} per GPU, grid {GRID}, device {name}, "
          f"torch {torch.__version__}; setup and step: occbench_baselines.common.trainer")
    models = [m for m in ("iso", "monoscene") if not args.only or m == args.only]
    results = {}
    for which in models:
        torch.manual_seed(0)
        model = build(which, args.tiny, args.prior_weights).to(device)
        n_params = sum(p.numel() for p in model.parameters())
        n_train = sum(p.numel() for p in model.parameters() if p.requires_grad)
        times, loss = time_training_steps(which, model, {k: v.to(device) if torch.is_tensor(v) else v
                                                         for k, v in batch.items()}, steps, warmup, device)
        reserved, allocated = peak_memory(device)
        label = "ISO" if which == "iso" else "MonoScene"
        print(f"{label}: parameters {n_params:,} total, {n_train:,} trainable; loss (last step) {loss:.4f}")
        print(f"{label}: train step (forward + losses + backward + AdamW): median {statistics.median(times):.3f} s, "
              f"min {min(times):.3f} s over {len(times)} steps after {warmup} warm-up")
        print(f"{label}: peak memory reserved {reserved:.2f} GiB, allocated {allocated:.2f} GiB ({memory_what})")
        results[which] = (statistics.median(times), reserved)
        del model
        gc.collect()
        if device.type == "cuda":
            torch.cuda.empty_cache()
    if len(results) == 2:
        (t_iso, m_iso), (t_mono, m_mono) = results["iso"], results["monoscene"]
        memory = f"{m_iso / m_mono:.2f}x" if device.type == "cuda" else "n/a on CPU (RSS is cumulative)"
        print(f"ISO / MonoScene: step time {t_iso / t_mono:.2f}x, peak memory reserved {memory}")
    if args.real_steps > 0:
        with tempfile.TemporaryDirectory() as tmp:
            for which in models:
                label = "ISO" if which == "iso" else "MonoScene"
                if which == "iso" and args.prior_weights is None and not args.tiny:
                    print(f"{label}: real run-baseline --preset paper skipped (give --prior-weights: a paper run "
                          f"trains the official prior only from its weights)")
                    continue
                print(f"{label}: real run-baseline --preset paper (synthetic NYUv2, data loading included): "
                      f"{real_run(which, args, device, Path(tmp))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
