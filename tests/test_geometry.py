"""occbench.geometry: exact official projection (golden file), enumeration order, visibility classes."""

from __future__ import annotations

import numpy as np
import pytest

from occbench.errors import DataError
from occbench.geometry import (
    VIS_FREE,
    VIS_OCCLUDED,
    VIS_OUTSIDE,
    VIS_SURFACE,
    VISIBILITY_NAMES,
    WORLD_GRID,
    Projection,
    default_visibility_tolerance,
    stored_to_world,
    vox2pix,
    voxel_centres,
    voxel_visibility,
    world_to_stored,
)
from reference_data import REFERENCE_DIR, reference_file

GOLDEN = REFERENCE_DIR / "golden" / "golden_nyu_synthetic.npz"


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    with np.load(reference_file(GOLDEN)) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.golden
def test_vox2pix_matches_official_output_exactly(golden: dict[str, np.ndarray]) -> None:
    proj = vox2pix(golden["cam_pose"], golden["cam_k"], golden["vox_origin"])
    assert proj.projected_pix.dtype == np.int64 and proj.projected_pix.shape == (129_600, 2)
    assert proj.fov_mask.dtype == np.bool_ and proj.pix_z.dtype == np.float32
    np.testing.assert_array_equal(proj.projected_pix, golden["projected_pix"])
    np.testing.assert_array_equal(proj.fov_mask, golden["fov_mask"])
    np.testing.assert_array_equal(proj.pix_z, golden["pix_z"])  # bit-exact float32, not allclose


def test_voxel_centres_order_and_values() -> None:
    origin = np.array([-1.5, 0.9, -0.05], dtype=np.float32)
    centres = voxel_centres(origin)
    assert centres.shape == (129_600, 3) and centres.dtype == np.float32
    i, j, k = 7, 31, 5
    flat = i * 2160 + j * 36 + k  # X slowest, Z fastest (MonoScene's vox2pix)
    expected = origin.astype(np.float64) + 0.08 * np.array([i, j, k]) + 0.04
    np.testing.assert_allclose(centres[flat], expected, atol=1e-6)
    assert np.all(np.diff(centres[:36, 2]) > 0) and np.all(centres[:36, :2] == centres[0, :2])


def test_world_stored_round_trip() -> None:
    grid = np.arange(np.prod(WORLD_GRID)).reshape(WORLD_GRID)
    nyu = world_to_stored(grid, ("x", "z", "y"))
    assert nyu.shape == (60, 36, 60) and nyu[3, 5, 7] == grid[3, 7, 5]
    np.testing.assert_array_equal(stored_to_world(nyu, ("x", "z", "y")), grid)
    np.testing.assert_array_equal(world_to_stored(grid, ("x", "y", "z")), grid)


def _looking_along_y(height: float = 1.5) -> np.ndarray:
    """Camera->world of a camera at (2.4, -1, height) looking along +Y (x right, y down, z forward)."""
    pose = np.eye(4, dtype=np.float32)
    pose[:3, 0] = (1, 0, 0)
    pose[:3, 1] = (0, 0, -1)
    pose[:3, 2] = (0, 1, 0)
    pose[:3, 3] = (2.4, -1.0, height)
    return pose


def test_visibility_against_a_flat_wall() -> None:
    pose = _looking_along_y()
    k = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    proj = vox2pix(pose, k, np.zeros(3))
    depth = np.full((480, 640), 3.0, dtype=np.float32)  # a wall 3 m in front (camera z)
    depth[:, :100] = 0.0  # no reading on the left
    codes = voxel_visibility(proj, depth)
    tol = default_visibility_tolerance()
    assert tol == pytest.approx(0.08 * np.sqrt(3) / 2)
    z = proj.pix_z.astype(np.float64)
    u = proj.projected_pix[:, 0]
    fov = proj.fov_mask
    valid = fov & (u >= 100)
    assert np.all(codes[~valid] == VIS_OUTSIDE)
    assert np.all(codes[valid & (z < 3.0 - tol)] == VIS_FREE)
    assert np.all(codes[valid & (np.abs(z - 3.0) <= tol)] == VIS_SURFACE)
    assert np.all(codes[valid & (z > 3.0 + tol)] == VIS_OCCLUDED)
    assert set(np.unique(codes)) == {VIS_OUTSIDE, VIS_FREE, VIS_SURFACE, VIS_OCCLUDED}
    assert VISIBILITY_NAMES[VIS_OCCLUDED] == "occluded" and len(VISIBILITY_NAMES) == 4
    # voxels behind the camera (y < -1 in world) are never visible
    centres = voxel_centres(np.zeros(3))
    assert not np.any(fov[centres[:, 1] < -1.0])


def test_visibility_tolerance_boundaries() -> None:
    pix = np.array([[0, 0], [1, 0], [2, 0], [3, 0]], dtype=np.int64)
    z = np.array([1.9, 2.0, 2.1, 2.0], dtype=np.float32)
    proj = Projection(pix, np.array([True, True, True, False]), z)
    depth = np.full((1, 4), 2.0, dtype=np.float32)
    codes = voxel_visibility(proj, depth, tolerance=0.05)
    assert codes.tolist() == [VIS_FREE, VIS_SURFACE, VIS_OCCLUDED, VIS_OUTSIDE]
    assert voxel_visibility(proj, depth, tolerance=0.2).tolist() == [VIS_SURFACE] * 3 + [VIS_OUTSIDE]
    depth[0, 1] = np.nan
    assert voxel_visibility(proj, depth, tolerance=0.05)[1] == VIS_OUTSIDE


def test_visibility_rejects_bad_depth() -> None:
    proj = vox2pix(_looking_along_y(), np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), np.zeros(3))
    with pytest.raises(DataError, match="2-D"):
        voxel_visibility(proj, np.zeros((480, 640, 1)))
    with pytest.raises(DataError, match="smaller"):
        voxel_visibility(proj, np.ones((240, 320)))
    with pytest.raises(DataError, match="tolerance"):
        voxel_visibility(proj, np.ones((480, 640)), tolerance=-1.0)
