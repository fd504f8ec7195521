"""Voxel and camera geometry shared by the evaluator's breakdowns and both baselines (torch-free).

Conventions (formats.md §4, MonoScene ``helpers.py::vox2pix``):

* the grid is enumerated in world order (X, Y, Z-up) = (60, 60, 36) with an ``ij`` meshgrid, flattened in
  C order (``flat = i*2160 + j*36 + k``);
* voxel centre ``c = voxel_origin + 0.08 * (idx + 0.5)`` (float32, as the official numba helper);
* ``p_cam = inv(cam_pose) @ [c; 1]`` (float32); ``u = round(fx*x/z + cx)``, ``v = round(fy*y/z + cy)``
  with numpy's round-half-to-even, as ``np.round``; ``pix_z = z`` (camera-frame depth);
* ``fov_mask = (0 <= u < W) & (0 <= v < H) & (z > 0)``;
* NYUv2 stores its target as (X, Z, Y) = (60, 36, 60): :func:`world_to_stored` swaps the last two axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VOXEL_SIZE: float = 0.08
SCENE_SIZE: tuple[float, float, float] = (4.8, 4.8, 2.88)
#: world-order grid (X, Y, Z); hard-coded rather than ceil(scene/voxel), which can give 61 (formats.md §4.1)
WORLD_GRID: tuple[int, int, int] = (60, 60, 36)
IMAGE_SIZE: tuple[int, int] = (640, 480)  # (W, H)


@dataclass(frozen=True)
class Projection:
    """Result of :func:`vox2pix`, all in world enumeration order (N = 129,600 voxels)."""

    projected_pix: np.ndarray  # (N, 2) int64 as (u, v)
    fov_mask: np.ndarray  # (N,) bool
    pix_z: np.ndarray  # (N,) float32


def voxel_centres(voxel_origin: np.ndarray, voxel_size: float = VOXEL_SIZE,
                  grid: tuple[int, int, int] = WORLD_GRID) -> np.ndarray:
    """World coordinates (N, 3) float32 of the voxel centres in world enumeration order."""
    ii, jj, kk = np.meshgrid(np.arange(grid[0]), np.arange(grid[1]), np.arange(grid[2]), indexing="ij")
    idx = np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1).astype(np.float32)
    origin = np.asarray(voxel_origin, dtype=np.float32).reshape(1, 3)
    return (origin + np.float32(voxel_size) * (idx + np.float32(0.5))).astype(np.float32)


def world_to_camera(points: np.ndarray, cam_pose: np.ndarray) -> np.ndarray:
    """Transform world points (N, 3) into the camera frame with ``inv(cam_pose)`` (cam_pose = cam->world)."""
    world_to_cam = np.linalg.inv(np.asarray(cam_pose, dtype=np.float32)).astype(np.float32)
    return (points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]).astype(np.float32)


def vox2pix(cam_pose: np.ndarray, cam_k: np.ndarray, voxel_origin: np.ndarray,
            image_size: tuple[int, int] = IMAGE_SIZE, voxel_size: float = VOXEL_SIZE,
            grid: tuple[int, int, int] = WORLD_GRID) -> Projection:
    """Project every voxel centre into the image with the official rounding (see the module docstring).

    Args:
        cam_pose: (4, 4) camera->world.
        cam_k: (3, 3) intrinsics for an image of ``image_size`` = (W, H).
        voxel_origin: (3,) world position of the corner of voxel (0, 0, 0).
    """
    cam = world_to_camera(voxel_centres(voxel_origin, voxel_size, grid), cam_pose)
    k = np.asarray(cam_k, dtype=np.float32)
    x, y, z = cam[:, 0], cam[:, 1], cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(x * k[0, 0] / z + k[0, 2])
        v = np.round(y * k[1, 1] / z + k[1, 2])
    u = np.nan_to_num(u, nan=-1, posinf=-1, neginf=-1)
    v = np.nan_to_num(v, nan=-1, posinf=-1, neginf=-1)
    u = np.clip(u, -(2**31), 2**31).astype(np.int64)
    v = np.clip(v, -(2**31), 2**31).astype(np.int64)
    width, height = image_size
    fov = (u >= 0) & (u < width) & (v >= 0) & (v < height) & (z > 0)
    return Projection(projected_pix=np.stack([u, v], axis=1), fov_mask=fov, pix_z=z.astype(np.float32))


def world_to_stored(grid_world: np.ndarray, dataset_axis_order: tuple[str, str, str]) -> np.ndarray:
    """Reorder a world-order (X, Y, Z) grid (leading axes) into a dataset's stored order.

    ``("x", "z", "y")`` (NYUv2) swaps the last two axes; ``("x", "y", "z")`` returns the grid unchanged.
    Extra trailing axes (channels) are not supported; put channels first and call per channel.
    """
    perm = tuple("xyz".index(a) for a in dataset_axis_order)
    return np.transpose(grid_world, perm)
