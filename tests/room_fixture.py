"""A tiny procedural in-memory dataset in the Occ-ScanNet layout conventions (60x60x36, X-Y-Z stored).

Test scaffolding (tests/test_monoscene.py, tests/test_color_jitter.py): seconds-sized frames held in memory,
where the embedded synthetic benchmark (``occbench.synth``) would be generated to disk first. Each frame is a
box room (floor, ceiling, walls, a window) with a few furniture boxes, seen by a camera standing near one wall;
the image is the voxel colours splatted with a z-buffer, so the image carries the layout a model has to learn.
Voxels behind the walls are unknown (255). Everything is a pure function of (seed, frame index).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from occbench import DatasetReader, Frame, SplitSpec
from occbench.geometry import WORLD_GRID, vox2pix
from occbench.labels import CLASS_COLORS

NYU_K = np.array([[518.8579, 0.0, 320.0], [0.0, 518.8579, 240.0], [0.0, 0.0, 1.0]])


def _look_at_pose(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """cam->world pose of a camera at ``eye`` looking at ``target`` (x right, y down, z forward)."""
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, fwd, eye
    return pose.astype(np.float32)


def downsample_target(target: np.ndarray, factor: int = 4) -> np.ndarray:
    """Majority label of each ``factor``^3 block over non-255 voxels (255 when the block is all unknown)."""
    a, b, c = (s // factor for s in target.shape)
    blocks = target[: a * factor, : b * factor, : c * factor].reshape(a, factor, b, factor, c, factor)
    blocks = blocks.transpose(0, 2, 4, 1, 3, 5).reshape(a * b * c, -1).astype(np.int64)
    counts = np.zeros((blocks.shape[0], 256), dtype=np.int64)
    np.add.at(counts, (np.repeat(np.arange(blocks.shape[0]), blocks.shape[1]), blocks.reshape(-1)), 1)
    unknown = counts[:, 255] == blocks.shape[1]
    counts[:, 255] = -1
    out = counts.argmax(axis=1).astype(np.uint8)
    out[unknown] = 255
    return out.reshape(a, b, c)


def make_room(seed: int, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(target (60,60,36) uint8 X-Y-Z, cam_pose, voxel_origin, image (480,640,3) uint8) of one frame."""
    rng = np.random.default_rng([seed, index])
    gx, gy, gz = WORLD_GRID
    t = np.zeros(WORLD_GRID, dtype=np.uint8)
    x0, x1 = rng.integers(2, 10), rng.integers(50, 58)
    y0, y1 = rng.integers(2, 10), rng.integers(50, 58)
    ceil = rng.integers(28, 35)
    t[:, :, 0:2] = 2  # floor
    t[:, :, ceil:] = 1  # ceiling
    t[x0 - 2:x0, :, :ceil] = 3
    t[x1:x1 + 2, :, :ceil] = 3
    t[:, y1:y1 + 2, :ceil] = 3
    wx = rng.integers(x0 + 5, x1 - 15)
    t[wx:wx + 10, y1:y1 + 2, 12:24] = 4  # a window in the far wall
    for _ in range(rng.integers(2, 5)):  # furniture boxes
        cls = int(rng.choice([5, 6, 7, 8, 9, 10, 11]))
        sx, sy, sz = rng.integers(4, 12), rng.integers(4, 12), rng.integers(4, 14)
        bx, by = rng.integers(x0, max(x0 + 1, x1 - sx)), rng.integers(y0 + 15, max(y0 + 16, y1 - sy))
        t[bx:bx + sx, by:by + sy, 2:2 + sz] = cls
    t[: max(x0 - 2, 0)] = 255  # behind the side walls: unknown
    t[x1 + 2:] = 255
    t[:, y1 + 2:] = 255
    origin = np.array([-2.4, 0.0, 0.0], dtype=np.float32) + rng.normal(0, 0.05, 3).astype(np.float32)
    eye = origin + np.array([2.4 + rng.normal(0, 0.2), -0.3, 1.3 + rng.normal(0, 0.1)])
    look = origin + np.array([2.4 + rng.normal(0, 0.4), 3.0, 0.8])
    pose = _look_at_pose(eye.astype(np.float64), look.astype(np.float64))
    image = render(t, pose, origin, rng)
    return t, pose, origin, image


def render(target_world: np.ndarray, pose: np.ndarray, origin: np.ndarray,
           rng: np.random.Generator) -> np.ndarray:
    """Z-buffer splat of occupied voxel colours (3x3 pixel footprint) plus noise; background grey."""
    proj = vox2pix(pose, NYU_K, origin)
    lab = target_world.reshape(-1)
    keep = proj.fov_mask & (lab != 0) & (lab != 255)
    u, v, z, c = proj.projected_pix[keep, 0], proj.projected_pix[keep, 1], proj.pix_z[keep], lab[keep]
    palette = np.array([CLASS_COLORS[i] for i in range(12)], dtype=np.float32)
    img = np.full((480, 640, 3), 90.0, dtype=np.float32)
    depth = np.full((480, 640), np.inf, dtype=np.float32)
    radius = np.clip((518.0 * 0.08 / np.maximum(z, 0.1) / 2).astype(np.int64), 1, 20)
    order = np.argsort(-z)  # far first, near overwrite
    for r in np.unique(radius):
        sel = order[radius[order] == r]
        for du in range(-r, r + 1, max(1, r // 2)):
            for dv in range(-r, r + 1, max(1, r // 2)):
                uu, vv = np.clip(u[sel] + du, 0, 639), np.clip(v[sel] + dv, 0, 479)
                closer = z[sel] < depth[vv, uu]
                depth[vv[closer], uu[closer]] = z[sel][closer]
                img[vv[closer], uu[closer]] = palette[c[sel][closer]]
    shade = np.clip(1.2 - 0.08 * np.where(np.isfinite(depth), depth, 6.0), 0.5, 1.2)[..., None]
    img = img * shade + rng.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


class FixtureReader(DatasetReader):
    """In-memory procedural rooms; splits ``train`` (``n_train`` frames) and ``val``/``test`` (``n_val``).

    Frame ids ``roomNNNN/00000`` (one frame per scene). ``empty_frames`` lists frames whose target has no
    occupied voxel (``n_empty`` of the training frames are made empty on purpose, to exercise skipping).
    """

    stored_grid = WORLD_GRID
    stored_axis_order = ("x", "y", "z")

    def __init__(self, root: object = None, *, n_train: int = 16, n_val: int = 4, seed: int = 0,
                 n_empty: int = 0) -> None:
        super().__init__(str(root or "fixture:"))
        self.seed, self.n_train, self.n_val, self.n_empty = seed, n_train, n_val, n_empty
        self._ids = {"train": [f"room{i:04d}/00000" for i in range(n_train)],
                     "val": [f"room{i:04d}/00000" for i in range(n_train, n_train + n_val)]}
        self.empty_frames = frozenset(self._ids["train"][:n_empty])

    def frame_ids(self, split: SplitSpec) -> list[str]:
        name = "val" if split.name in ("val", "test") else "train"
        return list(self._ids[name])

    @lru_cache(maxsize=512)  # noqa: B019 - a reader lives for one run
    def _frame(self, frame_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        index = int(frame_id[4:8])
        t, pose, origin, image = make_room(self.seed, index)
        if frame_id in self.empty_frames:
            t = np.where(t == 255, 255, 0).astype(np.uint8)
        return t, pose, origin, image

    def load_target(self, frame_id: str) -> np.ndarray:
        return self._frame(frame_id)[0].copy()

    def load_frame(self, frame_id: str, *, with_image: bool = True) -> Frame:
        t, pose, origin, image = self._frame(frame_id)
        return Frame(frame_id=frame_id, scene_id=self.scene_of(frame_id), image=image if with_image else None,
                     depth=None, cam_k=NYU_K.copy(), cam_pose=pose.copy(), voxel_origin=origin.copy(),
                     target=t.copy(), target_1_16=downsample_target(t))
