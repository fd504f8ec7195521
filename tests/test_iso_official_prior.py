"""The official ISO depth prior (occbench_baselines.iso.official_prior): layout, key map, loaders, freezing.

Numbers against the official code are in tests/test_iso_golden.py; here the release layout (all 455 keys,
both directions of the key map), strict loading and its one-line errors, the standalone metric-indoor file,
the frozen / trainable semantics and the preprocessing arithmetic, mostly on the tiny configuration.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from occbench.errors import DataError, UsageError  # noqa: E402
from occbench_baselines.iso import official_prior as OP  # noqa: E402
from occbench_baselines.iso.official_prior import weights as OP_weights  # noqa: E402
from occbench_baselines.iso.depth_prior import DEPTH_SOURCES, DepthPrior, build_depth_prior  # noqa: E402
from reference_data import REFERENCE_DIR, reference_file  # noqa: E402

MANIFEST = REFERENCE_DIR / "checkpoints" / "iso_nyu_state_dict.json"
needs_manifest = pytest.mark.golden
TINY = OP.OfficialPriorConfig.tiny()


@pytest.fixture(scope="module")
def release_prior_entries() -> list[dict]:
    """The 455 ``net_depth.*`` entries of the released ISO NYU checkpoint, in checkpoint order."""
    return [e for e in json.loads(reference_file(MANIFEST).read_text()) if e["key"].startswith("net_depth.")]


@pytest.fixture(scope="module")
def vitl_meta() -> OP.OfficialDepthPrior:
    """The release-size prior on the meta device (shapes only, no memory)."""
    with torch.device("meta"):
        return OP.OfficialDepthPrior(OP.VITL)


def tiny_state(seed: int = 0) -> dict[str, torch.Tensor]:
    """Random official-layout weights for the tiny prior (k_idx / K_minus_1 keep their official values)."""
    gen = torch.Generator().manual_seed(seed)
    out = {}
    for key, value in OP.OfficialDepthPrior(TINY).state_dict().items():
        if not value.is_floating_point() or "K_minus_1" in key:
            out[key] = value.clone()
        else:
            norm = key.endswith(("norm1.weight", "norm2.weight", "norm.weight"))
            out[key] = torch.randn(value.shape, generator=gen) * 0.1 + (1.0 if norm else 0.0)
    return out


def tiny_images(batch: int = 2, height: int = 48, width: int = 64, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (batch, height, width, 3), generator=gen, dtype=torch.uint8)


# ---------------------------------------------------------------- layout and key map
@needs_manifest
def test_release_size_module_has_the_455_released_entries_in_order(release_prior_entries, vitl_meta):
    own = vitl_meta.state_dict()
    assert len(release_prior_entries) == 455
    assert [f"net_depth.{k}" for k in own] == [e["key"] for e in release_prior_entries]
    for e in release_prior_entries:
        tensor = own[e["key"][len("net_depth."):]]
        assert list(tensor.shape) == e["shape"], e["key"]
        assert str(tensor.dtype) == f"torch.{e['dtype']}", e["key"]
    head = sum(v.numel() for k, v in vitl_meta.named_parameters() if not k.startswith("core."))
    assert head == 478_145  # the ZoeDepth metric head's parameter count (the official metric head's)
    assert sum(1 for k in own if not k.startswith("core.")) == 48


@needs_manifest
def test_key_map_covers_every_released_key_both_ways(release_prior_entries, vitl_meta):
    official = {e["key"][len("net_depth."):]: tuple(e["shape"]) for e in release_prior_entries}
    to_module = OP.official_to_module(official)
    own = vitl_meta.state_dict()
    assert list(to_module) == list(own)  # every key named, in order
    assert all(tuple(own[k].shape) == shape for k, shape in to_module.items())
    assert OP.module_to_official(to_module) == official
    assert list(OP.module_to_official(to_module)) == list(official)
    # every official key matches exactly one prefix rule of the data file
    rules = json.loads(OP.KEY_MAP_PATH.read_text())["official_to_module"]
    for key in official:
        assert sum(key.startswith(old) for old, _ in rules) == 1, key
    # the release prefix and the fused qkv tensors are as the manifest says
    assert OP.release_prior_entries({e["key"]: 0 for e in release_prior_entries}).keys() == official.keys()
    assert official["core.core.pretrained.blocks.7.attn.qkv.weight"] == (3072, 1024)


def test_key_map_functions_apply_the_data_file(monkeypatch):
    """With a renaming rule in the data, both functions rename and invert each other (not a hidden identity)."""
    table = json.loads(OP.KEY_MAP_PATH.read_text())
    table["official_to_module"] = [["core.core.pretrained.", "backbone."], ["conv2.", "bottleneck."]]
    monkeypatch.setattr(OP_weights, "_key_map", lambda: table)
    state = {"core.core.pretrained.cls_token": 1, "conv2.weight": 2, "attractors.0._net.0.bias": 3}
    mapped = OP.official_to_module(state)
    assert mapped == {"backbone.cls_token": 1, "bottleneck.weight": 2, "attractors.0._net.0.bias": 3}
    assert OP.module_to_official(mapped) == state


def test_key_map_file_is_package_data():
    assert OP.KEY_MAP_PATH.is_file()
    table = json.loads(OP.KEY_MAP_PATH.read_text())
    assert table["iso_release"]["prefix"] == "net_depth." and table["iso_release"]["entries"] == 455
    assert table["metric_indoor"] == {**table["metric_indoor"], "container_key": "model", "strip_prefix": "module."}


# ---------------------------------------------------------------- strict loading
def test_release_loader_takes_the_net_depth_entries_of_a_whole_checkpoint():
    prior = OP.OfficialDepthPrior(TINY)
    state = tiny_state(1)
    release = {"net_rgb.encoder.weight": torch.zeros(3), **{f"net_depth.{k}": v for k, v in state.items()},
               "depthnet_1_1.depth_pred.bias": torch.zeros(64)}
    OP.load_release_prior(prior, release, source="iso_nyu.ckpt")
    for key, value in prior.state_dict().items():
        assert torch.equal(value, state[key]), key
    assert prior.weights_source == "iso_nyu.ckpt"


@pytest.mark.parametrize("damage, words", [
    ("drop", ["1 missing", "core.core.pretrained.blocks.1.attn.qkv.weight"]),
    ("extra", ["1 unexpected", "core.core.pretrained.register_tokens"]),
    ("shape", ["1 mis-shaped", "conv2.weight (16, 16, 3, 3) (expected (16, 16, 1, 1))"]),
])
def test_release_loader_is_strict_with_one_line(damage, words):
    state = {f"net_depth.{k}": v for k, v in tiny_state().items()}
    if damage == "drop":
        del state["net_depth.core.core.pretrained.blocks.1.attn.qkv.weight"]
    elif damage == "extra":
        state["net_depth.core.core.pretrained.register_tokens"] = torch.zeros(1, 4, 32)
    else:
        state["net_depth.conv2.weight"] = torch.zeros(16, 16, 3, 3)
    prior = OP.OfficialDepthPrior(TINY)
    before = {k: v.clone() for k, v in prior.state_dict().items()}
    with pytest.raises(DataError) as info:
        OP.load_release_prior(prior, state, source="bad.ckpt")
    assert len(info.value.problems) == 1 and "\n" not in info.value.problems[0]
    line = info.value.problems[0]
    assert line.startswith("bad.ckpt: ") and all(w in line for w in words), line
    # nothing was half-loaded
    assert all(torch.equal(v, before[k]) for k, v in prior.state_dict().items())


def test_release_loader_lists_every_kind_of_problem_and_counts():
    state = {f"net_depth.{k}": v for k, v in tiny_state().items()}
    for key in [k for k in state if ".blocks.2." in k]:
        del state[key]
    state["net_depth.extra"] = torch.zeros(1)
    state["net_depth.conv2.bias"] = torch.zeros(3)
    state["net_depth.conv2.weight"] = [0.0]
    with pytest.raises(DataError) as info:
        OP.load_release_prior(OP.OfficialDepthPrior(TINY), state, source="x.ckpt")
    line = info.value.problems[0]
    assert "14 missing" in line and "and 11 more" in line  # a block has 14 entries and "1 unexpected: extra" in line
    assert "2 mis-shaped: conv2.weight <list, not a tensor> (expected (16, 16, 1, 1)), conv2.bias (3,) (expected" in line


def test_release_loader_without_prior_entries():
    with pytest.raises(DataError, match=r"m\.ckpt: no net_depth\.\* entries"):
        OP.load_release_prior(OP.OfficialDepthPrior(TINY), {"net_rgb.w": torch.zeros(1)}, source="m.ckpt")


# ---------------------------------------------------------------- the standalone metric-indoor file
@pytest.mark.parametrize("layout", ["zoedepth-trainer-ddp", "zoedepth-trainer", "bare"])
def test_metric_indoor_file_layouts_load(tmp_path, layout):
    state = tiny_state(2)
    if layout == "zoedepth-trainer-ddp":  # what ZoeDepth's trainer writes for a DDP model
        blob = {"model": {f"module.{k}": v for k, v in state.items()}, "optimizer": None, "epoch": 4}
    elif layout == "zoedepth-trainer":
        blob = {"model": state, "optimizer": None, "epoch": 4}
    else:
        blob = state
    path = tmp_path / OP.METRIC_INDOOR_FILENAME
    torch.save(blob, path)
    prior = OP.OfficialDepthPrior(TINY)
    OP.load_metric_indoor_checkpoint(prior, tmp_path)  # the directory is enough
    assert all(torch.equal(v, state[k]) for k, v in prior.state_dict().items())
    built = OP.build_official_prior("tiny", weights=path)  # meta-device build + assignment
    assert all(torch.equal(v, state[k]) for k, v in built.state_dict().items())
    assert built.weights_source == str(path)
    assert not any(p.requires_grad for p in built.parameters())


def test_metric_indoor_file_errors(tmp_path):
    with pytest.raises(UsageError, match="does not exist"):
        OP.load_metric_indoor_checkpoint(OP.OfficialDepthPrior(TINY), tmp_path / "none.pt")
    not_torch = tmp_path / "text.pt"
    not_torch.write_text("hello")
    with pytest.raises(DataError, match=r"text\.pt: not a loadable weights file"):
        OP.load_metric_indoor_checkpoint(OP.OfficialDepthPrior(TINY), not_torch)
    # a pickled object outside weights_only's allow-list: refused, and the whole global is named
    odd = tmp_path / "odd.pt"
    torch.save({"model": tiny_state(), "conf": math.inf, "cls": Path("x")}, odd)
    with pytest.raises(DataError) as info:
        OP.load_metric_indoor_checkpoint(OP.OfficialDepthPrior(TINY), odd)
    line = info.value.problems[0]
    assert "\n" not in line and "PosixPath" in line, line
    nested = tmp_path / "nested.pt"
    torch.save({"model": {"a": {"b": torch.zeros(1)}}}, nested)
    with pytest.raises(DataError, match="not a ZoeDepth-format weights file"):
        OP.load_metric_indoor_checkpoint(OP.OfficialDepthPrior(TINY), nested)


def test_metric_indoor_file_declaring_huge_storages_is_refused_before_allocating(tmp_path):
    """torch.load allocated what the file declares: a 380-byte legacy file asked for 8 GB (a MemoryError, or
    GBs reserved), a zip whose central directory claims 4 GB for a one-byte record likewise."""
    import io
    import zipfile

    buf = io.BytesIO()
    torch.save({"model": {"w": torch.ones(3, dtype=torch.uint8)}}, buf, _use_new_zipfile_serialization=False)
    data = buf.getvalue()
    at = data.index(b"cpu") + 5  # BINUNICODE 'cpu', BINPUT: then the storage's element count, BININT1 3
    assert data[at:at + 2] == b"K\x03"
    legacy = tmp_path / "legacy.pt"
    legacy.write_bytes(data[:at] + b"\x8a\x08" + (8 * 10**9).to_bytes(8, "little") + data[at + 2:])
    with pytest.raises(DataError, match=r"legacy\.pt: .*storages declare 8000000000 bytes or more, the file has"):
        OP.load_metric_indoor_checkpoint(OP.OfficialDepthPrior(TINY), legacy)
    torch.save({"model": {"w": torch.ones(1, dtype=torch.uint8)}}, tmp_path / "ok.pt")
    raw = bytearray((tmp_path / "ok.pt").read_bytes())
    with zipfile.ZipFile(tmp_path / "ok.pt") as zf:
        record = next(n for n in zf.namelist() if n.endswith("/data/0")).encode()
    at = raw.index(b"PK\x01\x02")  # central directory entries, until the storage record's
    while raw[at + 46:at + 46 + len(record)] != record:
        at = raw.index(b"PK\x01\x02", at + 4)
    raw[at + 24:at + 28] = (4 * 10**9).to_bytes(4, "little")  # uncompressed size: 4 GB
    (tmp_path / "claims.pt").write_bytes(bytes(raw))
    with pytest.raises(DataError, match=r"claims\.pt: .*declares 4000000000 bytes, the file holds"):
        OP.load_metric_indoor_checkpoint(OP.OfficialDepthPrior(TINY), tmp_path / "claims.pt")
    assert OP.read_metric_indoor_checkpoint(tmp_path / "ok.pt")[0]["w"].tolist() == [1]


# ---------------------------------------------------------------- frozen / trainable
def test_frozen_prior_gets_no_gradient_and_runs_without_graph():
    prior = OP.OfficialDepthPrior(TINY, frozen=True)
    prior.load_official_state_dict(tiny_state(), source="t")
    assert isinstance(prior, DepthPrior) and prior.trainable is False
    assert not any(p.requires_grad for p in prior.parameters())
    depth = prior(tiny_images(), {})
    assert depth.shape == (2, 1, 48, 64) and not depth.requires_grad and depth.grad_fn is None


def test_trainable_prior_trains_the_metric_head_only():
    prior = OP.OfficialDepthPrior(TINY, frozen=False)
    prior.load_official_state_dict(tiny_state(), source="t")
    trainable = {k for k, p in prior.named_parameters() if p.requires_grad}
    assert trainable == {k for k, _ in prior.named_parameters() if not k.startswith("core.")}
    prior(tiny_images(), {}).sum().backward()
    for name, param in prior.named_parameters():
        if name.startswith("core."):
            assert param.grad is None, name
    assert all(prior.get_parameter(k).grad is not None for k in trainable)
    assert any(float(prior.get_parameter(k).grad.abs().sum()) > 0 for k in trainable)
    # loading keeps the mode
    prior.load_official_state_dict(tiny_state(3), source="t2")
    assert {k for k, p in prior.named_parameters() if p.requires_grad} == trainable


def test_batch_equals_per_image_calls():
    """The official code calls the prior once per image; the network has no batch-dependent layer."""
    prior = OP.OfficialDepthPrior(TINY)
    prior.load_official_state_dict(tiny_state(), source="t")
    images = tiny_images(3)
    batched = prior(images)
    single = torch.cat([prior(images[i:i + 1]) for i in range(3)])
    assert torch.allclose(batched, single, rtol=1e-5, atol=1e-6)
    assert batched.min() > 0  # softplus bin centres and a probability average: positive metres


def test_trace_stages_have_the_official_shapes():
    prior = OP.OfficialDepthPrior(TINY)
    prior.load_official_state_dict(tiny_state(), source="t")
    trace = prior.trace(tiny_images(1, 48, 64))
    # 48x64 padded by (int(sqrt(24)*3), int(sqrt(32)*3)) = (14, 16) -> 76x96, scale 70/96 wins -> 56x70
    assert trace.net_input.shape == (1, 3, 56, 70)
    assert len(trace.tokens) == 4 and all(t.shape == (1, 1 + 4 * 5, 32) for t in trace.tokens)
    assert trace.rel_depth.shape == (1, 56, 70) and trace.metric_depth_net.shape == (1, 1, 56, 70)
    assert trace.metric_depth.shape == (1, 1, 48, 64)
    assert torch.equal(trace.metric_depth, prior(tiny_images(1, 48, 64)))


# ---------------------------------------------------------------- preprocessing arithmetic
def test_padding_and_resize_by_hand():
    assert OP.zoedepth_padding(480, 640) == (46, 53)  # int(sqrt(240)*3) = int(46.48), int(sqrt(320)*3) = int(53.67)
    assert OP.zoedepth_padding(48, 64) == (14, 16)
    # 572x746 padded NYU frame: 518/746 = 0.694 is closer to 1 than 392/572 = 0.685 -> 397.2 -> 392, 518
    assert OP.resize_to_multiple(572, 746, (392, 518)) == (392, 518)
    # height factor closer to 1: both sides scale by 392/400
    assert OP.resize_to_multiple(400, 900, (392, 518)) == (392, 882)
    with pytest.raises(ValueError, match="too small"):
        OP.resize_to_multiple(2, 2, (5, 5))


def test_preprocessing_matches_a_slow_reference():
    """Reflect padding, align-corners bilinear resize and normalisation written out per pixel (numpy, float64)."""
    img = tiny_images(1, 12, 16, seed=5)
    config = dataclasses.replace(OP.OfficialPriorConfig.tiny(), net_size=(14, 28))
    x, (ph, pw) = OP.official_preprocess(img, config)
    a = img[0].numpy().astype(np.float64) / 255.0
    assert (ph, pw) == (int(math.sqrt(6) * 3), int(math.sqrt(8) * 3)) == (7, 8)
    rows = [r if r < 12 else 2 * 11 - r for r in (abs(i) for i in range(-ph, 12 + ph))]
    cols = [c if c < 16 else 2 * 15 - c for c in (abs(j) for j in range(-pw, 16 + pw))]
    padded = a[np.ix_(rows, cols)]  # (26, 32, 3)
    out_h, out_w = x.shape[-2:]
    assert (out_h, out_w) == OP.resize_to_multiple(26, 32, (14, 28)) == (28, 28)  # 28/32 closer to 1 than 14/26
    ref = np.zeros((out_h, out_w, 3))
    for i in range(out_h):
        for j in range(out_w):
            y, xx = i * (26 - 1) / (out_h - 1), j * (32 - 1) / (out_w - 1)
            y0, x0 = int(math.floor(y)), int(math.floor(xx))
            y1, x1 = min(y0 + 1, 25), min(x0 + 1, 31)
            fy, fx = y - y0, xx - x0
            ref[i, j] = ((1 - fy) * ((1 - fx) * padded[y0, x0] + fx * padded[y0, x1])
                         + fy * ((1 - fx) * padded[y1, x0] + fx * padded[y1, x1]))
    ref = (ref - np.array(OP.IMAGENET_MEAN)) / np.array(OP.IMAGENET_STD)
    assert np.abs(x[0].permute(1, 2, 0).numpy() - ref).max() < 1e-5


def test_position_embedding_uses_scale_factors_not_sizes():
    """DINOv2 resizes the grid with scale factors (h0 + 0.1) / sqrt N; ``size=`` samples elsewhere."""
    vit = OP.DinoVisionTransformer(TINY)
    with torch.no_grad():
        vit.pos_embed.normal_()
    pos = vit.interpolate_pos_encoding(1 + 3 * 5, 3 * 14, 5 * 14)
    grid = vit.pos_embed[:, 1:].reshape(1, 4, 4, -1).permute(0, 3, 1, 2)
    by_factor = torch.nn.functional.interpolate(grid, scale_factor=(3.1 / 4, 5.1 / 4), mode="bicubic")
    by_size = torch.nn.functional.interpolate(grid, size=(3, 5), mode="bicubic")
    got = pos[:, 1:].reshape(1, 3, 5, -1).permute(0, 3, 1, 2)
    assert torch.equal(got, by_factor) and not torch.allclose(got, by_size, atol=1e-3)
    assert torch.equal(pos[:, 0], vit.pos_embed[:, 0])
    # a square image with N patches keeps the stored embedding
    assert vit.interpolate_pos_encoding(17, 56, 56) is vit.pos_embed


# ---------------------------------------------------------------- registration
def test_registered_as_depth_source_official(tmp_path, monkeypatch):
    assert "official" in DEPTH_SOURCES
    monkeypatch.setitem(OP.CONFIGS, "vitl", TINY)  # the release size is built the same way; keep the test small
    path = tmp_path / OP.METRIC_INDOOR_FILENAME
    state = tiny_state(4)
    torch.save({"model": state, "optimizer": None, "epoch": 1}, path)
    prior = build_depth_prior("official", model_dir=tmp_path, learned=False)
    assert isinstance(prior, OP.OfficialDepthPrior) and prior.config == TINY and prior.frozen
    assert prior.weights_source == str(path)
    assert all(torch.equal(v, state[k]) for k, v in prior.state_dict().items())
    learned = build_depth_prior("official", model_dir=path, learned=True)
    assert learned.trainable and not learned.frozen
    unloaded = build_depth_prior("official")  # weights to come from an ISO checkpoint
    assert unloaded.weights_source is None
    with pytest.raises(UsageError, match="does not exist"):
        build_depth_prior("official", model_dir=tmp_path / "missing.pt")
