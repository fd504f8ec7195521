"""Hot loops of the evaluator: the confusion-matrix kernel.

``confusion(pred, gt, n_classes, ignore_id) -> (n_classes, n_classes) int64`` counts, over the voxels with
``gt != ignore_id``, ``cm[g, p]`` = number of voxels with ground truth g and prediction p (rows = GT), the
confusion-matrix form of MonoScene's ``SSCMetrics`` (:mod:`occbench.metrics`).

Fast path (uint8 ``pred`` and ``gt``, 12 classes, an ignore id whose codes do not collide with valid ones,
as 255): the arrays are read as uint64 words of 8 voxels, and each byte lane gets the code
``(gt * 12 + pred) mod 256`` with carry-free SWAR arithmetic (``g*12 = (g << 3) + (g << 2)`` per byte).
Valid codes are 0..143; an ignored voxel (gt = 255) lands in the sentinel bins 244..255
(255*12 + p = 244 + p mod 256), which are dropped. Two words (16 lanes) per step count into 16 interleaved
uint32 sub-histograms: a single histogram suffers a store-to-load dependency whenever neighbouring voxels share a
code (long runs of "empty -> empty"). Inputs are split into calls short enough that no uint32 can overflow.

The same pass ORs range flags, so a prediction outside ``[0, n_classes)`` or a GT value that is neither a
class nor ``ignore_id`` raises ``ValueError`` instead of being counted under another class.

General path: any integer dtype, a direct per-voxel loop with bounds checks. Without numba, a numpy
bincount does the same.
"""

from __future__ import annotations

import functools

import numpy as np
from numba import njit

#: words (8 voxels) per call of the fast kernel: 2**31 words = 2**30 steps of 2 words, each adding at most one
#: count to a uint32 sub-histogram bin, so none can overflow; longer inputs are split by the wrapper
_MAX_WORDS_PER_CALL = 1 << 31


@njit(cache=True, nogil=True)
def _confusion_u8x8(pred_words: np.ndarray, gt_words: np.ndarray, n_classes: int, ignore_id: int,
                    out: np.ndarray) -> int:
    """Byte-code histogram of uint8 voxels packed 8 per uint64 word, for ``n_classes == 12``.

    ``pred_words`` and ``gt_words`` hold an even number of words, at most ``_MAX_WORDS_PER_CALL`` (so no
    uint32 bin can overflow: one count per bin and step at most). Per byte lane (SWAR, no carry crosses a
    byte): ``code = g*8 + g*4 + p`` mod 256. Two words are handled per step, their 16 lanes counting into
    16 uint32 sub-histograms, added to ``out`` (256,) int64 at the end. Returns a flag: bit 1 = a prediction
    >= n_classes, bit 2 = a GT value >= n_classes other than ``ignore_id``. Range flags:
    ``(x & 0x7F) + (128 - n)`` has its high bit set iff ``x & 0x7F >= n``, OR ``x`` catches ``x >= 128``;
    they are OR-ed over all words and masked with the high bits once at the end.
    """
    low7 = np.uint64(0x7F7F7F7F7F7F7F7F)
    high = np.uint64(0x8080808080808080)
    ones = np.uint64(0x0101010101010101)
    mask_shl2 = np.uint64(0xFCFCFCFCFCFCFCFC)
    mask_shl3 = np.uint64(0xF8F8F8F8F8F8F8F8)
    limit = np.uint64(128 - n_classes) * ones
    ignore_word = np.uint64(ignore_id) * ones
    byte = np.uint64(255)
    hist = np.zeros((16, 256), dtype=np.uint32)
    bad_pred = np.uint64(0)
    bad_gt = np.uint64(0)
    n_words = pred_words.shape[0]
    i = 0
    while i + 2 <= n_words:
        for k in range(2):  # constant trip count: unrolled, lanes 8k..8k+7 are constants
            p = pred_words[i + k]
            g = gt_words[i + k]
            g8 = (g << np.uint64(3)) & mask_shl3
            g4 = (g << np.uint64(2)) & mask_shl2
            g12 = ((g8 & low7) + (g4 & low7)) ^ ((g8 ^ g4) & high)
            c = ((g12 & low7) + (p & low7)) ^ ((g12 ^ p) & high)
            bad_pred |= ((p & low7) + limit) | p
            x = g ^ ignore_word  # zero byte where g == ignore_id
            bad_gt |= (((g & low7) + limit) | g) & (((x & low7) + low7) | x)
            lane = 8 * k
            hist[lane, c & byte] += 1
            hist[lane + 1, (c >> np.uint64(8)) & byte] += 1
            hist[lane + 2, (c >> np.uint64(16)) & byte] += 1
            hist[lane + 3, (c >> np.uint64(24)) & byte] += 1
            hist[lane + 4, (c >> np.uint64(32)) & byte] += 1
            hist[lane + 5, (c >> np.uint64(40)) & byte] += 1
            hist[lane + 6, (c >> np.uint64(48)) & byte] += 1
            hist[lane + 7, c >> np.uint64(56)] += 1
        i += 2
    for b in range(256):
        total = np.int64(0)
        for lane in range(16):
            total += np.int64(hist[lane, b])
        out[b] += total
    return (1 if (bad_pred & high) != 0 else 0) | (2 if (bad_gt & high) != 0 else 0)

@njit(cache=True, nogil=True)
def _confusion_general(pred: np.ndarray, gt: np.ndarray, n_classes: int, ignore_id: int,
                       out: np.ndarray, unknown: np.ndarray) -> int:
    """Direct loop for any integer dtypes into ``out`` (n_classes, n_classes) and ``unknown``
    (n_classes,) int64 (predictions on ``gt == ignore_id`` voxels); returns a flag."""
    flag = 0
    for i in range(pred.shape[0]):
        p = np.int64(pred[i])
        if p < 0 or p >= n_classes:  # checked on ignored voxels too, as the fast path does
            flag |= 1
            continue
        g = np.int64(gt[i])
        if g == ignore_id:
            unknown[p] += 1
            continue
        if g < 0 or g >= n_classes:
            flag |= 2
            continue
        out[g, p] += 1
    return flag


@functools.cache
def _fast_path_ok(n_classes: int, ignore_id: int) -> bool:
    """True when byte codes ``(g*n + p) mod 256`` of valid voxels and ignored voxels never collide."""
    if n_classes != 12 or not 0 <= ignore_id <= 255 or ignore_id < n_classes:
        return False
    valid = set(range(n_classes * n_classes))
    ignored = {(ignore_id * n_classes + p) % 256 for p in range(n_classes)}
    return not (valid & ignored)


def _raise_flag(flag: int, n_classes: int, ignore_id: int) -> None:
    if flag & 1:
        raise ValueError(f"prediction values outside [0, {n_classes})")
    if flag & 2:
        raise ValueError(f"ground-truth values outside [0, {n_classes}) other than {ignore_id}")


def confusion_numpy(pred: np.ndarray, gt: np.ndarray, n_classes: int, ignore_id: int) -> np.ndarray:
    """The same matrix with one numpy bincount of ``gt * n_classes + pred`` over the kept voxels."""
    g = np.asarray(gt).ravel()
    p = np.asarray(pred).ravel()
    if p.size and (p.min() < 0 or p.max() >= n_classes):
        _raise_flag(1, n_classes, ignore_id)
    keep = g != ignore_id
    g = g[keep].astype(np.int64)
    p = p[keep].astype(np.int64)
    if g.size and (g.min() < 0 or g.max() >= n_classes):
        _raise_flag(2, n_classes, ignore_id)
    idx = g * n_classes + p
    return np.bincount(idx, minlength=n_classes * n_classes).reshape(n_classes, n_classes).astype(np.int64)


def confusion(pred: np.ndarray, gt: np.ndarray, n_classes: int, ignore_id: int) -> np.ndarray:
    """Confusion matrix over voxels with ``gt != ignore_id`` (rows = GT, columns = prediction), int64.

    Raises:
        ValueError: shapes differ, a prediction is outside ``[0, n_classes)``, or a GT value is neither a
            class nor ``ignore_id``.
    """
    return confusion_split(pred, gt, n_classes, ignore_id)[0]


def confusion_split(pred: np.ndarray, gt: np.ndarray, n_classes: int,
                    ignore_id: int) -> tuple[np.ndarray, np.ndarray]:
    """The confusion matrix over voxels with ``gt != ignore_id``, and the predictions on the others.

    Returns ``(cm, unknown)``: ``cm`` as :func:`confusion`; ``unknown[p]`` = number of voxels with
    ``gt == ignore_id`` predicted ``p`` (int64, length ``n_classes``). ``cm`` with ``unknown`` added to row
    ``empty_id`` is the matrix of the ground truth with ignore remapped to empty (ISO's 255 -> 0), in the
    same single pass; ``unknown.sum()`` is the number of masked voxels under the ignore policy.

    Raises:
        ValueError: shapes differ, a prediction is outside ``[0, n_classes)``, or a GT value is neither a
            class nor ``ignore_id``.
    """
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"pred shape {pred.shape} != gt shape {gt.shape}")
    if pred.dtype.kind not in "iub" or gt.dtype.kind not in "iub":
        raise ValueError(f"integer arrays expected, got pred {pred.dtype} and gt {gt.dtype}")
    p = np.ascontiguousarray(pred).reshape(-1)
    g = np.ascontiguousarray(gt).reshape(-1)
    if p.dtype == np.uint8 and g.dtype == np.uint8 and _fast_path_ok(n_classes, ignore_id):
        hist = np.zeros(256, dtype=np.int64)
        n_main = p.shape[0] - p.shape[0] % 16  # whole pairs of 8-voxel words; the rest < 16 voxels below
        pw = p[:n_main].view(np.uint64)
        gw = g[:n_main].view(np.uint64)
        flag = 0
        for start in range(0, pw.shape[0], _MAX_WORDS_PER_CALL):  # one call for any real grid
            stop = start + _MAX_WORDS_PER_CALL
            flag |= _confusion_u8x8(pw[start:stop], gw[start:stop], n_classes, ignore_id, hist)
        cm = hist[: n_classes * n_classes].reshape(n_classes, n_classes)  # a view of a fresh array
        codes = _unknown_codes_tuple(n_classes, ignore_id)
        if codes[-1] - codes[0] == n_classes - 1:  # contiguous sentinel bins (244..255 for ignore 255)
            unknown = hist[codes[0]: codes[-1] + 1]
        else:
            unknown = hist[np.array(codes, dtype=np.intp)]
        if n_main < p.shape[0]:
            flag |= _confusion_general(p[n_main:], g[n_main:], n_classes, ignore_id, cm, unknown)
        _raise_flag(flag, n_classes, ignore_id)
        return cm, unknown
    if p.dtype == np.bool_:
        p = p.view(np.uint8)
    if g.dtype == np.bool_:
        g = g.view(np.uint8)
    out = np.zeros((n_classes, n_classes), dtype=np.int64)
    unknown = np.zeros(n_classes, dtype=np.int64)
    flag = _confusion_general(p, g, n_classes, ignore_id, out, unknown)
    _raise_flag(flag, n_classes, ignore_id)
    return out, unknown


@functools.cache
def _unknown_codes_tuple(n_classes: int, ignore_id: int) -> tuple[int, ...]:
    """Byte codes of (gt = ignore_id, pred = p) for p in 0..n_classes-1 (the fast path's sentinel bins)."""
    return tuple((ignore_id * n_classes + p) % 256 for p in range(n_classes))
