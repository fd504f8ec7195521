"""Torch dataset and batch contract shared by MonoScene and ISO.

One item (and, stacked, one batch) is a dict; voxel tensors are in the reader's *stored* grid (the
network grid: NYUv2 (60, 36, 60), Occ-ScanNet (60, 60, 36)):

=====================  =======================================================================
``frame_id``           str (list in a batch)
``img``                (3, H, W) float32, ImageNet-normalised, at the network input size
``target``             (*grid) int64 training labels (255 = ignored; 255 -> 0 when ``unknown_as_empty``)
``projected_pix``      (N, 2) int64 (u, v) in the network image (flipped with the image)
``fov_mask``           (N,) bool;  ``pix_z`` (N,) float32
``frustum_index``      (*grid) int64 frustum id (-1 = none), in the full 640x480 image, before the flip
``frustum_dists``      (64, 12) float32
``cp_matrix``          (4, 2025, 196) uint8 (only when ``with_cp``)
``cam_k``              (3, 3) float32 intrinsics of the network image; ``cam_pose`` (4, 4); ``vox_origin`` (3,)
``raw_img``            (H, W, 3) uint8 un-normalised network image (only when ``with_raw_image``; ISO)
``depth``              (H, W) float32 metres, 0 = none (only when ``with_depth``; ISO)
=====================  =======================================================================

Augmentation (train only; MonoScene's ``monoscene/data/NYU/nyu_dataset.py`` and ``nyu_dm.py``): colour jitter on the
RGB only (``raw_img`` stays un-jittered, as ISO's dataset copies it before), then with p = 0.5 a horizontal flip of
the image (and raw image and depth) with ``u <- W-1-u``; voxel tensors are unchanged. Two jitters
(``DataConfig.color_jitter_mode``):

* ``"torchvision"`` (the release; MonoScene's and ISO's ``ColorJitter(0.4, 0.4, 0.4)`` on the PIL image,
  before ``ToTensor``): :func:`color_jitter_uint8`, brightness / contrast / saturation factors uniform in
  [max(0, 1-j), 1+j], applied **in a random order per sample** to the 8-bit image, each op rounding to
  uint8 as PIL's ``ImageEnhance`` does;
* ``"float"`` (the cpu presets): :func:`color_jitter`, the same factors in the fixed order brightness,
  contrast, saturation on the float image.

Its randomness is a pure function of (seed, epoch, frame index) (:meth:`SSCDataset.item`), never of a
process-wide random stream, so an interrupted and resumed run sees the same samples, and so do DataLoader worker
processes, whatever their number (:mod:`occbench_baselines.common.loader`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageEnhance

from occbench import DatasetReader
from occbench.errors import DataError, UsageError
from occbench_baselines.common.pipeline import FrameCache, compute_frame_tensors, input_digest, scale_intrinsics

#: ImageNet channel mean and standard deviation (RGB, of values in [0, 1]): the normalisation of the
#: EfficientNet encoder's and the DINOv2 depth prior's input (torchvision / timm defaults)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class DataConfig:
    """How frames become items (see the module docstring).

    Attributes:
        image_size: network input (W, H); (640, 480) in the paper, smaller for the cpu preset.
        frustum_size: 8.
        with_cp: compute the CRP relation matrix (needs ``target_1_16``).
        unknown_as_empty: train with 255 -> 0 (ISO on Occ-ScanNet) instead of ignoring 255.
        color_jitter: jitter strength j (0.4), train only.
        color_jitter_mode: "torchvision" (the release: 8-bit, random order) or "float" (module docstring).
        flip: random horizontal flip, train only.
        with_raw_image, with_depth: extra keys for ISO.
    """

    image_size: tuple[int, int] = (640, 480)
    frustum_size: int = 8
    with_cp: bool = True
    unknown_as_empty: bool = False
    color_jitter: float = 0.4
    color_jitter_mode: str = "torchvision"
    flip: bool = True
    with_raw_image: bool = False
    with_depth: bool = False


class SSCDataset(torch.utils.data.Dataset):
    """Items of ``frame_ids`` read through ``reader`` (see the module docstring).

    Args:
        reader: any :class:`occbench.datasets.DatasetReader`.
        frame_ids: the frames, in order.
        config: :class:`DataConfig`.
        train: apply augmentation.
        cache: where derived tensors are cached: a :class:`~occbench_baselines.common.pipeline.FrameCache`, a
            folder, or None (no cache: computed for every item).
        seed: augmentation seed.
        with_stored_target: add ``stored_target``, the target as stored (uint8, before ``unknown_as_empty``),
            for the in-training validation (read in the loader's workers with the rest of the frame).
    """

    def __init__(self, reader: DatasetReader, frame_ids: Sequence[str], config: DataConfig, *, train: bool,
                 cache_dir: FrameCache | str | Path | None = None, seed: int = 0,
                 with_stored_target: bool = False) -> None:
        self.reader = reader
        self.frame_ids = list(frame_ids)
        self.config = config
        self.train = train
        self.cache = cache_dir if isinstance(cache_dir, FrameCache) or cache_dir is None else FrameCache(cache_dir)
        self.seed = seed
        self.epoch = 0
        self.with_stored_target = with_stored_target
        if config.color_jitter_mode not in JITTER_MODES:
            raise UsageError(f"data.color_jitter_mode={config.color_jitter_mode!r}: choose one of "
                             f"{', '.join(JITTER_MODES)}")

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose augmentation ``dataset[index]`` draws (:meth:`item` takes it directly)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.frame_ids)

    def _tensors(self, frame, target: np.ndarray):  # noqa: ANN001, ANN202
        cfg = self.config
        digest = input_digest(frame.cam_pose, frame.cam_k, frame.voxel_origin, target, frame.target_1_16,
                              extra=f"{self.reader.stored_axis_order}|{cfg.image_size}|{cfg.frustum_size}|{cfg.with_cp}")
        if self.cache is not None:
            hit = self.cache.load(frame.frame_id, digest)
            if hit is not None:
                return hit
        tensors = compute_frame_tensors(frame.cam_pose, frame.cam_k, frame.voxel_origin, target,
                                        frame.target_1_16 if cfg.with_cp else None, self.reader.stored_axis_order,
                                        cfg.image_size, frustum_size=cfg.frustum_size, with_cp=cfg.with_cp)
        if cfg.with_cp and tensors.cp_matrix is None:
            raise DataError(f"frame {frame.frame_id}: no target_1_16, needed for the CRP relation matrix")
        if self.cache is not None:
            self.cache.save(frame.frame_id, digest, tensors)
        return tensors

    def __getitem__(self, index: int) -> dict:
        return self.item(index, self.epoch)

    def item(self, index: int, epoch: int) -> dict:
        """Frame ``index`` as seen in ``epoch``: its augmentation (training only) is drawn from a generator seeded
        with ``hash_seed(seed, epoch, index)`` and nothing else."""
        cfg = self.config
        frame_id = self.frame_ids[index]
        frame = self.reader.load_frame(frame_id, with_image=True)
        if frame.image is None:
            raise DataError(f"frame {frame_id}: no RGB image, needed by the baseline")
        stored = np.asarray(frame.target, dtype=np.uint8)
        target = stored
        t16 = frame.target_1_16
        if cfg.unknown_as_empty:
            target = np.where(target == 255, 0, target).astype(np.uint8)
            if t16 is not None:
                t16 = np.where(t16 == 255, 0, t16).astype(np.uint8)
        frame.target_1_16 = t16
        tensors = self._tensors(frame, target)
        w, h = cfg.image_size
        image = frame.image
        if image.shape[:2] != (h, w):
            image = np.asarray(Image.fromarray(image).resize((w, h), Image.BILINEAR))
        depth = None
        if cfg.with_depth:
            depth = frame.depth if frame.depth is not None else np.zeros(frame.image.shape[:2], np.float32)
            if depth.shape != (h, w):
                depth = np.asarray(Image.fromarray(depth.astype(np.float32)).resize((w, h), Image.NEAREST))
        image = np.array(image, dtype=np.uint8, copy=True)  # readers may hand out read-only arrays
        pix = torch.from_numpy(tensors.projected_pix.copy())
        raw = torch.from_numpy(image)
        gen = torch.Generator().manual_seed(hash_seed(self.seed, epoch, index)) if self.train else None
        if gen is not None and cfg.color_jitter_mode == "torchvision":
            image = color_jitter_uint8(image, cfg.color_jitter, gen)  # a new array: raw_img stays un-jittered
        img = torch.from_numpy(image).permute(2, 0, 1).float() / 255.0
        if gen is not None:
            if cfg.color_jitter_mode == "float":
                img = color_jitter(img, cfg.color_jitter, gen)
            if cfg.flip and torch.rand((), generator=gen).item() < 0.5:
                img = img.flip(-1)
                raw = raw.flip(1)
                pix[:, 0] = w - 1 - pix[:, 0]
                if depth is not None:
                    depth = depth[:, ::-1].copy()
        mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
        std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
        item = {
            "frame_id": frame_id,
            "img": (img - mean) / std,
            "target": torch.from_numpy(target.astype(np.int64)),
            "projected_pix": pix,
            "fov_mask": torch.from_numpy(tensors.fov_mask.copy()),
            "pix_z": torch.from_numpy(tensors.pix_z.copy()),
            "frustum_index": torch.from_numpy(tensors.frustum_index.astype(np.int64)).reshape(target.shape),
            "frustum_dists": torch.from_numpy(tensors.frustum_dists.astype(np.float32)),
            "cam_k": torch.from_numpy(scale_intrinsics(frame.cam_k, w / 640, h / 480).astype(np.float32)),
            "cam_pose": torch.from_numpy(np.asarray(frame.cam_pose, dtype=np.float32)),
            "vox_origin": torch.from_numpy(np.asarray(frame.voxel_origin, dtype=np.float32)),
        }
        if tensors.cp_matrix is not None:
            item["cp_matrix"] = torch.from_numpy(tensors.cp_matrix)
        if cfg.with_raw_image:
            item["raw_img"] = raw
        if depth is not None:
            item["depth"] = torch.from_numpy(np.array(depth, dtype=np.float32))  # a copy: cached depth maps are read-only
        if self.with_stored_target:
            item["stored_target"] = torch.from_numpy(np.array(stored, dtype=np.uint8))
        return item


def hash_seed(*parts: int) -> int:
    """A 63-bit seed from integers (numpy's SeedSequence), stable across runs and platforms."""
    return int(np.random.SeedSequence([int(p) & 0xFFFFFFFF for p in parts]).generate_state(2, np.uint64)[0]
               >> np.uint64(1))


JITTER_MODES = ("torchvision", "float")


def pil_luma(rgb: np.ndarray) -> np.ndarray:
    """PIL's ``convert("L")`` of (H, W, 3) uint8: ``(19595 R + 38470 G + 7471 B + 0x8000) >> 16`` (ITU-R 601-2
    weights in 16-bit fixed point, rounded; Pillow ``Convert.c`` ``rgb2l``)."""
    return np.asarray(Image.fromarray(rgb).convert("L"))


def _enhance(enhancer: type, image: np.ndarray, factor: float) -> np.ndarray:
    """What torchvision's ``adjust_*`` runs on a PIL image: ``ImageEnhance.<op>(img).enhance(factor)``, i.e.
    ``Image.blend(degenerate, img, factor)`` = ``trunc(clip(d + f (i - d), 0, 255))`` in float32 (Pillow
    ``Blend.c``). Pillow itself is called, so the result is the official one for the installed Pillow."""
    return np.array(enhancer(Image.fromarray(image)).enhance(factor))  # np.array: a writable copy


def adjust_brightness_uint8(image: np.ndarray, factor: float) -> np.ndarray:
    """``ImageEnhance.Brightness``: blend with black."""
    return _enhance(ImageEnhance.Brightness, image, factor)


def adjust_contrast_uint8(image: np.ndarray, factor: float) -> np.ndarray:
    """``ImageEnhance.Contrast``: blend with the grey level ``int(mean(L) + 0.5)`` of the whole image."""
    return _enhance(ImageEnhance.Contrast, image, factor)


def adjust_saturation_uint8(image: np.ndarray, factor: float) -> np.ndarray:
    """``ImageEnhance.Color``: blend with the image's own grey version (L, repeated over the channels)."""
    return _enhance(ImageEnhance.Color, image, factor)


#: torchvision ``ColorJitter``'s op indices: 0 brightness, 1 contrast, 2 saturation (3, hue, is off at 0)
_JITTER_OPS = (adjust_brightness_uint8, adjust_contrast_uint8, adjust_saturation_uint8)


def jitter_params(strength: float, gen: torch.Generator) -> tuple[list[int], list[float]]:
    """torchvision ``ColorJitter.get_params`` for brightness = contrast = saturation = ``strength``, hue off:
    a random order of the three ops and three float32 factors uniform in [max(0, 1-s), 1+s]."""
    order = torch.randperm(3, generator=gen).tolist()
    factors = torch.empty(3).uniform_(max(0.0, 1.0 - strength), 1.0 + strength, generator=gen).tolist()
    return order, factors


def apply_color_jitter(image: np.ndarray, order: Sequence[int], factors: Sequence[float]) -> np.ndarray:
    """Op ``order[0]``, then ``order[1]``, ... (0 brightness, 1 contrast, 2 saturation) with ``factors[op]``,
    each on the 8-bit result of the previous one, as torchvision's ``ColorJitter.forward``. (H, W, 3) uint8."""
    out = image.copy()
    for op in order:
        out = _JITTER_OPS[op](out, factors[op])
    return out


def color_jitter_uint8(image: np.ndarray, strength: float, gen: torch.Generator) -> np.ndarray:
    """MonoScene's ``ColorJitter(s, s, s)`` as torchvision applies it to a PIL image (:func:`jitter_params`,
    :func:`apply_color_jitter`). (H, W, 3) uint8 -> a new (H, W, 3) uint8."""
    if strength <= 0:
        return image.copy()
    return apply_color_jitter(image, *jitter_params(strength, gen))


def color_jitter(img: torch.Tensor, strength: float, gen: torch.Generator) -> torch.Tensor:
    """Brightness, contrast, saturation with factors uniform in [1-s, 1+s], in that order, on the float
    image (the cpu presets' jitter, ``color_jitter_mode="float"``); img (3, H, W) in [0, 1]."""
    if strength <= 0:
        return img
    f = 1.0 + (torch.rand(3, generator=gen) * 2 - 1) * strength
    img = (img * f[0]).clamp(0, 1)
    gray = (0.299 * img[0] + 0.587 * img[1] + 0.114 * img[2])
    img = ((img - gray.mean()) * f[1] + gray.mean()).clamp(0, 1)
    gray = (0.299 * img[0] + 0.587 * img[1] + 0.114 * img[2]).unsqueeze(0)
    return ((img - gray) * f[2] + gray).clamp(0, 1)


def collate(items: list[dict]) -> dict:
    """Stack every tensor key; ``frame_id`` becomes a list."""
    out: dict = {"frame_id": [it["frame_id"] for it in items]}
    for key in items[0]:
        if key != "frame_id":
            out[key] = torch.stack([it[key] for it in items])
    return out


def to_device(batch: dict, device: torch.device) -> dict:
    """Move every tensor of a batch to ``device``."""
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in batch.items()}
