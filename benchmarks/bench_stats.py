"""Speed of occbench.stats and occbench.evaluation.breakdowns on Occ-ScanNet-sized inputs (prints measured figures).

Run: ``nice python benchmarks/bench_stats.py [--frames 20000] [--scenes 681] [--resamples 10000]``

* scene bootstrap CI of mIoU/IoU/P/R/per-class IoU: ``bootstrap_ci`` vs a per-resample reference loop
  (``scores_from_confusion`` on ``counts @ scene_cms``), the ratio measured in this run;
* paired comparison (bootstrap and permutation) of two results on the same frames;
* breakdown cost per frame (projection + visibility + distance + three group histograms) next to the
  plain confusion matrix of the same frame.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from occbench.evaluation.breakdowns import BreakdownAccumulator
from occbench.datasets.base import Frame
from occbench.geometry import vox2pix
from occbench.metrics import confusion_matrix, scores_from_confusion
from occbench.protocols import load_protocol
from occbench.results import encode_frame_confusions, scores_dict
from occbench.stats import (
    _bootstrap_counts,
    bootstrap_ci,
    compare_results,
    frame_bootstrap_ci,
    scene_confusions,
)


def fake_frames(rng: np.random.Generator, scene_index: np.ndarray, quality: float) -> np.ndarray:
    """(n, 12, 12) matrices with Occ-ScanNet-like totals (129,600 voxels, 60 % empty GT).

    Accuracy varies by scene (normal, sd 0.1 around ``quality``) so that scenes differ as real rooms do.
    """
    n_frames = len(scene_index)
    scene_quality = np.clip(quality + rng.normal(0, 0.1, size=scene_index.max() + 1), 0.05, 0.99)
    gt = rng.multinomial(129_600, [0.6] + [0.4 / 11] * 11, size=n_frames)
    correct = rng.binomial(gt, scene_quality[scene_index][:, None])
    cms = np.zeros((n_frames, 12, 12), dtype=np.int64)
    idx = np.arange(12)
    cms[:, idx, idx] = correct
    wrong = gt - correct
    spread = rng.multinomial(1000, [1 / 12] * 12, size=(n_frames, 12)) / 1000.0
    cms += np.floor(wrong[:, :, None] * spread).astype(np.int64)
    return cms


def timed(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


class BenchReader:
    """A reader serving one synthetic camera + depth map for every frame."""

    stored_axis_order = ("x", "y", "z")

    def __init__(self) -> None:
        self.depth = np.full((480, 640), 2.5, dtype=np.float32)
        self.depth[:, 400:] = 0.0
        pose = np.eye(4, dtype=np.float32)
        pose[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=np.float32)  # look along +Y
        pose[:3, 3] = [0.0, -0.2, 1.4]
        self.pose = pose

    def load_frame(self, frame_id: str, *, with_image: bool = True) -> Frame:
        return Frame(frame_id=frame_id, scene_id=frame_id.split("/")[0], image=None, depth=self.depth,
                     cam_k=np.array([[577.6, 0, 320], [0, 577.6, 240], [0, 0, 1]]), cam_pose=self.pose,
                     voxel_origin=np.array([-2.4, 0.0, 0.0]), target=np.zeros((60, 60, 36), np.uint8),
                     target_1_16=None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--scenes", type=int, default=681)
    parser.add_argument("--resamples", type=int, default=10_000)
    parser.add_argument("--breakdown-frames", type=int, default=50)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    scene_index = (np.arange(args.frames) * args.scenes) // args.frames
    scene_ids = [f"scene{s:04d}_00" for s in scene_index]
    cms_a = fake_frames(rng, scene_index, 0.75)
    cms_b = fake_frames(rng, scene_index, 0.74)
    print(f"inputs: {args.frames} frames in {args.scenes} scenes, {args.resamples} resamples")

    t_ci, ci = timed(lambda: bootstrap_ci(cms_a, scene_ids, n_resamples=args.resamples, seed=0))
    print(f"bootstrap_ci: {t_ci:.3f} s  (miou CI [{100 * ci['miou'][0]:.2f}, {100 * ci['miou'][1]:.2f}])")

    t_fr, fr = timed(lambda: frame_bootstrap_ci(cms_a, n_resamples=args.resamples, seed=0), repeat=1)
    w_scene, w_frame = ci["miou"][1] - ci["miou"][0], fr["miou"][1] - fr["miou"][0]
    print(f"frame bootstrap (naive, for contrast): {t_fr:.3f} s; mIoU CI width scene {100 * w_scene:.2f} vs "
          f"frame {100 * w_frame:.2f} points ({w_scene / w_frame:.1f}x wider by scene)")

    # reference: one scores_from_confusion call per resample, on the same resample draws
    n_ref = min(500, args.resamples)
    _, scene_cms = scene_confusions(cms_a, scene_ids)
    flat = scene_cms.reshape(len(scene_cms), -1).astype(np.float64)

    def reference() -> None:
        for counts in _bootstrap_counts(np.random.default_rng(0), n_ref, len(scene_cms)):
            for row in counts:
                scores_from_confusion((row @ flat).astype(np.int64).reshape(12, 12))

    t_ref, _ = timed(reference, repeat=1)
    t_ref_full = t_ref * args.resamples / n_ref
    print(f"per-resample loop (scores_from_confusion), {n_ref} resamples: {t_ref:.3f} s "
          f"-> {t_ref_full:.2f} s for {args.resamples}; vectorised is {t_ref_full / t_ci:.1f}x faster")

    proto = load_protocol("occscannet")
    frame_ids = [f"{s}/{i:05d}" for i, s in enumerate(scene_ids)]

    def result(cms: np.ndarray) -> dict:
        return {"protocol": {**proto.summary(), "fingerprint": proto.fingerprint(frame_ids)},
                "per_frame": {"frame_ids": frame_ids, "scene_ids": scene_ids,
                              "confusion": encode_frame_confusions(cms)},
                **scores_dict(cms.sum(axis=0))}

    a, b = result(cms_a), result(cms_b)
    for method in ("bootstrap", "permutation"):
        t_cmp, cmp = timed(lambda m=method: compare_results(a, b, n_resamples=args.resamples, method=m), repeat=1)
        print(f"compare_results ({method}): {t_cmp:.3f} s  (delta mIoU {100 * cmp['miou']['delta']:+.2f}, "
              f"p = {cmp['miou']['p_value']:.4f})")

    reader = BenchReader()
    acc = BreakdownAccumulator(proto, reader)
    gt = rng.integers(0, 12, size=(60, 60, 36)).astype(np.uint8)
    pred = np.where(rng.random(gt.shape) < 0.7, gt, 0).astype(np.uint8)
    confusion_matrix(pred, gt)  # compile the kernel outside the timing
    acc.add("warm/0", pred, gt)
    t0 = time.perf_counter()
    for i in range(args.breakdown_frames):
        acc.add(f"scene{i:04d}_00/00000", pred, gt)
    t_bd = (time.perf_counter() - t0) / args.breakdown_frames
    t0 = time.perf_counter()
    for _ in range(args.breakdown_frames):
        confusion_matrix(pred, gt)
    t_cm = (time.perf_counter() - t0) / args.breakdown_frames
    frame = reader.load_frame("x/0")
    t0 = time.perf_counter()
    for _ in range(args.breakdown_frames):
        vox2pix(frame.cam_pose, frame.cam_k, frame.voxel_origin)
    t_proj = (time.perf_counter() - t0) / args.breakdown_frames
    print(f"breakdown per frame: {1e3 * t_bd:.2f} ms, of which occbench.geometry.vox2pix {1e3 * t_proj:.2f} ms "
          f"(confusion matrix alone {1e3 * t_cm:.3f} ms; breakdown/confusion {t_bd / t_cm:.0f}x); "
          f"{args.frames} frames -> {t_bd * args.frames:.0f} s")
    t_dict, _ = timed(acc.to_dict)
    print(f"breakdown to_dict ({len(acc.scene_cms)} scenes): {1e3 * t_dict:.1f} ms")


if __name__ == "__main__":
    main()
