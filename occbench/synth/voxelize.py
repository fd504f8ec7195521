"""Label volumes of a synthetic room, at SSCNet's 0.02 m resolution, then block-downsampled.

A fine voxel ``a`` covers ``[o + 0.02 a, o + 0.02 (a + 1)]`` on each axis and takes the label of the
geometry containing its *centre* (later boxes win). Filling order: everything 255 (outside the room),
then the wall slab box, the floor and ceiling slabs, the interior as empty (0), the windows and the
furniture. Because the 0.08 m voxel ``i`` is exactly the 4x4x4 block of fine voxels ``4i..4i+3``, its
centre is ``o + 0.08 (i + 0.5)``, the centre :func:`occbench.geometry.vox2pix` projects: the labels and
the projection line up without the 1 cm offset of real NYUv2 (whose 0.02 m origin is SSCNet's first sample
point, so a 4x4x4 block's centroid lies 0.03 m from it, not 0.04 m).

The 0.08 m and 0.32 m targets are MonoScene's ``_downsample_label`` rule (``monoscene/data/NYU/preprocess.py``)
applied to the fine grid, via :func:`occbench.datasets.formats.downsample_labels`, after mapping the raw NYU ids to the
12 SSC ids with :func:`occbench.labels.nyu36_to_11_table` (as MonoScene's preprocessing does).
"""

from __future__ import annotations

import math

import numpy as np

from occbench.datasets.formats import downsample_labels
from occbench.labels import nyu36_to_11_table
from occbench.synth.layout import RAW_CEILING, RAW_FLOOR, RAW_WALL, SHELL_THICKNESS, Scene

FINE_VOXEL: float = 0.02
#: fine grid in world order (X, Y, Z) = 4 x (60, 60, 36)
FINE_GRID_WORLD: tuple[int, int, int] = (240, 240, 144)
_LUT = nyu36_to_11_table()


def _index_range(lo: float, hi: float, origin: float, n: int) -> tuple[int, int]:
    """Fine voxels ``a`` with centre ``origin + 0.02 (a + 0.5)`` in ``[lo, hi]``, as a slice ``[a0, a1)``."""
    a0 = math.ceil((lo - origin) / FINE_VOXEL - 0.5 - 1e-9)
    a1 = math.floor((hi - origin) / FINE_VOXEL - 0.5 + 1e-9) + 1
    return max(a0, 0), min(a1, n)


def _fill(grid: np.ndarray, origin: np.ndarray, lo: np.ndarray, hi: np.ndarray, value: int) -> None:
    ranges = [_index_range(float(lo[a]), float(hi[a]), float(origin[a]), grid.shape[a]) for a in range(3)]
    if all(r[1] > r[0] for r in ranges):
        (x0, x1), (y0, y1), (z0, z1) = ranges
        grid[x0:x1, y0:y1, z0:z1] = value


def raw_fine_grid(scene: Scene, voxel_origin: np.ndarray, *, classes: bool = False) -> np.ndarray:
    """(240, 240, 144) uint8 raw NYU ids in world order (X, Y, Z) at 0.02 m; 255 outside the room.

    With ``classes=True`` every box is filled with its 12-class id instead, which equals
    ``nyu36_to_11_table()[raw grid]`` voxel for voxel but skips an 8.3 M-element table lookup.
    """
    origin = np.asarray(voxel_origin, dtype=np.float64)
    grid = np.full(FINE_GRID_WORLD, 255, dtype=np.uint8)
    lx, ly, h = scene.size
    t = SHELL_THICKNESS
    _fill(grid, origin, np.array([-t, -t, -t]), np.array([lx + t, ly + t, h + t]), RAW_WALL)
    _fill(grid, origin, np.array([-t, -t, -t]), np.array([lx + t, ly + t, 0.0]), RAW_FLOOR)
    _fill(grid, origin, np.array([-t, -t, h]), np.array([lx + t, ly + t, h + t]), RAW_CEILING)
    # the interior's bounds are surfaces: centres exactly on them belong to the shell (open interval)
    eps = 1e-6
    _fill(grid, origin, np.array([eps, eps, eps]), np.array([lx - eps, ly - eps, h - eps]), 0)
    for box in scene.boxes:
        _fill(grid, origin, box.lo, box.hi, int(_LUT[box.raw_id]) if classes else box.raw_id)
    return grid


def targets_from_fine(raw_world: np.ndarray, *, mapped: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(target_1_4 (60, 60, 36), target_1_16 (15, 15, 9))`` uint8 in world order from a fine grid.

    ``raw_world`` holds raw NYU ids (mapped 36 -> 11 first, as MonoScene) unless ``mapped`` says it already
    holds the 12-class ids (:func:`raw_fine_grid` with ``classes=True``).
    """
    labels = raw_world if mapped else _LUT[raw_world]
    return downsample_labels(labels, 4), downsample_labels(labels, 16)
