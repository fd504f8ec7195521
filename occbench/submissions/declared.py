"""Checks of what a prediction file *declares* (element type, shape, body size) before its body is read.

Every reader calls :func:`checked_layout` with the declared dtype and shape: an array that cannot be a prediction
of the grid is refused without allocating anything (a header may declare a trillion elements), with the same
problem lines :func:`occbench.submissions.checks.check_prediction` gives for a loaded array. Numbers and shapes
in messages are cut short (:func:`brief`).
"""

from __future__ import annotations

import math

import numpy as np

from occbench.errors import SubmissionError
from occbench.submissions.sources import GRID_NAMES, MAX_ITEMSIZE, MAX_UNCHECKED_VOXELS


def grid_voxels(grid: tuple[int, ...] | None) -> int:
    """Elements of a grid; without a grid, :data:`MAX_UNCHECKED_VOXELS`."""
    if grid is None:
        return MAX_UNCHECKED_VOXELS
    n = 1
    for s in grid:
        n *= int(s)
    return n


def body_limit(grid: tuple[int, ...] | None) -> int:
    """The most array bytes a prediction file may hold: the grid's voxels at the widest element type."""
    return grid_voxels(grid) * MAX_ITEMSIZE


def element_type_problem(dtype: np.dtype) -> str | None:
    """Why ``dtype`` cannot hold a prediction at all (None when it is a plain number type)."""
    if dtype.hasobject:
        return "object array (pickled Python objects are refused); store an integer array"
    if dtype.kind not in "biufc" or dtype.shape != () or not 0 < dtype.itemsize <= MAX_ITEMSIZE:
        return f"dtype {str(dtype)[:60]} is not an integer type"
    return None


def declared_problems(dtype: np.dtype, shape: tuple[int, ...], grid: tuple[int, ...] | None,
                       where: str) -> list[str]:
    """Problems visible from a declared dtype and shape alone, when the body will not be read (its element
    count does not fit the grid); the same lines :func:`check_prediction` gives for such an array."""
    want = grid
    if len(shape) == 0:
        return [f"{where}: 0-d array (a single value)" + (f", expected shape {want}" if want else "")]
    problems: list[str] = []
    kind = dtype.kind
    if kind == "b":
        problems.append(f"{where}: bool dtype; expected integer class ids 0..11")
    elif kind in "fc":
        problems.append(f"{where}: {dtype} dtype; expected integer class ids 0..11 (take the argmax over classes)")
    if want is not None and tuple(shape) != want:
        problems.append(f"{where}: {shape_problem(tuple(shape), want)}")
    elif want is None:
        problems.append(f"{where}: shape {brief(tuple(shape))} declares {brief(element_count(shape))} elements, more "
                        f"than any grid ({MAX_UNCHECKED_VOXELS})")
    return problems


def element_count(shape: tuple[int, ...]) -> int:
    return math.prod(shape)  # Python ints: no overflow, however large the declared dimensions


#: longest number and longest shape shown in a message (a header may declare dimensions of thousands of digits)
MAX_SHOWN_NUMBER = 40
MAX_SHOWN_SHAPE = 100


def brief(value: int | tuple[int, ...]) -> str:
    """A declared number or shape for a message: each number cut to :data:`MAX_SHOWN_NUMBER` characters and a
    shape to :data:`MAX_SHOWN_SHAPE`, then ``...`` (``str`` of an int of over 4300 digits even raises)."""
    if isinstance(value, tuple):
        text = "(" + ", ".join(brief(n) for n in value) + ("," if len(value) == 1 else "") + ")"
        return text if len(text) <= MAX_SHOWN_SHAPE else text[:MAX_SHOWN_SHAPE] + "..."
    try:
        text = str(value)
    except ValueError:  # more digits than Python converts; only the leading ones are shown anyway
        digits = int(abs(value).bit_length() * math.log10(2))
        text = str(value // 10 ** (digits - MAX_SHOWN_NUMBER)) + "0" * 8  # still longer than the cut
    return text if len(text) <= MAX_SHOWN_NUMBER else text[:MAX_SHOWN_NUMBER] + "..."


def checked_layout(dtype: np.dtype, shape: tuple[int, ...], grid: tuple[int, ...] | None,
                    where: str) -> int:
    """The body size in bytes of a declared array that may be read; raises its problems otherwise."""
    problem = element_type_problem(dtype)
    if problem is not None:
        problems = [f"{where}: {problem}"]
        if not dtype.hasobject and grid is not None and tuple(shape) != grid and len(shape) > 0:
            problems.append(f"{where}: {shape_problem(tuple(shape), grid)}")
        raise SubmissionError(problems)
    count = element_count(shape)
    if count != grid_voxels(grid) and (grid is not None or count > MAX_UNCHECKED_VOXELS):
        raise SubmissionError(declared_problems(dtype, shape, grid, where))
    return count * dtype.itemsize


def shape_problem(shape: tuple[int, ...], grid: tuple[int, ...]) -> str:
    name = GRID_NAMES.get(grid, "protocol")
    shown = brief(shape)
    base = f"shape {shown}, expected {grid}"
    if len(shape) == len(grid) and sorted(shape) == sorted(grid):
        swapped = [i for i in range(len(grid)) if shape[i] != grid[i]]
        if len(swapped) == 2:
            a, b = swapped
            return f"shape {shown} looks like the {name} grid {grid} with axes {a} and {b} swapped"
        return f"shape {shown} looks like the {name} grid {grid} with its axes permuted"
    if len(shape) == len(grid) + 1 and shape[0] == 1 and shape[1:] == grid:
        return f"{base}: drop the leading batch axis of length 1"
    if len(shape) == len(grid) + 1 and shape[1:] == grid:
        return f"{base}: one file per frame, not a batch of {brief(shape[0])}"
    return base
