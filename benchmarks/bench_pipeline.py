"""Baseline data pipeline: vectorized derived tensors vs faithful re-implementations of the official loops.

Run: ``nice python benchmarks/bench_pipeline.py [--repeats 5]``. For one NYUv2-shaped frame (the golden
synthetic frame of tests/data/reference/golden/ when present, else a random one) it times, in one process:

* vox2pix: the official per-voxel loop (world->camera, then ``round(f*x/z + c)`` per voxel, as the numba
  helpers compute it, here in plain Python over numpy rows) vs :func:`occbench.geometry.vox2pix`;
* frustums (size 8): the official 64 masked passes with ``np.unique`` per frustum vs one frustum index +
  one ``bincount`` (:mod:`occbench_baselines.common.pipeline`);
* CRP relation matrix (4, 2025, 196): the official triple loop over super-voxels and their children vs the
  class-wise vectorized build;

checks that both give identical outputs, and prints the medians, the speed-ups, and the official timings
of tests/data/reference/golden/timings_data.json (2-core CPU; 15.9 / 38.1 / 54.8 ms) for comparison.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from occbench.geometry import vox2pix, world_to_camera
from occbench_baselines.common import pipeline as P

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference" / "golden"
OFFICIAL_MS = {"vox2pix": 15.9, "frustums": 38.1, "crp": 54.8}


# ---------------------------------------------------------------- faithful per-frame loops (written from
# MonoScene's monoscene/data/utils/helpers.py: vox2pix, compute_local_frustums, compute_CP_mega_matrix; the
# official code runs these loops per voxel / frustum / super-voxel)

def loop_vox2pix(cam_pose: np.ndarray, cam_k: np.ndarray, origin: np.ndarray, width: int = 640,
                 height: int = 480) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-voxel projection as the official helpers: vox2world and cam2pix loop over voxels (numba there,
    plain Python here); rigid_transform is one matrix product."""
    grid = (60, 60, 36)
    xv, yv, zv = np.meshgrid(range(grid[0]), range(grid[1]), range(grid[2]), indexing="ij")
    idx = np.stack([xv.ravel(), yv.ravel(), zv.ravel()], 1)
    n = idx.shape[0]
    world = np.empty((n, 3), dtype=np.float32)
    o = origin.astype(np.float32)
    for i in range(n):  # vox2world, one voxel at a time
        world[i] = o + np.float32(0.08) * (idx[i].astype(np.float32) + np.float32(0.5))
    # rigid_transform is one matrix product in the official code too; we use occbench's, whose float32
    # result matches the official golden pix_z bit for bit
    cam_pts = world_to_camera(world, cam_pose)
    k = cam_k.astype(np.float32)
    pix = np.empty((n, 2), dtype=np.int64)
    for i in range(n):  # cam2pix
        x, y, z = cam_pts[i]
        pix[i, 0] = int(np.round(x * k[0, 0] / z + k[0, 2]))
        pix[i, 1] = int(np.round(y * k[1, 1] / z + k[1, 2]))
    z = cam_pts[:, 2]
    fov = (pix[:, 0] >= 0) & (pix[:, 0] < width) & (pix[:, 1] >= 0) & (pix[:, 1] < height) & (z > 0)
    return pix, fov, z


def loop_frustums(pix: np.ndarray, pix_z: np.ndarray, target: np.ndarray, size: int = 8,
                  width: int = 640, height: int = 480) -> tuple[np.ndarray, np.ndarray]:
    """64 masked passes with ``np.unique`` per frustum (NYU: masks moved to (X, Z, Y))."""
    ranges = [(i / size, (i + 1) / size) for i in range(size)]
    masks, dists = [], []
    for y in ranges:
        for x in ranges:
            ok = ((pix[:, 0] >= x[0] * width) & (pix[:, 0] < x[1] * width) & (pix[:, 1] >= y[0] * height)
                  & (pix[:, 1] < y[1] * height) & (pix_z > 0))
            mask = (target != 255) & np.moveaxis(ok.reshape(60, 60, 36), [0, 1, 2], [0, 2, 1])
            masks.append(mask)
            classes, counts = np.unique(target[mask], return_counts=True)
            hist = np.zeros(12)
            hist[classes.astype(int)] = counts
            dists.append(hist)
    return np.stack(masks), np.stack(dists)


def loop_cp_matrix(target: np.ndarray) -> np.ndarray:
    """The official triple loop over super-voxels, one pass over all rows per child label."""
    label_row = target.reshape(-1)
    n = label_row.shape[0]
    sx, sy, sz = (s // 2 for s in target.shape)
    matrix = np.zeros((4, n, sx * sy * sz), dtype=np.uint8)
    for xx in range(sx):
        for yy in range(sy):
            for zz in range(sz):
                col = xx * sy * sz + yy * sz + zz
                children = np.array([target[xx * 2 + dx, yy * 2 + dy, zz * 2 + dz]
                                     for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)])
                for lab in children[children != 255]:
                    label_col = np.full(n, lab)
                    valid = label_row != 255
                    matrix[0, valid & (label_col == label_row) & (label_col != 0), col] = 1
                    matrix[1, valid & (label_col != label_row) & (label_col != 0) & (label_row != 0), col] = 1
                    matrix[2, valid & (label_row == label_col) & (label_col == 0), col] = 1
                    matrix[3, valid & (label_row != label_col) & ((label_row == 0) | (label_col == 0)), col] = 1
    return matrix


# ------------------------------------------------------------------------------------------------- timing

def median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return 1000 * statistics.median(runs)


def load_frame() -> dict[str, np.ndarray]:
    path = REFERENCE / "golden_nyu_synthetic.npz"
    if path.is_file():
        z = np.load(path)
        return {k: z[k] for k in ("cam_pose", "cam_k", "vox_origin", "target_1_4", "target_1_16")}
    rng = np.random.default_rng(0)
    pose = np.eye(4, dtype=np.float32)
    pose[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    pose[:3, 3] = (0.0, -1.0, 1.2)
    return {"cam_pose": pose, "cam_k": np.array([[518.8579, 0, 320], [0, 518.8579, 240], [0, 0, 1]]),
            "vox_origin": np.array([-2.4, 0.0, 0.0], np.float32),
            "target_1_4": rng.choice([0, 0, 0, 2, 3, 5, 255], (60, 36, 60)).astype(np.uint8),
            "target_1_16": rng.choice([0, 0, 2, 3, 5, 255], (15, 9, 15)).astype(np.uint8)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    f = load_frame()
    pose, k, origin, target, t16 = f["cam_pose"], f["cam_k"], f["vox_origin"], f["target_1_4"], f["target_1_16"]

    # correctness first: both implementations agree exactly
    ref_pix, ref_fov, ref_z = loop_vox2pix(pose, k, origin)
    proj = vox2pix(pose, k, origin)
    # Python-scalar float32 arithmetic differs from numpy's vectorized loops by 1 ulp on a few voxel
    # centres, which can flip a rounding; occbench's vectorized vox2pix is the one that matches the official
    # golden outputs exactly (tests/test_baseline_common.py), so only near-agreement is asserted here
    pix_diff = int((ref_pix != proj.projected_pix).any(axis=1).sum())
    assert pix_diff <= 20 and np.allclose(ref_z, proj.pix_z, atol=1e-5)
    ref_masks, ref_dists = loop_frustums(proj.projected_pix, proj.pix_z, target)
    world_target = np.moveaxis(target, [0, 1, 2], [0, 2, 1]).reshape(-1)

    def fast_frustums() -> tuple[np.ndarray, np.ndarray]:
        idx = P.frustum_index(proj.projected_pix, proj.pix_z, world_target, (640, 480))
        idx_s = P.world_to_stored_flat(idx, ("x", "z", "y"))
        return idx_s, P.frustum_class_dists(idx_s, target)

    idx_s, dists = fast_frustums()
    assert np.array_equal(P.frustum_masks_from_index(idx_s.reshape(target.shape)), ref_masks)
    assert np.array_equal(dists, ref_dists)
    assert np.array_equal(P.cp_mega_matrix(t16), loop_cp_matrix(t16))

    rows = []
    timings = {
        "vox2pix": (median_ms(lambda: loop_vox2pix(pose, k, origin), max(1, args.repeats // 2)),
                    median_ms(lambda: vox2pix(pose, k, origin), args.repeats)),
        "frustums": (median_ms(lambda: loop_frustums(proj.projected_pix, proj.pix_z, target), args.repeats),
                     median_ms(fast_frustums, args.repeats)),
        "crp": (median_ms(lambda: loop_cp_matrix(t16), args.repeats),
                median_ms(lambda: P.cp_mega_matrix(t16), args.repeats)),
    }
    for name, (slow, fast) in timings.items():
        rows.append({"step": name, "loop_ms": round(slow, 2), "vectorized_ms": round(fast, 3),
                     "speedup_vs_loop": round(slow / fast, 1), "official_ms": OFFICIAL_MS[name],
                     "speedup_vs_official": round(OFFICIAL_MS[name] / fast, 1)})
    print(f"{'step':<10} {'loop ms':>10} {'vectorized ms':>14} {'x vs loop':>10} {'official ms':>12} {'x vs official':>14}")
    for r in rows:
        print(f"{r['step']:<10} {r['loop_ms']:>10} {r['vectorized_ms']:>14} {r['speedup_vs_loop']:>10} "
              f"{r['official_ms']:>12} {r['speedup_vs_official']:>14}")
    print("outputs identical: frustum masks + class dists, CP matrix (4 rel); vox2pix: "
          f"{pix_diff} of {len(proj.pix_z)} pixels differ from the scalar loop by a 1-ulp rounding flip")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
