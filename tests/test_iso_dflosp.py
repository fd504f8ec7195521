"""ISO D-FLoSP: voxel depth probabilities and the two fusions on both grids."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from occbench.geometry import WORLD_GRID, vox2pix  # noqa: E402
from occbench_baselines.iso.bins import DEFAULT_BINS  # noqa: E402
from occbench_baselines.iso.dflosp import (  # noqa: E402
    OFFICIAL_DEPTH_GAIN,
    downsample_depth_distribution,
    fuse,
    lss_lift,
    to_grid,
    voxel_depth_probability,
)

W, H = 80, 60  # a small image; intrinsics scaled from NYU's
K = np.array([[518.8579 / 8, 0, 320 / 8], [0, 519.4696 / 8, 240 / 8], [0, 0, 1]])
# camera at the origin looking along +z (cam->world identity), grid in front of it
POSE = np.eye(4, dtype=np.float32)
ORIGIN = np.array([-2.4, -1.44, 0.3])
GRIDS = {"nyu": ((60, 36, 60), "xzy"), "occscannet": ((60, 60, 36), "xyz")}


def _projection() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    proj = vox2pix(POSE, K, ORIGIN, image_size=(W, H))
    return (torch.from_numpy(proj.projected_pix)[None], torch.from_numpy(proj.fov_mask)[None],
            torch.from_numpy(proj.pix_z)[None])


def test_voxel_depth_probability_picks_the_bin_at_the_pixel():
    pix, fov, z = _projection()
    assert fov.sum() > 1000
    probs = torch.softmax(torch.randn(1, 64, H, W), dim=1)
    pvox = voxel_depth_probability(probs, pix, fov, z, 1, WORLD_GRID, None)
    assert pvox.shape == (1, 1, *WORLD_GRID)
    flat = pvox.reshape(-1)
    zi = DEFAULT_BINS.index(z[0])
    rng = np.random.default_rng(0)
    checked = 0
    for v in rng.choice(np.nonzero(fov[0].numpy())[0], 50, replace=False):
        if zi[v] < 64:
            u_, v_ = pix[0, v].tolist()
            assert float(flat[v]) == pytest.approx(float(probs[0, zi[v], v_, u_]))
            checked += 1
    assert checked > 20
    assert (flat[~fov[0]] == 0).all()
    # scale 8: the distribution is average-pooled and the pixel floor-divided
    p8 = downsample_depth_distribution(probs, 8)
    assert p8.shape == (1, 64, 8, 10)
    torch.testing.assert_close(p8.sum(1), torch.ones(1, 8, 10))
    pvox8 = voxel_depth_probability(probs, pix, fov, z, 8, WORLD_GRID, None).reshape(-1)
    v = int(np.nonzero((fov[0] & (zi < 64)).numpy())[0][0])
    u_, v_ = pix[0, v].tolist()
    assert float(pvox8[v]) == pytest.approx(float(p8[0, zi[v], v_ // 8, u_ // 8]))


def test_to_grid_reorders_world_to_stored():
    values = torch.arange(int(np.prod(WORLD_GRID)), dtype=torch.float32)[None, None]
    nyu = to_grid(values, WORLD_GRID, "xzy")
    assert nyu.shape == (1, 1, 60, 36, 60)
    # world voxel (i, j, k) -> stored [i, k, j]; flat world index = i*2160 + j*36 + k
    assert float(nyu[0, 0, 3, 5, 7]) == 3 * 2160 + 7 * 36 + 5
    assert to_grid(values, WORLD_GRID, "xyz").shape == (1, 1, 60, 60, 36)


@pytest.mark.parametrize("dataset", ["nyu", "occscannet"])
@pytest.mark.parametrize("fusion", ["official", "paper"])
@pytest.mark.parametrize("multi_scale", [False, True])
def test_fuse_shapes_both_grids(dataset, fusion, multi_scale):
    grid, order = GRIDS[dataset]
    pix, fov, z = _projection()
    c = 4
    flosp = {s: torch.rand(1, c, *grid) for s in (1, 2, 4, 8)}
    probs = torch.softmax(torch.randn(1, 64, H, W), dim=1)
    x3d = fuse(flosp, probs, pix, fov, z, WORLD_GRID, order, fusion=fusion, multi_scale=multi_scale)
    assert x3d.shape == (1, c, *grid)
    assert torch.isfinite(x3d).all()


def test_fusion_formulas():
    grid, order = GRIDS["nyu"]
    pix, fov, z = _projection()
    flosp = {s: torch.rand(1, 3, *grid) for s in (1, 2, 4, 8)}
    probs = torch.softmax(torch.randn(1, 64, H, W), dim=1)
    p = {s: voxel_depth_probability(probs, pix, fov, z, s, WORLD_GRID, order) for s in (1, 2, 4, 8)}
    plain = sum(flosp.values())
    official = fuse(flosp, probs, pix, fov, z, WORLD_GRID, order, fusion="official")
    torch.testing.assert_close(official, plain + OFFICIAL_DEPTH_GAIN * p[1] * flosp[8])
    paper_ms = fuse(flosp, probs, pix, fov, z, WORLD_GRID, order, fusion="paper", multi_scale=True)
    torch.testing.assert_close(paper_ms, sum(p[s] * flosp[s] for s in (1, 2, 4, 8)))
    paper_single = fuse(flosp, probs, pix, fov, z, WORLD_GRID, order, fusion="paper")
    torch.testing.assert_close(paper_single, p[8] * plain)
    official_ms = fuse(flosp, probs, pix, fov, z, WORLD_GRID, order, fusion="official", multi_scale=True)
    torch.testing.assert_close(official_ms, plain + OFFICIAL_DEPTH_GAIN * sum(p[s] * flosp[s] for s in (1, 2, 4, 8)))
    with pytest.raises(ValueError):
        fuse(flosp, probs, pix, fov, z, WORLD_GRID, order, fusion="sum")


def test_fuse_gradient_reaches_depth_probs():
    grid, order = GRIDS["occscannet"]
    pix, fov, z = _projection()
    logits = torch.randn(1, 64, H, W, requires_grad=True)
    flosp = {s: torch.rand(1, 2, *grid) for s in (1, 2, 4, 8)}
    fuse(flosp, torch.softmax(logits, 1), pix, fov, z, WORLD_GRID, order).sum().backward()
    assert logits.grad.abs().sum() > 0


def test_lss_lift_puts_feature_at_the_depth_of_the_peak():
    """A one-hot depth at bin k lifts each pixel's feature to the voxel at that depth along its ray."""
    grid, order = GRIDS["occscannet"]
    k_bin = 30  # centre ~2.3 m: inside the grid (z from 0.3 to 3.18 m)
    probs = torch.zeros(1, 64, H, W)
    probs[:, k_bin] = 1.0
    feats = torch.ones(1, 1, H // 8, W // 8)
    out = lss_lift(feats, probs, torch.from_numpy(K)[None].float(), torch.from_numpy(POSE)[None],
                   torch.from_numpy(ORIGIN)[None].float(), WORLD_GRID, order)
    assert out.shape == (1, 1, *grid)
    occupied = torch.nonzero(out[0, 0])
    assert len(occupied) > 10
    # camera z of those voxel centres (pose = identity, so world z) is within a voxel of the bin centre
    zc = ORIGIN[2] + 0.08 * (occupied[:, 2].numpy() + 0.5)
    centre = DEFAULT_BINS.centres()[k_bin]
    assert np.all(np.abs(zc - centre) < 0.08)
    assert float(out.sum()) <= (H // 8) * (W // 8) + 1e-4  # each pixel contributes at most its weight 1
