"""ISO network: official state-dict layout (paper preset), tiny forward/backward for every variant, groups."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from occbench.geometry import vox2pix  # noqa: E402
from occbench_baselines.iso.model import ISO, ISOConfig, iso_losses  # noqa: E402
from reference_data import REFERENCE_DIR, reference_file  # noqa: E402

REF = REFERENCE_DIR / "checkpoints" / "iso_nyu_state_dict.json"
W, H = 64, 48
K_FULL = np.array([[518.8579, 0, 320], [0, 519.4696, 240], [0, 0, 1.0]])


@pytest.mark.golden
def test_paper_model_is_the_release_layout_key_for_key_in_order():
    """The paper preset's ISO (official prior) = the released state dict: 2,333 keys, shapes, dtypes, order."""
    from occbench_baselines.iso import paper_preset

    entries = json.loads(reference_file(REF).read_text())
    with torch.device("meta"):  # no memory: only names, shapes and dtypes are compared
        model = ISO(paper_preset("nyuv2").model, (60, 36, 60))
    state = model.state_dict()
    assert len(entries) == 2333
    assert list(state) == [e["key"] for e in entries]
    for e in entries:
        assert list(state[e["key"]].shape) == e["shape"], e["key"]
        assert str(state[e["key"]].dtype).removeprefix("torch.") == e["dtype"], e["key"]
    # what --weights checks a file against, and its inverse (the prior's key map, both ways)
    layout = model.checkpoint_layout()
    assert list(layout) == [e["key"] for e in entries] and all(layout[e["key"]] == tuple(e["shape"]) for e in entries)
    assert list(model.from_checkpoint_layout(dict(layout))) == list(state)
    params = dict(model.named_parameters())
    assert sum(v.numel() for v in params.values()) == 638_361_174  # checkpoints/README.md
    assert sum(v.numel() for k, v in params.items() if k.startswith("depthnet_1_1.")) == 4_220_224
    # frozen prior: only the non-prior parameters train (the release marks the 478,145 head values trainable
    # but runs them under no_grad, so the same set is optimised)
    assert sum(v.numel() for v in params.values() if v.requires_grad) == 303_045_525 - 478_145
    assert not any(v.requires_grad for k, v in params.items() if k.startswith("net_depth."))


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
            ("tf_efficientnet_b7", 200, "official", "official", False, 256, 0.05, True, 0)
        # the release's training semantics: prior frozen (no gradients), DepthNet once per frame
        assert (m.depth_learned, m.depthnet_batching) == (False, "per_sample")
        assert paper.data.image_size == (640, 480) and paper.data.with_depth and paper.data.with_raw_image
    cpu, mono_cpu = iso.cpu_preset("synth-occscannet"), monoscene.cpu_preset("synth-occscannet")
    assert cpu.train == mono_cpu.train  # same budget, schedule, batch, seed handling
    assert replace(cpu.data, with_raw_image=False, with_depth=False) == mono_cpu.data
    for f in fields(mono_cpu.model):  # same base network
        if f.name != "conv2_padding":
            assert getattr(cpu.model, f.name) == getattr(mono_cpu.model, f.name), f.name
    assert cpu.model.depth_source == "simulated"
    assert cpu.model.depthnet_batching == "batched"  # as the cpu preset's measured results (docs/iso.md)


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


def _tiny_official_prior(monkeypatch) -> None:
    """``depth_source=official`` builds the tiny official prior (same structure, 4 narrow blocks)."""
    from occbench_baselines.iso.official_prior import architecture as OP

    def build(model_dir=None, learned=False, seed=0):  # noqa: ANN001, ANN202, ARG001
        torch.manual_seed(1)
        return OP.build_official_prior("tiny", frozen=not learned)

    monkeypatch.setattr(OP, "build_from_options", build)


def _one_training_step(model: ISO, batch: dict) -> dict[str, torch.Tensor]:
    """What the trainer does per batch: train mode, forward, losses, backward, AdamW (weight decay on)."""
    model.train()
    optimizer = torch.optim.AdamW(model.param_groups(1e-3), lr=1e-3, weight_decay=1e-4)
    terms = model.losses(model(batch), batch, training=True)
    optimizer.zero_grad(set_to_none=True)
    terms["total"].backward()
    optimizer.step()
    return terms


def test_paper_semantics_frozen_official_prior_gets_no_gradient_and_does_not_change(monkeypatch):
    _tiny_official_prior(monkeypatch)
    torch.manual_seed(0)
    model = ISO(_tiny_config(depth_source="official", depth_learned=False, depthnet_batching="per_sample"),
                (60, 60, 36), "xyz")
    prior_before = {k: v.detach().clone() for k, v in model.net_depth.state_dict().items()}
    depthnet_before = model.depthnet_1_1.depth_pred.weight.detach().clone()
    assert not model.prior_trainable
    batch = _tiny_batch((60, 60, 36), "xyz")
    assert not model.prior_depth(batch).requires_grad  # run without autograd, as infer_pil under no_grad
    grouped = {id(p) for g in model.param_groups(1e-3) for p in g["params"]}
    assert not any(id(p) in grouped for p in model.net_depth.parameters())
    terms = _one_training_step(model, batch)
    assert torch.isfinite(terms["total"]) and "depth" in terms
    assert all(p.grad is None for p in model.net_depth.parameters())
    after = model.net_depth.state_dict()
    assert all(torch.equal(after[k], v) for k, v in prior_before.items())  # nothing changed, buffers included
    assert not model.net_depth.training  # a frozen prior stays in eval mode under model.train()
    assert not torch.equal(model.depthnet_1_1.depth_pred.weight, depthnet_before)  # the step did happen


def test_depth_learned_deviation_trains_only_the_official_metric_head(monkeypatch):
    _tiny_official_prior(monkeypatch)
    torch.manual_seed(0)
    model = ISO(_tiny_config(depth_source="official", depth_learned=True), (60, 60, 36), "xyz")
    assert model.prior_trainable
    _one_training_step(model, _tiny_batch((60, 60, 36), "xyz"))
    grads = {k: p.grad for k, p in model.net_depth.named_parameters()}
    assert all(g is None for k, g in grads.items() if k.startswith("core."))  # DINOv2 + DPT stay frozen
    head = {k: g for k, g in grads.items() if not k.startswith("core.")}
    assert head and any(g is not None and g.abs().sum() > 0 for g in head.values())


@pytest.mark.golden
def test_depthnet_batching_per_sample_is_the_official_train_mode_call():
    """Through ISO.depthnet_logits: per_sample reproduces the official per-frame train-mode logits, batched
    does not; in eval mode both give the official eval logits (golden/iso/depthnet.npz)."""
    golden_dir = REF.parents[1] / "golden" / "iso"
    from occbench_baselines.iso.depthnet import DepthNet
    from occbench_baselines.iso.official_prior.weights import seeded_state_dict

    rules = json.loads(reference_file(golden_dir / "weights_rules.json").read_text())
    with np.load(reference_file(golden_dir / "depthnet.npz")) as z:
        golden = {k: z[k] for k in z.files}
    feats, depth = torch.from_numpy(golden["features"]), torch.from_numpy(golden["metric_depth"])
    cam_k = torch.from_numpy(golden["cam_k"]).float()

    with torch.device("meta"):  # the 3D and 2D parts are not run: no memory
        iso = ISO(ISOConfig(depth_source="gt"), (60, 36, 60))

    def logits(batching: str, train: bool) -> torch.Tensor:
        iso.config = replace(iso.config, depthnet_batching=batching)
        iso.depthnet_1_1 = DepthNet(201, 256, 200, 64).train(train)  # fresh BatchNorm statistics each call
        iso.depthnet_1_1.load_state_dict(seeded_state_dict(rules, "depthnet_1_1."), strict=True)
        with torch.no_grad():
            return iso.depthnet_logits(feats, depth, cam_k)

    def rel(a: torch.Tensor, b: np.ndarray) -> float:
        return float((a - torch.from_numpy(b)).abs().max() / np.abs(b).max())

    assert rel(logits("per_sample", True), golden["logits_train_per_sample"]) < 1e-5
    assert rel(logits("batched", True), golden["logits_train_per_sample"]) > 0.1  # batch statistics differ
    for batching in ("per_sample", "batched"):
        assert rel(logits(batching, False), golden["logits_eval"]) < 1e-5


@pytest.mark.golden
def test_release_layout_file_passes_the_strict_check_and_a_damaged_one_is_named(tmp_path):
    """A file with the release's 2,333 entries (zero-stride values, a few hundred kB) passes ``--weights``'
    strict check against the paper model; a damaged one is refused in one line naming the keys."""
    from occbench.errors import UsageError
    from occbench_baselines.common.checkpoints import layout_problem, read_state_dict
    from occbench_baselines.common.checkpoint_io import load_weights
    from occbench_baselines.iso import paper_preset

    entries = json.loads(reference_file(REF).read_text())

    def release_state() -> dict[str, torch.Tensor]:
        return {e["key"]: torch.tensor(i, dtype=getattr(torch, e["dtype"])).expand(e["shape"])
                for i, e in enumerate(entries)}

    path = tmp_path / "iso_nyu.ckpt"
    torch.save({"state_dict": release_state(), "epoch": 29, "pytorch-lightning_version": "2.0.9", "loops": {}}, path)
    with torch.device("meta"):
        model = ISO(paper_preset("nyuv2").model, (60, 36, 60))
    state, info = read_state_dict(path)
    assert info.layout == "lightning" and list(state) == [e["key"] for e in entries]
    assert layout_problem(model.checkpoint_layout(), state, path) is None
    damaged = release_state()
    dropped = "net_depth.core.core.pretrained.blocks.23.ls2.gamma"
    damaged.pop(dropped)
    damaged["net_depth.core.core.pretrained.blocks.0.attn.q.weight"] = torch.zeros(1024, 1024)  # a split qkv
    damaged["depthnet_1_1.reduce_conv.0.weight"] = torch.zeros(256, 200, 3, 3)
    torch.save({"state_dict": damaged}, tmp_path / "damaged.ckpt")
    with pytest.raises(UsageError) as err:
        load_weights(model, tmp_path / "damaged.ckpt")
    (line,) = err.value.problems
    assert "damaged.ckpt: does not match the ISO model" in line
    assert f"1 keys missing (first: {dropped})" in line
    assert "1 unexpected keys (first: net_depth.core.core.pretrained.blocks.0.attn.q.weight)" in line
    assert "depthnet_1_1.reduce_conv.0.weight (256, 200, 3, 3) vs (256, 201, 3, 3)" in line
