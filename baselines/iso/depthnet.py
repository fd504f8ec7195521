"""ISO's DepthNet (``iso/models/depthnet.py``, from BEVDepth / OccDepth), official ``DepthNet(201, 256, 200, 64)``.

Structure (module names reproduce the official ``depthnet_1_1.*`` state-dict keys):

1. input = concat(2D feature at scale 1 with C channels, metric depth prior with 1 channel);
2. ``reduce_conv``: 3x3 conv (C+1 -> mid) + BN + ReLU;
3. camera-aware squeeze-excite: ``pixel_size = ||(K^-1[0,0], K^-1[1,1])||_2 * 1000`` (one scalar per image),
   ``x_se = mlp(pixel_size)`` with ``mlp = fc1 (1 -> mid), ReLU, fc2 (mid -> mid)``, and
   ``x <- x * sigmoid(conv_expand(ReLU(conv_reduce(x_se))))`` (``se``);
4. ``depth_conv``: 3 residual BasicBlocks (conv3x3-BN-ReLU-conv3x3-BN + identity, ReLU);
5. ``depth_pred``: 1x1 conv mid -> N bins; the caller applies softmax over bins.

The official ``context_channels`` argument (200) is unused; it is kept in the signature for parity.
"""

from __future__ import annotations

import torch
from torch import nn


class Mlp(nn.Module):
    """``fc1 -> ReLU -> fc2`` (the official ``Mlp`` with dropout 0)."""

    def __init__(self, in_features: int, hidden_features: int, out_features: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden_features)
        self.act = nn.ReLU(inplace=True)
        self.fc2 = nn.Linear(hidden_features, out_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class SELayer(nn.Module):
    """Camera-aware excitation: ``x * sigmoid(conv_expand(ReLU(conv_reduce(x_se))))``."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv_reduce = nn.Conv2d(channels, channels, 1, bias=True)
        self.act1 = nn.ReLU()
        self.conv_expand = nn.Conv2d(channels, channels, 1, bias=True)
        self.gate = nn.Sigmoid()

    def forward(self, x: torch.Tensor, x_se: torch.Tensor) -> torch.Tensor:
        return x * self.gate(self.conv_expand(self.act1(self.conv_reduce(x_se))))


class BasicBlock(nn.Module):
    """ResNet BasicBlock without bias; norms registered before convs as in the official key order."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm1 = nn.BatchNorm2d(channels)
        self.norm2 = nn.BatchNorm2d(channels)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return self.relu(out + x)


def camera_pixel_size(cam_k: torch.Tensor) -> torch.Tensor:
    """(B, 1) ``||(K^-1[0,0], K^-1[1,1])||_2 * 1000`` (the SE input, ``iso/models/iso.py``)."""
    k_inv = torch.linalg.inv(cam_k.double())
    return (torch.linalg.vector_norm(torch.stack([k_inv[:, 0, 0], k_inv[:, 1, 1]], dim=1), dim=1,
                                     keepdim=True) * 1000.0).float()


class DepthNet(nn.Module):
    """Refines (2D feature, metric depth) into logits over the LID bins, (B, N, H, W)."""

    def __init__(self, in_channels: int, mid_channels: int, context_channels: int, depth_channels: int) -> None:
        super().__init__()
        del context_channels  # unused in the official DepthNet too
        self.reduce_conv = nn.Sequential(
            nn.Conv2d(in_channels, mid_channels, 3, padding=1),
            nn.BatchNorm2d(mid_channels),
            nn.ReLU(inplace=True),
        )
        self.mlp = Mlp(1, mid_channels, mid_channels)
        self.se = SELayer(mid_channels)
        self.depth_conv = nn.Sequential(BasicBlock(mid_channels), BasicBlock(mid_channels), BasicBlock(mid_channels))
        self.depth_pred = nn.Conv2d(mid_channels, depth_channels, 1)

    def forward(self, features: torch.Tensor, metric_depth: torch.Tensor, cam_k: torch.Tensor) -> torch.Tensor:
        """Logits (B, N, H, W) from features (B, C, H, W), metric depth (B, 1, H, W) m and intrinsics (B, 3, 3)."""
        x = self.reduce_conv(torch.cat([features, metric_depth.to(features.dtype)], dim=1))
        x_se = self.mlp(camera_pixel_size(cam_k).to(x.dtype))[..., None, None]
        x = self.se(x, x_se)
        return self.depth_pred(self.depth_conv(x))
