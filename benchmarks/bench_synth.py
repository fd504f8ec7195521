"""Speed of the synthetic benchmark generator (target: >= 10 frames/s at 640x480 on the 2-core dev box).

Measures, for the same frames in one run: the ray cast alone (RGB + depth + class map), the label volume
(0.02 m fill + x4/x16 block rule), the file encoders (JPEG, 16-bit PNG, pickle / SSCNet .bin) and the
whole ``generate_dataset`` per frame, for both formats.

    nice python benchmarks/bench_synth.py [--frames 40]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from occbench.datasets.formats import encode_depth_png_values, encode_sscnet_bin
from occbench.synth.generator import (
    OCCSCANNET_CAM_K,
    SynthConfig,
    depth_mm,
    encode_jpeg,
    encode_png16,
    generate_dataset,
    occscannet_pickle,
    scene_rng,
    synth_scene_frames,
)
from occbench.synth.layout import generate_scene, sample_cameras
from occbench.synth.raycast import render
from occbench.synth.voxelize import raw_fine_grid, targets_from_fine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40, help="frames per measurement")
    args = parser.parse_args()
    n_scenes = max(1, args.frames // 5)

    # warm up the numba kernels (compiled or loaded from cache) outside the timings
    synth_scene_frames(0, 0, 1, OCCSCANNET_CAM_K)

    scenes = []
    for s in range(n_scenes):
        rng = scene_rng(123, s)
        scene, footprints = generate_scene(rng)
        scenes.append((scene, sample_cameras(rng, scene, footprints, 5, OCCSCANNET_CAM_K)))
    views = [(sc, cam) for sc, cams in scenes for cam in cams]

    t0, c0 = time.perf_counter(), time.process_time()
    rendered = [render(sc, cam.cam_pose, OCCSCANNET_CAM_K) for sc, cam in views]
    t_render = (time.perf_counter() - t0) / len(views)
    c_render = (time.process_time() - c0) / len(views)

    t0, c0 = time.perf_counter(), time.process_time()
    labels = [targets_from_fine(raw_fine_grid(sc, cam.voxel_origin, classes=True), mapped=True) for sc, cam in views]
    t_labels = (time.perf_counter() - t0) / len(views)
    c_labels = (time.process_time() - c0) / len(views)

    t0 = time.perf_counter()
    for (rgb, depth, _), _lab in zip(rendered, labels):
        encode_jpeg(rgb)
        encode_png16(depth_mm(depth))
    t_encode = (time.perf_counter() - t0) / len(views)

    _, frames = synth_scene_frames(123, 0, 3, OCCSCANNET_CAM_K, keep_raw=True)
    t0 = time.perf_counter()
    for f in frames:
        occscannet_pickle(f, "scene0000_00", "00000")
    t_pickle = (time.perf_counter() - t0) / len(frames)
    t0 = time.perf_counter()
    for f in frames:
        encode_sscnet_bin(f.camera.voxel_origin, f.camera.cam_pose, np.ascontiguousarray(f.raw_fine.transpose(0, 2, 1)))
        encode_png16(encode_depth_png_values(f.depth))
    t_nyu_files = (time.perf_counter() - t0) / len(frames)

    results = {}
    tmp = Path(tempfile.mkdtemp(prefix="bench_synth_"))
    try:
        for fmt, scenes_n, views_n in (("occscannet", n_scenes, 5), ("nyuv2", n_scenes * 5, 1)):
            c0 = time.process_time()
            summary = generate_dataset(SynthConfig(fmt, scenes_n, views_n, 7), tmp / fmt)
            n = sum(summary.frames.values())
            results[fmt] = (n, summary.seconds, time.process_time() - c0)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"frames per measurement: {len(views)} (640x480); load average {load:.1f} on {os.cpu_count()} cores")
    print("wall-clock figures depend on the other processes; CPU time (process_time) is this process alone")
    print(f"ray cast (RGB + depth + classes): {1000 * t_render:7.1f} ms/frame wall ({1 / t_render:6.1f} frames/s), "
          f"{1000 * c_render:6.1f} ms CPU ({1 / c_render:6.1f} frames/CPU-s)")
    print(f"labels (0.02 m fill + x4/x16):     {1000 * t_labels:7.1f} ms/frame wall ({1 / t_labels:6.1f} frames/s), "
          f"{1000 * c_labels:6.1f} ms CPU ({1 / c_labels:6.1f} frames/CPU-s)")
    print(f"render + labels:                   {1000 * (t_render + t_labels):7.1f} ms/frame wall "
          f"({1 / (t_render + t_labels):6.1f} frames/s), {1 / (c_render + c_labels):6.1f} frames/CPU-s")
    print(f"JPEG + 16-bit PNG encode:          {1000 * t_encode:7.1f} ms/frame")
    print(f"Occ-ScanNet pickle:                {1000 * t_pickle:7.1f} ms/frame")
    print(f"NYU .bin RLE + rotated PNG:        {1000 * t_nyu_files:7.1f} ms/frame")
    for fmt, (n, sec, cpu) in results.items():
        print(f"generate_dataset {fmt:<10} end to end: {n} frames in {sec:.2f} s = {n / sec:6.1f} frames/s wall, "
              f"{n / cpu:6.1f} frames/CPU-s (includes rejected camera draws and file writes)")


if __name__ == "__main__":
    main()
