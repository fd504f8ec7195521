"""The SSC metric as one integer confusion matrix (rows = ground truth, columns = prediction).

Every published number is a pure function of the split-level matrix ``cm``, as
MonoScene's ``SSCMetrics`` (``monoscene/loss/sscMetrics.py``, astra-vision/MonoScene f52bbb1) computes it from
its per-class counts (``TP_c = cm[c, c]``, ``FP_c`` = column sum - ``TP_c``, ``FN_c`` = row sum - ``TP_c``):

* completion (geometry), occupied = class > 0, no epsilon:
  ``TP = cm[1:,1:].sum()``, ``FP = cm[0,1:].sum()``, ``FN = cm[1:,0].sum()``;
  precision = TP/(TP+FP), recall = TP/(TP+FN), IoU = TP/(TP+FP+FN); all three 0 when TP = 0;
* per class c (empty included): IoU_c = TP_c / (TP_c + FP_c + FN_c + ε), ε = 1e-5 (as MonoScene's
  ``get_score_semantic_and_completion``);
* mIoU = mean of IoU_c over classes 1..11; a class absent from both GT and prediction counts 0 and stays
  in the divisor (no nanmean).

Counts are int64 (Occ-ScanNet val under ISO's protocol scores 2.56e9 voxels, over int32).
This module imports only numpy (and numba, lazily, for the fast kernel); it does no file I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

N_CLASSES_DEFAULT = 12


def confusion_matrix(
    pred: np.ndarray,
    gt: np.ndarray,
    *,
    n_classes: int = N_CLASSES_DEFAULT,
    ignore_id: int = 255,
) -> np.ndarray:
    """Confusion matrix of one frame (or any batch of voxels) over the voxels with ``gt != ignore_id``.

    Args:
        pred: integer class per voxel, values in ``[0, n_classes)`` (validated by the submission reader).
        gt: ground truth, same shape, values in ``[0, n_classes)`` or ``ignore_id``. Remaps such as ISO's
            255 -> empty belong to :meth:`occbench.protocols.spec.Protocol.prepare_gt`, not here.
        n_classes: number of classes, empty included.
        ignore_id: the ground-truth id whose voxels are not scored.

    Returns:
        ``(n_classes, n_classes)`` int64 array, ``cm[g, p]`` = number of voxels with GT g predicted p.
    """
    if pred.shape != gt.shape:
        raise ValueError(f"pred shape {pred.shape} != gt shape {gt.shape}")
    from occbench import _kernels  # imported on first use: importing numba costs ~0.3 s that `import occbench` skips

    return _kernels.confusion(pred, gt, n_classes, ignore_id)


def confusion_matrix_with_unknown(
    pred: np.ndarray,
    gt: np.ndarray,
    *,
    n_classes: int = N_CLASSES_DEFAULT,
    ignore_id: int = 255,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`confusion_matrix` plus the predictions on the ignored voxels, in one pass.

    Returns:
        ``(cm, unknown)``; ``unknown[p]`` = number of voxels with ``gt == ignore_id`` predicted ``p``. Adding
        ``unknown`` to row ``empty_id`` of ``cm`` gives the matrix of ISO's Occ-ScanNet protocol, where
        unknown ground truth is scored as empty (``unknown_policy = "as_empty"``); ``unknown.sum()`` is the
        number of voxels the ``ignore`` policy masks.
    """
    if pred.shape != gt.shape:
        raise ValueError(f"pred shape {pred.shape} != gt shape {gt.shape}")
    from occbench import _kernels  # on first use, as in confusion_matrix

    return _kernels.confusion_split(pred, gt, n_classes, ignore_id)


@dataclass(frozen=True)
class SSCScores:
    """Scores derived from a confusion matrix; all fractions in [0, 1]."""

    precision: float
    recall: float
    iou: float
    miou: float
    per_class_iou: tuple[float, ...]
    per_class_precision: tuple[float, ...]
    per_class_recall: tuple[float, ...]
    completion_tp: int
    completion_fp: int
    completion_fn: int


def scores_from_confusion(
    cm: np.ndarray,
    *,
    empty_id: int = 0,
    miou_classes: Sequence[int] = tuple(range(1, 12)),
    epsilon: float = 1e-5,
) -> SSCScores:
    """Derive every reported number from a split-level confusion matrix (see the module docstring).

    Per-class precision and recall (not in the papers) are TP_c/(TP_c+FP_c) and TP_c/(TP_c+FN_c), 0 when
    the denominator is 0.
    """
    cm = np.asarray(cm, dtype=np.int64)
    tp_c = np.diag(cm).astype(np.float64)
    fp_c = cm.sum(axis=0).astype(np.float64) - tp_c
    fn_c = cm.sum(axis=1).astype(np.float64) - tp_c
    iou_c = tp_c / (tp_c + fp_c + fn_c + epsilon)
    with np.errstate(invalid="ignore", divide="ignore"):
        prec_c = np.where(tp_c + fp_c > 0, tp_c / np.maximum(tp_c + fp_c, 1), 0.0)
        rec_c = np.where(tp_c + fn_c > 0, tp_c / np.maximum(tp_c + fn_c, 1), 0.0)
    miou = float(np.mean(iou_c[list(miou_classes)]))
    occ = np.ones(cm.shape[0], dtype=bool)
    occ[empty_id] = False
    sc_tp = int(cm[np.ix_(occ, occ)].sum())
    sc_fp = int(cm[empty_id, occ].sum())
    sc_fn = int(cm[occ, empty_id].sum())
    if sc_tp > 0:
        precision = sc_tp / (sc_tp + sc_fp)
        recall = sc_tp / (sc_tp + sc_fn)
        iou = sc_tp / (sc_tp + sc_fp + sc_fn)
    else:
        precision = recall = iou = 0.0
    return SSCScores(
        precision=float(precision), recall=float(recall), iou=float(iou), miou=miou,
        per_class_iou=tuple(float(x) for x in iou_c),
        per_class_precision=tuple(float(x) for x in prec_c),
        per_class_recall=tuple(float(x) for x in rec_c),
        completion_tp=sc_tp, completion_fp=sc_fp, completion_fn=sc_fn,
    )


class SSCConfusion:
    """Stateful accumulator: ``update`` adds a frame, ``merge`` adds another accumulator, ``compute`` scores.

    Matrices merge by addition, so sharded, parallel and batch-wise accumulation give the same result.

    Example:
        >>> import numpy as np
        >>> acc = SSCConfusion()
        >>> gt = np.array([0, 1, 1, 255], dtype=np.uint8); pred = np.array([1, 1, 0, 3], dtype=np.uint8)
        >>> acc.update(pred, gt)
        >>> round(acc.compute().iou, 4)  # TP 1, FP 1, FN 1
        0.3333
    """

    def __init__(self, n_classes: int = N_CLASSES_DEFAULT, ignore_id: int = 255) -> None:
        self.n_classes = n_classes
        self.ignore_id = ignore_id
        self.cm = np.zeros((n_classes, n_classes), dtype=np.int64)

    def update(self, pred: np.ndarray, gt: np.ndarray) -> None:
        """Add one frame's counts (``gt`` already in the protocol's evaluation grid and remap)."""
        self.cm += confusion_matrix(pred, gt, n_classes=self.n_classes, ignore_id=self.ignore_id)

    def merge(self, other: SSCConfusion) -> None:
        """Add the counts of another accumulator."""
        self.cm += other.cm

    def compute(self, **kwargs: object) -> SSCScores:
        """Scores of the accumulated counts (keyword arguments go to :func:`scores_from_confusion`)."""
        return scores_from_confusion(self.cm, **kwargs)  # type: ignore[arg-type]
