"""Voxel and camera geometry shared by the evaluator's breakdowns and both baselines (torch-free).

Conventions (MonoScene ``monoscene/data/utils/helpers.py::vox2pix`` and ``fusion.py``, f52bbb1), reproduced
bit for bit:

* the grid is enumerated in world order (X, Y, Z-up) = (60, 60, 36) with an ``ij`` meshgrid, flattened in
  C order (``flat = i*2160 + j*36 + k``);
* voxel centre ``c = voxel_origin + 0.08*idx + 0.08*0.5``: as the official numba ``vox2world`` it is
  evaluated in float64 (the Python-float voxel size promotes the float32 operands) and stored as float32;
* ``p_cam = inv(cam_pose) @ [c; 1]`` with ``inv`` of the float32 pose and a float32 ``np.dot``
  (``fusion.rigid_transform``); ``pix_z = z`` (camera-frame depth, float32);
* ``u = int(round(x*fx/z + cx))``, ``v = int(round(y*fy/z + cy))`` in float32 with float32 intrinsics and
  numpy's round-half-to-even (numba ``cam2pix``);
* ``fov_mask = (0 <= u < W) & (0 <= v < H) & (z > 0)``;
* NYUv2 stores its target as (X, Z, Y) = (60, 36, 60): :func:`world_to_stored` swaps the last two axes.

Per-voxel visibility (:func:`voxel_visibility`) compares ``pix_z`` with the depth map at the voxel's pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from occbench.errors import DataError

VOXEL_SIZE: float = 0.08
SCENE_SIZE: tuple[float, float, float] = (4.8, 4.8, 2.88)
#: world-order grid (X, Y, Z); hard-coded rather than ceil(scene/voxel), which can give 61 (MonoScene ``vox2pix``)
WORLD_GRID: tuple[int, int, int] = (60, 60, 36)
IMAGE_SIZE: tuple[int, int] = (640, 480)  # (W, H)

#: visibility codes returned by :func:`voxel_visibility` (index = code)
VIS_OUTSIDE: int = 0  # outside the camera frustum: behind the camera, outside the image, or no depth reading
VIS_FREE: int = 1  # observed free space: in front of the observed surface (z < d - tol)
VIS_SURFACE: int = 2  # on the observed surface: |z - d| <= tol
VIS_OCCLUDED: int = 3  # behind the observed surface: z > d + tol
VISIBILITY_NAMES: tuple[str, ...] = ("outside_frustum", "observed_free", "observed_surface", "occluded")


@dataclass(frozen=True)
class Projection:
    """Result of :func:`vox2pix`, all in world enumeration order (N = 129,600 voxels)."""

    projected_pix: np.ndarray  # (N, 2) int64 as (u, v)
    fov_mask: np.ndarray  # (N,) bool
    pix_z: np.ndarray  # (N,) float32


def voxel_indices(grid: tuple[int, int, int] = WORLD_GRID) -> np.ndarray:
    """Integer voxel indices (N, 3) int64 in world enumeration order (``ij`` meshgrid, C-order flatten)."""
    ii, jj, kk = np.meshgrid(np.arange(grid[0]), np.arange(grid[1]), np.arange(grid[2]), indexing="ij")
    return np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1)


@lru_cache(maxsize=4)
def _float_indices(grid: tuple[int, int, int]) -> np.ndarray:
    """:func:`voxel_indices` as float64 (read-only, cached: every projection of a grid reuses it)."""
    idx = voxel_indices(grid).astype(np.float32).astype(np.float64)
    idx.setflags(write=False)
    return idx


def voxel_centres(voxel_origin: np.ndarray, voxel_size: float = VOXEL_SIZE,
                  grid: tuple[int, int, int] = WORLD_GRID) -> np.ndarray:
    """World coordinates (N, 3) float32 of the voxel centres in world enumeration order.

    ``c = float32(float64(origin_f32) + size*idx + size*0.5)``, the operation order and precision of
    MonoScene's numba ``TSDFVolume.vox2world`` (float32 origin and indices, Python-float voxel size).
    """
    idx = _float_indices(tuple(int(g) for g in grid))  # type: ignore[arg-type]
    origin = np.asarray(voxel_origin, dtype=np.float32).reshape(1, 3).astype(np.float64)
    size = float(voxel_size)
    return ((origin + size * idx) + size * 0.5).astype(np.float32)


def world_to_camera(points: np.ndarray, cam_pose: np.ndarray) -> np.ndarray:
    """Transform world points (N, 3) into the camera frame with ``inv(cam_pose)`` (cam_pose = cam->world).

    As ``fusion.rigid_transform``: homogeneous float32 points, float32 ``inv(cam_pose)``, one float32
    ``np.dot`` (the same BLAS call, hence the same rounding as the official code).
    """
    world_to_cam = np.linalg.inv(np.asarray(cam_pose, dtype=np.float32))
    pts = np.asarray(points, dtype=np.float32)
    homogeneous = np.hstack([pts, np.ones((len(pts), 1), dtype=np.float32)])
    return np.dot(world_to_cam, homogeneous.T).T[:, :3].astype(np.float32, copy=False)


def vox2pix(cam_pose: np.ndarray, cam_k: np.ndarray, voxel_origin: np.ndarray,
            image_size: tuple[int, int] = IMAGE_SIZE, voxel_size: float = VOXEL_SIZE,
            grid: tuple[int, int, int] = WORLD_GRID) -> Projection:
    """Project every voxel centre into the image with the official arithmetic (see the module docstring).

    Args:
        cam_pose: (4, 4) camera->world.
        cam_k: (3, 3) intrinsics for an image of ``image_size`` = (W, H).
        voxel_origin: (3,) world position of the corner of voxel (0, 0, 0).

    Returns:
        :class:`Projection` matching MonoScene's ``vox2pix`` value for value (``projected_pix``,
        ``fov_mask``, ``pix_z``).
    """
    cam = world_to_camera(voxel_centres(voxel_origin, voxel_size, grid), cam_pose)
    k = np.asarray(cam_k, dtype=np.float32)
    x, y, z = cam[:, 0], cam[:, 1], cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        u = np.round(x * k[0, 0] / z + k[0, 2])
        v = np.round(y * k[1, 1] / z + k[1, 2])
    # z == 0 gives inf/nan; the official int() would raise there, any out-of-image value is equivalent
    u = np.nan_to_num(u, nan=-1, posinf=-1, neginf=-1)
    v = np.nan_to_num(v, nan=-1, posinf=-1, neginf=-1)
    u = np.clip(u, -(2**31), 2**31).astype(np.int64)
    v = np.clip(v, -(2**31), 2**31).astype(np.int64)
    width, height = image_size
    fov = (u >= 0) & (u < width) & (v >= 0) & (v < height) & (z > 0)
    return Projection(projected_pix=np.stack([u, v], axis=1), fov_mask=fov, pix_z=z.astype(np.float32))


def default_visibility_tolerance(voxel_size: float = VOXEL_SIZE) -> float:
    """Half the voxel diagonal, ``voxel_size * sqrt(3) / 2`` (0.0693 m at 0.08 m voxels).

    A voxel whose centre lies within this distance of the observed depth intersects the surface's
    depth layer whatever the orientation of the surface along the ray.
    """
    return float(voxel_size) * float(np.sqrt(3.0)) / 2.0


def voxel_visibility(projection: Projection, depth_m: np.ndarray, *, tolerance: float | None = None,
                     voxel_size: float = VOXEL_SIZE) -> np.ndarray:
    """Visibility class of every voxel from one depth map (world enumeration order, (N,) uint8).

    With ``d = depth_m[v, u]`` at the voxel centre's pixel and ``z = pix_z`` (both camera-frame depth
    along the optical axis, as NYU/ScanNet depth maps store it) and ``tol`` = ``tolerance``
    (default :func:`default_visibility_tolerance`, half a voxel diagonal):

    * :data:`VIS_OUTSIDE` (0): outside the FOV mask (behind the camera or outside the image) or ``d`` is
      not a valid reading (``d <= 0`` or not finite);
    * :data:`VIS_FREE` (1): ``z < d - tol`` (seen through: free space in front of the surface);
    * :data:`VIS_SURFACE` (2): ``|z - d| <= tol``;
    * :data:`VIS_OCCLUDED` (3): ``z > d + tol``.

    Names are :data:`VISIBILITY_NAMES`. Reshape to :data:`WORLD_GRID` and use :func:`world_to_stored` to
    line the codes up with a stored target.

    Raises:
        DataError: ``depth_m`` is not a 2-D map covering every in-FOV pixel.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise DataError(f"depth map must be 2-D (H, W), got shape {depth.shape}")
    tol = default_visibility_tolerance(voxel_size) if tolerance is None else float(tolerance)
    if not tol >= 0:
        raise DataError(f"visibility tolerance must be >= 0, got {tolerance}")
    fov = np.asarray(projection.fov_mask, dtype=bool)
    pix = projection.projected_pix
    codes = np.full(fov.shape[0], VIS_OUTSIDE, dtype=np.uint8)
    idx = np.flatnonzero(fov)
    if idx.size == 0:
        return codes
    u, v = pix[idx, 0], pix[idx, 1]
    if int(u.max()) >= depth.shape[1] or int(v.max()) >= depth.shape[0]:
        raise DataError(f"depth map of shape {depth.shape} is smaller than the projection's image "
                        f"(needs at least {int(v.max()) + 1}x{int(u.max()) + 1})")
    d = depth[v, u].astype(np.float64)
    z = projection.pix_z[idx].astype(np.float64)
    valid = np.isfinite(d) & (d > 0)
    sub = np.full(idx.size, VIS_OUTSIDE, dtype=np.uint8)
    sub[valid & (z < d - tol)] = VIS_FREE
    sub[valid & (np.abs(z - d) <= tol)] = VIS_SURFACE
    sub[valid & (z > d + tol)] = VIS_OCCLUDED
    codes[idx] = sub
    return codes


def world_to_stored(grid_world: np.ndarray, dataset_axis_order: tuple[str, str, str]) -> np.ndarray:
    """Reorder a world-order (X, Y, Z) grid (leading axes) into a dataset's stored order.

    ``("x", "z", "y")`` (NYUv2) swaps the last two axes; ``("x", "y", "z")`` returns the grid unchanged.
    Extra trailing axes (channels) are not supported; put channels first and call per channel.
    """
    perm = tuple("xyz".index(a) for a in dataset_axis_order)
    return np.transpose(grid_world, perm)


def stored_to_world(grid_stored: np.ndarray, dataset_axis_order: tuple[str, str, str]) -> np.ndarray:
    """Inverse of :func:`world_to_stored`: a stored grid back to world order (X, Y, Z)."""
    perm = tuple(dataset_axis_order.index(a) for a in "xyz")
    return np.transpose(grid_stored, perm)
