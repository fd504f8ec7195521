"""ISO against the official code's outputs (tests/data/reference/golden/iso, README there).

The weights are regenerated from the key names (:func:`occbench_baselines.iso.official_prior.weights.seeded_state_dict`,
the README's ``golden_weights`` rule) and loaded into occbench's modules; every stored array must be
reproduced to float32 rounding: ``max|ours - golden| / max|golden| <= 1e-5`` (the README's tolerance: BLAS
builds and thread counts round differently; with 2 threads on the development machine the full prior is
bitwise equal), and exactly where the computation is a pure gather.

(a)  the full metric prior (Depth-Anything V1 ViT-L + DPT + ZoeDepth head) on the 480x640 test image: the
     network input, block 23's normed tokens, relative depth, metric depth at network size and at image size
     (slow: 24 s at load 1.5, 41 s at load 5 on the 2-core machine, 2.7 GB);
(a2) the ZoeDepth metric head alone on spread-out inputs: metric depth, bin centres, probabilities;
(b)  DepthNet(201, 256, 200, 64) in eval mode and in train mode called once per frame;
(c)  D-FLoSP with the official fusion: ``pvox_1`` (exact) and the 3D UNet input ``x3d``.
"""

from __future__ import annotations

import dataclasses
import gc
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from occbench_baselines.common import pipeline as P  # noqa: E402
from occbench_baselines.common.unet3d import flosp  # noqa: E402
from occbench_baselines.iso import official_prior as OP  # noqa: E402
from occbench_baselines.iso.depthnet import DepthNet, camera_pixel_size  # noqa: E402
from occbench_baselines.iso.dflosp import fuse, voxel_depth_probability  # noqa: E402
from reference_data import REFERENCE_DIR, reference_file  # noqa: E402

GOLDEN = REFERENCE_DIR / "golden" / "iso"
pytestmark = pytest.mark.golden
TOLERANCE = 1e-5


def relative_error(ours: torch.Tensor | np.ndarray, golden: np.ndarray) -> float:
    """``max|ours - golden| / max|golden|`` in float64."""
    ours = ours.detach().numpy() if isinstance(ours, torch.Tensor) else ours
    assert ours.shape == golden.shape, (ours.shape, golden.shape)
    return float(np.abs(ours.astype(np.float64) - golden).max() / np.abs(golden.astype(np.float64)).max())


@pytest.fixture(scope="module")
def rules() -> list[dict]:
    return json.loads(reference_file(GOLDEN / "weights_rules.json").read_text())


def load(name: str) -> dict[str, np.ndarray]:
    with np.load(reference_file(GOLDEN / name)) as z:
        return {k: z[k] for k in z.files}


# ---------------------------------------------------------------- (a) the prior, cheap parts
def test_preprocessing_reproduces_net_input():
    """ToTensor, reflect padding 46/53, 392x518 align-corners resize, ImageNet normalisation."""
    golden = load("prior_depth_anything_vitl_zoedepth.npz")
    net_input, pads = OP.official_preprocess(torch.from_numpy(golden["image_uint8"])[None])
    assert pads == (46, 53)
    assert relative_error(net_input, golden["net_input"]) <= TOLERANCE


def test_golden_test_image_follows_its_definition():
    """The stored image is the README's formula (so the prior test runs on what the README says)."""
    img = load("prior_depth_anything_vitl_zoedepth.npz")["image_uint8"].astype(np.float64)
    h, w = 480, 640
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    ref = np.stack([255 * x / (w - 1), 255 * y / (h - 1), 127.5 + 127.5 * np.sin(x / 40) * np.cos(y / 30)], -1)
    ref[(x - 0.625 * w) ** 2 + (y - 0.4167 * h) ** 2 < (0.125 * w) ** 2] = (230, 40, 40)
    ref[int(0.2083 * h):int(0.4583 * h), int(0.09375 * w):int(0.40625 * w)] = (30, 200, 60)
    ref[int(0.75 * h):int(0.8 * h)] = (250, 250, 250)
    assert np.array_equal(np.clip(np.round(ref), 0, 255), img)


# ---------------------------------------------------------------- (a2) the metric head
@pytest.fixture(scope="module")
def metric_head_golden(rules) -> tuple[dict[str, np.ndarray], dict[str, torch.Tensor]]:
    golden = load("zoedepth_metric_head.npz")
    head_rules = [e for e in rules if e["key"].startswith("net_depth.") and not e["key"].startswith("net_depth.core.")]
    return golden, OP.seeded_state_dict(head_rules, "net_depth.")


def run_head(config: OP.OfficialPriorConfig, golden: dict, state: dict) -> dict[str, torch.Tensor]:
    head = OP.ZoeDepthMetricHead(config)
    head.load_state_dict(state, strict=True)
    feats = {k: torch.from_numpy(golden[k]) for k in ("out_conv", "l4_rn", "r4", "r3", "r2", "r1")}
    with torch.no_grad():
        return head(torch.from_numpy(golden["rel_depth"]), feats)


def test_metric_head_reproduces_golden(metric_head_golden):
    golden, state = metric_head_golden
    assert len(state) == 48
    out = run_head(OP.VITL, golden, state)
    for name in ("metric_depth", "bin_centers", "probs"):
        assert relative_error(out[name], golden[name]) <= TOLERANCE, name
    # the probabilities are distributions over the 64 bins
    assert torch.allclose(out["probs"].sum(1), torch.ones(1, 56, 70), atol=1e-5)


def test_metric_head_attractor_strength_is_the_function_default(metric_head_golden):
    """The official code never passes its configured alpha = 1000 to ``inv_attractor``: 300 is what runs."""
    golden, state = metric_head_golden
    assert OP.VITL.attractor_alpha == 300.0
    out = run_head(dataclasses.replace(OP.VITL, attractor_alpha=1000.0), golden, state)
    assert relative_error(out["bin_centers"], golden["bin_centers"]) > 1e-3


# ---------------------------------------------------------------- (a) the full prior (slow)
@pytest.fixture(scope="module")
def full_prior_trace(rules, tmp_path_factory) -> OP.PriorTrace:
    """The release-size prior with the golden weights, read back from a file in the metric-indoor layout."""
    state = OP.seeded_state_dict(rules, "net_depth.")
    assert len(state) == 455
    path = tmp_path_factory.mktemp("prior") / OP.METRIC_INDOOR_FILENAME
    # the layout ZoeDepth's trainer writes for a DDP-trained model (what the official ISO reads)
    torch.save({"model": {f"module.{k}": v for k, v in state.items()}, "optimizer": None, "epoch": 5}, path)
    del state
    prior = OP.build_official_prior("vitl", weights=path)
    path.unlink()
    image = torch.from_numpy(load("prior_depth_anything_vitl_zoedepth.npz")["image_uint8"])[None]
    trace = prior.trace(image)
    del prior
    gc.collect()
    return trace


@pytest.mark.slow
def test_full_prior_reproduces_golden(full_prior_trace):
    golden = load("prior_depth_anything_vitl_zoedepth.npz")
    trace = full_prior_trace
    assert relative_error(trace.net_input, golden["net_input"]) <= TOLERANCE
    assert relative_error(trace.tokens[3], golden["vit_block23_normed_tokens"]) <= TOLERANCE
    assert relative_error(trace.rel_depth, golden["rel_depth"]) <= TOLERANCE
    assert relative_error(trace.metric_depth_net, golden["metric_depth_net"]) <= TOLERANCE
    metric = trace.metric_depth[0, 0]
    assert relative_error(metric, golden["metric_depth"]) <= TOLERANCE
    # the map is nearly flat (0.6963-0.6976 m): compare its spatial pattern too, in float64. float32
    # rounding of ~0.7 m values is ~1e-4 of the spread, so 1e-2 still rejects any wrong pattern
    ours = metric.numpy().astype(np.float64)
    ref = golden["metric_depth"].astype(np.float64)
    assert relative_error(ours - ours.mean(), ref - ref.mean()) <= 1e-2
    assert np.corrcoef(ours.ravel(), ref.ravel())[0, 1] > 0.9999


# ---------------------------------------------------------------- (b) DepthNet
@pytest.fixture(scope="module")
def depthnet_golden(rules) -> tuple[dict[str, np.ndarray], dict[str, torch.Tensor]]:
    return load("depthnet.npz"), OP.seeded_state_dict(rules, "depthnet_1_1.")


def fresh_depthnet(state: dict[str, torch.Tensor]) -> DepthNet:
    net = DepthNet(201, 256, 200, 64)
    net.load_state_dict(state, strict=True)
    return net


def test_depthnet_eval_reproduces_golden(depthnet_golden):
    golden, state = depthnet_golden
    cam_k = torch.from_numpy(golden["cam_k"])
    assert relative_error(camera_pixel_size(cam_k), golden["se_input_pixel_size"]) <= TOLERANCE
    # the official call's K is the 4x4 padding of the 3x3 K
    assert np.array_equal(golden["intrins_4x4"][:, :3, :3], golden["cam_k"])
    net = fresh_depthnet(state).eval()
    with torch.no_grad():
        logits = net(torch.from_numpy(golden["features"]), torch.from_numpy(golden["metric_depth"]), cam_k)
    assert relative_error(logits, golden["logits_eval"]) <= TOLERANCE


def test_depthnet_train_mode_per_sample_reproduces_golden(depthnet_golden):
    """The official ISO calls DepthNet once per frame, so each frame's BatchNorm uses its own statistics."""
    golden, state = depthnet_golden
    feats, depth = torch.from_numpy(golden["features"]), torch.from_numpy(golden["metric_depth"])
    cam_k = torch.from_numpy(golden["cam_k"])
    net = fresh_depthnet(state).train()
    with torch.no_grad():
        per_sample = torch.cat([net(feats[i:i + 1], depth[i:i + 1], cam_k[i:i + 1]) for i in range(2)])
        batched = fresh_depthnet(state).train()(feats, depth, cam_k)
    assert relative_error(per_sample, golden["logits_train_per_sample"]) <= TOLERANCE
    assert relative_error(batched, golden["logits_train_per_sample"]) > 0.1  # a batched call differs


# ---------------------------------------------------------------- (c) D-FLoSP
@pytest.fixture(scope="module")
def dflosp_inputs() -> dict[str, torch.Tensor | np.ndarray]:
    golden = load("dflosp_official.npz")
    order = ("x", "z", "y")  # NYUv2 stored order; the golden voxel arrays are in world (X, Y, Z) C order
    stored = {name: torch.from_numpy(np.stack([P.world_to_stored_flat(golden[key][i], order) for i in range(2)]))
              for name, key in (("pix", "projected_pix_int32"), ("fov", "fov_mask"), ("z", "pix_z"))}
    assert not set(stored) & set(golden)
    return {**golden, **stored, "pix": stored["pix"].long(),
            "probs": torch.softmax(torch.from_numpy(golden["depth_logits"]), dim=1)}


def test_dflosp_voxel_depth_probability_is_exact(dflosp_inputs):
    g = dflosp_inputs
    pvox = voxel_depth_probability(g["probs"], g["pix"], g["fov"], g["z"], 1, (60, 36, 60))
    assert np.array_equal(pvox.numpy(), g["pvox_1"])
    # the same from world-order voxels, permuted to the stored order inside
    world = voxel_depth_probability(g["probs"], torch.from_numpy(g["projected_pix_int32"]).long(),
                                    torch.from_numpy(g["fov_mask"]), torch.from_numpy(g["pix_z"]), 1,
                                    (60, 60, 36), "xzy")
    assert np.array_equal(world.numpy(), g["pvox_1"])


def test_dflosp_official_fusion_reproduces_x3d(dflosp_inputs):
    g = dflosp_inputs
    grid = (60, 36, 60)
    by_scale = {s: flosp(torch.from_numpy(g[f"x_rgb_1_{s}"]), g["pix"], g["fov"], s, grid) for s in (1, 2, 4, 8)}
    x3d = fuse(by_scale, g["probs"], g["pix"], g["fov"], g["z"], grid, None, fusion="official",
               multi_scale=False)
    assert relative_error(x3d, g["x3d"]) <= TOLERANCE
    # only the 1/8-scale term is depth-weighted (the released loop overwrites the others)
    plain = sum(by_scale.values())
    assert relative_error(plain, g["x3d"]) > 1e-2
