"""Single-core speed of the confusion-matrix kernel against numpy and the official per-class loop.

Run: ``nice python benchmarks/bench_metric.py [--frames 200]``

All three are measured in ONE run on the SAME uint8 arrays (structured mock frames of both grids,
60x36x60 and 60x60x36, ~10 % unknown), pinned to one core (``os.sched_setaffinity``, NUMBA_NUM_THREADS=1):

* ``occbench``: :func:`occbench.metrics.confusion_matrix` per frame (the numba kernel);
* ``numpy bincount``: one ``np.bincount(gt*12 + pred)`` over the kept voxels per frame;
* ``official loop``: a re-implementation of MonoScene's ``SSCMetrics.add_batch`` per frame as
  ``monoscene/loss/sscMetrics.py`` computes it: completion counts with ``np.where`` on binarised grids, then one
  ``np.where`` per class for TP/FP/FN (12 classes), pred set to 0 where gt == 255.

The three are checked to give the same counts before timing. Target: >= 1.5 G voxels/s for the kernel.
"""

from __future__ import annotations

import os

os.environ["NUMBA_NUM_THREADS"] = "1"  # before numba is imported

import argparse  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402


def pin_one_core() -> int:
    """Pin this process to the first CPU it may run on; returns that CPU."""
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def numpy_bincount(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """The plain numpy confusion matrix: bincount of gt*12 + pred over gt != 255."""
    g = gt.ravel()
    keep = g != 255
    idx = g[keep].astype(np.int64) * 12 + pred.ravel()[keep]
    return np.bincount(idx, minlength=144).reshape(12, 12)


def official_loop(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Counts as MonoScene's SSCMetrics computes them for one frame (per-class np.where); returned as the
    vector (tp, fp, fn, tp_0..11, fp_0..11, fn_0..11) so it can be compared with the matrix form."""
    y_pred = pred.reshape(-1).astype(np.int64).copy()
    y_true = gt.reshape(-1).astype(np.int64)
    nonempty = y_true != 255
    y_pred[~nonempty] = 0  # as the official code: pred = 0 where gt is unknown
    # completion: binarise, then count with np.where over the valid voxels
    b_pred = np.zeros_like(y_pred)
    b_true = np.zeros_like(y_true)
    b_pred[y_pred > 0] = 1
    b_true[y_true > 0] = 1
    b_pred_v = b_pred[nonempty]
    b_true_v = b_true[nonempty]
    tp = np.array(np.where(np.logical_and(b_true_v == 1, b_pred_v == 1))).size
    fp = np.array(np.where(np.logical_and(b_true_v != 1, b_pred_v == 1))).size
    fn = np.array(np.where(np.logical_and(b_true_v == 1, b_pred_v != 1))).size
    out = [tp, fp, fn]
    # semantic: one pass per class
    p_v = y_pred[nonempty]
    t_v = y_true[nonempty]
    tps, fps, fns = [], [], []
    for j in range(12):
        tps.append(np.array(np.where(np.logical_and(t_v == j, p_v == j))).size)
        fps.append(np.array(np.where(np.logical_and(t_v != j, p_v == j))).size)
        fns.append(np.array(np.where(np.logical_and(t_v == j, p_v != j))).size)
    return np.array(out + tps + fps + fns, dtype=np.int64)


def counts_from_cm(cm: np.ndarray) -> np.ndarray:
    tp_c = np.diag(cm)
    return np.array([cm[1:, 1:].sum(), cm[0, 1:].sum(), cm[1:, 0].sum(), *tp_c, *(cm.sum(0) - tp_c),
                     *(cm.sum(1) - tp_c)], dtype=np.int64)


def time_pass(fn: Callable[[np.ndarray, np.ndarray], object], preds: list[np.ndarray],
              gts: list[np.ndarray], repeats: int) -> tuple[float, float]:
    """Best-of-``repeats`` (wall seconds, this thread's CPU seconds) for one pass over all frames.

    On a shared machine the best pass is the one least disturbed by other jobs; CPU time excludes the time
    the thread waited for a core.
    """
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        for p, g in zip(preds, gts, strict=True):
            fn(p, g)
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.thread_time() - c0)
    return best_wall, best_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--official-frames", type=int, default=20, help="frames for the (slow) official loop")
    parser.add_argument("--repeats", type=int, default=40)
    args = parser.parse_args()
    cpu = pin_one_core()

    from occbench.metrics import confusion_matrix
    from occbench.testing.mocks import mock_target

    print(f"pinned to CPU {cpu}; NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']}")
    for like, shape in (("nyuv2", (60, 36, 60)), ("occscannet", (60, 60, 36))):
        rng = np.random.default_rng(0)
        gts = [mock_target(like, seed) for seed in range(args.frames)]  # type: ignore[arg-type]
        preds = []
        for g in gts:
            p = np.where(g == 255, 0, g).astype(np.uint8)
            flip = rng.random(g.shape) < 0.3
            p[flip] = rng.integers(0, 12, int(flip.sum()), dtype=np.uint8)
            preds.append(p)
        # the three agree before anything is timed
        for p, g in list(zip(preds, gts, strict=True))[:5]:
            cm = confusion_matrix(p, g)
            assert np.array_equal(cm, numpy_bincount(p, g))
            assert np.array_equal(counts_from_cm(cm), official_loop(p, g))
        voxels = int(np.prod(shape))
        n_off = min(args.official_frames, args.frames)
        timings = {
            "occbench kernel": (args.frames, time_pass(confusion_matrix, preds, gts, args.repeats)),
            "numpy bincount": (args.frames, time_pass(numpy_bincount, preds, gts, max(1, args.repeats // 4))),
            "official loop": (n_off, time_pass(official_loop, preds[:n_off], gts[:n_off], 3)),
        }
        print(f"\ngrid {shape} ({like}), uint8, {args.frames} frames ({n_off} for the official loop), one core, "
              f"load average {os.getloadavg()[0]:.2f}")
        rates: dict[str, tuple[float, float]] = {}
        for name, (n, (wall, cpu)) in timings.items():
            rates[name] = (n * voxels / wall, n * voxels / cpu)
            print(f"  {name:16s}: {rates[name][0] / 1e9:7.3f} G voxels/s wall, {rates[name][1] / 1e9:7.3f} G voxels/s "
                  f"CPU  ({1e6 * wall / n:8.1f} us/frame)")
        kernel = rates["occbench kernel"]
        print(f"  ratios (wall): kernel / numpy = {kernel[0] / rates['numpy bincount'][0]:.1f}x, "
              f"kernel / official = {kernel[0] / rates['official loop'][0]:.0f}x;  target >= 1.5 G voxels/s: "
              f"{'met' if kernel[0] >= 1.5e9 else 'NOT met'} (wall), {'met' if kernel[1] >= 1.5e9 else 'NOT met'} (CPU)")


if __name__ == "__main__":
    main()
