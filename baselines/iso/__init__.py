"""ISO baseline (ECCV 2024): ``occbench run-baseline iso`` (entry point ``occbench_baselines.iso:SPEC``).

ISO = MonoScene's 2D UNet, FLoSP and 3D UNet (reused from :mod:`occbench_baselines.common`) + a metric depth
prior, DepthNet over 64 LID bins with a depth BCE loss, and D-FLoSP (:mod:`.model`, docs/iso.md).

Presets (each built from MonoScene's preset of the same name, so the two baselines share budget and base
network):

* ``cpu`` (default): MonoScene's cpu preset, every field copied (timm ``tinynet_e``, 160x120, 16 features,
  batch 2, AdamW 1e-3, its fixed budget of optimisation steps) + the simulated metric prior
  (:class:`.depth_prior.SimulatedPrior`),
  DepthNet(17, 32, 16, 64),
  official fusion, DepthNet at the base lr (x 1.0, not the paper's x 0.05: see docs/iso.md) and once per
  batch; the encoder trains in train mode;
* ``cpu-ranks``: the same on MonoScene's cpu-ranks preset (batch 4 in one-frame passes on 4 ranks: against
  competitors of its own session);
* ``paper``: the release as it trains (``iso.py``): 640x480, EfficientNet-B7, 200 features, the official
  prior (Depth-Anything V1 ViT-L + ZoeDepth metric head, :mod:`.official_prior`; ``--set
  depth_model_dir=FILE``, the metric-indoor checkpoint, to train) **frozen, without gradients**,
  DepthNet(201, 256, 200, 64) called **once per frame**, official fusion, AdamW 1e-4 / wd 1e-4, DepthNet
  lr x 0.05, encoder in eval mode (``frozen_encoder``), MonoScene's colour jitter as torchvision applies it;
  NYUv2 30 epochs x0.1 at 20, Occ-ScanNet 60 / 40 (the released configs). ``--weights iso_nyu.ckpt`` loads
  the released checkpoint (all 2,333 entries, strictly) instead of training.

Ablation switches (``--set key=value``; Tables 3-4 of the paper): ``variant`` baseline / bev-depth /
voxel-depth, ``depth_source`` official / gt / zoedepth / depth-anything / simulated, ``depth_learned`` true /
false, ``depthnet_batching`` per_sample / batched, ``multi_scale`` true / false, ``fusion`` official / paper,
``depth_model_dir`` PATH. Every ``model.*``, ``data.*`` and ``train.*`` field is reachable too
(``--set model.depthnet_mid=64``).
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

from occbench.runs import ExtraOption
from occbench.errors import UsageError
from occbench_baselines.common.presets import Preset, parse_value
from occbench_baselines.common.runner import TorchBaseline

#: the paper's ablation switches, as ``--set`` keys without a prefix (each maps to an ISOConfig field)
ABLATION_OPTIONS: dict[str, ExtraOption] = {
    "variant": ExtraOption("Table 3: baseline (FLoSP only), bev-depth (LSS lifting), voxel-depth (D-FLoSP, ISO)",
                           None, ("voxel-depth", "bev-depth", "baseline")),
    "depth_source": ExtraOption("Table 4 depth-method: official (the release's prior: Depth-Anything V1 + ZoeDepth "
                                "metric head), depth-anything / zoedepth (local dir), gt, simulated",
                                None, ("official", "depth-anything", "zoedepth", "gt", "simulated")),
    "depth_learned": ExtraOption("Table 4 'learned': train the prior's head (true; a deviation from the release) or "
                                 "keep it frozen without gradients (false, the release)", None, ("true", "false")),
    "depthnet_batching": ExtraOption("DepthNet once per frame (per_sample: the release, per-frame BatchNorm "
                                     "statistics) or once per batch (batched)", None, ("per_sample", "batched")),
    "multi_scale": ExtraOption("Table 4 'multi-scale': per-scale depth weighting", None, ("true", "false")),
    "fusion": ExtraOption("D-FLoSP fusion: official (released code, default) or paper (the paper's text)",
                          None, ("official", "paper")),
    "depth_model_dir": ExtraOption("official: the Depth-Anything V1 metric-indoor file (or its directory), needed to "
                                   "train; depth-anything / zoedepth: a local transformers model directory"),
}


def _from_monoscene(mono_model: Any, **iso_fields: Any) -> Any:
    """An ISOConfig with every MonoSceneConfig field copied, then ISO's own fields."""
    from occbench_baselines.iso.model import ISOConfig

    iso_names = {g.name for g in fields(ISOConfig)}
    missing = [f.name for f in fields(mono_model) if f.name not in iso_names]
    if missing:  # a new MonoScene field must reach ISO too, or the two would silently differ
        raise RuntimeError(f"ISOConfig lacks MonoSceneConfig fields {missing}; add them to ISOConfig")
    shared = {f.name: getattr(mono_model, f.name) for f in fields(mono_model)}
    shared.pop("conv2_padding", None)  # ISO's decoder conv2 has padding 0 (``iso/models/unet2d.py``)
    return ISOConfig(**shared, **iso_fields)


def paper_preset(dataset: str) -> Preset:
    """The published ISO configuration for ``dataset`` (schedules as MonoScene's paper preset)."""
    from occbench_baselines.monoscene import paper_preset as mono_paper

    mono = mono_paper(dataset)
    # the release's training semantics (iso.py): the official prior, frozen and run without gradients;
    # DepthNet once per frame (per-frame BatchNorm statistics)
    model = _from_monoscene(mono.model, depth_source="official", fusion="official", multi_scale=False,
                            depth_learned=False, depthnet_batching="per_sample", depthnet_mid=256,
                            depthnet_lr_factor=0.05, encoder_eval_mode=True)
    data = replace(mono.data, with_raw_image=True, with_depth=True)
    return replace(mono, name="paper", model=model, data=data)


def cpu_preset(dataset: str) -> Preset:
    """MonoScene's cpu preset + ISO's depth branch with the simulated metric prior (docs/iso.md)."""
    from occbench_baselines.monoscene import cpu_preset as mono_cpu

    return _iso_cpu(mono_cpu(dataset))


def cpu_ranks_preset(dataset: str) -> Preset:
    """MonoScene's cpu-ranks preset (one-frame passes on 4 ranks) + ISO's cpu depth branch."""
    from occbench_baselines.monoscene import cpu_ranks_preset as mono_cpu_ranks

    return _iso_cpu(mono_cpu_ranks(dataset))


def _iso_cpu(mono: Preset) -> Preset:
    """ISO's cpu settings on top of a MonoScene cpu preset (name, budget and batch kept)."""
    model = _from_monoscene(mono.model, depth_source="simulated", fusion="official", multi_scale=False,
                            depth_learned=False, depthnet_mid=2 * mono.model.feature,
                            # the paper's x0.05 assumes 30 epochs; in a few hundred steps it leaves the
                            # DepthNet near-uniform (docs/iso.md, measured); MonoScene's cpu preset likewise
                            # raises the base lr for its short schedule. --set model.depthnet_lr_factor=0.05
                            depthnet_lr_factor=1.0,
                            # a randomly initialised encoder in eval mode would never normalise (its BN
                            # running stats stay at 0/1); MonoScene's cpu preset trains it in train mode too
                            encoder_eval_mode=False,
                            # one DepthNet call per batch, as this preset's measured results were made
                            # (docs/iso.md); --set depthnet_batching=per_sample gives the release's
                            depthnet_batching="batched")
    data = replace(mono.data, with_raw_image=True, with_depth=True)
    return replace(mono, model=model, data=data)


def apply_ablation(model_config: Any, extra: dict[str, str]) -> Any:
    """``model_config`` with the un-prefixed ablation switches of ``extra`` applied (all problems listed)."""
    problems, changes = [], {}
    for key, text in extra.items():
        if key not in ABLATION_OPTIONS:
            problems.append(f"--set {key}={text}: unknown ISO option (known: {', '.join(ABLATION_OPTIONS)})")
            continue
        current = getattr(model_config, key)
        changes[key] = parse_value(text, current if current is not None else None, key)
    if problems:
        raise UsageError(problems)
    return replace(model_config, **changes)


def build_model(preset: Preset, grid_shape: tuple[int, int, int], extra: dict[str, str]) -> Any:
    """An :class:`~.model.ISO` for the preset (+ ablation switches) and the dataset's stored grid."""
    from occbench_baselines.iso.model import ISO

    return ISO(apply_ablation(preset.model, extra), grid_shape)


SPEC = TorchBaseline(
    name="iso",
    description="ISO (ECCV 2024): MonoScene + metric depth prior, DepthNet (64 LID bins) and D-FLoSP",
    presets={"cpu": cpu_preset, "paper": paper_preset, "cpu-ranks": cpu_ranks_preset},
    build_model=build_model,
    extra_options=ABLATION_OPTIONS,
)

__all__ = ["ABLATION_OPTIONS", "SPEC", "apply_ablation", "build_model", "cpu_preset", "cpu_ranks_preset",
           "paper_preset"]
