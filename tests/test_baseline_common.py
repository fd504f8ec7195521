"""Shared baseline machinery: golden data helpers, FLoSP, losses, guards, frame selection, overrides."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from occbench.runs.api import ExtraOption, RunOptions, check_overrides, parse_overrides  # noqa: E402
from occbench.errors import UsageError  # noqa: E402
from occbench.geometry import vox2pix  # noqa: E402
from occbench_baselines.common import losses as L  # noqa: E402
from occbench_baselines.common import pipeline as P  # noqa: E402
from occbench_baselines.common.presets import apply_overrides  # noqa: E402
from occbench.runs.frames import select_fraction  # noqa: E402
from occbench_baselines.common.distributed import DistInfo, rank_batches  # noqa: E402
from occbench_baselines.common.trainer import epoch_order  # noqa: E402
from occbench_baselines.common.unet3d import flosp  # noqa: E402
from reference_data import REFERENCE_DIR, reference_file  # noqa: E402

GOLDEN = REFERENCE_DIR / "golden"
needs_golden = pytest.mark.golden


@pytest.fixture(scope="module")
def golden() -> dict:
    z = np.load(reference_file(GOLDEN / "golden_nyu_synthetic.npz"))
    data = {k: z[k] for k in z.files}
    data["ref"] = json.loads(reference_file(GOLDEN / "golden_nyu_synthetic.json").read_text())
    data["tensors"] = P.compute_frame_tensors(data["cam_pose"], data["cam_k"], data["vox_origin"],
                                              data["target_1_4"], data["target_1_16"], ("x", "z", "y"), (640, 480))
    return data


@needs_golden
def test_pipeline_matches_golden(golden: dict) -> None:
    t = golden["tensors"]
    # NYU: the network grid is the stored (X, Z, Y) order; the golden vox2pix arrays are in world order
    proj = vox2pix(golden["cam_pose"], golden["cam_k"], golden["vox_origin"])
    assert np.array_equal(proj.projected_pix, golden["projected_pix"])
    assert np.array_equal(proj.fov_mask, golden["fov_mask"])
    assert np.array_equal(proj.pix_z, golden["pix_z"])
    assert np.array_equal(P.world_to_stored_flat(golden["projected_pix"], ("x", "z", "y")), t.projected_pix)
    masks = P.frustum_masks_from_index(t.frustum_index.reshape(golden["target_1_4"].shape))
    assert np.array_equal(masks, golden["frustums_masks_size8"])
    assert np.array_equal(t.frustum_dists, golden["frustums_class_dists_size8"])
    assert np.array_equal(t.cp_matrix, golden["CP_mega_matrix_4rel"])
    assert np.array_equal(P.cp_mega_matrix(golden["target_1_16"], 2), golden["CP_mega_matrix_binary"])


@needs_golden
def test_flosp_matches_golden(golden: dict) -> None:
    t = golden["tensors"]
    pix = torch.from_numpy(t.projected_pix)[None]
    fov = torch.from_numpy(t.fov_mask)[None]
    x1 = (torch.arange(4 * 480 * 640).reshape(1, 4, 480, 640) / 1000).float()
    x8 = (torch.arange(4 * 60 * 80).reshape(1, 4, 60, 80) / 10).float()
    assert np.array_equal(flosp(x1, pix, fov, 1, (60, 36, 60))[0].numpy(), golden["flosp_x3d_s1"])
    assert np.array_equal(flosp(x8, pix, fov, 8, (60, 36, 60))[0].numpy(), golden["flosp_x3d_s8"])


@needs_golden
def test_losses_match_golden(golden: dict) -> None:
    ref = golden["ref"]
    logit = torch.from_numpy(golden["ssc_logit"])
    target = torch.from_numpy(golden["target_1_4"])[None]
    t = golden["tensors"]
    assert L.ce_ssc_loss(logit, target).item() == pytest.approx(ref["CE_ssc_loss"], rel=1e-6)
    assert L.sem_scal_loss(logit, target).item() == pytest.approx(ref["sem_scal_loss"], rel=1e-6)
    assert L.geo_scal_loss(logit, target).item() == pytest.approx(ref["geo_scal_loss"], rel=1e-6)
    rel = L.relation_loss(torch.from_numpy(golden["P_logits"]), torch.from_numpy(t.cp_matrix)[None])
    assert rel.item() == pytest.approx(ref["relation_loss(compute_super_CP_multilabel_loss)"], rel=1e-6)
    fr = L.frustum_proportion_loss(logit, torch.from_numpy(t.frustum_index.reshape(60, 36, 60).astype(np.int64))[None],
                                   torch.from_numpy(t.frustum_dists)[None])
    assert fr.item() == pytest.approx(ref["frustum_loss"], rel=1e-5)  # float32 summation order


def test_losses_guard_empty_frame() -> None:
    torch.manual_seed(0)
    logit = torch.randn(1, 12, 8, 8, 4, requires_grad=True)
    target = torch.zeros(1, 8, 8, 4, dtype=torch.long)
    target[0, :2] = 255  # unknown + empty only: no occupied voxel
    batch = {"target": target, "cp_matrix": torch.zeros(1, 4, 4, 1, dtype=torch.uint8),
             "frustum_index": torch.full((1, 8, 8, 4), -1), "frustum_dists": torch.zeros(1, 64, 12)}
    outputs = {"ssc_logit": logit, "P_logits": torch.randn(1, 4, 1, 4, requires_grad=True)}
    terms = L.monoscene_losses(outputs, batch)
    assert all(torch.isfinite(v) for v in terms.values()), terms
    terms["total"].backward()
    assert torch.isfinite(logit.grad).all()
    # all voxels unknown: still finite
    batch["target"] = torch.full_like(target, 255)
    assert all(torch.isfinite(v) for v in L.monoscene_losses(outputs, batch).values())


def test_frame_cache_roundtrip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    target = rng.choice([0, 0, 0, 2, 3, 255], size=(60, 60, 36)).astype(np.uint8)
    t16 = target[::4, ::4, ::4].copy()
    pose = np.eye(4, dtype=np.float32)
    pose[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # camera looks along world +y, image y down
    pose[:3, 3] = (0.0, -1.0, 1.0)
    k = np.array([[300.0, 0, 320], [0, 300.0, 240], [0, 0, 1]])
    origin = np.array([-2.4, 0.5, -1.4], dtype=np.float32)
    tensors = P.compute_frame_tensors(pose, k, origin, target, t16, ("x", "y", "z"), (160, 120))
    cache = P.FrameCache(tmp_path)
    digest = P.input_digest(pose, k, origin, target, t16)
    assert cache.load("scene0000_00/00000", digest) is None
    cache.save("scene0000_00/00000", digest, tensors)
    back = cache.load("scene0000_00/00000", digest)
    assert back is not None
    for name in ("projected_pix", "fov_mask", "pix_z", "frustum_index", "frustum_dists", "cp_matrix"):
        assert np.array_equal(getattr(back, name), getattr(tensors, name)), name
    changed = target.copy()
    changed[0, 0, 0] = 5
    assert P.input_digest(pose, k, origin, changed, t16) != digest
    # the network image (160x120) sees the same voxels as the full image, at a quarter of the pixels
    full = vox2pix(pose, k, origin)
    assert 0.05 < tensors.fov_mask.mean() and abs(tensors.fov_mask.mean() - full.fov_mask.mean()) < 0.02
    inside = tensors.fov_mask
    assert tensors.projected_pix[inside].max(axis=0).tolist() <= [159, 119]


def test_frame_cache_on_a_full_disk_is_skipped_not_fatal(tmp_path: Path, monkeypatch) -> None:
    """Old code: a derived-tensor cache write on a full disk raised out of the data loader and ended the
    training run mid-epoch; now the frame is simply not cached."""
    import errno

    def disk_full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    rng = np.random.default_rng(0)
    target = rng.choice([0, 0, 2, 255], size=(60, 60, 36)).astype(np.uint8)
    pose, k, origin = np.eye(4), np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]]), np.zeros(3)
    tensors = P.compute_frame_tensors(pose, k, origin, target, None, ("x", "y", "z"), (160, 120), with_cp=False)
    monkeypatch.setattr(os, "fsync", disk_full)
    cache = P.FrameCache(tmp_path)
    assert cache.save("scene0000_00/00000", "d" * 20, tensors) is False
    assert list(tmp_path.iterdir()) == [] and cache.load("scene0000_00/00000", "d" * 20) is None


def test_select_fraction_deterministic_and_stratified() -> None:
    ids = [f"scene{s:04d}_00/{v:05d}" for s in range(10) for v in range(10)]
    scene = lambda f: f.split("/")[0]  # noqa: E731
    a = select_fraction(ids, 0.1, 3, scene, "frame")
    assert a == select_fraction(ids, 0.1, 3, scene, "frame")
    assert len(a) == 10 and len({scene(f) for f in a}) == 10  # one frame from every scene
    assert a != select_fraction(ids, 0.1, 4, scene, "frame")
    assert select_fraction(ids, 1.0, 0, scene, "frame") == ids
    assert len(select_fraction(ids, 0.001, 0, scene, "frame")) == 1


def test_rank_batches_partition_without_duplicates() -> None:
    order = epoch_order(11, seed=1, epoch=0)
    assert sorted(order) == list(range(11)) and order == epoch_order(11, seed=1, epoch=0)
    assert order != epoch_order(11, seed=1, epoch=1)
    seen: list[int] = []
    for rank in range(2):
        for batch in rank_batches(order, 4, DistInfo(rank=rank, world=2)):
            assert len(batch) == 2
            seen.extend(batch)
    assert len(seen) == len(set(seen)) == 8  # 5 frames per rank -> 2 full batches of 2 each (drop_last)


def test_overrides_parse_and_apply() -> None:
    from occbench_baselines.monoscene import SPEC, cpu_preset

    pairs = parse_overrides(["train.lr=0.01", "data.image_size=64x48", "model.head_dilations=1,2",
                             "model.encoder_weights=/x/w.pth", "train.max_steps=none"])
    check_overrides(SPEC, pairs)
    preset = apply_overrides(cpu_preset("synth-occscannet"), pairs)
    assert preset.train.lr == 0.01 and preset.data.image_size == (64, 48)
    assert preset.model.head_dilations == (1, 2) and str(preset.model.encoder_weights) == "/x/w.pth"
    assert preset.train.max_steps is None
    with pytest.raises(UsageError, match="unknown option"):
        check_overrides(SPEC, {"train.nope": "1"})
    with pytest.raises(UsageError, match="expected key=value"):
        parse_overrides(["novalue"])
    with pytest.raises(UsageError, match="cannot parse"):
        apply_overrides(cpu_preset("x"), {"train.lr": "fast"})


def test_run_options_validation(tmp_path: Path) -> None:
    with pytest.raises(UsageError) as err:
        RunOptions(train_fraction=0.0, epochs=-1, device="tpu", weights=tmp_path / "none.ckpt").validate()
    assert len(err.value.problems) == 4
    assert RunOptions(seed=3).output_dir("monoscene") == Path("runs/monoscene-synth-occscannet-cpu-seed3")


def test_extra_option_choices_checked() -> None:
    class Spec:
        name = "x"
        options = {"fusion": ExtraOption("how", "add", ("add", "mul"))}

    check_overrides(Spec(), {"fusion": "mul"})  # type: ignore[arg-type]
    with pytest.raises(UsageError, match="must be one of"):
        check_overrides(Spec(), {"fusion": "cat"})  # type: ignore[arg-type]


def _conv_backends(conv: torch.nn.Module, x: torch.Tensor) -> set[str]:
    """The aten convolution kernels a forward of ``conv`` on ``x`` runs (from the profiler)."""
    from torch.profiler import profile

    with profile() as prof:
        conv(x)
    return {e.key for e in prof.key_averages() if "conv" in e.key}


@pytest.mark.parametrize("threads", [1, 2])
def test_onednn_conv3d_matches_conv3d_and_avoids_the_slow_path(threads: int) -> None:
    from occbench_baselines.common.unet3d import OneDNNConv3d

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        plain = torch.nn.Conv3d(8, 8, 3, padding=2, dilation=2, bias=False)
        fast = OneDNNConv3d(8, 8, 3, padding=2, dilation=2, bias=False)
        fast.load_state_dict(plain.state_dict())
        assert list(fast.state_dict()) == ["weight"]  # the official key layout is kept
        x = torch.randn(1, 8, 6, 5, 4)
        # what torch does with one small frame, and what the subclass makes of it
        assert "aten::mkldnn_convolution" not in _conv_backends(plain, x)
        assert "aten::mkldnn_convolution" in _conv_backends(fast, x)
        xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
        ya, yb = plain(xa), fast(xb)
        assert yb.shape == ya.shape == (1, 8, 6, 5, 4)
        torch.testing.assert_close(yb, ya, rtol=1e-5, atol=1e-5)
        grad = torch.randn_like(ya)
        ya.backward(grad)
        yb.backward(grad)
        torch.testing.assert_close(xb.grad, xa.grad, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(fast.weight.grad, plain.weight.grad, rtol=1e-5, atol=1e-5)
        # batches > 1 and inputs past torch's threshold take the plain path, bit for bit
        two = torch.randn(2, 8, 6, 5, 4)
        assert torch.equal(fast(two), plain(two))
        big = torch.randn(1, 8, 51, 51, 2)  # 8 * 51 * 51 = 20808 > 20480: already oneDNN in torch
        assert torch.equal(fast(big), plain(big))
    finally:
        torch.set_num_threads(before)
