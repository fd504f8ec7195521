"""ISO training-step time and peak memory, paper preset, random weights (prepared for a GPU session).

    python benchmarks/bench_iso_gpu.py                 # paper preset, NYUv2 grid, 640x480, batch 1, CUDA
    python benchmarks/bench_iso_gpu.py --tiny          # a tiny model on CPU (checks that the script runs)

Paper preset: EfficientNet-B7 2D UNet (random init), 200 features, the 3D UNet + CRP on (60, 36, 60),
DepthNet(201, 256, 200, 64), official D-FLoSP fusion, and a Depth-Anything *metric* prior of the ViT-L size
built from a transformers config with random weights (``--depth-model-dir`` loads a real local one instead);
it is saved to a temporary directory and loaded back through :class:`DepthAnythingPrior`, the real path.
Each step is forward + ISO losses + backward + AdamW step (DepthNet group at lr x 0.05) on one random
batch. Prints the median / min step time over ``--steps`` after ``--warmup`` steps, and the peak memory
(``torch.cuda.max_memory_allocated``; on CPU the process's peak RSS).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from occbench.geometry import vox2pix
from occbench_baselines.iso.depth_prior import _import_transformers
from occbench_baselines.iso.model import ISO, ISOConfig

NYU_K = np.array([[518.8579, 0.0, 320.0], [0.0, 519.4696, 240.0], [0.0, 0.0, 1.0]])


def random_depth_anything(out_dir: Path, tiny: bool) -> Path:
    """Save a randomly initialised Depth-Anything metric model (ViT-L layout, or tiny) to ``out_dir``."""
    tf = _import_transformers()
    if tiny:
        backbone = tf.Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                                   patch_size=14, image_size=98, out_features=["stage1", "stage2", "stage3", "stage4"],
                                   reshape_hidden_states=False)
        cfg = tf.DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=32,
                                     neck_hidden_sizes=[8, 16, 16, 32], fusion_hidden_size=16, head_hidden_size=8,
                                     depth_estimation_type="metric", max_depth=10)
    else:
        # Depth-Anything ViT-L: DINOv2-L/14 backbone taps 5, 12, 18, 24; DPT neck 256/512/1024/1024
        backbone = tf.Dinov2Config(hidden_size=1024, num_hidden_layers=24, num_attention_heads=16,
                                   intermediate_size=4096, patch_size=14, image_size=518,
                                   out_indices=[5, 12, 18, 24], reshape_hidden_states=False, apply_layernorm=True)
        cfg = tf.DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=1024,
                                     neck_hidden_sizes=[256, 512, 1024, 1024], fusion_hidden_size=256,
                                     head_hidden_size=32, depth_estimation_type="metric", max_depth=10)
    tf.DepthAnythingForDepthEstimation(cfg).save_pretrained(out_dir)
    return out_dir


def make_batch(width: int, height: int, grid: tuple[int, int, int], device: torch.device) -> dict:
    """One random batch (B = 1) with every key ISO and its losses read; geometry of a NYU-like camera."""
    k = NYU_K.copy()
    k[0] *= width / 640
    k[1] *= height / 480
    pose = np.eye(4, dtype=np.float32)
    origin = np.array([-2.4, -1.44, 0.2])
    proj = vox2pix(pose, k, origin, image_size=(width, height))

    def stored(a: np.ndarray) -> np.ndarray:  # world (X, Y, Z) -> NYU stored (X, Z, Y)
        vol = a.reshape((60, 60, 36) + a.shape[1:])
        return np.ascontiguousarray(np.swapaxes(vol, 1, 2)).reshape(a.shape)

    rng = np.random.default_rng(0)
    target = rng.integers(0, 12, size=(1, *grid))
    target[:, :, :, :5] = 255
    size_1_16 = tuple((s + 3) // 4 for s in grid)
    n16 = int(np.prod(size_1_16))
    m = int(np.prod([s // 2 for s in size_1_16]))
    batch = {
        "frame_id": ["bench"],
        "img": torch.randn(1, 3, height, width),
        "raw_img": torch.from_numpy(rng.integers(0, 256, (1, height, width, 3), dtype=np.uint8)),
        "depth": torch.from_numpy(rng.uniform(0.5, 8.0, (1, height, width)).astype(np.float32)),
        "cam_k": torch.from_numpy(k).float()[None],
        "cam_pose": torch.from_numpy(pose)[None],
        "vox_origin": torch.from_numpy(origin).float()[None],
        "projected_pix": torch.from_numpy(stored(proj.projected_pix))[None],
        "fov_mask": torch.from_numpy(stored(proj.fov_mask))[None],
        "pix_z": torch.from_numpy(stored(proj.pix_z))[None],
        "target": torch.from_numpy(target),
        "cp_matrix": torch.from_numpy(rng.integers(0, 2, (1, 4, n16, m), dtype=np.uint8)),
        "frustum_index": torch.from_numpy(rng.integers(-1, 64, (1, *grid))),
        "frustum_dists": torch.from_numpy(rng.uniform(0, 50, (1, 64, 12)).astype(np.float32)),
    }
    return {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tiny", action="store_true", help="tiny model and image, CPU allowed (a smoke run)")
    parser.add_argument("--device", default=None, help="cuda (default when available) or cpu")
    parser.add_argument("--steps", type=int, default=None, help="timed steps (default 5, tiny 2)")
    parser.add_argument("--warmup", type=int, default=None, help="untimed steps first (default 2, tiny 1)")
    parser.add_argument("--depth-model-dir", type=Path, default=None,
                        help="a local Depth-Anything metric model directory (default: random ViT-L)")
    args = parser.parse_args(argv)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    steps = args.steps if args.steps is not None else (2 if args.tiny else 5)
    warmup = args.warmup if args.warmup is not None else (1 if args.tiny else 2)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
        torch.set_float32_matmul_precision("high")  # as the official train_iso.py
    grid = (60, 36, 60)
    width, height = (64, 48) if args.tiny else (640, 480)
    with tempfile.TemporaryDirectory() as tmp:
        model_dir = args.depth_model_dir or random_depth_anything(Path(tmp) / "depth-anything", args.tiny)
        if args.tiny:
            cfg = ISOConfig(encoder="efficientnet_b0", decoder_features=64, feature=8, depthnet_mid=16,
                            head_dilations=(1,), crp_dilations=(1,), depth_model_dir=model_dir)
        else:
            cfg = ISOConfig(depth_model_dir=model_dir)  # the paper preset
        torch.manual_seed(0)
        model = ISO(cfg, grid).to(device)
    n_params = sum(p.numel() for p in model.parameters())
    n_train = sum(p.numel() for p in model.parameters() if p.requires_grad)
    optimizer = torch.optim.AdamW(model.param_groups(1e-4), lr=1e-4, weight_decay=1e-4)
    batch = make_batch(width, height, grid, device)
    model.train()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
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
        peak_what = "torch.cuda.max_memory_allocated"
        name = torch.cuda.get_device_name(device)
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        peak_what = "process peak RSS"
        name = "cpu"
    print(f"ISO {'tiny' if args.tiny else 'paper'} preset, {width}x{height}, batch 1, grid {grid}, device {name}")
    print(f"parameters: {n_params:,} total, {n_train:,} trainable")
    print(f"loss (last step): {float(loss.detach()):.4f}")
    print(f"train step (forward + losses + backward + AdamW): median {statistics.median(times):.3f} s, "
          f"min {min(times):.3f} s over {len(times)} steps after {warmup} warm-up")
    print(f"peak memory: {peak:.2f} GiB ({peak_what})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
