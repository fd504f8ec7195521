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

import functools
import json
import math
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

import torch
import torch.nn.functional as F
from torch import nn

from occbench.errors import DataError, UsageError
from occbench_baselines.common.checkpoints import check_torch_file, layout_diff

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
KEY_MAP_PATH = Path(__file__).with_name("official_prior_keymap.json")
#: the standalone Depth-Anything V1 metric-indoor file the official ISO reads (``pretrained_resource``)
METRIC_INDOOR_FILENAME = "depth_anything_metric_depth_indoor.pt"

T = TypeVar("T")


@dataclass(frozen=True)
class OfficialPriorConfig:
    """Sizes of the official prior (defaults: the release, :data:`VITL`).

    Attributes:
        embed_dim, depth, num_heads, mlp_ratio, patch_size: DINOv2 ViT (ViT-L/14: 1024, 24, 16, 4, 14).
        pos_grid: side of the stored position-embedding grid (DINOv2 ``img_size`` 518 / 14 = 37).
        layer_scale_init: LayerScale ``init_values`` (1.0; the released weights overwrite it).
        out_channels: DPT ``projects`` widths (256, 512, 1024, 1024); ``features``: DPT width (256).
        head_features_2: width of ``output_conv2``'s hidden layer = ZoeDepth ``N_MIDAS_OUT`` (32).
        n_bins, bin_embedding_dim, n_attractors, min_temp, max_temp, min_depth, max_depth: ZoeDepth's metric
            head (config ``zoedepth / infer / nyu`` of the Depth-Anything metric code: 64, 128, (16, 8, 4, 1),
            0.0212, 50, 1e-3, 10; ``bin_centers_type="softplus"``, ``attractor_kind="mean"``,
            ``attractor_type="inv"``).
        attractor_alpha, attractor_gamma: the attractor strength **as computed**: 300 and 2. The config says
            ``attractor_alpha=1000``, but ZoeDepth's ``AttractorLayerUnnormed.forward`` calls the scripted
            ``inv_attractor(dx)`` without passing alpha / gamma, so the function's defaults (300, 2) apply
            (``zoedepth/models/layers/attractor.py``; confirmed by the golden outputs: alpha 1000 is 0.66 %
            off in the bin centres, alpha 300 matches to 3e-8).
        seed_mlp_dim, projector_mlp_dim, attractor_mlp_dim: hidden widths of the seed bin regressor (256),
            projectors (128) and attractors (128), ZoeDepth's defaults.
        net_size: network input (H, W) for the keep-aspect resize (392, 518).
        pad_factor: ZoeDepth's padding factors ``fh = fw = 3``.
    """

    embed_dim: int = 1024
    depth: int = 24
    num_heads: int = 16
    mlp_ratio: float = 4.0
    patch_size: int = 14
    pos_grid: int = 37
    layer_scale_init: float = 1.0
    out_channels: tuple[int, int, int, int] = (256, 512, 1024, 1024)
    features: int = 256
    head_features_2: int = 32
    n_bins: int = 64
    bin_embedding_dim: int = 128
    n_attractors: tuple[int, ...] = (16, 8, 4, 1)
    attractor_alpha: float = 300.0  # not the config's 1000: see the docstring
    attractor_gamma: int = 2
    min_temp: float = 0.0212
    max_temp: float = 50.0
    min_depth: float = 1e-3
    max_depth: float = 10.0
    seed_mlp_dim: int = 256
    projector_mlp_dim: int = 128
    attractor_mlp_dim: int = 128
    net_size: tuple[int, int] = (392, 518)
    pad_factor: float = 3.0

    @staticmethod
    def tiny() -> OfficialPriorConfig:
        """The same structure, narrow and shallow (tests): 4 blocks of width 32, a 4x4 position grid."""
        return replace(OfficialPriorConfig(), embed_dim=32, depth=4, num_heads=2, pos_grid=4,
                       out_channels=(8, 16, 32, 32), features=16, head_features_2=8, n_bins=16,
                       bin_embedding_dim=8, seed_mlp_dim=16, projector_mlp_dim=8, attractor_mlp_dim=8,
                       net_size=(56, 70))


#: the released configuration (Depth-Anything V1 ViT-L + ZoeDepth NYU metric head)
VITL = OfficialPriorConfig()
CONFIGS: dict[str, OfficialPriorConfig] = {"vitl": VITL, "tiny": OfficialPriorConfig.tiny()}


# ----------------------------------------------------------------------------------------------- DINOv2
class PatchEmbed(nn.Module):
    """(B, 3, H, W) -> (B, H/p * W/p, C) by a p x p stride-p convolution (DINOv2 ``PatchEmbed``)."""

    def __init__(self, patch_size: int, embed_dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head self-attention with a fused ``qkv`` projection: ``softmax((q / sqrt(d)) k^T) v`` (DINOv2)."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.scale = (dim // num_heads) ** -0.5
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.num_heads, c // self.num_heads).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0] * self.scale, qkv[1], qkv[2]  # the scale on q first, as DINOv2's Attention
        attn = (q @ k.transpose(-2, -1)).softmax(dim=-1)
        return self.proj((attn @ v).transpose(1, 2).reshape(b, n, c))


class LayerScale(nn.Module):
    """``x * gamma`` per channel (CaiT's LayerScale, as DINOv2)."""

    def __init__(self, dim: int, init_value: float) -> None:
        super().__init__()
        self.gamma = nn.Parameter(init_value * torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Mlp(nn.Module):
    """``fc2(GELU(fc1(x)))`` (exact erf GELU)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block: ``x + ls1(attn(norm1(x)))``, then ``x + ls2(mlp(norm2(x)))``."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, init_value: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, num_heads)
        self.ls1 = LayerScale(dim, init_value)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.ls2 = LayerScale(dim, init_value)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class DinoVisionTransformer(nn.Module):
    """DINOv2 ViT without register tokens (parameter order as the official state dict)."""

    def __init__(self, config: OfficialPriorConfig) -> None:
        super().__init__()
        c = config
        self.patch_size = c.patch_size
        self.interpolate_offset = 0.1  # DINOv2's work-around offset (facebookresearch/dino issue 8)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, c.embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, c.pos_grid ** 2 + 1, c.embed_dim))
        self.mask_token = nn.Parameter(torch.zeros(1, c.embed_dim))  # unused at inference; in the state dict
        self.patch_embed = PatchEmbed(c.patch_size, c.embed_dim)
        self.blocks = nn.ModuleList(Block(c.embed_dim, c.num_heads, c.mlp_ratio, c.layer_scale_init)
                                    for _ in range(c.depth))
        self.norm = nn.LayerNorm(c.embed_dim, eps=1e-6)

    def interpolate_pos_encoding(self, n_tokens: int, height: int, width: int) -> torch.Tensor:
        """The position embedding for an image of ``height x width`` pixels (DINOv2 ``interpolate_pos_encoding``).

        The patch grid (sqrt N)^2 is resized bicubically (``antialias=False``) with
        ``scale_factor = ((h0 + 0.1) / sqrt N, (w0 + 0.1) / sqrt N)``, h0 = H // p, w0 = W // p; the factors (not
        the output size) set the sampling positions, so this differs from ``size=(h0, w0)``. Unchanged when the
        token count equals N and the image is square.
        """
        n_grid = self.pos_embed.shape[1] - 1
        if n_tokens - 1 == n_grid and height == width:
            return self.pos_embed
        pos = self.pos_embed.float()
        side = math.sqrt(n_grid)
        h0, w0 = height // self.patch_size, width // self.patch_size
        grid = pos[:, 1:].reshape(1, int(side), int(side), -1).permute(0, 3, 1, 2)
        grid = F.interpolate(grid, scale_factor=((h0 + self.interpolate_offset) / side,
                                                 (w0 + self.interpolate_offset) / side),
                             mode="bicubic", antialias=False)
        if grid.shape[-2:] != (h0, w0):
            raise ValueError(f"position grid resized to {tuple(grid.shape[-2:])}, expected {(h0, w0)}")
        grid = grid.permute(0, 2, 3, 1).reshape(1, h0 * w0, -1)
        return torch.cat((pos[:, :1], grid), dim=1).to(self.pos_embed.dtype)

    def last_block_tokens(self, x: torch.Tensor, n_last: int = 4) -> list[torch.Tensor]:
        """The outputs of the last ``n_last`` blocks, each through ``norm``: (B, 1 + h0 w0, C), class token first.

        As DINOv2 ``get_intermediate_layers(x, n_last, return_class_token=True)`` (norm=True).
        """
        b, _, height, width = x.shape
        if height % self.patch_size or width % self.patch_size:
            raise ValueError(f"input {height}x{width} is not a multiple of the patch size {self.patch_size}")
        tokens = torch.cat((self.cls_token.expand(b, -1, -1), self.patch_embed(x)), dim=1)
        tokens = tokens + self.interpolate_pos_encoding(tokens.shape[1], height, width)
        first_taken = len(self.blocks) - n_last
        outputs = []
        for index, block in enumerate(self.blocks):
            tokens = block(tokens)
            if index >= first_taken:
                outputs.append(self.norm(tokens))
        return outputs


# ----------------------------------------------------------------------------------------------- DPT head
class ResidualConvUnit(nn.Module):
    """``x + conv2(ReLU(conv1(ReLU(x))))`` (DPT, no BatchNorm)."""

    def __init__(self, features: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, 3, padding=1)
        self.conv2 = nn.Conv2d(features, features, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(F.relu(self.conv1(F.relu(x)))) + x


class FeatureFusionBlock(nn.Module):
    """DPT fusion: ``out_conv(up(rcu2(x + rcu1(skip))))``, ``up`` = bilinear (align_corners) to ``size`` or x2."""

    def __init__(self, features: int) -> None:
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, 1)
        self.resConfUnit1 = ResidualConvUnit(features)
        self.resConfUnit2 = ResidualConvUnit(features)

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None = None,
                size: Sequence[int] | None = None) -> torch.Tensor:
        if skip is not None:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        # Depth-Anything passes the next feature's size (odd patch grids); only the last block doubles
        modifier: dict[str, Any] = {"scale_factor": 2} if size is None else {"size": tuple(size)}
        x = F.interpolate(x, **modifier, mode="bilinear", align_corners=True)
        return self.out_conv(x)


class DPTHead(nn.Module):
    """Depth-Anything's DPT head on four token maps (``use_clstoken=False``, ``use_bn=False``)."""

    def __init__(self, config: OfficialPriorConfig) -> None:
        super().__init__()
        dim, oc, feat = config.embed_dim, config.out_channels, config.features
        self.projects = nn.ModuleList(nn.Conv2d(dim, ch, 1) for ch in oc)
        self.resize_layers = nn.ModuleList([
            nn.ConvTranspose2d(oc[0], oc[0], kernel_size=4, stride=4),
            nn.ConvTranspose2d(oc[1], oc[1], kernel_size=2, stride=2),
            nn.Identity(),
            nn.Conv2d(oc[3], oc[3], kernel_size=3, stride=2, padding=1),
        ])
        self.scratch = nn.Module()
        for index, ch in enumerate(oc, start=1):
            setattr(self.scratch, f"layer{index}_rn", nn.Conv2d(ch, feat, 3, padding=1, bias=False))
        for index in range(1, 5):
            setattr(self.scratch, f"refinenet{index}", FeatureFusionBlock(feat))
        self.scratch.output_conv1 = nn.Conv2d(feat, feat // 2, 3, padding=1)
        self.scratch.output_conv2 = nn.Sequential(
            nn.Conv2d(feat // 2, config.head_features_2, 3, padding=1),
            nn.ReLU(),  # its output is ZoeDepth's "out_conv" feature
            nn.Conv2d(config.head_features_2, 1, 1),
            nn.ReLU(),
            nn.Identity(),
        )

    def forward(self, tokens: Sequence[torch.Tensor], patch_h: int, patch_w: int,
                ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """(B, 1, 14 patch_h, 14 patch_w) relative depth and the features ZoeDepth hooks (``out_conv``, ...)."""
        layers = []
        for index, t in enumerate(tokens):
            x = t[:, 1:]  # class token dropped (use_clstoken=False)
            x = x.permute(0, 2, 1).reshape(x.shape[0], x.shape[-1], patch_h, patch_w)
            layers.append(self.resize_layers[index](self.projects[index](x)))
        s = self.scratch
        l1, l2, l3, l4 = (getattr(s, f"layer{i}_rn")(layers[i - 1]) for i in range(1, 5))
        r4 = s.refinenet4(l4, size=l3.shape[2:])
        r3 = s.refinenet3(r4, l3, size=l2.shape[2:])
        r2 = s.refinenet2(r3, l2, size=l1.shape[2:])
        r1 = s.refinenet1(r2, l1)
        out = s.output_conv1(r1)
        out = F.interpolate(out, (patch_h * 14, patch_w * 14), mode="bilinear", align_corners=True)
        conv, relu, last_conv, last_relu, _ = s.output_conv2
        out_conv = relu(conv(out))
        depth = last_relu(last_conv(out_conv))
        return depth, {"out_conv": out_conv, "l4_rn": l4, "r4": r4, "r3": r3, "r2": r2, "r1": r1}


class DPTDinoV2(nn.Module):
    """Depth-Anything ``DPT_DINOv2``: ``pretrained`` (DINOv2) + ``depth_head`` (DPT), last four blocks."""

    def __init__(self, config: OfficialPriorConfig) -> None:
        super().__init__()
        self.pretrained = DinoVisionTransformer(config)
        self.depth_head = DPTHead(config)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor], list[torch.Tensor]]:
        """``rel_depth`` (B, H, W) = ReLU(bilinear(head)), the hooked features and the four normed token maps."""
        h, w = x.shape[-2:]
        tokens = self.pretrained.last_block_tokens(x, 4)
        depth, feats = self.depth_head(tokens, h // 14, w // 14)
        depth = F.relu(F.interpolate(depth, size=(h, w), mode="bilinear", align_corners=True))
        return depth.squeeze(1), feats, tokens


class DepthAnythingCore(nn.Module):
    """ZoeDepth's ``DepthAnythingCore``: the relative-depth network as ``core`` (no parameters of its own)."""

    def __init__(self, config: OfficialPriorConfig) -> None:
        super().__init__()
        self.core = DPTDinoV2(config)


# ----------------------------------------------------------------------------------------------- ZoeDepth
class _MLP(nn.Module):
    """ZoeDepth's 1x1-conv MLPs keep their layers in ``_net`` (the official key names)."""

    def __init__(self, *layers: nn.Module) -> None:
        super().__init__()
        self._net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._net(x)


def _seed_bin_regressor(in_ch: int, n_bins: int, mlp_dim: int) -> _MLP:
    """``SeedBinRegressorUnnormed``: bin centres = softplus(conv(ReLU(conv(x)))), unbounded (softplus type)."""
    return _MLP(nn.Conv2d(in_ch, mlp_dim, 1), nn.ReLU(), nn.Conv2d(mlp_dim, n_bins, 1), nn.Softplus())


def _projector(in_ch: int, out_ch: int, mlp_dim: int) -> _MLP:
    """``Projector``: conv(ReLU(conv(x))), the bin embedding."""
    return _MLP(nn.Conv2d(in_ch, mlp_dim, 1), nn.ReLU(), nn.Conv2d(mlp_dim, out_ch, 1))


class AttractorLayer(_MLP):
    """ZoeDepth ``AttractorLayerUnnormed`` (softplus bins), inverse attractor, mean over attractors.

    With a = softplus(conv(ReLU(conv(e + up(e_prev))))) the attractor points (B, n_a, h, w) and c the
    previous centres bilinearly resized (``align_corners=True``), the new centres are
    ``c_j + mean_i dx_ij / (1 + alpha dx_ij^gamma)`` with ``dx_ij = a_i - c_j`` (ZoeDepth's "inv" attractor;
    alpha = 300, gamma = 2 as the official code computes it, see :class:`OfficialPriorConfig`).
    """

    def __init__(self, in_ch: int, n_attractors: int, mlp_dim: int, alpha: float, gamma: int) -> None:
        super().__init__(nn.Conv2d(in_ch, mlp_dim, 1), nn.ReLU(), nn.Conv2d(mlp_dim, n_attractors, 1),
                         nn.Softplus())
        self.alpha = alpha
        self.gamma = gamma

    def forward(self, embedding: torch.Tensor, b_prev: torch.Tensor,  # type: ignore[override]
                prev_embedding: torch.Tensor) -> torch.Tensor:
        prev_embedding = F.interpolate(prev_embedding, embedding.shape[-2:], mode="bilinear", align_corners=True)
        attractors = self._net(embedding + prev_embedding)
        h, w = attractors.shape[-2:]
        centres = F.interpolate(b_prev, (h, w), mode="bilinear", align_corners=True)
        dx = attractors.unsqueeze(2) - centres.unsqueeze(1)
        delta = torch.mean(dx.div(1 + self.alpha * dx.pow(self.gamma)), dim=1)
        return centres + delta


class LogBinomial(nn.Module):
    """Softmax over k of ``(log C(K-1, k) + k log p + (K-1-k) log(1-p)) / t`` (ZoeDepth ``LogBinomial``).

    ``log C(n, k)`` is ZoeDepth's Stirling form ``n log n - k log k - (n-k) log(n-k+eps)`` with n, k shifted
    by eps = 1e-7; p is clamped to [1e-4, 1]. The buffers ``k_idx`` and ``K_minus_1`` are in the state dict.
    """

    def __init__(self, n_classes: int) -> None:
        super().__init__()
        self.K = n_classes
        self.register_buffer("k_idx", torch.arange(0, n_classes).view(1, -1, 1, 1))
        self.register_buffer("K_minus_1", torch.tensor([float(n_classes - 1)]).view(1, -1, 1, 1))

    @staticmethod
    def log_binom(n: torch.Tensor, k: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
        n, k = n + eps, k + eps
        return n * torch.log(n) - k * torch.log(k) - (n - k) * torch.log(n - k + eps)

    def forward(self, p: torch.Tensor, t: torch.Tensor, eps: float = 1e-4) -> torch.Tensor:
        p = p.unsqueeze(1) if p.ndim == 3 else p
        one_minus_p = torch.clamp(1 - p, eps, 1)
        p = torch.clamp(p, eps, 1)
        y = (self.log_binom(self.K_minus_1, self.k_idx) + self.k_idx * torch.log(p)
             + (self.K - 1 - self.k_idx) * torch.log(one_minus_p))
        return torch.softmax(y / t, dim=1)


class ConditionalLogBinomial(nn.Module):
    """ZoeDepth ``ConditionalLogBinomial``: (p, t) from an MLP on cat(x, cond), then :class:`LogBinomial`.

    ``pt = softplus(conv(GELU(conv(cat))))`` (4 channels); ``p = (pt0 + e) / (pt0 + pt1 + 2e)``,
    ``t = min_t + (max_t - min_t) (pt2 + e) / (pt2 + pt3 + 2e)`` with e = 1e-4.
    """

    def __init__(self, in_features: int, condition_dim: int, n_classes: int, min_temp: float,
                 max_temp: float) -> None:
        super().__init__()
        self.p_eps = 1e-4
        self.min_temp = min_temp
        self.max_temp = max_temp
        self.log_binomial_transform = LogBinomial(n_classes)
        bottleneck = (in_features + condition_dim) // 2
        self.mlp = nn.Sequential(nn.Conv2d(in_features + condition_dim, bottleneck, 1), nn.GELU(),
                                 nn.Conv2d(bottleneck, 4, 1), nn.Softplus())

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        pt = self.mlp(torch.concat((x, cond), dim=1))
        p, t = pt[:, :2] + self.p_eps, pt[:, 2:] + self.p_eps
        p = p[:, 0] / (p[:, 0] + p[:, 1])
        t = (t[:, 0] / (t[:, 0] + t[:, 1])).unsqueeze(1)
        t = (self.max_temp - self.min_temp) * t + self.min_temp
        return self.log_binomial_transform(p, t)


class ZoeDepthMetricHead(nn.Module):
    """ZoeDepth's metric-bins head (the 48 ``net_depth.{conv2, ..., conditional_log_binomial}`` entries).

    From the bottleneck ``l4_rn``: ``x0 = conv2(l4_rn)``, seed centres ``c = seed_bin_regressor(x0)`` and
    embedding ``e = seed_projector(x0)``; for each decoder feature r4, r3, r2, r1 (coarse to fine) the
    embedding ``e_i = projectors[i](r_i)`` and ``c <- attractors[i](e_i, c, e_{i-1})``; then
    ``probs = conditional_log_binomial(cat(out_conv, up(rel_depth)), up(e_4))`` and
    ``metric = sum_k probs_k up(c)_k`` (every ``up`` bilinear, ``align_corners=True``, to ``out_conv``'s size).
    """

    def __init__(self, config: OfficialPriorConfig) -> None:
        super().__init__()
        self._add_head_layers(config)

    def _add_head_layers(self, config: OfficialPriorConfig) -> None:
        c, feat, emb = config, config.features, config.bin_embedding_dim
        self.conv2 = nn.Conv2d(feat, feat, 1)
        self.seed_bin_regressor = _seed_bin_regressor(feat, c.n_bins, c.seed_mlp_dim)
        self.seed_projector = _projector(feat, emb, c.projector_mlp_dim)
        self.projectors = nn.ModuleList(_projector(feat, emb, c.projector_mlp_dim) for _ in range(4))
        self.attractors = nn.ModuleList(AttractorLayer(emb, n, c.attractor_mlp_dim, c.attractor_alpha,
                                                       c.attractor_gamma) for n in c.n_attractors)
        self.conditional_log_binomial = ConditionalLogBinomial(c.head_features_2 + 1, emb, c.n_bins,
                                                               c.min_temp, c.max_temp)

    def metric_head(self, rel_depth: torch.Tensor, features: Mapping[str, torch.Tensor]
                    ) -> dict[str, torch.Tensor]:
        """``metric_depth`` (B, 1, h, w), ``bin_centers`` (B, n_bins, h, w), ``probs`` (B, n_bins, h, w).

        ``rel_depth`` (B, H, W); ``features``: ``out_conv``, ``l4_rn``, ``r4``, ``r3``, ``r2``, ``r1``.
        """
        x0 = self.conv2(features["l4_rn"])
        centres = self.seed_bin_regressor(x0)
        prev_embedding = self.seed_projector(x0)
        for projector, attractor, name in zip(self.projectors, self.attractors, ("r4", "r3", "r2", "r1")):
            embedding = projector(features[name])
            centres = attractor(embedding, centres, prev_embedding)
            prev_embedding = embedding
        last = features["out_conv"]
        rel = F.interpolate(rel_depth.unsqueeze(1), size=last.shape[2:], mode="bilinear", align_corners=True)
        last = torch.cat([last, rel], dim=1)
        embedding = F.interpolate(prev_embedding, last.shape[-2:], mode="bilinear", align_corners=True)
        probs = self.conditional_log_binomial(last, embedding)
        centres = F.interpolate(centres, probs.shape[-2:], mode="bilinear", align_corners=True)
        return {"metric_depth": torch.sum(probs * centres, dim=1, keepdim=True), "bin_centers": centres,
                "probs": probs}

    forward = metric_head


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


# ----------------------------------------------------------------------------------------------- key map
@functools.lru_cache(maxsize=1)
def _key_map() -> dict[str, Any]:
    """``official_prior_keymap.json`` (read once; treat as read-only)."""
    return json.loads(KEY_MAP_PATH.read_text())


def _rename(keys: Iterable[str], rules: Sequence[Sequence[str]]) -> dict[str, str]:
    """Each key -> the key with the prefix of its first matching rule replaced (unmatched keys unchanged)."""
    out = {}
    for key in keys:
        for old, new in rules:
            if key.startswith(old):
                out[key] = new + key[len(old):]
                break
        else:
            out[key] = key
    return out


def official_to_module(state: Mapping[str, T]) -> dict[str, T]:
    """Official ZoeDepth names (``core.core.pretrained.blocks.0.attn.qkv.weight``, ...) -> this module's names.

    The rules are the ``official_to_module`` prefix pairs of ``official_prior_keymap.json``; a key matching none
    is kept as it is, so the strict check names it as unexpected. Order is preserved.
    """
    names = _rename(state, _key_map()["official_to_module"])
    return {names[k]: v for k, v in state.items()}


def module_to_official(state: Mapping[str, T]) -> dict[str, T]:
    """The inverse of :func:`official_to_module` (the same prefix pairs, read right to left)."""
    rules = [(new, old) for old, new in _key_map()["official_to_module"]]
    names = _rename(state, rules)
    return {names[k]: v for k, v in state.items()}


def check_state_dict(module: nn.Module, state: Mapping[str, torch.Tensor], source: str) -> None:
    """Raise :class:`DataError` (one line) unless ``state`` has exactly ``module``'s keys and shapes."""
    own = {k: tuple(v.shape) for k, v in module.state_dict().items()}
    missing, unexpected, mis_shaped = layout_diff(own, state)
    shapes = [f"{k} {got} (expected {want})" for k, got, want in mis_shaped]
    parts = []
    for label, items in (("missing", missing), ("unexpected", unexpected), ("mis-shaped", shapes)):
        if items:
            more = f" and {len(items) - 3} more" if len(items) > 3 else ""
            parts.append(f"{len(items)} {label}: {', '.join(items[:3])}{more}")
    if parts:
        raise DataError(f"{source}: depth prior weights do not match the official layout "
                        f"({len(own)} entries expected): {'; '.join(parts)}")


def release_prior_entries(release_state: Mapping[str, T]) -> dict[str, T]:
    """The prior's entries of an ISO state dict (``net_depth.*``), prefix removed, in checkpoint order."""
    prefix = _key_map()["iso_release"]["prefix"]
    return {k[len(prefix):]: v for k, v in release_state.items() if k.startswith(prefix)}


def load_release_prior(prior: OfficialDepthPrior, release_state: Mapping[str, torch.Tensor], *,
                       source: str) -> None:
    """Load the 455 ``net_depth.*`` entries of a released ISO state dict into ``prior`` (strict).

    ``release_state`` is the whole ISO ``state_dict`` (other prefixes are ignored) or its ``net_depth.*`` part.

    Raises:
        DataError: no ``net_depth.*`` entry, or missing / unexpected / mis-shaped entries (one line).
    """
    entries = release_prior_entries(release_state)
    if not entries:
        raise DataError(f"{source}: no {_key_map()['iso_release']['prefix']}* entries (not an ISO checkpoint "
                        "with the official depth prior)")
    prior.load_official_state_dict(entries, source=source)


def load_torch_file(path: Path) -> Any:
    """``torch.load(path, weights_only=True)`` on CPU (nothing executed); unreadable -> :class:`DataError`.

    Declared sizes are checked first (:func:`~occbench_baselines.common.checkpoints.check_torch_file`): torch
    allocates a storage, or a compressed record, at the size the file declares before reading it.
    """
    if not path.is_file():
        raise UsageError(f"{path}: depth prior weights file does not exist (occbench never downloads weights)")
    try:
        check_torch_file(path)
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file; show the whole reason
        reason = " ".join(str(exc).split())
        raise DataError(f"{path}: not a loadable weights file ({type(exc).__name__}: {reason})") from None


def metric_indoor_state(blob: Any, source: str) -> dict[str, torch.Tensor]:
    """The official-layout state dict inside a ZoeDepth-format file (see ``official_prior_keymap.json``).

    ZoeDepth's trainer saves ``{"model": state_dict, "optimizer": None, "epoch": n}``, keys prefixed
    ``module.`` when trained with DistributedDataParallel; its loader (``model_io.load_state_dict``) also takes a
    bare state dict and strips ``module.``. Both are accepted here.
    """
    layout = _key_map()["metric_indoor"]
    container = layout["container_key"]
    state = blob.get(container, blob) if isinstance(blob, Mapping) else blob
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise DataError(f"{source}: not a ZoeDepth-format weights file (expected a state dict or "
                        f"{{'{container}': state dict, ...}})")
    strip = layout["strip_prefix"]
    return {(k[len(strip):] if k.startswith(strip) else k): v for k, v in state.items()}


def read_metric_indoor_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], str]:
    """(official-layout state dict, file name) of the standalone metric-indoor file or its directory.

    Read with ``weights_only=True`` (nothing executed), layout as :func:`metric_indoor_state`.

    Raises:
        UsageError: the file does not exist. DataError: unreadable or not in the ZoeDepth layout.
    """
    file = Path(path).expanduser()
    if file.is_dir():
        file = file / METRIC_INDOOR_FILENAME
    return metric_indoor_state(load_torch_file(file), str(file)), str(file)


def load_metric_indoor_checkpoint(prior: OfficialDepthPrior, path: str | Path) -> None:
    """Load the standalone Depth-Anything V1 metric-indoor file (``depth_anything_metric_depth_indoor.pt``).

    ``path`` is the file or a directory holding it; it is read with ``weights_only=True`` and loaded strictly.

    Raises:
        UsageError: the file does not exist. DataError: unreadable, wrong layout, wrong keys or shapes.
    """
    state, source = read_metric_indoor_checkpoint(path)
    prior.load_official_state_dict(state, source=source)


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


def seeded_state_dict(entries: Iterable[Mapping[str, Any]], prefix: str = "") -> dict[str, torch.Tensor]:
    """Deterministic weights from key names: the rule of ``tests/data/reference/golden/iso/README.md``.

    For each entry ``{key, shape, dtype, rule[, value]}`` whose key starts with ``prefix`` (removed in the
    output): ``r = 0.02 * randn(shape)`` from a generator seeded with ``crc32(key)``, and the value is ``r``
    ("randn"), ``1 + r`` ("1+randn"), ``1 + |r|`` ("1+abs(randn)"), zeros ("zero") or the stored ``value``
    ("official"). Used by the golden tests and to build release-layout random checkpoints.
    """
    out: dict[str, torch.Tensor] = {}
    for entry in entries:
        key, shape, dtype, rule = entry["key"], tuple(entry["shape"]), entry["dtype"], entry["rule"]
        if not key.startswith(prefix):
            continue
        if rule == "zero":
            tensor = torch.zeros(shape, dtype=getattr(torch, dtype))
        elif rule == "official":
            tensor = torch.tensor(entry["value"], dtype=getattr(torch, dtype)).reshape(shape)
        else:
            gen = torch.Generator().manual_seed(zlib.crc32(key.encode()))
            r = torch.randn(shape, generator=gen, dtype=torch.float32) * 0.02
            if rule == "randn":
                tensor = r
            elif rule == "1+randn":
                tensor = 1 + r
            elif rule == "1+abs(randn)":
                tensor = 1 + r.abs()
            else:
                raise ValueError(f"{key}: unknown weight rule {rule!r}")
        out[key[len(prefix):]] = tensor
    return out


__all__ = [
    "CONFIGS", "METRIC_INDOOR_FILENAME", "VITL", "OfficialDepthPrior", "OfficialPriorConfig", "PriorTrace",
    "ZoeDepthMetricHead", "build_from_options", "build_official_prior", "check_state_dict",
    "load_metric_indoor_checkpoint", "load_release_prior", "metric_indoor_state", "module_to_official",
    "official_preprocess", "official_to_module", "read_metric_indoor_checkpoint", "release_prior_entries",
    "resize_to_multiple", "seeded_state_dict", "zoedepth_padding",
]
