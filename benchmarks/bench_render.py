"""Speed of the isometric voxel splatter (occbench.reporting.render) against matplotlib's 3D ``voxels``.

Run: ``nice python benchmarks/bench_render.py``. Prints seconds per render of a full
60x60x36 grid (a furnished room, and a worst case with 30 % random occupancy, which defeats the hidden-voxel
culling) and, on a grid small enough for matplotlib to finish, the ratio of the two in this same run.
"""

from __future__ import annotations

import io
import time

import numpy as np

from occbench.labels import CLASS_COLORS
from occbench.reporting.render import render_grids_png, render_voxels


def room(shape: tuple[int, int, int] = (60, 60, 36)) -> np.ndarray:
    """A furnished box room in world order (X, Y, Z-up)."""
    g = np.zeros(shape, np.uint8)
    x, y, z = shape
    g[:, :, 0] = 2
    g[:, y - 1, :] = 3
    g[x - 1, :, :] = 3
    g[:, :, z - 1] = 1
    g[x // 3:x // 2, y // 3:y // 2, : z // 4] = 8
    g[x // 2:2 * x // 3, y // 6:y // 3, : z // 3] = 5
    g[x // 6:x // 3, 2 * y // 3:y - 2, : z // 6] = 6
    return g


def best_of(fn, repeat: int = 3) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def matplotlib_voxels(grid: np.ndarray) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    colours = np.zeros(grid.shape + (3,))
    for cid, rgb in CLASS_COLORS.items():
        if 1 <= cid <= 11:
            colours[grid == cid] = np.asarray(rgb) / 255
    ax.voxels((grid >= 1) & (grid <= 11), facecolors=colours)
    fig.savefig(io.BytesIO(), format="png")


def main() -> None:
    full = room()
    rng = np.random.default_rng(0)
    noisy = np.where(rng.random(full.shape) < 0.3, rng.integers(1, 12, full.shape), 0).astype(np.uint8)
    print(f"render_voxels 60x60x36 room:          {best_of(lambda: render_voxels(full)):.3f} s")
    print(f"render_voxels 60x60x36 30% random:    {best_of(lambda: render_voxels(noisy)):.3f} s")
    t = best_of(lambda: render_grids_png(None, full, full, ("x", "y", "z")), repeat=2)
    print(f"full side-by-side PNG (2 views):      {t:.3f} s")
    small = room((24, 24, 14))
    t_splat = best_of(lambda: render_voxels(small))
    t_mpl = best_of(lambda: matplotlib_voxels(small), repeat=1)
    print(f"24x24x14 room: splat {t_splat:.4f} s, matplotlib voxels {t_mpl:.3f} s, ratio {t_mpl / t_splat:.0f}x")


if __name__ == "__main__":
    main()
