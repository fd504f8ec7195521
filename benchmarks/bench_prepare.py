"""Benchmark: NYUv2 preparation (``occbench data prepare nyuv2``) vs a faithful per-block loop, and the
ground-truth cache on an Occ-ScanNet-sized split.

Run: ``nice python benchmarks/bench_prepare.py [--nyu-frames 654] [--cache-frames 19764]``

1. Downsampling: ``downsample_labels`` (numba) and its numpy path vs ``downsample_labels_reference``, a
   per-block Python loop that follows MonoScene's ``_downsample_label`` step by step, on the real NYU
   frame when present (else a structured random volume); outputs must be identical.
2. Whole-frame preparation (decode .bin, 36->11 map, x4 and x16) per frame, reference vs occbench.
3. ``prepare_nyuv2`` end to end (files written) and the ground-truth cache on 654 raw NYU frames (copies
   of the real one): cold vs warm pass.
4. Ground-truth cache: cold pass (pack) and warm pass (memory-map + checksum check) over N (60, 60, 36) frames
   read by an Occ-ScanNet reader from real pickles on disk.
Figures are printed; ratios are measured inside one run.
"""

from __future__ import annotations

import argparse
import pickle
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

#: the real NYUv2 frame of the test data (tests/data/reference/real-samples/README.md)
REAL_NYU_BIN = (Path(__file__).resolve().parents[1] / "tests" / "data" / "reference" / "real-samples" / "nyuv2"
                / "NYUtest" / "NYU0001_0000.bin")


def downsample_labels_reference(labels: np.ndarray, ds: int) -> np.ndarray:
    """MonoScene ``_downsample_label`` as written: one Python iteration per block, flat index with x
    fastest (``z = i // s01``, ``y = (i - z*s01) // sx``, ``x = i - z*s01 - y*sx``), numpy counts per block.
    """
    sx, sy, sz = (s // ds for s in labels.shape)
    out = np.zeros((sx, sy, sz), dtype=np.uint8)
    empty_t = 0.95 * ds**3
    s01 = sx * sy
    for i in range(sx * sy * sz):
        z = i // s01
        y = (i - z * s01) // sx
        x = i - z * s01 - y * sx
        block = labels[x * ds:(x + 1) * ds, y * ds:(y + 1) * ds, z * ds:(z + 1) * ds].flatten()
        zero_count_0 = np.array(np.where(block == 0)).size
        zero_count_255 = np.array(np.where(block == 255)).size
        if zero_count_0 + zero_count_255 > empty_t:
            out[x, y, z] = 0 if zero_count_0 > zero_count_255 else 255
        else:
            semantic = block[np.where(np.logical_and(block > 0, block < 255))]
            out[x, y, z] = np.argmax(np.bincount(semantic))
    return out


def _best_of(fn, repeats: int) -> float:
    """Best wall-clock seconds of ``repeats`` calls (the least disturbed by other jobs)."""
    return _best_of_both(fn, repeats)[0]


def _best_of_both(fn, repeats: int) -> tuple[float, float]:
    """Best wall-clock and best CPU seconds (``process_time``: this process only) of ``repeats`` calls."""
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        best_wall = min(best_wall, time.perf_counter() - t)
        best_cpu = min(best_cpu, time.process_time() - c)
    return best_wall, best_cpu


def bench_downsample() -> None:
    from occbench.datasets import formats
    from occbench.labels import nyu36_to_11_table

    real = REAL_NYU_BIN
    if real.is_file():
        _, _, raw = formats.decode_sscnet_bin(real.read_bytes(), str(real))
        source = "real NYU0001_0000"
    else:
        rng = np.random.default_rng(0)
        raw = np.repeat(rng.integers(0, 37, (60, 36, 60)).astype(np.uint8), 4, 0).repeat(4, 1).repeat(4, 2)
        source = "structured random"
    mapped = nyu36_to_11_table()[raw]
    formats.downsample_labels(mapped, 4)  # jit warm-up (cached on disk after the first run)
    print(f"## downsampling 240x144x240 ({source})")
    for ds in (4, 16):
        t_ref = _best_of(lambda: downsample_labels_reference(mapped, ds), 2)
        ref = downsample_labels_reference(mapped, ds)
        t_fast = _best_of(lambda: formats.downsample_labels(mapped, ds), 5)
        t_np = _best_of(lambda: formats._downsample_labels_numpy(mapped, ds), 3)
        same = np.array_equal(formats.downsample_labels(mapped, ds), ref) and np.array_equal(
            formats._downsample_labels_numpy(mapped, ds), ref)
        print(f"x{ds}: reference loop {t_ref * 1e3:9.1f} ms | occbench (numba) {t_fast * 1e3:7.2f} ms "
              f"({t_ref / t_fast:6.0f}x) | numpy path {t_np * 1e3:7.1f} ms ({t_ref / t_np:5.1f}x) | identical: {same}")

    def prepare_reference() -> None:
        # MonoScene's path: expand the runs, map every voxel through seg_class_map, loop over blocks
        _, _, r = formats.decode_sscnet_bin(real.read_bytes(), str(real))
        m = nyu36_to_11_table()[r]
        downsample_labels_reference(m, 4)
        downsample_labels_reference(m, 16)

    if real.is_file():
        from occbench.datasets.nyuv2 import monoscene_pickle, targets_from_bin

        def prepare_fast() -> None:  # occbench's prepare path for one frame (without the file write)
            monoscene_pickle(real.stem, targets_from_bin(real))

        t_ref, c_ref = _best_of_both(prepare_reference, 3)
        t_fast, c_fast = _best_of_both(prepare_fast, 10)
        print(f"whole frame (read .bin + decode + 36->11 map + x4 + x16 + pickle): reference {t_ref * 1e3:.0f} ms, "
              f"occbench {t_fast * 1e3:.1f} ms -> {t_ref / t_fast:.0f}x wall-clock; CPU time {c_ref * 1e3:.0f} vs "
              f"{c_fast * 1e3:.1f} ms -> {c_ref / c_fast:.0f}x; for 1,449 frames: {1449 * t_ref / 60:.1f} min vs "
              f"{1449 * t_fast:.1f} s")


def bench_nyu_cache(n_frames: int) -> None:
    """Ground-truth cache on raw NYU .bin frames (each load decodes and downsamples)."""
    from occbench.datasets.cache import iter_targets
    from occbench.datasets.nyuv2 import NYUv2Reader
    from occbench.protocols import SplitSpec

    real = REAL_NYU_BIN
    if not real.is_file():
        return
    work = Path(tempfile.mkdtemp(prefix="occbench-bench-nyu-"))
    try:
        (work / "NYUtest").mkdir()
        data = real.read_bytes()
        for i in range(n_frames):
            (work / "NYUtest" / f"NYU{i:04d}_0000.bin").write_bytes(data)
        reader = NYUv2Reader(work)
        ids = reader.frame_ids(SplitSpec("test", {"kind": "directory", "dir": "NYUtest"}, None))
        cache = work / "cache"
        t = time.perf_counter()
        list(iter_targets(reader, ids, cache_dir=cache))
        cold = time.perf_counter() - t
        t = time.perf_counter()
        list(iter_targets(reader, ids, cache_dir=cache))
        warm = time.perf_counter() - t
        from occbench.datasets.nyuv2 import prepare_nyuv2

        t = time.perf_counter()
        summary = prepare_nyuv2(work, work / "prepared")
        prep = time.perf_counter() - t
        print(f"\n## prepare_nyuv2 (occbench data prepare nyuv2) on {n_frames} raw frames: {prep:.2f} s "
              f"({prep / n_frames * 1e3:.1f} ms/frame, {sum(summary.written.values())} pickles written)")
        print(f"\n## ground-truth cache, {n_frames} raw NYU .bin frames (copies of the real one)")
        print(f"cold pass (decode + x4 + pack): {cold:.2f} s ({cold / n_frames * 1e3:.1f} ms/frame) | "
              f"warm pass: {warm * 1e3:.0f} ms ({cold / warm:.0f}x faster)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


def bench_cache(n_frames: int) -> None:
    from occbench.datasets.cache import iter_targets
    from occbench.datasets.occscannet import OccScanNetReader
    from occbench.protocols import SplitSpec

    work = Path(tempfile.mkdtemp(prefix="occbench-bench-cache-"))
    try:
        rng = np.random.default_rng(0)
        base = rng.choice(np.array([0, 0, 0, 255, 1, 2, 3, 11], np.uint8), size=(60, 60, 36))
        t16 = base[::4, ::4, ::4].copy()
        lines = []
        t = time.perf_counter()
        for i in range(n_frames):
            scene, frame = f"scene{i // 30:04d}_00", f"{i % 30:05d}"
            folder = work / "gathered_data" / scene
            folder.mkdir(parents=True, exist_ok=True)
            target = np.roll(base, i, axis=0)
            record = {"cam_pose": np.eye(4), "intrinsic": np.eye(4), "voxel_origin": np.zeros(3),
                      "target_1_4": target, "target_1_16": t16, "img": "x", "depth_gt": "y"}
            (folder / f"{frame}.pkl").write_bytes(pickle.dumps(record, protocol=4))
            lines.append(f"gathered_data/{scene}/{frame}.pkl\n")
        (work / "val_subscenes.txt").write_text("".join(lines))
        print(f"\n## ground-truth cache, {n_frames} frames of (60, 60, 36) (wrote pickles in "
              f"{time.perf_counter() - t:.1f} s)")
        reader = OccScanNetReader(work)
        ids = reader.frame_ids(SplitSpec("val", {"kind": "list_file", "file": "val_subscenes.txt"}, None))
        cache = work / "cache"

        def stream() -> int:
            total = 0
            for _, tgt in iter_targets(reader, ids, cache_dir=cache):
                total += int(tgt[0, 0, 0])  # touch each target
            return total

        t = time.perf_counter()
        stream()
        cold = time.perf_counter() - t
        t = time.perf_counter()
        stream()
        warm = time.perf_counter() - t
        t = time.perf_counter()
        for fid in ids:
            reader.load_target(fid)
        direct = time.perf_counter() - t
        print(f"cold pass (read pickles + pack): {cold:.2f} s | warm pass (mmap + checksum): {warm:.2f} s | "
              f"no cache (safe_pickle per frame): {direct:.2f} s -> warm is {direct / warm:.1f}x faster")
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--cache-frames", type=int, default=19764, help="frames in the cache benchmark")
    parser.add_argument("--nyu-frames", type=int, default=654, help="raw NYU frames in the NYU cache benchmark")
    parser.add_argument("--skip-cache", action="store_true", help="skip the Occ-ScanNet-sized cache benchmark")
    args = parser.parse_args(argv)
    bench_downsample()
    bench_nyu_cache(args.nyu_frames)
    if not args.skip_cache:
        bench_cache(args.cache_frames)


if __name__ == "__main__":
    sys.exit(main())
