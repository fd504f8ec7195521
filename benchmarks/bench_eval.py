"""Full-split evaluation speed and memory: an Occ-ScanNet-val-sized submission on mock ground truth.

Run: ``nice python benchmarks/bench_eval.py [--frames 19764] [--workers 2] [--dir /tmp/x]``

Writes (into a temporary folder, removed afterwards unless ``--keep``):

* mock ground truth for ``--frames`` frames of 60x60x36 (packed into one file, read with ``os.pread`` by
  :class:`occbench.testing.mocks.MockReader`; the evaluator goes through the ground-truth cache
  :mod:`occbench.datasets.cache` when it exists), under a copy of ISO's Occ-ScanNet protocol (255 -> empty,
  all 129,600 voxels scored) expecting that many frames, plus variants scoring the first 1/4 and 1/2;
* a submission of one ``.npy`` per frame in ~100-frame scene folders (``scene0000_00/00000.npy``).

Each measurement runs in a fresh process (so peak memory is that run's): a first pass warms the page cache
and builds the ground-truth cache, the second is timed. Reported per size: wall time of ``evaluate()``,
frames/s, CPU time of all its threads (``process_time``: the figure that depends least on other jobs on a
shared machine), peak RSS (VmHWM; includes file pages of the memory-mapped GT cache that the run touched) and peak
anonymous memory (RssAnon, sampled every 20 ms: the evaluator's own allocations).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from occbench.testing.mocks import MockBenchmark

CHILD_FLAG = "--child"


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return -1


def child(root: str, pred: str, protocol: str, workers: int) -> None:
    """One evaluation in this process; prints a JSON line with time and memory."""
    from occbench.datasets import DatasetInfo, register_dataset
    from occbench.evaluation.score import evaluate

    register_dataset(DatasetInfo("bench-occscannet", "occbench.testing.mocks:MockReader", protocol, (protocol,),
                                 "OCCBENCH_BENCH_ROOT"), protocol_files=[protocol], replace=True)
    peak_anon = [0]
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            peak_anon[0] = max(peak_anon[0], _status_kib("RssAnon"))
            stop.wait(0.02)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.perf_counter()
    c0 = time.process_time()
    [result] = evaluate(pred, split="val", dataset="bench-occscannet", data_root=root, protocols=protocol,
                        workers=workers, partial=True)
    seconds = time.perf_counter() - t0
    cpu_seconds = time.process_time() - c0
    stop.set()
    sampler.join()
    print(json.dumps({"seconds": seconds, "cpu_seconds": cpu_seconds, "n_frames": result["n_frames"], "vmhwm_mib": _status_kib("VmHWM") / 1024,
                      "peak_anon_mib": peak_anon[0] / 1024, "miou": result["miou"],
                      "voxels_scored": result["voxels_scored"]}))


def run_child(root: Path, pred: Path, protocol: str, workers: int) -> dict[str, float]:
    env = {**os.environ, "OCCBENCH_CACHE": str(root.parent / "cache")}
    proc = subprocess.run([sys.executable, __file__, CHILD_FLAG, str(root), str(pred), protocol, str(workers)],
                          capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"child failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def write_protocol(root: Path, name: str, n_frames: int, head: int | None) -> str:
    """A copy of the shipped ``occscannet`` protocol for the mock dataset, expecting ``n_frames``."""
    from occbench.protocols import load_protocol

    raw = dict(load_protocol("occscannet").raw)
    frames: dict[str, object] = {"kind": "list_file", "file": "val.txt"}
    if head is not None:
        frames["head"] = head
    raw.update(name=name, id=name.replace("-", "_") + "_v1", dataset="bench-occscannet",
               splits={"val": {"frames": frames, "expected_frames": n_frames}}, split_aliases={})
    path = root / "protocols" / f"{name}.json"
    path.write_text(json.dumps(raw, indent=2))
    return str(path)


def write_data(work: Path, n_frames: int) -> tuple[MockBenchmark, list[str], Path]:
    """Mock GT (packed, 64 distinct grids cycled) and one .npy prediction per frame in scene folders."""
    from occbench.testing.mocks import make_mock_benchmark, mock_target

    bench = make_mock_benchmark(work / "gt", "occscannet", n_frames=n_frames, split="val", packed=True,
                                scenes=max(1, n_frames // 100), distinct_targets=64)
    ids = bench.frame_ids["val"]
    rng = np.random.default_rng(0)
    pool = []
    for seed in range(64):  # the same seeds make_mock_benchmark cycles through
        gt = mock_target("occscannet", seed)
        p = np.where(gt == 255, 0, gt).astype(np.uint8)
        flip = rng.random(p.shape) < 0.2
        p[flip] = rng.integers(0, 12, int(flip.sum()), dtype=np.uint8)
        pool.append(p)
    pred_dir = work / "pred"
    for i, fid in enumerate(ids):
        path = pred_dir / f"{fid}.npy"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, pool[i % 64])  # bench setup: plain writes (the SubmissionWriter fsyncs each file)
    return bench, ids, pred_dir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=19764, help="split size (Occ-ScanNet val: 19,764)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--dir", type=Path, default=None, help="work folder (default: a new temporary one)")
    parser.add_argument("--keep", action="store_true", help="keep the written data")
    parser.add_argument("--reuse", action="store_true", help="reuse data kept in --dir by an earlier --keep run")
    args = parser.parse_args()

    work = args.dir or Path(tempfile.mkdtemp(prefix="occbench-bench-eval-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        t0 = time.perf_counter()
        if args.reuse:
            ids = (work / "gt" / "val.txt").read_text().split()
            bench = MockBenchmark(work / "gt", "bench-occscannet", "occscannet", (), {"val": ids})
            pred_dir = work / "pred"
        else:
            bench, ids, pred_dir = write_data(work, args.frames)
        print(f"{len(ids)} GT frames and {len(ids)} prediction files ({len(ids) * 129600 / 1e9:.2f} GB each), "
              f"{'reused' if args.reuse else 'written'} in {time.perf_counter() - t0:.1f} s under {work}")
        load_before = f"{os.getloadavg()[0]:.2f}"
        sizes = [(len(ids) // 4, "1/4"), (len(ids) // 2, "1/2"), (len(ids), "full")]
        rows = []
        for n, label in sizes:
            proto = write_protocol(bench.root, f"bench-occscannet-{n}", n, None if n == len(ids) else n)
            warm = run_child(bench.root, pred_dir, proto, args.workers)  # page cache + GT cache
            timed = run_child(bench.root, pred_dir, proto, args.workers)
            rows.append((label, n, warm, timed))
            print(f"{label:>4} ({n:6d} frames): first pass {warm['seconds']:6.2f} s, warm pass {timed['seconds']:6.2f} s "
                  f"wall ({n / timed['seconds']:5.0f} frames/s), {timed['cpu_seconds']:6.2f} s CPU (all threads); "
                  f"peak RSS {timed['vmhwm_mib']:7.1f} MiB, peak anonymous {timed['peak_anon_mib']:6.1f} MiB",
                  flush=True)
        full = rows[-1][3]
        print(f"\nfull split: {full['n_frames']} frames, {full['voxels_scored']:,} voxels scored, warm evaluation "
              f"{full['seconds']:.2f} s wall / {full['cpu_seconds']:.2f} s CPU with --workers {args.workers} "
              f"(target <= 10 s wall: {'met' if full['seconds'] <= 10 else 'NOT met'}); load average before/after: "
              f"{load_before} / {os.getloadavg()[0]:.2f}")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == CHILD_FLAG:
        child(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]))
    else:
        main()
