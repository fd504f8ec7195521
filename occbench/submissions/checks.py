"""Checks of one loaded prediction array (:func:`check_prediction`: dtype, shape with a hint for swapped axes
or a leading batch axis, NaN, labels outside ``0..11`` with 255 named), and its normal form for the digest and
the kernel (:func:`normalise_prediction`: C-contiguous uint8).
"""

from __future__ import annotations

import numpy as np

from occbench.submissions.declared import shape_problem


def check_prediction(arr: np.ndarray, grid_shape: tuple[int, ...], where: str, *,
                     n_classes: int = 12) -> list[str]:
    """Every problem of one prediction array (empty list = valid).

    Checks: 0-d, dtype (integer; not bool, float or object), shape (with a hint when only the axis order
    or a leading length-1 axis differs), NaN, labels outside ``0..n_classes-1`` (255 named specially).
    """
    problems: list[str] = []
    grid = tuple(int(s) for s in grid_shape)
    if arr.ndim == 0:
        return [f"{where}: 0-d array (a single value), expected shape {grid}"]
    kind = arr.dtype.kind
    if kind == "b":
        problems.append(f"{where}: bool dtype; expected integer class ids 0..{n_classes - 1}")
    elif kind in "fc":
        nan = bool(np.isnan(arr).any()) if arr.size else False
        problems.append(f"{where}: {arr.dtype} dtype{' with NaN values' if nan else ''}; expected integer "
                        f"class ids 0..{n_classes - 1} (take the argmax over classes)")
    elif kind not in "iu":
        problems.append(f"{where}: dtype {arr.dtype} is not an integer type")
    if tuple(arr.shape) != grid:
        problems.append(f"{where}: {shape_problem(tuple(arr.shape), grid)}")
    if kind in "iu" and arr.size:
        problems.extend(_range_problems(arr, where, n_classes))
    return problems


def _range_problems(arr: np.ndarray, where: str, n_classes: int) -> list[str]:
    lo = 0 if arr.dtype.kind == "u" else int(arr.min())  # one reduction for unsigned dtypes
    hi = int(arr.max())
    if lo >= 0 and hi < n_classes:
        return []
    flat = arr.reshape(-1)
    bad_mask = (flat < 0) | (flat >= n_classes)
    bad_values, counts = np.unique(flat[bad_mask], return_counts=True)
    problems: list[str] = []
    if 255 in bad_values:
        n255 = int(counts[list(bad_values).index(255)])
        problems.append(f"{where}: 255 (unknown) in {n255} voxels; a prediction must be a class "
                        f"0..{n_classes - 1} everywhere (unknown is a ground-truth label, not a prediction)")
    others = [(int(v), int(c)) for v, c in zip(bad_values, counts, strict=True) if v != 255]
    if others:
        shown = ", ".join(f"{v} ({c} voxels)" for v, c in others[:8])
        more = f" and {len(others) - 8} more values" if len(others) > 8 else ""
        problems.append(f"{where}: labels out of range 0..{n_classes - 1}: {shown}{more}")
    return problems


def normalise_prediction(arr: np.ndarray) -> np.ndarray:
    """A validated prediction as a C-contiguous uint8 array (the dtype the digest and the kernel use)."""
    if arr.dtype == np.uint8 and arr.flags.c_contiguous:
        return arr
    return np.ascontiguousarray(arr, dtype=np.uint8)
