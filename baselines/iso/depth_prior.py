"""Metric depth priors for ISO's depth branch (``iso/models/iso.py``; ISO paper, Sec. 3.1).

Every prior follows :class:`DepthPrior`: ``prior(raw_images, batch) -> (B, 1, H, W)`` metric depth in metres
for ``raw_images`` (B, H, W, 3) uint8 (the un-normalised RGB, ISO's ``raw_img``), and a ``trainable`` flag
that says whether its parameters receive gradients (the paper's "learned" column of Table 4).

Adapters:

* :class:`DepthAnythingPrior`: Depth-Anything *metric* depth through ``transformers``
  (``AutoModelForDepthEstimation.from_pretrained(LOCAL_DIR, local_files_only=True)``; never downloads).
  Preprocessing as the HF DPT processor of Depth-Anything: resize keeping the aspect ratio to the
  ``size`` (518) scale whose factor is closer to 1, each side a multiple of 14, bicubic; /255; ImageNet
  mean/std. The prediction is bicubic-resized back to (H, W).
* :class:`ZoeDepthPrior`: ZoeDepth through ``transformers`` (``ZoeDepthForDepthEstimation``, local dir):
  reflect-pad by ``floor(3 sqrt(h/2))`` rows and ``floor(3 sqrt(w/2))`` columns (ZoeDepth's ``infer_pil``
  padding), resize to 384x512 keeping the aspect ratio (multiple of 32), mean/std 0.5; the prediction is
  resized to the padded size and cropped.
* :class:`GroundTruthPrior`: the sensor depth itself (the paper's "GT" upper-bound row).
* :class:`SimulatedPrior`: for the synthetic benchmark, GT depth corrupted like a monocular metric
  estimate, deterministically per frame (see its docstring for the parameters).

``trainable`` for the transformers adapters follows the official code, which freezes the DINOv2/DPT core but
trains the metric head: ``learned=True`` leaves the backbone frozen and the neck + head trainable;
``learned=False`` freezes everything (the paper's "remains frozen").
"""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from occbench.errors import DataError, UsageError
from occbench_baselines.common.data import IMAGENET_MEAN, IMAGENET_STD



@runtime_checkable
class DepthPrior(Protocol):
    """A metric depth prior: ``(raw_images uint8 (B,H,W,3), batch) -> (B,1,H,W)`` metres."""

    trainable: bool

    def __call__(self, raw_images: torch.Tensor, batch: Mapping[str, Any]) -> torch.Tensor: ...


def _import_transformers() -> Any:
    """Import ``transformers`` so that its Depth-Anything / ZoeDepth classes load.

    Why: a CUDA torchvision wheel next to a CPU torch raises at import (``operator torchvision::nms does
    not exist``), which breaks transformers' optional torchvision import. The shared stack's timm import
    (:func:`occbench_baselines.common.unet2d.import_timm`) declares the missing op schemas so torchvision
    imports again (no torchvision op is used); we reuse it rather than masking torchvision, so timm and
    transformers keep working in the same process.
    """
    try:
        import torchvision  # noqa: F401
    except Exception:  # a RuntimeError / OSError from a mismatched build, not only ImportError
        from occbench_baselines.common.unet2d import import_timm

        import_timm()
    import transformers

    return transformers


def _check_local_dir(model_dir: str | Path, what: str) -> Path:
    path = Path(model_dir).expanduser()
    if not path.is_dir():
        raise UsageError(f"{path}: {what} model directory does not exist (give a local directory; "
                         "occbench never downloads weights)")
    if not (path / "config.json").is_file():
        raise DataError(f"{path}: no config.json; not a transformers model directory ({what})")
    return path


def _to_float_image(raw_images: torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float in [0, 1]."""
    if raw_images.dim() != 4 or raw_images.shape[-1] != 3:
        raise ValueError(f"raw_images must be (B, H, W, 3), got {tuple(raw_images.shape)}")
    return raw_images.permute(0, 3, 1, 2).float() / 255.0


def _keep_aspect_size(height: int, width: int, target_h: int, target_w: int, multiple: int) -> tuple[int, int]:
    """DPT's ``get_resize_output_image_size(keep_aspect_ratio=True)``: the factor closer to 1 wins."""
    scale_h, scale_w = target_h / height, target_w / width
    if abs(1 - scale_w) < abs(1 - scale_h):
        scale_h = scale_w
    else:
        scale_w = scale_h

    def constrain(x: float) -> int:
        y = int(round(x / multiple) * multiple)
        return max(y, multiple)

    return constrain(scale_h * height), constrain(scale_w * width)


class _TransformersPrior(nn.Module):
    """Common part of the two transformers adapters."""

    what = "depth"

    def __init__(self, model: nn.Module, model_dir: Path, learned: bool, size: tuple[int, int],
                 multiple: int, mean: tuple[float, ...], std: tuple[float, ...]) -> None:
        super().__init__()
        self.model = model
        self.model_dir = model_dir
        self.trainable = learned
        self.size = size
        self.multiple = multiple
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)
        for name, param in self.model.named_parameters():
            # the backbone (DINOv2 / BEiT) stays frozen as in the official code; head + neck train if learned
            param.requires_grad_(learned and not name.startswith("backbone."))

    @staticmethod
    def _processor_values(model_dir: Path, size: tuple[int, int], mean: tuple[float, ...],
                          std: tuple[float, ...]) -> tuple[tuple[int, int], tuple[float, ...], tuple[float, ...]]:
        """Read size / mean / std from ``preprocessor_config.json`` when the directory has one."""
        cfg_path = model_dir / "preprocessor_config.json"
        if not cfg_path.is_file():
            return size, mean, std
        try:
            cfg = json.loads(cfg_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"{cfg_path}: unreadable preprocessor config ({exc})") from exc
        sz = cfg.get("size", {})
        if isinstance(sz, dict) and "height" in sz and "width" in sz:
            size = (int(sz["height"]), int(sz["width"]))
        return size, tuple(cfg.get("image_mean", mean)), tuple(cfg.get("image_std", std))

    def _predict(self, pixel_values: torch.Tensor) -> torch.Tensor:
        out = self.model(pixel_values=pixel_values)
        depth = out.predicted_depth
        return depth.unsqueeze(1) if depth.dim() == 3 else depth

    def _run(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, 3, H, W) in [0, 1] -> (B, 1, H, W) metres (no padding)."""
        h, w = images.shape[-2:]
        new_h, new_w = _keep_aspect_size(h, w, self.size[0], self.size[1], self.multiple)
        x = F.interpolate(images, size=(new_h, new_w), mode="bicubic", align_corners=False).clamp(0, 1)
        x = (x - self.mean) / self.std
        depth = self._predict(x)
        return F.interpolate(depth, size=(h, w), mode="bicubic", align_corners=False)

    def forward(self, raw_images: torch.Tensor, batch: Mapping[str, Any] | None = None) -> torch.Tensor:
        images = _to_float_image(raw_images).to(self.mean.device)
        if not self.trainable:
            self.model.eval()
            with torch.no_grad():
                return self._run(images).clamp_min(0.0)
        return self._run(images).clamp_min(0.0)


class DepthAnythingPrior(_TransformersPrior):
    """Depth-Anything metric depth (``DepthAnythingForDepthEstimation``) from a local directory."""

    what = "Depth-Anything"

    def __init__(self, model_dir: str | Path, learned: bool = True) -> None:
        path = _check_local_dir(model_dir, self.what)
        transformers = _import_transformers()
        try:
            model = transformers.AutoModelForDepthEstimation.from_pretrained(str(path), local_files_only=True)
        except (OSError, ValueError) as exc:
            raise DataError(f"{path}: cannot load a Depth-Anything model ({str(exc).splitlines()[0]})") from exc
        if getattr(model.config, "depth_estimation_type", "relative") != "metric":
            raise DataError(f"{path}: depth_estimation_type is "
                            f"{getattr(model.config, 'depth_estimation_type', None)!r}; ISO needs a metric model")
        size, mean, std = self._processor_values(path, (518, 518), IMAGENET_MEAN, IMAGENET_STD)
        super().__init__(model, path, learned, size, 14, mean, std)


class ZoeDepthPrior(_TransformersPrior):
    """ZoeDepth metric depth (``ZoeDepthForDepthEstimation``) from a local directory, with ZoeDepth's padding."""

    what = "ZoeDepth"

    def __init__(self, model_dir: str | Path, learned: bool = True) -> None:
        path = _check_local_dir(model_dir, self.what)
        transformers = _import_transformers()
        try:
            model = transformers.ZoeDepthForDepthEstimation.from_pretrained(str(path), local_files_only=True)
        except (OSError, ValueError) as exc:
            raise DataError(f"{path}: cannot load a ZoeDepth model ({str(exc).splitlines()[0]})") from exc
        size, mean, std = self._processor_values(path, (384, 512), (0.5, 0.5, 0.5), (0.5, 0.5, 0.5))
        super().__init__(model, path, learned, size, 32, mean, std)

    def _run(self, images: torch.Tensor) -> torch.Tensor:
        h, w = images.shape[-2:]
        pad_h, pad_w = int(math.floor(3 * math.sqrt(h / 2))), int(math.floor(3 * math.sqrt(w / 2)))
        padded = F.pad(images, (pad_w, pad_w, pad_h, pad_h), mode="reflect")
        depth = super()._run(padded)  # resized back to the padded size
        return depth[..., pad_h:pad_h + h, pad_w:pad_w + w]


#: batch keys holding the sensor depth: the shared pipeline's ``depth``, the official ``depth_gt``
DEPTH_KEYS = ("depth", "depth_gt")


def batch_depth(batch: Mapping[str, Any]) -> torch.Tensor | None:
    """The batch's sensor depth (B, 1, H, W) float metres (0 = none), or None when it has none."""
    for key in DEPTH_KEYS:
        if batch.get(key) is not None:
            depth = torch.as_tensor(batch[key]).float()
            return depth.unsqueeze(1) if depth.dim() == 3 else depth
    return None


def _batch_depth(batch: Mapping[str, Any], like: torch.Tensor) -> torch.Tensor:
    """:func:`batch_depth` on ``like``'s device; raises when absent."""
    depth = batch_depth(batch)
    if depth is None:
        raise DataError("batch has no depth (keys depth / depth_gt): this depth prior needs the frames' sensor depth")
    return depth.to(like.device)


class GroundTruthPrior(nn.Module):
    """The frame's sensor depth as the prior (the paper's GT-depth upper bound). Not trainable."""

    trainable = False

    def forward(self, raw_images: torch.Tensor, batch: Mapping[str, Any]) -> torch.Tensor:
        depth = _batch_depth(batch, raw_images)
        if depth.shape[-2:] != raw_images.shape[1:3]:
            depth = F.interpolate(depth, size=tuple(raw_images.shape[1:3]), mode="nearest")
        return depth


def _frame_seed(batch: Mapping[str, Any], index: int, seed: int) -> int:
    """A per-frame seed: crc32 of the frame id (or its batch index) mixed with ``seed``."""
    ids = batch.get("frame_id") or batch.get("name") or batch.get("frame_ids")
    key = str(ids[index]) if ids is not None and index < len(ids) else f"#{index}"
    return zlib.crc32(f"{seed}:{key}".encode()) & 0x7FFFFFFF


def _gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of (B, 1, H, W), reflect padding, radius 3 sigma."""
    if sigma <= 0:
        return x
    radius = max(1, int(math.ceil(3 * sigma)))
    radius = min(radius, x.shape[-1] - 1, x.shape[-2] - 1)
    t = torch.arange(-radius, radius + 1, dtype=x.dtype, device=x.device)
    kernel = torch.exp(-0.5 * (t / sigma) ** 2)
    kernel = kernel / kernel.sum()
    x = F.conv2d(F.pad(x, (radius, radius, 0, 0), mode="reflect"), kernel.view(1, 1, 1, -1))
    return F.conv2d(F.pad(x, (0, 0, radius, radius), mode="reflect"), kernel.view(1, 1, -1, 1))


class SimulatedPrior(nn.Module):
    """GT depth corrupted like a monocular metric estimate, deterministic per frame.

    For each frame (seed = crc32(f"{seed}:{frame_id}")), with D the GT depth (0 = no reading):

    1. holes filled by normalised convolution: ``blur(D*m)/blur(m)`` with sigma = ``fill_sigma`` x W
       (m = D > 0), then the global median where still empty;
    2. blurred edges: Gaussian blur with sigma = ``edge_sigma`` x W pixels (a network smooths depth
       discontinuities);
    3. smooth low-frequency noise: a ``noise_grid`` (rows, cols) grid of N(0, ``noise_std``) values,
       bicubic-upsampled, as a multiplicative factor ``exp(noise)``;
    4. a per-image scale error ``exp(N(0, scale_std))`` (the dominant error of metric monocular depth).

    Defaults (documented in docs/iso.md): scale_std 0.10 (~10 % scale error), noise_std 0.05 on a 6x8
    grid, edge_sigma 1/160 of the width (4 px at 640), fill_sigma 1/40. ``learned=True`` adds two
    trainable scalars, a log-scale and a shift (m) applied to the output, so the "learned" ablation has
    something to learn; they start at the identity.
    """

    def __init__(self, seed: int = 0, scale_std: float = 0.10, noise_std: float = 0.05,
                 noise_grid: tuple[int, int] = (6, 8), edge_sigma: float = 1 / 160, fill_sigma: float = 1 / 40,
                 learned: bool = False) -> None:
        super().__init__()
        self.seed = seed
        self.scale_std = scale_std
        self.noise_std = noise_std
        self.noise_grid = noise_grid
        self.edge_sigma = edge_sigma
        self.fill_sigma = fill_sigma
        self.trainable = learned
        if learned:
            self.log_scale = nn.Parameter(torch.zeros(()))
            self.shift = nn.Parameter(torch.zeros(()))

    @torch.no_grad()
    def corrupt(self, depth: torch.Tensor, batch: Mapping[str, Any]) -> torch.Tensor:
        """(B, 1, H, W) GT metres -> (B, 1, H, W) simulated prior metres (no gradient)."""
        b, _, h, w = depth.shape
        valid = (depth > 0).to(depth.dtype)
        fill_sigma = self.fill_sigma * w
        num = _gaussian_blur(depth * valid, fill_sigma)
        den = _gaussian_blur(valid, fill_sigma)
        filled = torch.where(valid > 0, depth, num / den.clamp_min(1e-6))
        out = []
        for i in range(b):
            d = filled[i:i + 1]
            good = (den[i:i + 1] > 1e-3) | (valid[i:i + 1] > 0)
            median = depth[i][depth[i] > 0].median() if bool((depth[i] > 0).any()) else depth.new_tensor(2.0)
            d = torch.where(good, d, median)
            d = _gaussian_blur(d, self.edge_sigma * w)
            gen = torch.Generator().manual_seed(_frame_seed(batch, i, self.seed))
            noise = torch.randn((1, 1, *self.noise_grid), generator=gen) * self.noise_std
            noise = F.interpolate(noise, size=(h, w), mode="bicubic", align_corners=True).to(d.device, d.dtype)
            scale = math.exp(float(torch.randn((), generator=gen)) * self.scale_std)
            out.append(d * torch.exp(noise) * scale)
        return torch.cat(out).clamp_min(0.0)

    def forward(self, raw_images: torch.Tensor, batch: Mapping[str, Any]) -> torch.Tensor:
        depth = _batch_depth(batch, raw_images)
        if depth.shape[-2:] != raw_images.shape[1:3]:
            depth = F.interpolate(depth, size=tuple(raw_images.shape[1:3]), mode="nearest")
        prior = self.corrupt(depth, batch)
        if self.trainable:
            prior = prior * torch.exp(self.log_scale) + self.shift
        return prior


#: priors defined in their own module: source -> lazy "module:builder", each called as
#: ``builder(model_dir=..., learned=..., seed=...)`` (a new one is one entry here)
PRIOR_BUILDERS: dict[str, str] = {
    # ISO's released prior: Depth-Anything V1 ViT-L + ZoeDepth metric head (model_dir = metric-indoor .pt file)
    "official": "occbench_baselines.iso.official_prior.architecture:build_from_options",
}
DEPTH_SOURCES = ("depth-anything", "zoedepth", "gt", "simulated", *PRIOR_BUILDERS)


def build_depth_prior(source: str, *, model_dir: str | Path | None = None, learned: bool = False,
                      seed: int = 0) -> nn.Module:
    """The prior for ``source`` in :data:`DEPTH_SOURCES` (``model_dir`` for the transformers ones)."""
    if source not in DEPTH_SOURCES:
        raise UsageError(f"depth_source={source!r}: unknown; choose one of {', '.join(DEPTH_SOURCES)}")
    if source in PRIOR_BUILDERS:
        import importlib

        module_name, attr = PRIOR_BUILDERS[source].split(":")
        return getattr(importlib.import_module(module_name), attr)(model_dir=model_dir, learned=learned, seed=seed)
    if source in ("depth-anything", "zoedepth"):
        if not model_dir:
            raise UsageError(f"depth_source={source} needs depth_model_dir=<local transformers model directory> "
                             "(weights are never downloaded)")
        cls = DepthAnythingPrior if source == "depth-anything" else ZoeDepthPrior
        return cls(model_dir, learned=learned)
    if source == "gt":
        return GroundTruthPrior()
    return SimulatedPrior(seed=seed, learned=learned)


def prior_depth_stats(prior: torch.Tensor, gt: torch.Tensor) -> dict[str, float]:
    """AbsRel and delta<1.25 of a prior against GT over valid pixels (for docs and sanity checks)."""
    mask = gt > 0
    p, g = prior[mask].double(), gt[mask].double()
    ratio = torch.maximum(p / g.clamp_min(1e-6), g / p.clamp_min(1e-6))
    return {"abs_rel": float(((p - g).abs() / g).mean()), "delta1": float((ratio < 1.25).double().mean()),
            "n_pixels": float(np.int64(mask.sum().item()))}
