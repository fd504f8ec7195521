"""ISO depth branch: LID bins, depth BCE, DepthNet, depth priors (incl. the real transformers loading path)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from occbench.errors import DataError, UsageError  # noqa: E402
from occbench_baselines.iso.bins import DEFAULT_BINS, LIDBins  # noqa: E402
from occbench_baselines.iso.depth_loss import depth_bce_loss, gt_depth_bins  # noqa: E402
from occbench_baselines.iso.depth_prior import (  # noqa: E402
    DepthAnythingPrior,
    DepthPrior,
    GroundTruthPrior,
    SimulatedPrior,
    ZoeDepthPrior,
    _import_transformers,
    build_depth_prior,
    prior_depth_stats,
)
from occbench_baselines.iso.depthnet import DepthNet, camera_pixel_size  # noqa: E402
from reference_data import REFERENCE_DIR, reference_file  # noqa: E402

REF = REFERENCE_DIR
NYU_K = torch.tensor([[[518.8579, 0.0, 320.0], [0.0, 519.4696, 240.0], [0.0, 0.0, 1.0]]])


# ---------------------------------------------------------------- bins
def test_bin_layout_is_the_official_lid_of_64_bins_over_0_to_10_m():
    b = DEFAULT_BINS
    assert b.n_bins == 64
    assert b.bin_size == pytest.approx(20 / (64 * 65))
    edges = b.edges()
    assert edges[0] == 0.0 and edges[-1] == pytest.approx(10.0)
    widths = np.diff(edges)
    assert widths[0] == pytest.approx(0.0048077, rel=1e-4) and widths[-1] == pytest.approx(0.3077, rel=1e-3)
    np.testing.assert_allclose(widths, b.bin_size * np.arange(1, 65))


def test_bins_round_trip_edges_and_centres():
    b = DEFAULT_BINS
    edges = torch.tensor(b.edges(), dtype=torch.float64)
    # just above each edge k -> bin k; just below edge k -> bin k - 1 (edges themselves sit on the boundary)
    above = b.index(edges[:-1] + 1e-9)
    below = b.index(edges[1:] - 1e-9)
    assert above.tolist() == list(range(64))
    assert below.tolist() == list(range(64))
    centres = torch.tensor(b.centres(), dtype=torch.float64)
    assert b.index(centres).tolist() == list(range(64))
    assert b.index(centres.float()).tolist() == list(range(64))
    assert b.index_np(b.centres()).tolist() == list(range(64))


def test_bins_invalid_go_to_n():
    b = DEFAULT_BINS
    d = torch.tensor([-1.0, float("nan"), float("inf"), 10.0, 10.5, 1e5, 0.0, 9.99])
    assert b.index(d).tolist() == [64, 64, 64, 64, 64, 64, 0, 63]
    assert b.index_np(d.numpy()).tolist() == [64, 64, 64, 64, 64, 64, 0, 63]


def test_bins_other_layout_and_expected_depth():
    b = LIDBins(n_bins=8, depth_min=1.0, depth_max=5.0)
    assert b.edges()[-1] == pytest.approx(5.0)
    onehot = torch.zeros(1, 8, 1, 1)
    onehot[0, 3] = 1
    assert float(b.expected_depth(onehot)) == pytest.approx(b.centres()[3])


# ---------------------------------------------------------------- depth loss
def test_depth_loss_hand_made_cases():
    # one valid pixel at bin 5 with P = onehot(5) * 0.5 + 0.5/64 elsewhere ...
    probs = torch.full((1, 64, 1, 2), 1.0 / 64)
    depth = torch.zeros(1, 1, 2)
    depth[0, 0, 0] = float(DEFAULT_BINS.centres()[5])
    # pixel 1 has no reading (0) -> ignored; the loss is the BCE sum over bins of pixel 0 divided by 1
    expected = -(math.log(1 / 64) + 63 * math.log(1 - 1 / 64))
    assert float(depth_bce_loss(probs, depth)) == pytest.approx(expected, rel=1e-5)
    # a perfect prediction has zero loss
    perfect = torch.zeros(1, 64, 1, 2)
    perfect[0, 5, 0, 0] = 1.0
    assert float(depth_bce_loss(perfect, depth)) == pytest.approx(0.0, abs=1e-6)
    # a confidently wrong one hits torch's log clamp (-100) twice: at the true bin and at the wrong bin
    wrong = torch.zeros(1, 64, 1, 2)
    wrong[0, 6, 0, 0] = 1.0
    assert float(depth_bce_loss(wrong, depth)) == pytest.approx(200.0, rel=1e-6)


def test_depth_loss_normalises_by_foreground_count_not_pixels():
    probs = torch.full((1, 64, 2, 2), 1.0 / 64)
    one = torch.zeros(1, 2, 2)
    one[0, 0, 0] = 2.0
    two = one.clone()
    two[0, 1, 1] = 3.0
    # per-pixel loss is identical for uniform P, so the mean over foreground is the same
    assert float(depth_bce_loss(probs, one)) == pytest.approx(float(depth_bce_loss(probs, two)), rel=1e-6)
    # no valid pixel: 0, not NaN (max(1, #fg))
    assert float(depth_bce_loss(probs, torch.zeros(1, 2, 2))) == 0.0
    # out-of-range depth (> 10 m) is invalid too
    assert float(depth_bce_loss(probs, torch.full((1, 2, 2), 12.0))) == 0.0


def test_depth_loss_nearest_resize_and_gradient():
    gt = torch.tensor([[[1.0, 1.0, 3.0, 3.0], [1.0, 1.0, 3.0, 3.0]]])
    idx = gt_depth_bins(gt, (1, 2))
    assert idx.tolist() == [[[int(DEFAULT_BINS.index(torch.tensor(1.0))), int(DEFAULT_BINS.index(torch.tensor(3.0)))]]]
    logits = torch.randn(1, 64, 1, 2, requires_grad=True)
    depth_bce_loss(torch.softmax(logits, 1), gt).backward()
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0
    with pytest.raises(ValueError):
        depth_bce_loss(torch.rand(1, 32, 1, 2), gt)


# ---------------------------------------------------------------- DepthNet
def _official_depthnet_entries() -> list[dict]:
    entries = json.loads(reference_file(REF / "checkpoints" / "iso_nyu_state_dict.json").read_text())
    return [e for e in entries if e["key"].startswith("depthnet_1_1.")]


@pytest.mark.golden
def test_depthnet_state_dict_matches_official_keys_shapes_and_order():
    net = DepthNet(201, 256, 200, 64)
    ours = [(f"depthnet_1_1.{k}", list(v.shape)) for k, v in net.state_dict().items()]
    official = [(e["key"], e["shape"]) for e in _official_depthnet_entries()]
    assert ours == official
    assert sum(p.numel() for p in net.parameters()) == 4220224  # iso_info.json depthnet_1_1


def test_depthnet_shapes_and_camera_se():
    net = DepthNet(17, 32, 16, 64).eval()
    out = net(torch.randn(2, 16, 12, 16), torch.rand(2, 1, 12, 16) * 5, NYU_K.repeat(2, 1, 1))
    assert out.shape == (2, 64, 12, 16)
    ps = camera_pixel_size(NYU_K)
    assert float(ps) == pytest.approx(math.hypot(1 / 518.8579, 1 / 519.4696) * 1000, rel=1e-6)
    # the camera changes the output (the SE is camera-aware)
    k2 = NYU_K.clone()
    k2[0, 0, 0] = k2[0, 1, 1] = 100.0
    x, d = torch.randn(1, 16, 12, 16), torch.rand(1, 1, 12, 16)
    assert not torch.allclose(net(x, d, NYU_K), net(x, d, k2))


# ---------------------------------------------------------------- priors
def _tiny_depth_anything_dir(tmp_path: Path) -> Path:
    tf = _import_transformers()
    backbone = tf.Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                               patch_size=14, image_size=98, out_features=["stage1", "stage2", "stage3", "stage4"],
                               reshape_hidden_states=False)
    cfg = tf.DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=32, neck_hidden_sizes=[8, 16, 16, 32],
                                 fusion_hidden_size=16, head_hidden_size=8, depth_estimation_type="metric",
                                 max_depth=10)
    torch.manual_seed(0)
    tf.DepthAnythingForDepthEstimation(cfg).save_pretrained(tmp_path / "da")
    # a smaller processing size keeps the test fast; read through preprocessor_config.json like a real dir
    (tmp_path / "da" / "preprocessor_config.json").write_text(json.dumps(
        {"size": {"height": 70, "width": 70}, "image_mean": [0.485, 0.456, 0.406], "image_std": [0.229, 0.224, 0.225]}))
    return tmp_path / "da"


def test_depth_anything_adapter_loads_local_dir_and_runs(tmp_path):
    model_dir = _tiny_depth_anything_dir(tmp_path)
    prior = DepthAnythingPrior(model_dir, learned=True)
    assert isinstance(prior, DepthPrior) and prior.trainable
    assert prior.size == (70, 70)
    raw = torch.randint(0, 256, (2, 30, 40, 3), dtype=torch.uint8)
    depth = prior(raw, {})
    assert depth.shape == (2, 1, 30, 40)
    assert torch.isfinite(depth).all() and (depth >= 0).all() and depth.max() <= 10.0 + 1e-4
    # learned: the head trains, the DINOv2 backbone stays frozen (as the official code)
    grads = {n: p.requires_grad for n, p in prior.model.named_parameters()}
    assert not any(v for n, v in grads.items() if n.startswith("backbone."))
    assert any(v for n, v in grads.items() if n.startswith("head."))
    depth.mean().backward()
    frozen = DepthAnythingPrior(model_dir, learned=False)
    assert not any(p.requires_grad for p in frozen.parameters())
    torch.testing.assert_close(frozen(raw, {}), prior.eval()(raw, {}))


def test_depth_anything_refuses_missing_dir_and_relative_models(tmp_path):
    with pytest.raises(UsageError, match="does not exist"):
        DepthAnythingPrior(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no config.json"):
        DepthAnythingPrior(tmp_path / "empty")
    tf = _import_transformers()
    backbone = tf.Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                               patch_size=14, image_size=98, out_features=["stage1", "stage2", "stage3", "stage4"])
    cfg = tf.DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=32, neck_hidden_sizes=[8, 16, 16, 32],
                                 fusion_hidden_size=16, head_hidden_size=8, depth_estimation_type="relative")
    tf.DepthAnythingForDepthEstimation(cfg).save_pretrained(tmp_path / "rel")
    with pytest.raises(DataError, match="metric"):
        DepthAnythingPrior(tmp_path / "rel")
    with pytest.raises(UsageError, match="depth_model_dir"):
        build_depth_prior("depth-anything")
    with pytest.raises(UsageError, match="unknown"):
        build_depth_prior("lidar")


def test_zoedepth_adapter_loads_local_dir_and_runs(tmp_path):
    tf = _import_transformers()
    backbone = tf.BeitConfig(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                             image_size=64, patch_size=16, use_relative_position_bias=True, reshape_hidden_states=False,
                             out_features=["stage1", "stage2", "stage3", "stage4"])
    cfg = tf.ZoeDepthConfig(backbone_config=backbone, neck_hidden_sizes=[8, 16, 16, 32], fusion_hidden_size=16,
                            reassemble_hidden_size=32, num_relative_features=8, bottleneck_features=16,
                            bin_embedding_dim=16, num_attractors=[4, 4, 2, 1])
    tf.ZoeDepthForDepthEstimation(cfg).save_pretrained(tmp_path / "zoe")
    (tmp_path / "zoe" / "preprocessor_config.json").write_text(json.dumps({"size": {"height": 64, "width": 64}}))
    prior = build_depth_prior("zoedepth", model_dir=tmp_path / "zoe", learned=False)
    assert isinstance(prior, ZoeDepthPrior) and not prior.trainable
    depth = prior(torch.randint(0, 256, (1, 30, 40, 3), dtype=torch.uint8), {})
    assert depth.shape == (1, 1, 30, 40) and torch.isfinite(depth).all()


def test_gt_prior_is_the_sensor_depth():
    depth = torch.rand(2, 8, 10) * 4
    out = GroundTruthPrior()(torch.zeros(2, 8, 10, 3, dtype=torch.uint8), {"depth_gt": depth})
    torch.testing.assert_close(out[:, 0], depth)
    with pytest.raises(DataError, match="depth"):
        GroundTruthPrior()(torch.zeros(1, 8, 10, 3, dtype=torch.uint8), {})


def _smooth_room_depth(h: int = 48, w: int = 64) -> torch.Tensor:
    yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    depth = 2.0 + 2.0 * xx + 0.5 * yy
    depth[10:20, 10:30] = 1.2  # an object in front: a depth edge to blur
    depth[0:3, 0:5] = 0.0  # a hole (no reading)
    return depth[None, None]


def test_simulated_prior_is_close_but_not_exact_and_seeded_per_frame():
    depth = _smooth_room_depth().repeat(2, 1, 1, 1)
    raw = torch.zeros(2, 48, 64, 3, dtype=torch.uint8)
    prior = SimulatedPrior(seed=0)
    a = prior(raw, {"depth_gt": depth, "frame_id": ["f0", "f1"]})
    again = prior(raw, {"depth_gt": depth, "frame_id": ["f0", "f1"]})
    torch.testing.assert_close(a, again)  # deterministic
    assert not torch.allclose(a[0], a[1])  # per-frame seed: same depth, different corruption
    b = SimulatedPrior(seed=1)(raw, {"depth_gt": depth, "frame_id": ["f0", "f1"]})
    assert not torch.allclose(a, b)
    assert (a > 0).all()  # holes filled: a dense prior
    stats = prior_depth_stats(a, depth)
    assert 0.01 < stats["abs_rel"] < 0.3  # informative but wrong (documented magnitude ~0.1)
    exact = SimulatedPrior(seed=0, scale_std=0, noise_std=0, edge_sigma=0)
    none = exact(raw, {"depth_gt": depth, "frame_id": ["f0", "f1"]})
    valid = depth > 0
    torch.testing.assert_close(none[valid], depth[valid])


def test_simulated_prior_learned_has_parameters():
    prior = build_depth_prior("simulated", learned=True, seed=3)
    assert prior.trainable and len(list(prior.parameters())) == 2
    depth = _smooth_room_depth()
    out = prior(torch.zeros(1, 48, 64, 3, dtype=torch.uint8), {"depth_gt": depth, "frame_id": ["x"]})
    out.mean().backward()
    assert prior.log_scale.grad is not None
    assert not build_depth_prior("simulated").trainable
