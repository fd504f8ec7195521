"""ISO's depth BCE loss exactly as coded (``iso/loss/depth_loss.py`` at ISO 12d30d2).

``DepthClsLoss(downsample=1, d_bound=[0, 10, 0.16], depth_channels=64)``:

1. GT depth (B, H, W) metres is nearest-resized to the prediction size (h, w);
2. in each ``downsample x downsample`` cell the minimum *non-zero* depth is kept (0 -> 1e5, i.e. invalid);
3. that depth's LID bin (:class:`LIDBins`) is one-hot encoded over N + 1 values and the last (invalid)
   column dropped; foreground = pixels whose bin is valid;
4. ``L = sum_{fg pixels} sum_{bins} BCE(P, onehot) / max(1, #fg)``, a BCE on the *softmax probabilities*
   (torch's ``binary_cross_entropy``, log clamped at -100), averaged over the predicted scales (ISO: only "1").

The paper's formula (a mean over N_bins x H x W of every pixel) normalises differently; we follow the code.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from occbench_baselines.iso.bins import DEFAULT_BINS, LIDBins

#: the stand-in for "no reading" before the cell minimum, as the official code (0 -> 1e5)
NO_DEPTH: float = 1e5


def gt_depth_bins(depth_gt: torch.Tensor, size: tuple[int, int], bins: LIDBins = DEFAULT_BINS,
                  downsample: int = 1) -> torch.Tensor:
    """Per-pixel LID bin index (B, h, w) int64 of the GT depth at prediction size; invalid -> N.

    Args:
        depth_gt: (B, H, W) or (B, 1, H, W) metres, 0 = no reading.
        size: (h, w) of the prediction *before* the ``downsample`` pooling.
    """
    if depth_gt.dim() == 3:
        depth_gt = depth_gt.unsqueeze(1)
    depth = F.interpolate(depth_gt.float(), size=size, mode="nearest")[:, 0]
    depth = torch.where(depth > 0, depth, torch.full_like(depth, NO_DEPTH))
    if downsample > 1:
        # min over cells == -maxpool(-x)
        depth = -F.max_pool2d(-depth.unsqueeze(1), kernel_size=downsample, stride=downsample)[:, 0]
    return bins.index(depth)


def depth_bce_loss(depth_probs: torch.Tensor, depth_gt: torch.Tensor, bins: LIDBins = DEFAULT_BINS,
                   downsample: int = 1) -> torch.Tensor:
    """``sum_fg sum_bins BCE(P, onehot(idx(d_gt))) / max(1, #fg)`` (see the module docstring).

    Args:
        depth_probs: (B, N, h, w) softmax probabilities over the N bins.
        depth_gt: (B, H, W) or (B, 1, H, W) metres, 0 = no reading.
    """
    b, n_bins, h, w = depth_probs.shape
    if n_bins != bins.n_bins:
        raise ValueError(f"depth_probs has {n_bins} bins, the LID layout {bins.n_bins}")
    target_idx = gt_depth_bins(depth_gt, (h * downsample, w * downsample), bins, downsample)
    onehot = F.one_hot(target_idx, num_classes=n_bins + 1)[..., :n_bins].float()  # (B, h, w, N)
    foreground = target_idx < n_bins
    probs = depth_probs.permute(0, 2, 3, 1)[foreground]  # (#fg, N)
    # autocast off as the official code: BCE on probabilities is not autocast-safe
    with torch.autocast(device_type=probs.device.type, enabled=False):
        bce = F.binary_cross_entropy(probs.float().clamp(0.0, 1.0), onehot[foreground], reduction="none").sum()
    return bce / max(1.0, float(foreground.sum().item()))


def multi_scale_depth_loss(depth_probs_by_scale: dict[str, torch.Tensor], depth_gt: torch.Tensor,
                           bins: LIDBins = DEFAULT_BINS) -> torch.Tensor:
    """Mean of :func:`depth_bce_loss` over the predicted scales (ISO predicts only "1_1")."""
    losses = [depth_bce_loss(p, depth_gt, bins) for p in depth_probs_by_scale.values()]
    return torch.stack(losses).mean()
