"""The ISO network (ECCV 2024): MonoScene's 2D UNet, FLoSP and 3D UNet + ISO's depth branch and D-FLoSP.

Composition (``iso/models/iso.py`` at ISO 12d30d2; module names follow the official state dict,
``tests/data/reference/checkpoints/iso_nyu_state_dict.json``):

* ``net_3d_decoder``: :class:`occbench_baselines.common.unet3d.UNet3D` (identical to MonoScene's);
* ``net_rgb``: :class:`occbench_baselines.common.unet2d.UNet2D` with decoder ``conv2`` padding 0 (ISO);
* ``depthnet_1_1``: :class:`DepthNet` (201, 256, 200, 64) in the paper preset;
* ``net_depth``: the metric depth prior (:mod:`.depth_prior`). The paper preset's ``official`` prior
  (:mod:`.official_prior`) has the released names (``net_depth.core.core.pretrained.*`` ...), so the whole
  state dict is the release's 2,333 entries in its order and a released checkpoint loads strictly
  (:meth:`ISO.checkpoint_layout`); with transformers models the keys are ``net_depth.model.*``; the GT and
  simulated priors have no (or two) parameters.

Training semantics of the release (``iso.py``), the paper preset's defaults:

* the prior is **frozen**: it runs under ``torch.no_grad()`` (``infer_pil``), none of its parameters gets a
  gradient or changes (``depth_learned=False``; ``true`` trains its metric head: a deviation);
* DepthNet is called **once per sample** (``iso.py:290-294``), so in training each frame's BatchNorm uses
  its own statistics (``depthnet_batching="per_sample"``; ``"batched"`` normalises over the batch, a
  deviation). In eval mode the two agree (running statistics).

Forward (``variant``):

* ``baseline``: ``x3d = sum_s FLoSP_s`` (MonoScene's lifting, ISO's other settings), no depth branch;
* ``voxel-depth`` (ISO): ``D_metric = prior(raw_img)``, ``P = softmax(DepthNet(cat(F_1, D_metric), K))``,
  ``x3d = fuse(FLoSP_s, P)`` with ``fusion`` "official" or "paper" and ``multi_scale`` (:mod:`.dflosp`);
* ``bev-depth`` (Table 3's "+bev-depth"): ``x3d = sum_s FLoSP_s + LSS(F_8, P)`` (:func:`.dflosp.lss_lift`).

Outputs: ``ssc_logit`` (B, 12, *grid), ``P_logits`` (CRP), and ``depth_1_1`` (B, 64, H, W) when the depth
branch runs. Bad logits and depth probabilities are set to 0 (ISO's NaN/Inf guard).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from occbench_baselines.common.unet2d import EncoderConfig, UNet2D
from occbench_baselines.common.unet3d import UNet3D, flosp
from occbench_baselines.iso.bins import LIDBins
from occbench_baselines.iso.depth_prior import DEPTH_SOURCES, batch_depth, build_depth_prior
from occbench_baselines.iso.dflosp import FUSIONS, fuse, lss_lift
from occbench_baselines.iso.depthnet import DepthNet
from occbench_baselines.monoscene.model import MonoSceneConfig

VARIANTS = ("voxel-depth", "bev-depth", "baseline")
#: how DepthNet sees a batch: one call per frame (the release) or one per batch
DEPTHNET_BATCHINGS = ("per_sample", "batched")


@dataclass(frozen=True)
class ISOConfig(MonoSceneConfig):
    """Everything that shapes the ISO network (defaults: the paper preset on NYUv2).

    It extends :class:`occbench_baselines.monoscene.model.MonoSceneConfig` (every MonoScene field, so the ISO
    cpu preset is MonoScene's with the depth branch added); only ``conv2_padding`` changes its default.

    Attributes:
        encoder: timm EfficientNet name (paper: tf_efficientnet_b7); ``encoder_weights`` ``timm``, a local file,
            ``none`` or None (as :class:`~occbench_baselines.monoscene.model.MonoSceneConfig`).
        decoder_features: 2D decoder width nf (None = the encoder head's width, 2560 for B7).
        feature: channels of the 2D outputs and of x3d (paper: 200).
        project_scales: FLoSP scales (1, 2, 4, 8).
        context_prior, n_relations, head_dilations, crp_dilations, process_dilations: as :class:`UNet3D`.
        conv2_padding: the 2D decoder's first 1x1 conv padding; ISO uses 0 (MonoScene 1), ``iso/models/unet2d.py``.
        frustum_loss: include the frustum proportion loss in training.
        variant: see :data:`VARIANTS` (Table 3: baseline / +bev-depth / +voxel-depth).
        fusion: "official" (released code) or "paper" (the paper's text), :mod:`.dflosp`.
        multi_scale: per-scale depth weighting (Table 4's "multi-scale" column).
        depth_source: "official" (the release's Depth-Anything V1 + ZoeDepth metric head), "depth-anything",
            "zoedepth", "gt" or "simulated" (Table 4's "depth-method").
        depth_model_dir: the official prior's standalone metric-indoor file (or its directory), or the local
            transformers model directory for depth-anything / zoedepth.
        depth_learned: train the prior's head (Table 4's "learned" column; the release keeps it frozen).
        depthnet_batching: "per_sample" (the release: one DepthNet call per frame, per-frame BatchNorm
            statistics in training) or "batched" (one call per batch).
        depthnet_mid: DepthNet width (paper: 256); n_bins: LID bins (64 over 0-10 m).
        depthnet_lr_factor: DepthNet's lr multiplier (ISO: 0.05, i.e. 5e-6).
        encoder_eval_mode: ISO's ``frozen_encoder=True``: the encoder runs in eval mode (BN running stats)
            but is still optimised (``iso/models/unet2d.py``, ``Encoder``).
        prior_seed: seed of the simulated prior's per-frame corruption (a property of the data, not the run).
    """

    conv2_padding: int = 0  # ISO: 0, MonoScene: 1 (``iso/models/unet2d.py``)
    variant: str = "voxel-depth"
    fusion: str = "official"
    multi_scale: bool = False
    depth_source: str = "official"
    depth_model_dir: Path | None = None
    depth_learned: bool = False
    depthnet_batching: str = "per_sample"
    depthnet_mid: int = 256
    n_bins: int = 64
    depthnet_lr_factor: float = 0.05
    encoder_eval_mode: bool = True
    prior_seed: int = 0

    def problems(self) -> list[str]:
        """One line per inconsistent setting (empty when valid)."""
        out = []
        if self.variant not in VARIANTS:
            out.append(f"variant={self.variant!r}: choose one of {', '.join(VARIANTS)}")
        if self.fusion not in FUSIONS:
            out.append(f"fusion={self.fusion!r}: choose one of {', '.join(FUSIONS)}")
        if self.depth_source not in DEPTH_SOURCES:
            out.append(f"depth_source={self.depth_source!r}: choose one of {', '.join(DEPTH_SOURCES)}")
        if self.depthnet_batching not in DEPTHNET_BATCHINGS:
            out.append(f"depthnet_batching={self.depthnet_batching!r}: choose one of {', '.join(DEPTHNET_BATCHINGS)}")
        return out


AXIS_ORDER_OF_GRID = {(60, 36, 60): "xzy", (60, 60, 36): "xyz"}


class ISO(nn.Module):
    """The ISO network for one stored grid; ``forward(batch) -> dict`` (see the module docstring).

    Args:
        config: :class:`ISOConfig`.
        grid_shape: the stored (network) grid, (60, 36, 60) NYUv2 or (60, 60, 36) Occ-ScanNet.
        axis_order: the stored order in world letters (needed by bev-depth); None = from the grid shape.
    """

    def __init__(self, config: ISOConfig, grid_shape: tuple[int, int, int] = (60, 36, 60),
                 axis_order: str | None = None) -> None:
        super().__init__()
        problems = config.problems()
        if problems:
            from occbench.errors import UsageError

            raise UsageError(problems)
        self.config = config
        self.grid_shape = tuple(grid_shape)
        self.axis_order = axis_order or AXIS_ORDER_OF_GRID.get(self.grid_shape, "xyz")
        self.bins = LIDBins(n_bins=config.n_bins)
        # registration order = the official state-dict order: net_3d_decoder, net_rgb, depthnet_1_1, net_depth
        self.net_3d_decoder = UNet3D(config.feature, self.grid_shape, config.n_classes, config.context_prior,
                                     config.n_relations, head_dilations=config.head_dilations,
                                     crp_dilations=config.crp_dilations,
                                     process_dilations=config.process_dilations)
        self.net_rgb = UNet2D(EncoderConfig(config.encoder, config.encoder_weights), config.feature,
                              config.decoder_features, conv2_padding=config.conv2_padding)
        self.uses_depth = config.variant != "baseline"
        if self.uses_depth:
            self.depthnet_1_1 = DepthNet(config.feature + 1, config.depthnet_mid, config.feature, config.n_bins)
            self.net_depth = build_depth_prior(config.depth_source, model_dir=config.depth_model_dir,
                                               learned=config.depth_learned, seed=config.prior_seed)

    def train(self, mode: bool = True) -> ISO:
        super().train(mode)
        if mode and self.config.encoder_eval_mode:
            self.net_rgb.encoder.eval()  # ISO's frozen_encoder: eval mode only, weights still optimised
        if mode and self.uses_depth and not self.prior_trainable:
            self.net_depth.eval()  # a frozen prior has nothing to learn (the official one has no BN / dropout)
        return self

    @property
    def prior_trainable(self) -> bool:
        """Whether the depth prior receives gradients (``depth_learned``; False in the release)."""
        return bool(self.uses_depth and getattr(self.net_depth, "trainable", False))

    def untrained_parts(self) -> list[str]:
        """Problems that make training meaningless: the official prior without its pretrained weights.

        The runner asks before training (with ``--weights`` the release supplies every weight).
        """
        if self.uses_depth and self.config.depth_source == "official" and \
                getattr(self.net_depth, "weights_source", None) is None:
            return ["depth_source=official has no weights: give depth_model_dir=FILE (the Depth-Anything V1 "
                    "metric-indoor checkpoint, depth_anything_metric_depth_indoor.pt, or its directory) to train, "
                    "or --weights with a released ISO checkpoint (occbench never downloads weights)"]
        return []

    def encoder_init(self) -> dict[str, Any]:
        """How the encoder's weights were initialised (``Encoder.init_record``; the result records it)."""
        return dict(self.net_rgb.encoder.init_record)

    def checkpoint_layout(self) -> dict[str, tuple[int, ...]]:
        """The released checkpoint's key -> shape, in order (the trainer's strict ``--weights`` check).

        Equal to this model's state dict except that the official prior's entries are named through its
        key map (:func:`.official_prior.module_to_official`; the identity today).
        """
        return {k: tuple(v.shape) for k, v in self._prior_names(self.state_dict(), to_release=True).items()}

    def from_checkpoint_layout(self, state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A released state dict renamed to this model's keys (inverse of :meth:`checkpoint_layout`)."""
        return self._prior_names(state, to_release=False)

    def _prior_names(self, state: Mapping[str, Any], *, to_release: bool) -> dict[str, Any]:
        if not (self.uses_depth and self.config.depth_source == "official"):
            return dict(state)
        from occbench_baselines.iso.official_prior.weights import module_to_official, official_to_module

        prefix = "net_depth."
        convert = module_to_official if to_release else official_to_module
        prior = convert({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})
        out = {k: v for k, v in state.items() if not k.startswith(prefix)}
        out.update({prefix + k: v for k, v in prior.items()})  # the prior is last, as in the release
        return out

    def parameter_groups(self, lr: float, depthnet_lr_factor: float | None = None) -> list[dict[str, Any]]:
        """AdamW groups: ``depthnet_1_1.*`` at ``lr x depthnet_lr_factor`` (ISO: 5e-6), the rest at ``lr``.

        Frozen parameters (``requires_grad=False``, e.g. a frozen prior) are left out.
        """
        factor = self.config.depthnet_lr_factor if depthnet_lr_factor is None else depthnet_lr_factor
        depth, rest = [], []
        for name, param in self.named_parameters():
            if not param.requires_grad:
                continue
            (depth if name.startswith("depthnet_1_1.") else rest).append(param)
        groups = [{"params": rest, "lr": lr, "name": "default"}]
        if depth:
            groups.append({"params": depth, "lr": lr * factor, "name": "depthnet_1_1"})
        return groups

    def param_groups(self, lr: float) -> list[dict[str, Any]]:
        """The shared trainer's hook: :meth:`parameter_groups` with ISO's DepthNet factor 0.05."""
        return self.parameter_groups(lr)

    def losses(self, outputs: dict[str, torch.Tensor], batch: dict, *, training: bool = True
               ) -> dict[str, torch.Tensor]:
        """:func:`iso_losses`; the frustum loss is skipped outside training (official test step)."""
        return iso_losses(outputs, batch, with_frustum=self.config.frustum_loss and training,
                          class_weights=self.config.class_weights)

    @staticmethod
    def predict(outputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Argmax class per voxel, (B, *grid) uint8."""
        return outputs["ssc_logit"].argmax(dim=1).to(torch.uint8)

    def prior_depth(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """``prior(raw_img)`` (B, 1, H, W) metres, NaN/Inf set to 0; without autograd when the prior is frozen
        (as the release's ``infer_pil`` under ``torch.no_grad()``)."""
        with torch.set_grad_enabled(torch.is_grad_enabled() and self.prior_trainable):
            metric = self.net_depth(batch["raw_img"], batch)
        return torch.nan_to_num(metric, nan=0.0, posinf=0.0, neginf=0.0)

    def depthnet_logits(self, feats: torch.Tensor, metric: torch.Tensor, cam_k: torch.Tensor) -> torch.Tensor:
        """DepthNet logits (B, N, H, W): one call per frame (``per_sample``, the release) or per batch."""
        if self.config.depthnet_batching == "batched" or feats.shape[0] == 1:
            return self.depthnet_1_1(feats, metric, cam_k)
        return torch.cat([self.depthnet_1_1(feats[i:i + 1], metric[i:i + 1], cam_k[i:i + 1])
                          for i in range(feats.shape[0])])

    def depth_distribution(self, batch: Mapping[str, Any], x_rgb: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``softmax(DepthNet(cat(F_1, prior(raw_img)), K))`` (B, N, H, W), NaN/Inf set to 0."""
        metric = self.prior_depth(batch)
        feats = x_rgb["1_1"]
        if metric.shape[-2:] != feats.shape[-2:]:
            metric = nn.functional.interpolate(metric, size=feats.shape[-2:], mode="nearest")
        logits = self.depthnet_logits(feats, metric, batch["cam_k"].to(feats.device))
        probs = torch.softmax(logits, dim=1)
        return torch.nan_to_num(probs, nan=0.0, posinf=0.0, neginf=0.0)

    def forward(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        cfg = self.config
        img = batch["img"]
        x_rgb = self.net_rgb(img)
        pix, fov = batch["projected_pix"], batch["fov_mask"]
        flosp_by_scale = {s: flosp(x_rgb[f"1_{s}"], pix, fov, s, self.grid_shape) for s in cfg.project_scales}
        out: dict[str, torch.Tensor] = {}
        if not self.uses_depth:
            x3d = sum(flosp_by_scale.values())
        else:
            probs = self.depth_distribution(batch, x_rgb)
            out["depth_1_1"] = probs
            if cfg.variant == "voxel-depth":
                x3d = fuse(flosp_by_scale, probs, pix, fov, batch["pix_z"], self.grid_shape, None,
                           fusion=cfg.fusion, multi_scale=cfg.multi_scale, bins=self.bins)
            else:  # bev-depth
                coarsest = max(cfg.project_scales)
                world_grid = _world_grid(self.grid_shape, self.axis_order)
                x3d = sum(flosp_by_scale.values()) + lss_lift(
                    x_rgb[f"1_{coarsest}"], probs, batch["cam_k"], batch["cam_pose"], batch["vox_origin"],
                    world_grid, self.axis_order, bins=self.bins)
        dec = self.net_3d_decoder(x3d)
        dec["ssc_logit"] = torch.nan_to_num(dec["ssc_logit"], nan=0.0, posinf=0.0, neginf=0.0)
        out.update(dec)
        return out


def _world_grid(stored: Sequence[int], axis_order: str) -> tuple[int, int, int]:
    """World (X, Y, Z) shape of a stored grid whose axes are ``axis_order`` (e.g. xzy: (60,36,60) -> (60,60,36))."""
    return tuple(stored[axis_order.index(a)] for a in "xyz")  # type: ignore[return-value]


def iso_losses(outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any], *, with_frustum: bool = True,
               class_weights: Sequence[float] | None = None) -> dict[str, torch.Tensor]:
    """MonoScene's terms (:func:`occbench_baselines.common.losses.monoscene_losses`) plus ISO's depth BCE.

    ``depth`` = :func:`.depth_loss.depth_bce_loss` of ``outputs["depth_1_1"]`` against the batch's ``depth``
    (weight 1, at train / val / test as the official code), present only when the depth branch ran.
    ``total`` is the sum of every term.
    """
    from occbench_baselines.common.losses import monoscene_losses
    from occbench_baselines.iso.depth_loss import depth_bce_loss

    kwargs = {} if class_weights is None else {"class_weights": class_weights}
    terms = monoscene_losses(dict(outputs), dict(batch), with_frustum=with_frustum, **kwargs)
    depth_gt = batch_depth(batch)
    if "depth_1_1" in outputs and depth_gt is not None:
        terms["depth"] = depth_bce_loss(outputs["depth_1_1"], depth_gt.to(outputs["depth_1_1"].device))
        terms["total"] = terms["total"] + terms["depth"]
    return terms
