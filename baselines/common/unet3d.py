"""FLoSP, the 3D UNet of DDR bottlenecks, the 3D Context Relation Prior and the SSC head.

As MonoScene's ``monoscene/models/flosp.py``, ``unet3d_nyu.py``, ``DDR.py``, ``CRP3D.py`` and ``modules.py``
(astra-vision/MonoScene f52bbb1; ISO's copies are the same).

Module names reproduce the official ``net_3d_decoder.*`` layout (``process_1_4``, ``process_1_8``,
``CP_mega_voxels``, ``up_1_16_1_8``, ``up_1_8_1_4``, ``ssc_head_1_4``), so an official checkpoint loads
strictly into :class:`UNet3D` with ``feature=200``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def flosp(x2d: torch.Tensor, projected_pix: torch.Tensor, fov_mask: torch.Tensor, scale: int,
          grid_shape: Sequence[int]) -> torch.Tensor:
    """FLoSP at one scale: the official nearest-pixel gather (``monoscene/models/flosp.py``), batched.

    ``x3d[b, :, v] = x2d[b, :, v_pix // s, u_pix // s]`` for voxels in the FOV of the network image,
    0 elsewhere (the official zero column). No interpolation.

    Args:
        x2d: (B, C, h, w) features at 1/scale of the network input image.
        projected_pix: (B, N, 2) int64 (u, v) of each voxel in the network input image, in stored order.
        fov_mask: (B, N) bool.
        scale: the feature map's stride s.
        grid_shape: the stored (network) grid, product N (the pixels are already in its C order, so the
            official reshape + NYU permute is implicit).

    Returns:
        (B, C, *grid_shape).
    """
    b, c, h, w = x2d.shape
    src = torch.cat([x2d.reshape(b, c, h * w), x2d.new_zeros(b, c, 1)], dim=2)
    u = torch.div(projected_pix[..., 0], scale, rounding_mode="floor")
    v = torch.div(projected_pix[..., 1], scale, rounding_mode="floor")
    idx = torch.where(fov_mask, v * w + u, torch.full_like(u, h * w))
    out = torch.gather(src, 2, idx.unsqueeze(1).expand(b, c, idx.shape[1]))
    return out.reshape(b, c, *grid_shape)


class Bottleneck3D(nn.Module):
    """DDR bottleneck (planes = inplanes/4 for Process): 1x1 -> (1,1,3) -> (1,3,1) -> (3,1,1) -> 1x1 with
    the DDR cross residuals ``out3 += out2``, ``out4 += out2 + out3`` (``monoscene/models/DDR.py``, ``Bottleneck3D``).

    With ``stride`` 2, the cross residuals are average-pooled along the axes already strided and passed
    through 1x1 conv + BN (``downsample2/3/4``), and ``downsample`` maps the block input to the output.
    """

    def __init__(self, inplanes: int, planes: int, stride: int = 1, dilation: Sequence[int] = (1, 1, 1),
                 expansion: int = 4, downsample: nn.Module | None = None, bn_momentum: float = 0.1) -> None:
        super().__init__()
        d = dilation
        self.stride = stride
        self.conv1 = nn.Conv3d(inplanes, planes, kernel_size=1, bias=False)
        self.bn1 = nn.BatchNorm3d(planes, momentum=bn_momentum)
        self.conv2 = nn.Conv3d(planes, planes, kernel_size=(1, 1, 3), stride=(1, 1, stride),
                               dilation=(1, 1, d[0]), padding=(0, 0, d[0]), bias=False)
        self.bn2 = nn.BatchNorm3d(planes, momentum=bn_momentum)
        self.conv3 = nn.Conv3d(planes, planes, kernel_size=(1, 3, 1), stride=(1, stride, 1),
                               dilation=(1, d[1], 1), padding=(0, d[1], 0), bias=False)
        self.bn3 = nn.BatchNorm3d(planes, momentum=bn_momentum)
        self.conv4 = nn.Conv3d(planes, planes, kernel_size=(3, 1, 1), stride=(stride, 1, 1),
                               dilation=(d[2], 1, 1), padding=(d[2], 0, 0), bias=False)
        self.bn4 = nn.BatchNorm3d(planes, momentum=bn_momentum)
        self.conv5 = nn.Conv3d(planes, planes * expansion, kernel_size=1, bias=False)
        self.bn5 = nn.BatchNorm3d(planes * expansion, momentum=bn_momentum)
        self.relu = nn.ReLU()
        self.downsample = downsample

        def pooled(kernel: tuple[int, int, int]) -> nn.Sequential:
            return nn.Sequential(nn.AvgPool3d(kernel_size=kernel, stride=kernel),
                                 nn.Conv3d(planes, planes, kernel_size=1, bias=False),
                                 nn.BatchNorm3d(planes, momentum=bn_momentum))

        self.downsample2 = pooled((1, stride, 1))
        self.downsample3 = pooled((stride, 1, 1))
        self.downsample4 = pooled((stride, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out1 = self.relu(self.bn1(self.conv1(x)))
        out2 = self.bn2(self.conv2(out1))
        out3 = self.bn3(self.conv3(self.relu(out2)))
        if self.stride != 1:
            out2 = self.downsample2(out2)
        out3 = out3 + out2
        out4 = self.bn4(self.conv4(self.relu(out3)))
        if self.stride != 1:
            out2 = self.downsample3(out2)
            out3 = self.downsample4(out3)
        out4 = out4 + out2 + out3
        out5 = self.bn5(self.conv5(self.relu(out4)))
        residual = self.downsample(x) if self.downsample is not None else x
        return self.relu(out5 + residual)


class Process(nn.Module):
    """``len(dilations)`` stride-1 bottlenecks (expansion 4) with dilations 1, 2, 3 (``main``)."""

    def __init__(self, feature: int, dilations: Sequence[int] = (1, 2, 3), bn_momentum: float = 0.1) -> None:
        super().__init__()
        self.main = nn.Sequential(*[
            Bottleneck3D(feature, feature // 4, dilation=(i, i, i), bn_momentum=bn_momentum)
            for i in dilations])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.main(x)


class Downsample(nn.Module):
    """A stride-2 bottleneck with expansion 8: ``feature`` -> 2*feature at half resolution."""

    def __init__(self, feature: int, expansion: int = 8, bn_momentum: float = 0.1) -> None:
        super().__init__()
        residual = nn.Sequential(nn.AvgPool3d(kernel_size=2, stride=2),
                                 nn.Conv3d(feature, feature * expansion // 4, kernel_size=1, bias=False),
                                 nn.BatchNorm3d(feature * expansion // 4, momentum=bn_momentum))
        self.main = Bottleneck3D(feature, feature // 4, stride=2, expansion=expansion, downsample=residual,
                                 bn_momentum=bn_momentum)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.main(x)


#: torch (2.x, ``ConvParams::use_mkldnn``) sends a CPU conv of batch 1 whose ``C * D * H`` is at most this to
#: its unfold-and-matmul path instead of oneDNN
TORCH_SLOW_CONV_MAX = 20480


class OneDNNConv3d(nn.Conv3d):
    """``nn.Conv3d`` that keeps a one-frame CPU input on oneDNN by convolving it beside a zero frame.

    torch's CPU backend choice (``input.size(0) * C * D * H > 20480`` or batch > 1) sends a small one-frame
    3D conv to its slow unfold path: the cpu presets' 64-channel ASPP convs at 1/16 (15x15x9) cost 33 ms
    forward + backward there against 17 ms for *two* frames on oneDNN (benchmarks/bench_step.py). That
    is every training pass of a one-frame micro-batch (``--preset cpu-ranks``). The zero frame adds nothing
    to any gradient (its output is dropped, so its output gradient is 0). The paper presets never reach the
    threshold (4 x 200 channels at 1/16), so their numerics, and those of batches > 1, are unchanged.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 5 and x.shape[0] == 1 and x.device.type == "cpu" and \
                x.shape[1] * x.shape[2] * x.shape[3] <= TORCH_SLOW_CONV_MAX:
            return super().forward(torch.cat([x, torch.zeros_like(x)]))[:1]
        return super().forward(x)


def _dilated_branches(planes: int, dilations: Sequence[int]) -> tuple[nn.ModuleList, ...]:
    """conv1, bn1, conv2, bn2 lists of the [conv3(d) -> BN -> ReLU -> conv3(d) -> BN] branches, one per d
    (the attribute layout of the official ASPP and SSC head)."""
    def convs() -> nn.ModuleList:
        return nn.ModuleList([OneDNNConv3d(planes, planes, 3, padding=d, dilation=d, bias=False)
                              for d in dilations])

    def bns() -> nn.ModuleList:
        return nn.ModuleList([nn.BatchNorm3d(planes) for _ in dilations])

    return convs(), bns(), convs(), bns()


def _branch_sum(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Sum over the branches of ``module`` (built by :func:`_dilated_branches`) applied to ``x``."""
    y = module.bn2[0](module.conv2[0](module.relu(module.bn1[0](module.conv1[0](x)))))
    for i in range(1, len(module.conv1)):
        y = y + module.bn2[i](module.conv2[i](module.relu(module.bn1[i](module.conv1[i](x)))))
    return y


class ASPP(nn.Module):
    """Sum over dilations d of [conv3(d) -> BN -> ReLU -> conv3(d) -> BN], plus the input, then ReLU."""

    def __init__(self, planes: int, dilations: Sequence[int] = (1, 2, 3)) -> None:
        super().__init__()
        self.conv1, self.bn1, self.conv2, self.bn2 = _dilated_branches(planes, dilations)
        self.relu = nn.ReLU()

    def residual_sum(self, x: torch.Tensor) -> torch.Tensor:
        """The summed branches, without the identity."""
        return _branch_sum(self, x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.relu(self.residual_sum(x) + x)


class SegmentationHead(nn.Module):
    """SSC head (LMSCNet style): conv3 (+bias) + ReLU, then the :class:`ASPP` residual, then conv3 to the
    classes. Attributes are registered in the official order (conv0, conv1, bn1, conv2, bn2, conv_classes)."""

    def __init__(self, inplanes: int, planes: int, n_classes: int, dilations: Sequence[int] = (1, 2, 3)) -> None:
        super().__init__()
        self.conv0 = nn.Conv3d(inplanes, planes, kernel_size=3, padding=1, stride=1)
        self.conv1, self.bn1, self.conv2, self.bn2 = _dilated_branches(planes, dilations)
        self.relu = nn.ReLU()
        self.conv_classes = nn.Conv3d(planes, n_classes, kernel_size=3, padding=1, stride=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu(self.conv0(x))
        if len(self.conv1):  # no dilations (a light cpu preset): no ASPP residual
            x = self.relu(_branch_sum(self, x) + x)
        return self.conv_classes(x)


class CPMegaVoxels(nn.Module):
    """3D Context Relation Prior (``CPMegaVoxels`` of ``monoscene/models/CRP3D.py``) on the 1/16 grid ``size``.

    N = prod(size).

    ``x_agg = ASPP(x)``; context = conv3 stride 2, padding 0, f -> 2f (M super-voxels); per relation r,
    ``P_r = sigmoid(conv1(x_agg))^T`` (B, N, M) and ``ctx_r = P_r @ context``; ``cat([x, ctx_0..3])`` ->
    1x1 conv (no bias) -> Process(f, [1]). Returns ``{"x", "P_logits" (B, n_rel, M, N)}``.
    """

    def __init__(self, feature: int, size: Sequence[int], n_relations: int = 4, bn_momentum: float = 0.1,
                 aspp_dilations: Sequence[int] = (1, 2, 3)) -> None:
        super().__init__()
        self.size = tuple(size)
        self.n_relations = n_relations
        self.flatten_size = self.size[0] * self.size[1] * self.size[2]
        self.context_feature = feature * 2
        mega = [(s - 3) // 2 + 1 for s in self.size]  # conv k3 s2 p0
        self.flatten_context_size = mega[0] * mega[1] * mega[2]
        self.mega_context = nn.Sequential(nn.Conv3d(feature, self.context_feature, 3, stride=2, padding=0))
        self.context_prior_logits = nn.ModuleList([
            nn.Sequential(nn.Conv3d(feature, self.flatten_context_size, 1, padding=0))
            for _ in range(n_relations)])
        self.aspp = ASPP(feature, aspp_dilations)
        self.resize = nn.Sequential(
            nn.Conv3d(self.context_feature * n_relations + feature, feature, 1, padding=0, bias=False),
            Process(feature, dilations=(1,), bn_momentum=bn_momentum))

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        bs = x.shape[0]
        x_agg = self.aspp(x)
        context = self.mega_context(x_agg).reshape(bs, self.context_feature, -1).permute(0, 2, 1)  # (B, M, 2f)
        logits, rels = [], []
        for r in range(self.n_relations):
            logit = self.context_prior_logits[r](x_agg).reshape(bs, self.flatten_context_size, self.flatten_size)
            logits.append(logit.unsqueeze(1))
            rels.append(torch.bmm(torch.sigmoid(logit.permute(0, 2, 1)), context))  # (B, N, 2f)
        ctx = torch.cat(rels, dim=2).permute(0, 2, 1).reshape(bs, -1, *self.size)
        out = self.resize(torch.cat([x, ctx], dim=1))
        return {"x": out, "P_logits": torch.cat(logits, dim=1)}


class Upsample(nn.Module):
    """ConvTranspose3d(k3, s2, p1, output_padding 1) + BN + ReLU (``main``)."""

    def __init__(self, in_channels: int, out_channels: int, bn_momentum: float = 0.1) -> None:
        super().__init__()
        self.main = nn.Sequential(
            nn.ConvTranspose3d(in_channels, out_channels, kernel_size=3, stride=2, padding=1, dilation=1,
                               output_padding=1),
            nn.BatchNorm3d(out_channels, momentum=bn_momentum), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.main(x)


class UNet3D(nn.Module):
    """The 3D network (``monoscene/models/unet3d_nyu.py``): (B, f, *grid) -> ``{"ssc_logit", "P_logits"?}``.

    Args:
        feature: channels of the input x3d (200 in the paper).
        grid_shape: the stored (network) grid (60, 36, 60) or (60, 60, 36).
        n_classes: 12.
        context_prior: whether the CRP runs (its ``P_logits`` feed the relation loss).
        n_relations: 4.
        head_dilations: dilations of the SSC head's ASPP (official 1, 2, 3; empty = no ASPP).
        crp_dilations: dilations of the CRP's ASPP.
        process_dilations: dilations of the ``Process`` blocks before each downsampling (official 1, 2, 3).
    """

    def __init__(self, feature: int, grid_shape: Sequence[int], n_classes: int = 12, context_prior: bool = True,
                 n_relations: int = 4, bn_momentum: float = 0.1, head_dilations: Sequence[int] = (1, 2, 3),
                 crp_dilations: Sequence[int] = (1, 2, 3), process_dilations: Sequence[int] = (1, 2, 3)) -> None:
        super().__init__()
        f = feature
        pd = tuple(process_dilations)
        size_1_16 = tuple((s + 3) // 4 for s in grid_shape)  # ceil(grid/4): 15x9x15, 15x15x9
        self.process_1_4 = nn.Sequential(Process(f, pd, bn_momentum), Downsample(f, bn_momentum=bn_momentum))
        self.process_1_8 = nn.Sequential(Process(2 * f, pd, bn_momentum), Downsample(2 * f, bn_momentum=bn_momentum))
        self.up_1_16_1_8 = Upsample(4 * f, 2 * f, bn_momentum)
        self.up_1_8_1_4 = Upsample(2 * f, f, bn_momentum)
        self.ssc_head_1_4 = SegmentationHead(f, f, n_classes, head_dilations)
        self.context_prior = context_prior
        if context_prior:
            self.CP_mega_voxels = CPMegaVoxels(4 * f, size_1_16, n_relations, bn_momentum, crp_dilations)

    def forward(self, x3d: torch.Tensor) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        x_1_8 = self.process_1_4(x3d)
        x_1_16 = self.process_1_8(x_1_8)
        if self.context_prior:
            crp = self.CP_mega_voxels(x_1_16)
            x_1_16 = crp["x"]
            out["P_logits"] = crp["P_logits"]
        up_1_8 = self.up_1_16_1_8(x_1_16) + x_1_8
        up_1_4 = self.up_1_8_1_4(up_1_8) + x3d
        out["ssc_logit"] = self.ssc_head_1_4(up_1_4)
        return out

