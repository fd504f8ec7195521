"""ISO's official metric depth prior: Depth-Anything V1 (DINOv2 ViT-L/14 + DPT) under a ZoeDepth metric-bins head.

This is the network the released ISO builds with ``use_depthanything=True`` (``iso.py`` ``_init_depthanything``;
Depth-Anything ``metric_depth`` code, ZoeDepth config ``zoedepth / infer / nyu``), written here from the
published definitions (DINOv2, Oquab et al. 2023; DPT, Ranftl et al. 2021; Depth-Anything, Yang et al. 2024;
ZoeDepth, Bhat et al. 2023) and checked against the official code's outputs
(``tests/data/reference/golden/iso``, ``tests/test_iso_golden.py``).

Interface (what ISO's ``net_depth`` is; see :class:`OfficialDepthPrior`)::

    prior = OfficialDepthPrior(VITL, frozen=True)            # or OfficialPriorConfig.tiny() in tests
    load_release_prior(prior, iso_state_dict, source="iso_nyu.ckpt")   # the 455 ``net_depth.*`` entries
    load_metric_indoor_checkpoint(prior, "depth_anything_metric_depth_indoor.pt")  # the standalone file
    depth = prior(raw_images, batch)   # (B, H, W, 3) uint8 -> (B, 1, H, W) metres

Parameter names are the official ones (``core.core.pretrained.*`` DINOv2 with fused ``attn.qkv``,
``core.core.depth_head.*`` DPT, then ``conv2``, ``seed_bin_regressor``, ``seed_projector``, ``projectors``,
``attractors``, ``conditional_log_binomial``), registered in the official order, so ``ISO.state_dict()`` lists
``net_depth.*`` exactly as the release does. The key map between the official layouts and this module is data
(``official_prior_keymap.json``), applied by :func:`official_to_module` / :func:`module_to_official`.

What one forward computes (the official ``infer_pil(pil, with_flip_aug=False)`` per image):

1. ``x = raw / 255`` (torchvision ``ToTensor``), reflect padding ``pad_h = int(sqrt(H/2) * 3)``,
   ``pad_w = int(sqrt(W/2) * 3)`` (ZoeDepth ``_infer_with_pad_aug``; 480x640 -> 572x746);
2. keep-aspect resize to a multiple of 14 around ``net_size`` (392, 518), the scale closer to 1 winning
   (DPT ``Resize(..., resize_method="minimal")``), bilinear ``align_corners=True``; ImageNet mean / std
   -> ``net_input``;
3. DINOv2: 14x14 patch embedding, class token, position embedding resized by bicubic interpolation with
   ``scale_factor = ((h0 + 0.1) / sqrt(N), (w0 + 0.1) / sqrt(N))`` (DINOv2 ``interpolate_pos_encoding``,
   ``antialias=False``; not ``size=``), pre-norm blocks ``x += ls1 * attn(norm1(x)); x += ls2 * mlp(norm2(x))``;
   the outputs of the last four blocks, each through the final LayerNorm (eps 1e-6), class token dropped;
4. DPT head (Depth-Anything ``DPTHead``, ``use_clstoken=False``): 1x1 ``projects``, ``resize_layers``
   (x4 / x2 transposed convs, identity, stride-2 conv), ``scratch.layer{1..4}_rn``, ``refinenet4..1`` (each
   upsamples bilinearly, ``align_corners=True``, to the *next* feature's size; refinenet1 by x2),
   ``output_conv1``, bilinear to 14 x patches, ``output_conv2`` (conv-ReLU-conv-ReLU), bilinear to the input
   size, ReLU -> ``rel_depth``;
5. ZoeDepth metric bins (softplus bin centres, :class:`ZoeDepthMetricHead`) on the hooked features
   ``out_conv`` (the first ReLU of ``output_conv2``), ``layer4_rn``, ``refinenet4..1`` -> ``metric_depth_net``;
6. bicubic (``align_corners=False``) back to the padded size, crop -> ``metric_depth`` (B, 1, H, W).

``frozen=True`` (what the official training runs: ``infer_pil`` is decorated with ``torch.no_grad``): every
parameter has ``requires_grad=False`` and the forward runs under ``torch.no_grad()``. ``frozen=False`` is
ZoeDepth's own fine-tuning setting with ``train_midas=False``: the core (DINOv2 + DPT) still runs without
gradients, the metric head (46 parameters, 478,145 values) trains — a deviation from the ISO release.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from occbench.errors import UsageError
from occbench_baselines.common.data import IMAGENET_MEAN, IMAGENET_STD
from occbench_baselines.iso.official_prior.blocks import DepthAnythingCore, ZoeDepthMetricHead
from occbench_baselines.iso.official_prior.config import (
    CONFIGS,
    VITL,
    OfficialPriorConfig,
)
from occbench_baselines.iso.official_prior.weights import (
    check_state_dict,
    official_to_module,
    read_metric_indoor_checkpoint,
)


# ----------------------------------------------------------------------------------------------- the prior
@dataclass
class PriorTrace:
    """Every stage of one forward (names as the golden file ``prior_depth_anything_vitl_zoedepth.npz``)."""

    net_input: torch.Tensor          # (B, 3, h, w) normalised network input
    tokens: list[torch.Tensor]       # the last four blocks' normed tokens, (B, 1 + patches, C) each
    rel_depth: torch.Tensor          # (B, h, w)
    metric_depth_net: torch.Tensor   # (B, 1, h, w) at the network size
    metric_depth: torch.Tensor       # (B, 1, H, W) metres at the image size


def resize_to_multiple(height: int, width: int, target: tuple[int, int], multiple: int = 14) -> tuple[int, int]:
    """DPT ``Resize(keep_aspect_ratio=True, ensure_multiple_of=14, resize_method="minimal")`` output (h, w).

    Both sides take the scale (``target / size``) closer to 1, then round to the nearest multiple
    (ties to even, numpy's ``round``).
    """
    scale_h, scale_w = target[0] / height, target[1] / width
    if abs(1 - scale_w) < abs(1 - scale_h):
        scale_h = scale_w
    else:
        scale_w = scale_h
    new_h = int(round(scale_h * height / multiple) * multiple)
    new_w = int(round(scale_w * width / multiple) * multiple)
    if new_h <= 0 or new_w <= 0:
        raise ValueError(f"image {height}x{width} is too small for the depth prior's resize")
    return new_h, new_w


def zoedepth_padding(height: int, width: int, factor: float = 3.0) -> tuple[int, int]:
    """ZoeDepth ``_infer_with_pad_aug``'s reflect padding (rows, columns): ``int(sqrt(n / 2) * 3)``."""
    return int(math.sqrt(height / 2) * factor), int(math.sqrt(width / 2) * factor)


def official_preprocess(raw_images: torch.Tensor, config: OfficialPriorConfig = VITL
                        ) -> tuple[torch.Tensor, tuple[int, int]]:
    """(B, H, W, 3) uint8 -> (normalised network input, (pad_h, pad_w)): steps 1-2 of the module docstring.

    ``raw / 255`` (torchvision ``ToTensor``), reflect padding (:func:`zoedepth_padding`), bilinear
    (``align_corners=True``) resize to :func:`resize_to_multiple` of ``config.net_size``, then
    ``(x - mean) / std`` with ImageNet's mean and std.
    """
    if raw_images.dim() != 4 or raw_images.shape[-1] != 3:
        raise ValueError(f"raw_images must be (B, H, W, 3) uint8, got {tuple(raw_images.shape)}")
    # contiguous NCHW as ToTensor makes it: a channels-last input takes other (rounding) kernels below
    x = raw_images.permute(0, 3, 1, 2).contiguous().float() / 255.0
    pad_h, pad_w = zoedepth_padding(x.shape[2], x.shape[3], config.pad_factor)
    x = F.pad(x, [pad_w, pad_w, pad_h, pad_h], mode="reflect")
    size = resize_to_multiple(x.shape[2], x.shape[3], config.net_size, config.patch_size)
    x = F.interpolate(x, size, mode="bilinear", align_corners=True)
    mean = torch.tensor(IMAGENET_MEAN, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std, (pad_h, pad_w)


class OfficialDepthPrior(ZoeDepthMetricHead):
    """The official ISO metric depth prior: ``prior(raw_images, batch) -> (B, 1, H, W)`` metres.

    A :class:`~occbench_baselines.iso.depth_prior.DepthPrior`: ``raw_images`` (B, H, W, 3) uint8 (the
    dataset's ``raw_img``), ``batch`` unused. Every image goes through the official ``infer_pil`` path
    (module docstring); the network has no batch-dependent layer, so a batch equals per-image calls.

    Args:
        config: :data:`VITL` (the release) or :meth:`OfficialPriorConfig.tiny` (tests).
        frozen: True (the release): no parameter requires a gradient and the forward runs under
            ``torch.no_grad()``. False: the metric head trains, the core runs without gradients
            (ZoeDepth's ``train_midas=False``).

    Attributes:
        trainable: ``not frozen`` (the DepthPrior flag).
        weights_source: where the weights came from (None until a loader ran: PyTorch's default init).
    """

    def __init__(self, config: OfficialPriorConfig = VITL, *, frozen: bool = True) -> None:
        nn.Module.__init__(self)  # not the head's __init__: ``core`` must be registered before the head layers
        self.config = config
        self.core = DepthAnythingCore(config)  # registered first: the official state-dict order
        self._add_head_layers(config)
        self.weights_source: str | None = None
        self.set_frozen(frozen)

    def set_frozen(self, frozen: bool) -> OfficialDepthPrior:
        """Freeze everything (``frozen=True``) or only the core (``frozen=False``: the metric head trains)."""
        self.frozen = frozen
        self.trainable = not frozen
        for name, param in self.named_parameters():
            param.requires_grad_(not frozen and not name.startswith("core."))
        return self

    # -- stages
    def preprocess(self, raw_images: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        """:func:`official_preprocess` with this prior's sizes."""
        return official_preprocess(raw_images, self.config)

    def trace(self, raw_images: torch.Tensor) -> PriorTrace:
        """Run every stage and keep each one (gradients as :meth:`forward`)."""
        with torch.no_grad():
            net_input, (pad_h, pad_w) = self.preprocess(raw_images)
            rel_depth, feats, tokens = self.core.core(net_input)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen):
            metric_net = self.metric_head(rel_depth, feats)["metric_depth"]
            height, width = raw_images.shape[1:3]
            padded = (height + 2 * pad_h, width + 2 * pad_w)
            out = metric_net
            if out.shape[-2:] != padded:
                out = F.interpolate(out, size=padded, mode="bicubic", align_corners=False)
            out = out[:, :, pad_h:pad_h + height, pad_w:pad_w + width]
        return PriorTrace(net_input, tokens, rel_depth, metric_net, out)

    def forward(self, raw_images: torch.Tensor, batch: Mapping[str, Any] | None = None  # type: ignore[override]
                ) -> torch.Tensor:
        """(B, H, W, 3) uint8 -> (B, 1, H, W) metric depth in metres."""
        del batch  # the prior sees only the image
        device = next(self.parameters()).device
        return self.trace(raw_images.to(device)).metric_depth

    # -- weights
    @classmethod
    def from_official_state(cls, state: Mapping[str, torch.Tensor], config: OfficialPriorConfig = VITL, *,
                            source: str, frozen: bool = True) -> OfficialDepthPrior:
        """A prior holding ``state`` (official names) without first initialising 335 M parameters.

        Built on the meta device and filled by assignment (the tensors of ``state`` become the parameters,
        cast to float32 / int64 where needed), so the peak memory is one copy of the weights.
        """
        with torch.device("meta"):
            prior = cls(config, frozen=frozen)
        prior.load_official_state_dict(state, source=source, assign=True)
        return prior

    def load_official_state_dict(self, state: Mapping[str, torch.Tensor], *, source: str,
                                 assign: bool = False) -> None:
        """Load the official ZoeDepth-layout entries (no ``net_depth.`` prefix) strictly, through the key map.

        Raises:
            DataError: one line naming ``source`` and the first missing / unexpected / mis-shaped keys.
        """
        mapped = official_to_module(state)
        check_state_dict(self, mapped, source)
        own = self.state_dict()
        converted = {k: v.detach().to(dtype=own[k].dtype) for k, v in mapped.items()}
        self.load_state_dict(converted, strict=True, assign=assign)
        self.set_frozen(self.frozen)
        self.weights_source = source


# ----------------------------------------------------------------------------------------------- builders
def build_official_prior(size: str | OfficialPriorConfig = "vitl", *, weights: str | Path | None = None,
                         frozen: bool = True) -> OfficialDepthPrior:
    """An :class:`OfficialDepthPrior` of ``size`` ("vitl" or "tiny", or a config), optionally loaded.

    ``weights``: the standalone metric-indoor file (or its directory). Without it the weights are PyTorch's
    default initialisation (``weights_source`` None) until :func:`load_release_prior` or the ISO checkpoint
    loader fills them.
    """
    if isinstance(size, OfficialPriorConfig):
        config = size
    elif size in CONFIGS:
        config = CONFIGS[size]
    else:
        raise UsageError(f"official depth prior size {size!r}: choose one of {', '.join(CONFIGS)}")
    if weights is None:
        return OfficialDepthPrior(config, frozen=frozen)
    state, source = read_metric_indoor_checkpoint(weights)
    return OfficialDepthPrior.from_official_state(state, config, source=source, frozen=frozen)


def build_from_options(*, model_dir: str | Path | None = None, learned: bool = False, seed: int = 0,
                       ) -> OfficialDepthPrior:
    """:func:`~occbench_baselines.iso.depth_prior.build_depth_prior`'s entry for ``depth_source=official``.

    ``model_dir`` = the metric-indoor file or its directory (None: weights come from an ISO checkpoint later);
    ``learned`` = train the metric head (a deviation: the release keeps the prior frozen); ``seed`` unused.
    """
    del seed
    return build_official_prior("vitl", weights=model_dir, frozen=not learned)


__all__ = [
    "OfficialDepthPrior", "PriorTrace", "build_from_options", "build_official_prior", "official_preprocess",
    "resize_to_multiple", "zoedepth_padding",
]
