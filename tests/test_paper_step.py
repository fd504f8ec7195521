"""One paper-preset training step of MonoScene and of ISO at full size (640x480, EfficientNet-B7, 200 features,
ISO's official Depth-Anything prior), batch 1, on CPU, through the trainer's own setup and step.

What a GPU user would otherwise find out after hours: the losses are finite, every parameter that should train
receives a gradient, and the frozen prior receives none. Parameters that the official forward never uses get
none either, and are named here by rule: the encoder's ``bn2`` (the decoder taps ``conv_head`` before it,
MonoScene's ``monoscene/models/unet2d.py`` at f52bbb1), the decoder's ``resize_output_1_16`` (FLoSP lifts scales
1, 2, 4, 8) and the ``downsample2/3/4`` branches of stride-1 DDR bottlenecks (they exist in the release's module
tree and only run when the block strides, ``monoscene/models/DDR.py``; the reason DDP runs with
``find_unused_parameters``). Each step runs in a fresh process: about 3 minutes and 11 GB (MonoScene), 2-3 minutes
and 18 GB (ISO) on two cores.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def nyu_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("paper-step") / "nyu"
    generate_dataset(SynthConfig("nyuv2", scenes=1, views_per_scene=1, seed=0), root)
    return root


def unused_by_design(model: torch.nn.Module) -> set[str]:
    """Parameters the official forward never reaches (module docstring), plus the decoder's outputs at scales
    FLoSP does not lift (``resize_output_1_16``: the release lifts 1, 2, 4, 8)."""
    from occbench_baselines.common.unet3d import Bottleneck3D

    def of(prefix: str, module: torch.nn.Module) -> set[str]:
        return {f"{prefix}.{p}" for p, _ in module.named_parameters()}

    names = of("net_rgb.encoder.original_model.bn2", model.net_rgb.encoder.original_model.bn2)
    for scale in (1, 2, 4, 8, 16):
        if scale not in model.config.project_scales:
            names |= of(f"net_rgb.decoder.resize_output_1_{scale}",
                        getattr(model.net_rgb.decoder, f"resize_output_1_{scale}"))
    for mod_name, module in model.named_modules():
        if isinstance(module, Bottleneck3D) and module.stride == 1:
            for branch in ("downsample2", "downsample3", "downsample4"):
                names |= of(f"{mod_name}.{branch}", getattr(module, branch))
    return names


def step_report(baseline: str, root: str) -> dict:
    """One full-size step of ``baseline`` (run in a fresh process: each model's memory goes with it)."""
    from occbench.datasets import open_dataset
    from occbench.protocols import load_protocol
    from occbench_baselines.common import trainer as T
    from occbench_baselines.common.data import SSCDataset, collate
    from occbench_baselines.common.distributed import DistInfo
    from occbench_baselines.iso import SPEC as ISO_SPEC
    from occbench_baselines.monoscene import SPEC as MONO_SPEC

    torch.set_num_threads(2)
    spec = {"monoscene": MONO_SPEC, "iso": ISO_SPEC}[baseline]
    preset = spec.preset("paper", "synth-nyuv2")
    reader = open_dataset("synth-nyuv2", root)
    frame_id = reader.frame_ids(load_protocol("synth-nyuv2").resolve_split("train"))[0]
    torch.manual_seed(0)
    model = spec.build_model(preset, tuple(reader.stored_grid), {})
    before = {n: p.detach().clone() for n, p in model.named_parameters() if not p.requires_grad}
    batch = collate([SSCDataset(reader, [frame_id], preset.data, train=True).item(0, 0)])  # augmented, as trained
    setup = T.setup_training(model, replace(preset.train, batch_size=1), device=torch.device("cpu"),
                             dist_info=DistInfo())
    logged = T.train_step(setup, [batch])
    params = dict(model.named_parameters())
    return {
        "image": list(batch["img"].shape), "encoder": preset.model.encoder, "feature": preset.model.feature,
        "logged": logged,
        "trained": sorted(n for n, p in params.items() if p.requires_grad),
        "got_grad": sorted(n for n, p in params.items() if p.grad is not None),
        "grads_finite": all(bool(torch.isfinite(p.grad).all()) for p in params.values() if p.grad is not None),
        "unused_by_design": sorted(unused_by_design(model)),
        "frozen": sorted(before),
        "frozen_numel": sum(params[n].numel() for n in before),
        "frozen_unchanged": all(params[n].grad is None and torch.equal(params[n].detach(), before[n])
                                for n in before),
    }


@pytest.mark.parametrize("baseline", ["monoscene", "iso"])
def test_one_full_size_paper_step(baseline: str, nyu_root: Path) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        r = pool.submit(step_report, baseline, str(nyu_root)).result()
    assert r["image"] == [1, 3, 480, 640] and r["encoder"] == "tf_efficientnet_b7" and r["feature"] == 200
    assert r["logged"] and all(math.isfinite(v) for v in r["logged"].values()), r["logged"]
    # every trainable parameter received a gradient, except those the official forward never reaches
    assert set(r["trained"]) - set(r["got_grad"]) == set(r["unused_by_design"])
    assert set(r["got_grad"]) <= set(r["trained"]) and r["grads_finite"]
    if baseline == "iso":
        # the official prior: frozen, no gradient, unchanged by the step; everything else trains
        assert r["frozen"] and all(n.startswith("net_depth.") for n in r["frozen"])
        assert r["frozen_numel"] > 300_000_000  # the ViT-L and its heads
        assert r["frozen_unchanged"]
        assert any(n.startswith("depthnet_1_1.") for n in r["got_grad"]) and "depth" in r["logged"]
    else:
        assert r["frozen"] == []
