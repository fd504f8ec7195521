"""Occ-ScanNet reader for the layout ISO's loader expects
(``iso/data/OccScanNet/occscannet_dataset.py``, hongxiaoy/ISO 12d30d2), also used by synth-occscannet.

Layout under ``root``::

    train_subscenes.txt, val_subscenes.txt          ISO's lists (one ``gathered_data/<scene>/<frame>.pkl`` a line)
    train_final.txt, test_final.txt, *_mini_final.txt   EmbodiedOcc's filtered lists, when present
    gathered_data/<scene>/<frame>.pkl               one pickle per frame (read with occbench.io.safe_pickle)
    posed_images/<scene>/<frame>.jpg | .png         RGB and 16-bit depth (mm)

The split spec is ``{"kind": "list_file", "file": "val_subscenes.txt", "head": 2007}`` (``head`` optional:
the first N lines, in file order, as ISO's ``OccScanNet_mini``). A frame id is the list line without
``gathered_data/`` and ``.pkl``, e.g. ``scene0000_00/00000``.

The ``img`` / ``depth_gt`` strings stored in each pickle are absolute paths on the authors' machine; they are
never opened: the paths are rebuilt from the frame id.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from occbench.datasets.base import DatasetReader, Frame
from occbench.datasets.cache import empty_frames
from occbench.datasets.nyuv2 import read_png_uint16, read_rgb_640x480
from occbench.errors import DataError, UsageError
from occbench.io.safe_io import read_regular
from occbench.io.safe_pickle import safe_load
from occbench.protocols import SplitSpec

TARGET_1_4_SHAPE: tuple[int, int, int] = (60, 60, 36)
TARGET_1_16_SHAPE: tuple[int, int, int] = (15, 15, 9)
#: keys of a frame pickle that occbench reads (``img`` and ``depth_gt`` are present but never opened)
REQUIRED_KEYS: tuple[str, ...] = ("cam_pose", "intrinsic", "voxel_origin", "target_1_4", "target_1_16")
#: a list line: ``gathered_data/<scene>/<frame>.pkl`` (scene and frame without slashes or leading dots)
_LINE_RE = re.compile(r"^gathered_data/([^/\\.][^/\\]*)/([^/\\.][^/\\]*)\.pkl$")
#: at most this many malformed lines are named in one error
_MAX_LISTED = 20
#: the largest split list read (the official train list, 45,755 lines, is 1.6 MB)
MAX_LIST_BYTES: int = 64 << 20
#: elements of a pose / intrinsic / origin given as nested lists rather than an array (an official one has
#: at most 16; nested lists sharing one row through the pickle memo could otherwise declare 10^9)
_MAX_LIST_ELEMENTS = 64


def parse_list_file(path: Path, head: int | None = None) -> list[str]:
    """Frame ids of an Occ-ScanNet list file, in file order (blank lines skipped; first ``head`` ids if set).

    Raises:
        DataError: missing file, or malformed lines (each named with its line number).
    """
    if not os.path.lexists(path):
        raise DataError(f"{path}: split list file not found")
    # a regular file of bounded size (a FIFO would hang, /dev/zero would be read without end)
    data = read_regular(path, str(path), DataError, max_bytes=MAX_LIST_BYTES,
                        what="split list")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: cannot read split list ({exc})") from None
    ids: list[str] = []
    bad: list[str] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        match = _LINE_RE.match(line)
        if match is None:
            bad.append(f"{path}:{number}: malformed line {line[:80]!r} "
                       "(expected gathered_data/<scene>/<frame>.pkl)")
            continue
        ids.append(f"{match.group(1)}/{match.group(2)}")
    if bad:
        extra = len(bad) - _MAX_LISTED
        raise DataError(bad[:_MAX_LISTED] + ([f"{path}: ... and {extra} more malformed lines"] if extra > 0 else []))
    return ids[:head] if head is not None else ids


def _check_frame_id(frame_id: str) -> tuple[str, str]:
    parts = frame_id.split("/")
    if len(parts) != 2 or not all(parts) or any(p.startswith(".") or "\\" in p for p in parts):
        raise DataError(f"{frame_id!r}: not an Occ-ScanNet frame id (expected <scene>/<frame>)")
    return parts[0], parts[1]


def _as_label_grid(problems: list[str], path: Path, key: str, value: Any,
                   shape: tuple[int, int, int]) -> np.ndarray | None:
    """Check a stored label grid: an integer array of ``shape`` with values in 0..255, returned as uint8."""
    if not isinstance(value, np.ndarray):
        problems.append(f"{path}: {key} is {type(value).__name__}, expected a numpy array")
        return None
    if value.shape != shape:
        problems.append(f"{path}: {key} has shape {value.shape}, expected {shape}")
        return None
    if value.dtype == np.uint8:
        return value
    if value.dtype.kind not in "iu":
        problems.append(f"{path}: {key} has dtype {value.dtype}, expected uint8 labels")
        return None
    if value.size and (int(value.min()) < 0 or int(value.max()) > 255):
        problems.append(f"{path}: {key} has values outside 0..255 ({int(value.min())}..{int(value.max())})")
        return None
    return value.astype(np.uint8)


def _small_nested(value: Any, depth: int = 0) -> int:
    """Scalars in a nested list / tuple, counted until it exceeds ``_MAX_LIST_ELEMENTS`` (then more than it
    is returned); deeper than 4 levels counts as too many. Bounds ``np.asarray`` of a pickled list."""
    if not isinstance(value, (list, tuple)):
        return 1
    if depth >= 4 or len(value) > _MAX_LIST_ELEMENTS:
        return _MAX_LIST_ELEMENTS + 1
    total = 0
    for item in value:
        total += _small_nested(item, depth + 1)
        if total > _MAX_LIST_ELEMENTS:
            break
    return total


def _as_float_matrix(problems: list[str], path: Path, key: str, value: Any, min_shape: tuple[int, ...],
                     exact: bool) -> np.ndarray | None:
    if isinstance(value, (list, tuple)) and _small_nested(value) > _MAX_LIST_ELEMENTS:
        problems.append(f"{path}: {key} is a list of more than {_MAX_LIST_ELEMENTS} numbers, expected a small "
                        "numeric array")
        return None
    try:
        arr = np.asarray(value) if isinstance(value, (np.ndarray, list, tuple)) else None
    except (ValueError, TypeError):  # ragged nested lists
        arr = None
    if arr is None or arr.dtype.kind not in "fiu":
        problems.append(f"{path}: {key} is not a numeric array")
        return None
    ok = arr.shape == min_shape if exact else (arr.ndim == len(min_shape)
                                               and all(a >= b for a, b in zip(arr.shape, min_shape)))
    if not ok:
        want = f"{min_shape}" if exact else f"at least {min_shape}"
        problems.append(f"{path}: {key} has shape {arr.shape}, expected {want}")
        return None
    if not np.all(np.isfinite(arr)):
        problems.append(f"{path}: {key} has non-finite values")
        return None
    return arr


class OccScanNetReader(DatasetReader):
    """Reads Occ-ScanNet (and synth-occscannet) in ISO's layout (see the module docstring)."""

    stored_grid = TARGET_1_4_SHAPE
    stored_axis_order = ("x", "y", "z")

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        self._memo: tuple[str, dict[str, Any]] | None = None

    # ------------------------------------------------------------------------------------------ listing
    def frame_ids(self, split: SplitSpec) -> list[str]:
        """The list file's frame ids in file order (first ``head`` when the spec sets it)."""
        spec = split.frames
        if spec.get("kind") != "list_file" or not isinstance(spec.get("file"), str):
            raise UsageError(f"split {split.name!r}: Occ-ScanNet reads only {{'kind': 'list_file', 'file': ...}}")
        if not self.root.is_dir():
            raise DataError(f"{self.root}: Occ-ScanNet root does not exist or is not a directory")
        head = spec.get("head")
        return parse_list_file(self.root / spec["file"], int(head) if head is not None else None)

    def pkl_path(self, frame_id: str) -> Path:
        """``<root>/gathered_data/<scene>/<frame>.pkl``."""
        scene, frame = _check_frame_id(frame_id)
        return self.root / "gathered_data" / scene / f"{frame}.pkl"

    def image_path(self, frame_id: str) -> Path:
        """``<root>/posed_images/<scene>/<frame>.jpg`` (rebuilt from the id, never the stored string)."""
        scene, frame = _check_frame_id(frame_id)
        return self.root / "posed_images" / scene / f"{frame}.jpg"

    def depth_path(self, frame_id: str) -> Path:
        """``<root>/posed_images/<scene>/<frame>.png`` (16-bit depth in mm)."""
        scene, frame = _check_frame_id(frame_id)
        return self.root / "posed_images" / scene / f"{frame}.png"

    def source_files(self, frame_id: str) -> list[Path]:
        """The frame's pickle."""
        return [self.pkl_path(frame_id)]

    # ------------------------------------------------------------------------------------------ loading
    def load_record(self, frame_id: str) -> dict[str, Any]:
        """The checked fields of one frame pickle: cam_pose (4,4) float32, cam_k_stored (3,3) float64,
        voxel_origin (3,) float64, target_1_4 (60,60,36) uint8, target_1_16 (15,15,9) uint8.

        Raises:
            DataError: missing pkl, unsafe or corrupt pickle, missing keys, wrong shapes or dtypes (all listed).
        """
        if self._memo is not None and self._memo[0] == frame_id:
            return self._memo[1]
        path = self.pkl_path(frame_id)
        if not path.is_file():
            raise DataError(f"{path}: frame {frame_id} listed but its pickle is missing")
        obj = safe_load(path)
        if not isinstance(obj, dict):
            raise DataError(f"{path}: expected a dict, found {type(obj).__name__}")
        missing = [k for k in REQUIRED_KEYS if k not in obj]
        if missing:
            raise DataError(f"{path}: missing keys {', '.join(missing)}")
        problems: list[str] = []
        t4 = _as_label_grid(problems, path, "target_1_4", obj["target_1_4"], TARGET_1_4_SHAPE)
        t16 = _as_label_grid(problems, path, "target_1_16", obj["target_1_16"], TARGET_1_16_SHAPE)
        pose = _as_float_matrix(problems, path, "cam_pose", obj["cam_pose"], (4, 4), exact=True)
        k = _as_float_matrix(problems, path, "intrinsic", obj["intrinsic"], (3, 3), exact=False)
        origin = _as_float_matrix(problems, path, "voxel_origin", obj["voxel_origin"], (3,), exact=True)
        if problems:
            raise DataError(problems)
        assert t4 is not None and t16 is not None and pose is not None and k is not None and origin is not None
        record = {"cam_pose": pose.astype(np.float32), "cam_k_stored": k[:3, :3].astype(np.float64),
                  "voxel_origin": origin.astype(np.float64), "target_1_4": t4, "target_1_16": t16}
        self._memo = (frame_id, record)
        return record

    def load_target(self, frame_id: str) -> np.ndarray:
        """Stored ``target_1_4`` (60, 60, 36) uint8, 255 kept (the protocol decides 255 -> 0)."""
        return self.load_record(frame_id)["target_1_4"]

    def load_target_1_16(self, frame_id: str) -> np.ndarray:
        """Stored ``target_1_16`` (15, 15, 9) uint8."""
        return self.load_record(frame_id)["target_1_16"]

    def load_frame(self, frame_id: str, *, with_image: bool = True) -> Frame:
        """The full frame: RGB resized to 640x480 with intrinsics rescaled (ISO); depth png / 1000 m.

        Image and depth are None when their files are absent. ``cam_k`` is the stored intrinsic when the
        image is not loaded (its resolution is then unknown).
        """
        record = self.load_record(frame_id)
        image, cam_k = None, record["cam_k_stored"].copy()
        if with_image:
            jpg = self.image_path(frame_id)
            if jpg.is_file():
                image, cam_k = read_rgb_640x480(jpg, cam_k)
        depth = None
        png = self.depth_path(frame_id)
        if png.is_file():
            # not bit-rotated, unlike NYU: ISO reads it with PIL 'I;16' and divides by 1000
            depth = read_png_uint16(png).astype(np.float32) / np.float32(1000.0)
        return Frame(frame_id=frame_id, scene_id=self.scene_of(frame_id), image=image, depth=depth, cam_k=cam_k,
                     cam_pose=record["cam_pose"], voxel_origin=record["voxel_origin"],
                     target=record["target_1_4"], target_1_16=record["target_1_16"])

    def empty_frames(self, frame_ids: Iterable[str], *, cache_dir: str | Path | None = None) -> list[str]:
        """Frames whose target has no occupied voxel once 255 is read as empty (ISO's 255 -> 0), in order.

        Such frames make ``geo_scal_loss`` NaN (ISO issue #10); training may skip them. Uses the
        ground-truth cache (:func:`occbench.datasets.cache.iter_targets`).
        """
        return empty_frames(self, list(frame_ids), cache_dir=cache_dir)


__all__ = ["OccScanNetReader", "REQUIRED_KEYS", "parse_list_file"]
