"""NYUv2 reader for the two official layouts, and the MonoScene preprocessing (``occbench data prepare nyuv2``).

Layouts under ``root`` (SSCNet ``matlab_code/perpareNYUdata.m``; MonoScene ``monoscene/data/NYU/preprocess.py``
at f52bbb1), either or both:

- raw SSCNet/MonoScene ``nyu.zip``: ``NYUtrain/`` and ``NYUtest/`` with ``<name>.bin`` (RLE labels, origin,
  pose), ``<name>.png`` (bit-rotated depth) and ``<name>_color.jpg`` (640x480 RGB);
- MonoScene-preprocessed: ``base/NYUtrain/<name>.pkl`` and ``base/NYUtest/<name>.pkl`` (keys ``cam_pose``,
  ``voxel_origin``, ``name``, ``target_1_4`` (60, 36, 60) uint8, ``target_1_16`` (15, 9, 15) uint8).

A root holding both (``base/`` next to ``NYUtrain/`` and ``NYUtest/``, which is what
``occbench data prepare nyuv2 --raw R --out R`` produces) is the usual setup: targets come from the pickles,
images and depth from the raw folders. When the raw images live elsewhere, pass ``raw_root``.

The split spec is ``{"kind": "directory", "dir": "NYUtest"}``: frame ids are the sorted stems of
``base/NYUtest/*.pkl`` and ``NYUtest/*.bin`` (their union; a frame's pickle wins over its ``.bin``).
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from occbench.datasets.base import DatasetReader, Frame
from occbench.datasets.cache import empty_frames
from occbench.datasets.formats import (
    SSCNET_BIN_MAX_BYTES,
    decode_depth_png_values,
    decode_sscnet_bin_mapped,
    downsample_labels,
)
from occbench.errors import DataError, UsageError, printable
from occbench.io.outputs import atomic_write_bytes
from occbench.io.safe_io import os_reason, read_regular, require_regular
from occbench.io.safe_pickle import safe_load
from occbench.labels import nyu36_to_11_table
from occbench.protocols import SplitSpec

#: fixed NYU intrinsics for the native 640x480 image (SSCNet ``matlab_code/volume_param.m``)
NYU_CAM_K: np.ndarray = np.array([[518.8579, 0.0, 320.0], [0.0, 518.8579, 240.0], [0.0, 0.0, 1.0]])
IMAGE_WIDTH, IMAGE_HEIGHT = 640, 480
TARGET_1_4_SHAPE: tuple[int, int, int] = (60, 36, 60)
TARGET_1_16_SHAPE: tuple[int, int, int] = (15, 9, 15)
#: the split folders of the official layout
SPLIT_DIRS: tuple[str, ...] = ("NYUtrain", "NYUtest")
#: the keys MonoScene's preprocess.py writes, and nothing else
PKL_KEYS: tuple[str, ...] = ("cam_pose", "voxel_origin", "name", "target_1_4", "target_1_16")


@dataclass(frozen=True)
class NYUFrameTargets:
    """What a raw ``.bin`` or a preprocessed ``.pkl`` gives for one frame."""

    cam_pose: np.ndarray  # (4, 4) float32 camera->world
    voxel_origin: np.ndarray  # (3,) float32
    target_1_4: np.ndarray  # (60, 36, 60) uint8, 12 SSC ids and 255
    target_1_16: np.ndarray  # (15, 9, 15) uint8


def targets_from_bin(path: Path) -> NYUFrameTargets:
    """Decode a raw ``.bin`` and apply MonoScene's preprocessing: 36->11 map, then x4 and x16 block rule.

    As ``monoscene/data/NYU/preprocess.py``: labels are mapped with ``seg_class_map`` (255 kept) on the
    240x144x240 grid, then downsampled with ``_downsample_label``.
    """
    # a regular file no larger than the largest valid .bin (one run per voxel), checked before it is read:
    # a FIFO would hang, /dev/zero or a sparse multi-GB file would be read whole
    data = read_regular(path, str(path), DataError, max_bytes=SSCNET_BIN_MAX_BYTES, what="SSCNet .bin")
    origin, pose, mapped = decode_sscnet_bin_mapped(data, str(path), nyu36_to_11_table())
    _check_finite(path, "voxel_origin", origin)
    _check_finite(path, "cam_pose", pose)
    return NYUFrameTargets(pose, origin, downsample_labels(mapped, 4), downsample_labels(mapped, 16))


def _check_finite(path: Path, key: str, value: np.ndarray) -> None:
    """DataError when a pose or origin holds NaN or infinity (it would place the grid nowhere)."""
    if not np.all(np.isfinite(value)):
        raise DataError(f"{path}: {key} has non-finite values")


def _check_array(problems: list[str], path: Path, key: str, value: Any, shape: tuple[int, ...],
                 dtypes: tuple[str, ...]) -> None:
    if not isinstance(value, np.ndarray):
        problems.append(f"{path}: {key} is {type(value).__name__}, expected a numpy array")
    elif value.shape != shape:
        problems.append(f"{path}: {key} has shape {value.shape}, expected {shape}")
    elif value.dtype.name not in dtypes:
        problems.append(f"{path}: {key} has dtype {value.dtype}, expected {' or '.join(dtypes)}")


def targets_from_pkl(path: Path) -> NYUFrameTargets:
    """Read a MonoScene-preprocessed pickle (through :mod:`occbench.io.safe_pickle`) and check its fields.

    Raises:
        DataError: unreadable or unsafe pickle, not a dict, missing keys, wrong shapes or dtypes.
    """
    obj = safe_load(path)
    if not isinstance(obj, dict):
        raise DataError(f"{path}: expected a dict, found {type(obj).__name__}")
    missing = [k for k in ("cam_pose", "voxel_origin", "target_1_4", "target_1_16") if k not in obj]
    if missing:
        raise DataError(f"{path}: missing keys {', '.join(missing)}")
    problems: list[str] = []
    _check_array(problems, path, "target_1_4", obj["target_1_4"], TARGET_1_4_SHAPE, ("uint8",))
    _check_array(problems, path, "target_1_16", obj["target_1_16"], TARGET_1_16_SHAPE, ("uint8",))
    _check_array(problems, path, "cam_pose", obj["cam_pose"], (4, 4), ("float32", "float64"))
    _check_array(problems, path, "voxel_origin", obj["voxel_origin"], (3,), ("float32", "float64"))
    for key in ("cam_pose", "voxel_origin"):
        if not problems and not np.all(np.isfinite(obj[key])):
            problems.append(f"{path}: {key} has non-finite values")
    if problems:
        raise DataError(problems)
    return NYUFrameTargets(obj["cam_pose"].astype(np.float32), obj["voxel_origin"].astype(np.float32),
                           obj["target_1_4"], obj["target_1_16"])


def _utf8(name: str) -> bool:
    """False for a name holding undecodable bytes of a non-UTF-8 file name (surrogate escapes)."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _check_frame_id(frame_id: str) -> None:
    if not frame_id or "/" in frame_id or "\\" in frame_id or frame_id.startswith(".") or not _utf8(frame_id):
        raise DataError(f"{frame_id!r}: not a NYUv2 frame id (expected a file stem like NYU0003_0000)")


class NYUv2Reader(DatasetReader):
    """Reads NYUv2 in the raw and/or MonoScene-preprocessed layout (see the module docstring).

    Args:
        root: the dataset root (raw layout, preprocessed layout, or both).
        raw_root: where ``NYUtrain/`` and ``NYUtest/`` with the images and depth are, when not under ``root``.
    """

    stored_grid = TARGET_1_4_SHAPE
    stored_axis_order = ("x", "z", "y")

    def __init__(self, root: str | Path, raw_root: str | Path | None = None) -> None:
        super().__init__(root)
        self.raw_root = Path(raw_root) if raw_root is not None else self.root
        self._split_dirs: list[str] = list(SPLIT_DIRS)
        # the last decoded .bin: load_target then load_frame of the same frame decodes once
        self._memo: tuple[str, NYUFrameTargets] | None = None

    # ------------------------------------------------------------------------------------------ listing
    def frame_ids(self, split: SplitSpec) -> list[str]:
        """Sorted stems of ``base/<dir>/*.pkl`` and ``<dir>/*.bin`` (their union).

        Raises:
            DataError: also when a listed stem is a frame of another split folder too: a frame is looked up by
            its id alone (the first split folder that holds it), so it could be scored against the other
            split's file (the official data has no id in two splits).
        """
        spec = split.frames
        if spec.get("kind") != "directory" or not isinstance(spec.get("dir"), str):
            raise UsageError(f"split {split.name!r}: NYUv2 reads only {{'kind': 'directory', 'dir': ...}} specs")
        sub = spec["dir"]
        if sub not in self._split_dirs:
            self._split_dirs.append(sub)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: NYUv2 root does not exist or is not a directory")
        pkl_dir, bin_dir = self.root / "base" / sub, self.raw_root / sub
        if not pkl_dir.is_dir() and not bin_dir.is_dir():
            raise DataError(f"{self.root}: split {split.name!r} not found: neither {pkl_dir} nor {bin_dir} exists")
        files = list(pkl_dir.glob("*.pkl")) if pkl_dir.is_dir() else []
        if bin_dir.is_dir():
            files += bin_dir.glob("*.bin")
        bad = [p for p in files if not _utf8(p.name)]
        if bad:
            raise DataError([f"{printable(p)}: file name is not valid UTF-8 (cannot be a frame id)" for p in bad])
        stems = {p.stem for p in files}
        for other in self._split_dirs:
            if other == sub:
                continue
            shared = sorted(stems & self._stems_in(other))
            if shared:
                raise DataError(f"{self.root}: {len(shared)} frames of split {split.name!r} ({sub}) are also in "
                                f"{other} (first: {', '.join(shared[:3])}); a frame id must name one file")
        return sorted(stems)

    def _stems_in(self, sub: str) -> set[str]:
        """The frame ids that split folder ``sub`` holds in either layout (empty when it is absent)."""
        stems: set[str] = set()
        for folder, pattern in ((self.root / "base" / sub, "*.pkl"), (self.raw_root / sub, "*.bin")):
            if folder.is_dir():
                stems.update(p.stem for p in folder.glob(pattern))
        return stems

    def _find(self, frame_id: str, suffix: str, *, base: bool, strict: bool = False) -> Path | None:
        """The first ``<split>/<frame_id><suffix>`` that is a file; ``strict``: DataError on a directory, FIFO,
        device or dangling symlink of that name (a target file is never silently passed over)."""
        _check_frame_id(frame_id)
        top = self.root / "base" if base else self.raw_root
        for sub in self._split_dirs:
            path = top / sub / f"{frame_id}{suffix}"
            if path.is_file():
                return path
            if strict and os.path.lexists(path):
                require_regular(path, str(path), DataError)  # raises, saying what it is
        return None

    def target_source(self, frame_id: str) -> Path:
        """The file the frame's target is read from: its ``.pkl`` if present, else its ``.bin``.

        Raises:
            DataError: neither exists, or one of them is something other than a file.
        """
        path = self._find(frame_id, ".pkl", base=True, strict=True) or self._find(frame_id, ".bin", base=False,
                                                                                  strict=True)
        if path is None:
            dirs = ", ".join(self._split_dirs)
            raise DataError(f"{self.root}: frame {frame_id}: no base/<split>/{frame_id}.pkl nor "
                            f"<split>/{frame_id}.bin (splits searched: {dirs})")
        return path

    def source_files(self, frame_id: str) -> list[Path]:
        """The one file the frame's target comes from (``.pkl`` or ``.bin``)."""
        return [self.target_source(frame_id)]

    def image_path(self, frame_id: str) -> Path | None:
        """``<split>/<name>_color.jpg`` under the raw root, or None when absent."""
        return self._find(frame_id, "_color.jpg", base=False)

    def depth_path(self, frame_id: str) -> Path | None:
        """``<split>/<name>.png`` (bit-rotated depth) under the raw root, or None when absent."""
        return self._find(frame_id, ".png", base=False)

    # ------------------------------------------------------------------------------------------ loading
    def load_targets(self, frame_id: str) -> NYUFrameTargets:
        """Pose, origin and both targets of one frame (from the ``.pkl``, else computed from the ``.bin``)."""
        if self._memo is not None and self._memo[0] == frame_id:
            return self._memo[1]
        path = self.target_source(frame_id)
        targets = targets_from_pkl(path) if path.suffix == ".pkl" else targets_from_bin(path)
        self._memo = (frame_id, targets)
        return targets

    def load_target(self, frame_id: str) -> np.ndarray:
        """Stored ``target_1_4`` (60, 36, 60) uint8, 255 kept (raw ``.bin``: mapped and x4-downsampled)."""
        return self.load_targets(frame_id).target_1_4

    def empty_frames(self, frame_ids: Iterable[str], *, cache_dir: str | Path | None = None) -> list[str]:
        """Frames whose target has no voxel of a class 1..11 (see :func:`occbench.datasets.cache.empty_frames`)."""
        return empty_frames(self, list(frame_ids), cache_dir=cache_dir)

    def load_target_1_16(self, frame_id: str) -> np.ndarray:
        """Stored ``target_1_16`` (15, 9, 15) uint8."""
        return self.load_targets(frame_id).target_1_16

    def load_frame(self, frame_id: str, *, with_image: bool = True) -> Frame:
        """The full frame; image and depth are None when their files are absent."""
        targets = self.load_targets(frame_id)
        image = None
        cam_k = NYU_CAM_K.copy()
        if with_image:
            jpg = self.image_path(frame_id)
            if jpg is not None:
                image, cam_k = read_rgb_640x480(jpg, cam_k)
        depth = None
        png = self.depth_path(frame_id)
        if png is not None:
            depth = read_rotated_depth_png(png)
        return Frame(frame_id=frame_id, scene_id=self.scene_of(frame_id), image=image, depth=depth, cam_k=cam_k,
                     cam_pose=targets.cam_pose, voxel_origin=targets.voxel_origin, target=targets.target_1_4,
                     target_1_16=targets.target_1_16)


# ------------------------------------------------------------------------------------------ image helpers
def read_rgb_640x480(path: Path, cam_k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Read an RGB image as (480, 640, 3) uint8; a different size is resized and ``cam_k`` rescaled.

    Rescaling as ISO's loader: ``fx, cx *= 640 / W``; ``fy, cy *= 480 / H``
    (``iso/data/OccScanNet/occscannet_dataset.py``, hongxiaoy/ISO 12d30d2). The resize is
    PIL's bilinear filter; ISO uses cv2's ``INTER_LINEAR``, so resized pixel values can differ slightly
    (PIL low-pass filters when shrinking). Native 640x480 images are returned unchanged.
    """
    from PIL import Image

    try:
        with Image.open(path) as im:
            im = im.convert("RGB")
            width, height = im.size
            if (width, height) != (IMAGE_WIDTH, IMAGE_HEIGHT):
                im = im.resize((IMAGE_WIDTH, IMAGE_HEIGHT), Image.BILINEAR)
            rgb = np.asarray(im, dtype=np.uint8).copy()
    except OSError as exc:
        raise DataError(f"{path}: not a readable image ({exc})") from None
    k = np.array(cam_k, dtype=np.float64)
    k[0, 0] *= IMAGE_WIDTH / width
    k[0, 2] *= IMAGE_WIDTH / width
    k[1, 1] *= IMAGE_HEIGHT / height
    k[1, 2] *= IMAGE_HEIGHT / height
    return rgb, k


def read_png_uint16(path: Path) -> np.ndarray:
    """A 16-bit PNG's raw values as uint16 (PIL mode ``I;16`` or ``I``)."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            if im.mode not in ("I;16", "I;16B", "I;16L", "I", "L"):
                raise DataError(f"{path}: depth png has mode {im.mode}, expected 16-bit grey")
            values = np.asarray(im)
    except OSError as exc:
        raise DataError(f"{path}: not a readable png ({exc})") from None
    if values.ndim != 2:
        raise DataError(f"{path}: depth png has shape {values.shape}, expected (H, W)")
    return values.astype(np.uint16)


def read_rotated_depth_png(path: Path) -> np.ndarray:
    """SSCNet depth png -> (H, W) float32 metres (SSCNet ``readDepth.m``'s bit rotation; 0 = no reading)."""
    return decode_depth_png_values(read_png_uint16(path))


# --------------------------------------------------------------------------------------------- prepare
@dataclass
class PrepareSummary:
    """What :func:`prepare_nyuv2` did, per split folder."""

    written: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)


def monoscene_pickle(name: str, targets: NYUFrameTargets) -> bytes:
    """The MonoScene preprocessed pickle of one frame: exactly its keys, dtypes and values.

    ``{"cam_pose": float32 (4,4), "voxel_origin": float32 (3,), "name": str, "target_1_4": uint8 (60,36,60),
    "target_1_16": uint8 (15,9,15)}``, pickled with the highest protocol as ``preprocess.py`` does.
    """
    data = {"cam_pose": targets.cam_pose.astype(np.float32), "voxel_origin": targets.voxel_origin.astype(np.float32),
            "name": name, "target_1_4": targets.target_1_4.astype(np.uint8),
            "target_1_16": targets.target_1_16.astype(np.uint8)}
    return pickle.dumps(data, protocol=pickle.HIGHEST_PROTOCOL)


def prepare_nyuv2(raw_root: str | Path, out_root: str | Path, *, overwrite: bool = False,
                  splits: tuple[str, ...] = SPLIT_DIRS,
                  on_frame: Callable[[], None] | None = None) -> PrepareSummary:
    """Write ``<out_root>/base/NYU{train,test}/<name>.pkl`` from the raw ``.bin`` files, as MonoScene's
    ``preprocess.py`` (same keys, dtypes and values), each file atomically.

    Existing pickles are skipped, as the original does, unless ``overwrite``. ``on_frame`` is called once per
    ``.bin`` (the CLI's progress bar).

    Raises:
        DataError: the raw root or all its split folders are missing, or a ``.bin`` is malformed (all
            malformed files are listed; the good ones are still written).
    """
    raw, out = Path(raw_root), Path(out_root)
    if not raw.is_dir():
        raise DataError(f"{raw}: raw NYUv2 root does not exist or is not a directory")
    present = [s for s in splits if (raw / s).is_dir()]
    if not present:
        raise DataError(f"{raw}: no {' or '.join(splits)} folder with .bin files")
    summary = PrepareSummary()
    problems: list[str] = []
    for sub in present:
        summary.written[sub] = summary.skipped[sub] = 0
        folder = out / "base" / sub
        if os.path.lexists(folder) and not folder.is_dir():
            problems.append(f"{folder}: exists and is not a directory; no pickle of {sub} written")
            continue
        for bin_path in sorted((raw / sub).glob("*.bin")):
            if on_frame is not None:
                on_frame()
            target = folder / f"{bin_path.stem}.pkl"
            if target.exists() and not target.is_file():
                # neither skipped as if it were the pickle nor replaced: someone else's folder or device
                problems.append(f"{target}: exists and is not a regular file; remove it to write the pickle")
                continue
            if target.exists() and not overwrite:
                summary.skipped[sub] += 1
                continue
            try:
                targets = targets_from_bin(bin_path)
            except DataError as exc:
                problems.extend(exc.problems)
                continue
            try:
                atomic_write_bytes(target, monoscene_pickle(bin_path.stem, targets))
            except OSError as exc:
                problems.append(f"{target}: cannot write ({os_reason(exc)})")
                continue
            summary.written[sub] += 1
    if problems:
        raise DataError(problems)
    return summary


__all__ = ["NYU_CAM_K", "NYUFrameTargets", "NYUv2Reader", "PKL_KEYS", "PrepareSummary", "monoscene_pickle",
           "prepare_nyuv2", "read_rgb_640x480", "read_rotated_depth_png", "targets_from_bin", "targets_from_pkl"]
