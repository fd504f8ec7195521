"""Hot loops. The first version is a plain numpy bincount; the evaluator work replaces it with a JIT kernel.

``confusion(pred, gt, n_classes, ignore_id) -> (n_classes, n_classes) int64``.
"""

from __future__ import annotations

import numpy as np


def confusion(pred: np.ndarray, gt: np.ndarray, n_classes: int, ignore_id: int) -> np.ndarray:
    """Confusion matrix over voxels with ``gt != ignore_id`` (rows = GT, columns = prediction)."""
    g = gt.ravel()
    p = pred.ravel()
    keep = g != ignore_id
    idx = g[keep].astype(np.int64) * n_classes + p[keep].astype(np.int64)
    return np.bincount(idx, minlength=n_classes * n_classes).reshape(n_classes, n_classes).astype(np.int64)
