"""Update throughput of occbench.integrations.torchmetrics against the official SSCMetrics.add_batch and the numba
kernel.

Run: ``nice python benchmarks/bench_torchmetric.py [--frames 64] [--batch 4] [--device cpu|cuda]``

Everything is measured in ONE run on the SAME 60x36x60 frames (structured mock NYUv2 targets, ~10 %
unknown, predictions near the ground truth), on CPU pinned to one core with one torch / numba thread:

* ``SSCMetric.update`` with uint8 labels (the default histogram, ``torch.bincount`` on CPU; and
  ``scatter_add_``, what runs on accelerators), with int64 labels (what ``argmax`` gives) and with float32
  logits ``(B, 12, 60, 36, 60)`` (``argmax`` included), in batches of ``--batch`` frames;
* ``argmax`` of those logits alone (what any metric fed logits pays first);
* the drop-in ``SSCMetrics.add_batch`` on numpy arrays (as MonoScene / ISO call it), batches of 2;
* a faithful re-implementation of the official ``SSCMetrics.add_batch`` (MonoScene
  ``monoscene/loss/sscMetrics.py``): copies, 255 -> 0, float binarised grids and ``np.where`` counts for
  completion, then three ``np.where`` per class over the valid voxels, batches of 2 as MonoScene's NYU eval;
* :func:`occbench.metrics.confusion_matrix` per frame (the numba kernel ``occbench eval`` uses).

All give the same counts (checked before timing). ``--device cuda`` times the SSCMetric rows on the GPU
(synchronised around each pass; wall time only), the CPU rows stay for reference.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # before numba is imported

import argparse  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402


def pin_one_core() -> int:
    """Pin this process to the first CPU it may run on; returns that CPU."""
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


class OfficialSSCMetrics:
    """MonoScene's SSCMetrics counting, re-implemented operation for operation (for timing and checking)."""

    def __init__(self, n_classes: int = 12) -> None:
        self.n_classes = n_classes
        self.completion = np.zeros(3, dtype=np.int64)
        self.tps = np.zeros(n_classes)
        self.fps = np.zeros(n_classes)
        self.fns = np.zeros(n_classes)

    def add_batch(self, y_pred: np.ndarray, y_true: np.ndarray) -> None:
        mask = y_true != 255
        self.completion += self._completion(y_pred, y_true, mask)
        tp, fp, fn = self._semantic(y_pred, y_true, mask)
        self.tps += tp
        self.fps += fp
        self.fns += fn

    @staticmethod
    def _completion(y_pred: np.ndarray, y_true: np.ndarray, mask: np.ndarray) -> np.ndarray:
        pred, true = np.copy(y_pred), np.copy(y_true)
        bs = pred.shape[0]
        pred[true == 255] = 0
        true[true == 255] = 0
        true, pred = true.reshape(bs, -1), pred.reshape(bs, -1)
        occ_pred, occ_true = np.zeros(pred.shape), np.zeros(true.shape)  # float64, as the official code
        occ_pred[pred > 0] = 1
        occ_true[true > 0] = 1
        out = np.zeros(3, dtype=np.int64)
        for i in range(bs):
            keep = mask[i].reshape(-1) == 1
            t, p = occ_true[i][keep], occ_pred[i][keep]
            out[0] += np.array(np.where(np.logical_and(t == 1, p == 1))).size
            out[1] += np.array(np.where(np.logical_and(t != 1, p == 1))).size
            out[2] += np.array(np.where(np.logical_and(t == 1, p != 1))).size
        return out

    def _semantic(self, y_pred: np.ndarray, y_true: np.ndarray,
                  mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pred, true = np.copy(y_pred), np.copy(y_true)
        bs = pred.shape[0]
        pred[true == 255] = 0
        true[true == 255] = 0
        true, pred = true.reshape(bs, -1), pred.reshape(bs, -1)
        tp = np.zeros(self.n_classes, dtype=np.int32)
        fp = np.zeros(self.n_classes, dtype=np.int32)
        fn = np.zeros(self.n_classes, dtype=np.int32)
        for i in range(bs):
            sel = np.where(np.logical_and(mask[i].reshape(-1) == 1, true[i] != 255))
            t, p = true[i][sel], pred[i][sel]
            for c in range(self.n_classes):
                tp[c] += np.array(np.where(np.logical_and(t == c, p == c))).size
                fp[c] += np.array(np.where(np.logical_and(t != c, p == c))).size
                fn[c] += np.array(np.where(np.logical_and(t == c, p != c))).size
        return tp, fp, fn


def counts_from_cm(cm: np.ndarray) -> list[int]:
    """(completion tp, fp, fn, tp_c..., fp_c..., fn_c...) of a confusion matrix."""
    tp_c = np.diag(cm)
    return [int(cm[1:, 1:].sum()), int(cm[0, 1:].sum()), int(cm[1:, 0].sum()), *tp_c.tolist(),
            *(cm.sum(0) - tp_c).tolist(), *(cm.sum(1) - tp_c).tolist()]


def time_pass(run: Callable[[], object], repeats: int, sync: Callable[[], None]) -> tuple[float, float]:
    """Best-of-``repeats`` (wall seconds, CPU seconds of this thread) of ``run()`` (one pass over the frames).

    On a shared machine the best pass is the one least disturbed by other jobs; CPU time excludes waiting.
    """
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        sync()
        t0, c0 = time.perf_counter(), time.thread_time()
        run()
        sync()
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.thread_time() - c0)
    return best_wall, best_cpu


def main() -> None:  # noqa: PLR0915 - one linear script
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--batch", type=int, default=4, help="frames per SSCMetric.update")
    parser.add_argument("--official-frames", type=int, default=16, help="frames for the (slow) official loop")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:i] (for the SSCMetric rows)")
    args = parser.parse_args()
    cpu = pin_one_core()

    import torch

    from occbench.metrics import confusion_matrix
    from occbench.testing.mocks import mock_target
    from occbench.integrations.torchmetrics import SSCMetric, SSCMetrics

    torch.set_num_threads(1)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device here")
    sync = (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (lambda: None)
    shape = (60, 36, 60)
    voxels = int(np.prod(shape))
    rng = np.random.default_rng(0)
    gts = np.stack([mock_target("nyuv2", seed) for seed in range(args.frames)])
    preds = np.where(gts == 255, 0, gts).astype(np.uint8)
    flip = rng.random(preds.shape) < 0.3
    preds[flip] = rng.integers(0, 12, int(flip.sum()), dtype=np.uint8)
    b = args.batch
    starts = range(0, args.frames, b)
    gt_t = torch.from_numpy(gts).to(device)
    pred_u8 = torch.from_numpy(preds).to(device)
    pred_i64 = pred_u8.long()
    gen = torch.Generator().manual_seed(0)
    # logits of one batch, reused for every batch (their argmax is checked against the label path below)
    logits = torch.rand((b, 12, *shape), generator=gen)
    logits.scatter_(1, torch.from_numpy(preds[:b]).long().unsqueeze(1), 2.0)
    logits = logits.to(device)

    def metric_pass(labels: torch.Tensor, histogram: str) -> Callable[[], SSCMetric]:
        def run() -> SSCMetric:
            m = SSCMetric("nyuv2", histogram=histogram).to(device)  # type: ignore[arg-type]
            for s in starts:
                m.update(labels[s:s + b], gt_t[s:s + b])
            return m
        return run

    def logits_pass() -> SSCMetric:
        m = SSCMetric("nyuv2").to(device)
        for s in starts:
            n = min(b, args.frames - s)
            m.update(logits[:n], gt_t[s:s + n])
        return m

    def argmax_pass(as_sscmetric: bool) -> Callable[[], None]:
        def run() -> None:
            for s in starts:
                x = logits[:min(b, args.frames - s)]
                if as_sscmetric and x.device.type == "cpu":  # what SSCMetric does on CPU
                    x.movedim(1, -1).contiguous().argmax(dim=-1)
                else:
                    x.argmax(dim=1)
        return run

    def drop_in_pass(n_frames: int) -> Callable[[], SSCMetrics]:
        def run() -> SSCMetrics:
            m = SSCMetrics(12)
            for s in range(0, n_frames, 2):
                m.add_batch(preds[s:s + 2].astype(np.int64), gts[s:s + 2])
            return m
        return run

    def official_pass() -> OfficialSSCMetrics:
        m = OfficialSSCMetrics()
        for s in range(0, n_off, 2):
            m.add_batch(preds[s:s + 2].astype(np.int64), gts[s:s + 2])
        return m

    def kernel_pass() -> np.ndarray:
        cm = np.zeros((12, 12), dtype=np.int64)
        for p, g in zip(preds, gts, strict=True):
            cm += confusion_matrix(p, g)
        return cm

    # --- everything agrees before anything is timed
    n_off = min(args.official_frames, args.frames) // 2 * 2
    reference = kernel_pass()
    for histogram in ("bincount", "scatter_add"):
        got = metric_pass(pred_u8, histogram)().compute()["confusion_matrix"]
        assert got == reference.tolist(), histogram
    assert metric_pass(pred_i64, "auto")().compute()["confusion_matrix"] == reference.tolist()
    one_batch = SSCMetric("nyuv2").to(device)
    one_batch.update(logits, gt_t[:b])
    expected = np.zeros((12, 12), dtype=np.int64)
    for p, g in zip(preds[:b], gts[:b], strict=True):
        expected += confusion_matrix(p, g)
    assert one_batch.compute()["confusion_matrix"] == expected.tolist()
    off = official_pass()
    cm_off = np.zeros((12, 12), dtype=np.int64)
    for p, g in zip(preds[:n_off], gts[:n_off], strict=True):
        cm_off += confusion_matrix(p, g)
    assert counts_from_cm(cm_off) == [*off.completion.tolist(), *off.tps.astype(int).tolist(),
                                      *off.fps.astype(int).tolist(), *off.fns.astype(int).tolist()]
    drop = drop_in_pass(n_off)()
    assert drop.tps.tolist() == off.tps.tolist() and drop.completion_fp == int(off.completion[1])

    # --- timings: (label, frames per pass, device, (wall, cpu))
    nosync = lambda: None  # noqa: E731
    dev = str(device)
    rows = [
        (f"SSCMetric.update, uint8 labels, bincount (batch {b})", args.frames, dev,
         time_pass(metric_pass(pred_u8, "bincount"), args.repeats, sync)),
        (f"SSCMetric.update, uint8 labels, scatter_add (batch {b})", args.frames, dev,
         time_pass(metric_pass(pred_u8, "scatter_add"), args.repeats, sync)),
        (f"SSCMetric.update, int64 labels, default (batch {b})", args.frames, dev,
         time_pass(metric_pass(pred_i64, "auto"), args.repeats, sync)),
        (f"SSCMetric.update, float32 logits (batch {b})", args.frames, dev,
         time_pass(logits_pass, max(1, args.repeats // 2), sync)),
        ("  of which the argmax (as SSCMetric does it)", args.frames, dev,
         time_pass(argmax_pass(True), max(1, args.repeats // 2), sync)),
        ("  for reference: logits.argmax(dim=1)", args.frames, dev,
         time_pass(argmax_pass(False), max(1, args.repeats // 2), sync)),
        ("SSCMetrics.add_batch (drop-in, numpy, batch 2)", n_off, "cpu",
         time_pass(drop_in_pass(n_off), args.repeats, nosync)),
        ("official SSCMetrics.add_batch (batch 2)", n_off, "cpu", time_pass(official_pass, 3, nosync)),
        ("occbench.metrics.confusion_matrix (numba kernel)", args.frames, "cpu",
         time_pass(kernel_pass, args.repeats, nosync)),
    ]
    official_wall, official_cpu = next((w / n, c / n) for name, n, _, (w, c) in rows if name.startswith("official"))
    print(f"grid {shape}, {args.frames} frames ({n_off} for the official loop and the drop-in), torch "
          f"{torch.__version__}, 1 torch / numba thread, pinned to CPU {cpu}, load average {os.getloadavg()[0]:.2f}")
    if device.type == "cuda":
        print(f"device: {torch.cuda.get_device_name(device)} (SSCMetric rows: wall time, synchronised per pass; "
              f"their speed-up is against the official loop's wall time)")
    print(f"{'':58s} {'device':>7s} {'ms/frame':>9s} {'ms/frame':>9s} {'M voxels/s':>11s} {'M voxels/s':>11s} "
          f"{'x official':>10s}")
    print(f"{'':58s} {'':>7s} {'(wall)':>9s} {'(CPU)':>9s} {'(wall)':>11s} {'(CPU)':>11s} {'(CPU)':>10s}")
    for name, n, where, (wall, cpu_s) in rows:
        on_cpu = where == "cpu"
        cpu_ms = f"{1e3 * cpu_s / n:9.3f}" if on_cpu else f"{'-':>9s}"
        cpu_rate = f"{n * voxels / cpu_s / 1e6:11.1f}" if on_cpu else f"{'-':>11s}"
        speedup = official_cpu / (cpu_s / n) if on_cpu else official_wall / (wall / n)
        print(f"{name:58s} {where:>7s} {1e3 * wall / n:9.3f} {cpu_ms} {n * voxels / wall / 1e6:11.1f} {cpu_rate} "
              f"{speedup:10.1f}")


if __name__ == "__main__":
    main()
