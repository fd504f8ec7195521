"""The building blocks of ISO's official depth prior, written from the published definitions.

* DINOv2 ViT (Oquab et al. 2023): :class:`PatchEmbed`, :class:`Attention` (fused ``qkv``), :class:`LayerScale`,
  :class:`Mlp`, :class:`Block` (pre-norm), :class:`DinoVisionTransformer` (bicubic position-embedding resize);
* the DPT head of Depth-Anything (Ranftl et al. 2021; Yang et al. 2024): :class:`ResidualConvUnit`,
  :class:`FeatureFusionBlock`, :class:`DPTHead`, :class:`DPTDinoV2`, :class:`DepthAnythingCore`;
* ZoeDepth's metric bins (Bhat et al. 2023): :class:`AttractorLayer`, :class:`LogBinomial`,
  :class:`ConditionalLogBinomial`, :class:`ZoeDepthMetricHead`.

Module and parameter names are the official ones, so the released state dict loads without renaming.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from occbench_baselines.iso.official_prior.config import OfficialPriorConfig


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


__all__ = [
    "Attention", "AttractorLayer", "Block", "ConditionalLogBinomial", "DPTDinoV2", "DPTHead", "DepthAnythingCore",
    "DinoVisionTransformer", "FeatureFusionBlock", "LayerScale", "LogBinomial", "Mlp", "PatchEmbed",
    "ResidualConvUnit", "ZoeDepthMetricHead",
]
