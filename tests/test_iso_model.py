"""ISO network: official state-dict layout (paper preset), tiny forward/backward for every variant, groups."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from occbench.geometry import vox2pix  # noqa: E402
from occbench_baselines.iso.model import ISO, ISOConfig, iso_losses  # noqa: E402

REF = Path("/work/shared/reference/checkpoints/iso_nyu_state_dict.json")
W, H = 64, 48
K_FULL = np.array([[518.8579, 0, 320], [0, 519.4696, 240], [0, 0, 1.0]])


@pytest.mark.skipif(not REF.is_file(), reason="reference manifest missing")
def test_paper_model_matches_official_iso_keys_and_shapes():
    entries = json.loads(REF.read_text())
    with torch.device("meta"):  # no memory: only names and shapes are compared
        model = ISO(ISOConfig(depth_source="gt"), (60, 36, 60))
    sd = {k: list(v.shape) for k, v in model.state_dict().items()}
    official_non_prior = [e for e in entries if not e["key"].startswith("net_depth.")]
    assert len(official_non_prior) == 1825 + 53
    problems = [e["key"] for e in official_non_prior if sd.get(e["key"]) != e["shape"]]
    assert problems == []
    assert set(sd) == {e["key"] for e in official_non_prior}  # nothing extra either
    n_depthnet = sum(v.numel() for k, v in model.named_parameters() if k.startswith("depthnet_1_1."))
    assert n_depthnet == 4220224


def _tiny_batch(grid: tuple[int, int, int], order: str, b: int = 2) -> dict:
    """A batch with the keys ISO reads: a camera in front of a box room, depth from a plane."""
    pose = np.eye(4, dtype=np.float32)
    origin = np.array([-2.4, -1.44, 0.2])
    k = K_FULL.copy()
    k[:2] *= W / 640
    proj = vox2pix(pose, k, origin, image_size=(W, H))
    perm = tuple("xyz".index(a) for a in order)

    def stored(a: np.ndarray) -> np.ndarray:
        vol = a.reshape((60, 60, 36) + a.shape[1:])
        return np.ascontiguousarray(np.transpose(vol, perm + tuple(range(3, vol.ndim)))).reshape(a.shape)

    rng = np.random.default_rng(0)
    target = rng.integers(0, 12, size=(b, *grid)).astype(np.int64)
    target[:, :2] = 255
    return {
        "img": torch.randn(b, 3, H, W),
        "raw_img": torch.randint(0, 256, (b, H, W, 3), dtype=torch.uint8),
        "depth": torch.rand(b, H, W) * 3 + 0.5,
        "cam_k": torch.from_numpy(k).float()[None].repeat(b, 1, 1),
        "cam_pose": torch.from_numpy(pose)[None].repeat(b, 1, 1),
        "vox_origin": torch.from_numpy(origin).float()[None].repeat(b, 1),
        "projected_pix": torch.from_numpy(stored(proj.projected_pix))[None].repeat(b, 1, 1),
        "fov_mask": torch.from_numpy(stored(proj.fov_mask))[None].repeat(b, 1),
        "pix_z": torch.from_numpy(stored(proj.pix_z))[None].repeat(b, 1),
        "target": torch.from_numpy(target),
        "frame_id": [f"f{i}" for i in range(b)],
    }


def _tiny_config(**kw) -> ISOConfig:
    base = dict(encoder="efficientnet_b0", feature=8, decoder_features=64, depthnet_mid=16,
                depth_source="simulated", context_prior=False, head_dilations=(1,), crp_dilations=(1,))
    base.update(kw)
    return ISOConfig(**base)


@pytest.mark.parametrize("variant,fusion,multi_scale,dataset", [
    ("voxel-depth", "official", False, "occscannet"),
    ("voxel-depth", "paper", True, "nyu"),
    ("voxel-depth", "paper", False, "occscannet"),
    ("bev-depth", "official", False, "nyu"),
    ("baseline", "official", False, "occscannet"),
])
def test_tiny_iso_forward_backward(variant, fusion, multi_scale, dataset):
    grid, order = ((60, 36, 60), "xzy") if dataset == "nyu" else ((60, 60, 36), "xyz")
    torch.manual_seed(0)
    model = ISO(_tiny_config(variant=variant, fusion=fusion, multi_scale=multi_scale), grid, order)
    batch = _tiny_batch(grid, order)
    out = model(batch)
    assert out["ssc_logit"].shape == (2, 12, *grid)
    if variant == "baseline":
        assert "depth_1_1" not in out and not hasattr(model, "depthnet_1_1")
    else:
        assert out["depth_1_1"].shape == (2, 64, H, W)
        torch.testing.assert_close(out["depth_1_1"].sum(1), torch.ones(2, H, W))
    terms = iso_losses(out, batch, with_frustum=False)
    assert ("depth" in terms) == (variant != "baseline")
    assert torch.isfinite(terms["total"])
    terms["total"].backward()
    if variant != "baseline":
        assert model.depthnet_1_1.depth_pred.weight.grad.abs().sum() > 0


def test_parameter_groups_and_encoder_eval_mode():
    model = ISO(_tiny_config(depth_learned=True))
    groups = model.parameter_groups(1e-4)
    assert [g["name"] for g in groups] == ["default", "depthnet_1_1"]
    assert groups[1]["lr"] == pytest.approx(5e-6)
    n_depthnet = sum(p.numel() for p in model.depthnet_1_1.parameters())
    assert sum(p.numel() for p in groups[1]["params"]) == n_depthnet
    # the learned simulated prior's two scalars train at the base lr
    assert any(p is model.net_depth.log_scale for p in groups[0]["params"])
    model.train()
    assert not model.net_rgb.encoder.training and model.net_rgb.decoder.training
    assert model.net_rgb.encoder.original_model.conv_stem.weight.requires_grad  # still optimised
    frozen = ISO(_tiny_config(depth_learned=False, encoder_eval_mode=False)).train()
    assert frozen.net_rgb.encoder.training
    frozen_groups = frozen.parameter_groups(1e-4)
    assert not any(p is getattr(frozen.net_depth, "log_scale", None) for p in frozen_groups[0]["params"])


def test_bad_config_is_refused():
    from occbench.errors import UsageError

    with pytest.raises(UsageError, match="variant"):
        ISO(_tiny_config(variant="lidar"))


def test_presets_mirror_monoscene_and_the_paper():
    from dataclasses import fields, replace

    from occbench_baselines import iso, monoscene

    for dataset, epochs, milestones in (("nyuv2", 30, (20,)), ("occscannet", 60, (40,))):
        paper = iso.paper_preset(dataset)
        assert paper.train == monoscene.paper_preset(dataset).train
        assert (paper.train.epochs, paper.train.milestones, paper.train.lr, paper.train.weight_decay) == \
            (epochs, milestones, 1e-4, 1e-4)
        m = paper.model
        assert (m.encoder, m.feature, m.depth_source, m.fusion, m.multi_scale, m.depthnet_mid,
                m.depthnet_lr_factor, m.encoder_eval_mode, m.conv2_padding) == \
            ("tf_efficientnet_b7", 200, "depth-anything", "official", False, 256, 0.05, True, 0)
        assert paper.data.image_size == (640, 480) and paper.data.with_depth and paper.data.with_raw_image
    cpu, mono_cpu = iso.cpu_preset("synth-occscannet"), monoscene.cpu_preset("synth-occscannet")
    assert cpu.train == mono_cpu.train  # same budget, schedule, batch, seed handling
    assert replace(cpu.data, with_raw_image=False, with_depth=False) == mono_cpu.data
    for f in fields(mono_cpu.model):  # same base network
        if f.name != "conv2_padding":
            assert getattr(cpu.model, f.name) == getattr(mono_cpu.model, f.name), f.name
    assert cpu.model.depth_source == "simulated"


def test_ablation_switches_map_to_config():
    from occbench.errors import UsageError
    from occbench_baselines.iso import apply_ablation, cpu_preset

    base = cpu_preset("synth-occscannet").model
    cfg = apply_ablation(base, {"depth_source": "gt", "fusion": "paper", "depth_learned": "false",
                                "variant": "voxel-depth", "multi_scale": "true",
                                "depth_model_dir": "/models/da"})
    assert (cfg.depth_source, cfg.fusion, cfg.depth_learned, cfg.variant, cfg.multi_scale) == \
        ("gt", "paper", False, "voxel-depth", True)
    assert str(cfg.depth_model_dir) == "/models/da"
    with pytest.raises(UsageError, match="unknown ISO option"):
        apply_ablation(base, {"depth": "gt"})
