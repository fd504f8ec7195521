"""Writers of the synthetic benchmark in the exact official layouts (ISO's Occ-ScanNet loader,
``iso/data/OccScanNet/occscannet_dataset.py`` at hongxiaoy/ISO 12d30d2; MonoScene's NYU data,
``monoscene/data/NYU/preprocess.py`` at astra-vision/MonoScene f52bbb1).

Occ-ScanNet (ISO's layout and per-frame pickle keys)::

    train_subscenes.txt, val_subscenes.txt      lines gathered_data/sceneXXXX_00/NNNNN.pkl, 7/3 per scene
    gathered_data/<scene>/<frame>.pkl           img, depth_gt (absolute author paths), cam_pose, intrinsic,
                                                voxel_origin, target_1_4 (60,60,36), target_1_16 (15,15,9)
    posed_images/<scene>/<frame>.jpg|.png       RGB JPEG 640x480, 16-bit depth in millimetres

NYUv2 (MonoScene's ``nyu.zip`` plus its preprocessing)::

    NYUtrain/, NYUtest/   <name>.bin (SSCNet RLE, raw 36-class ids), <name>_color.jpg, <name>.png (bit-rotated)
    base/NYUtrain/, base/NYUtest/   <name>.pkl (cam_pose, voxel_origin, name, target_1_4, target_1_16)

Everything is a pure function of (format, scenes, views per scene, seed): every random draw comes from
``numpy.random.default_rng([seed, scene])``, the JPEG encoder settings are fixed and no file holds a
timestamp, so the same arguments give byte-identical files. A dataset is written into a temporary sibling
directory and renamed into place at the end, so an interrupted run leaves nothing half-written.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from occbench.datasets.formats import encode_depth_png_values, encode_sscnet_bin
from occbench.errors import UsageError
from occbench.io.outputs import atomic_write_text
from occbench.io.outputs import check_output_dir as check_writable_dir
from occbench.synth.layout import Camera, Scene, generate_scene, sample_cameras
from occbench.synth.raycast import render
from occbench.synth.voxelize import raw_fine_grid, targets_from_fine

#: bump when the generator's output changes (it is part of the default data's cache directory name)
SYNTH_VERSION: int = 3
FORMATS: tuple[str, ...] = ("occscannet", "nyuv2")
#: ScanNet-like pinhole intrinsics for the 640x480 synthetic Occ-ScanNet images (ScanNet depth camera)
OCCSCANNET_CAM_K: np.ndarray = np.array([[577.870605, 0.0, 319.5], [0.0, 577.870605, 239.5], [0.0, 0.0, 1.0]])
#: SSCNet's fixed NYU intrinsics (``matlab_code/volume_param.m``)
NYU_CAM_K: np.ndarray = np.array([[518.8579, 0.0, 320.0], [0.0, 518.8579, 240.0], [0.0, 0.0, 1.0]])
#: the absolute prefix the released Occ-ScanNet pickles carry in ``img`` / ``depth_gt``; readers must rebuild the path
AUTHOR_PREFIX: str = "/home/hongxiao.yu/projects/mmdetection3d/data/scannet/posed_images"
JPEG_QUALITY: int = 92
PNG_COMPRESS_LEVEL: int = 3
PICKLE_PROTOCOL: int = 4
#: ISO's frame filter (paper, "Occupancy Label Generation"): reject a view whose target is more than
#: 95 % unknown-or-empty or holds fewer than two semantic classes; we draw another camera instead
MAX_EMPTY_FRACTION: float = 0.95
MIN_SEMANTIC_CLASSES: int = 2
CAMERA_RETRIES: int = 12
INFO_FILE: str = "synth.json"


@dataclass(frozen=True)
class SynthConfig:
    """What determines a synthetic dataset (its files are a pure function of these fields)."""

    format: str
    scenes: int
    views_per_scene: int
    seed: int = 0

    def validate(self) -> None:
        """Raise :class:`UsageError` on an unknown format or a non-positive count."""
        problems = []
        if self.format not in FORMATS:
            problems.append(f"unknown synthetic format {self.format!r}; known: {', '.join(FORMATS)}")
        if self.scenes < 1:
            problems.append(f"--scenes must be >= 1, got {self.scenes}")
        if self.views_per_scene < 1:
            problems.append(f"--views-per-scene must be >= 1, got {self.views_per_scene}")
        if self.seed < 0:
            problems.append(f"--seed must be >= 0, got {self.seed}")
        if self.format == "occscannet" and self.scenes > 10000:
            problems.append("--scenes must be <= 10000 (scene ids have 4 digits)")
        if self.format == "nyuv2" and self.scenes * self.views_per_scene > 9999:
            problems.append("--scenes x --views-per-scene must be <= 9999 (NYU frame ids have 4 digits)")
        if problems:
            raise UsageError(problems)


@dataclass(frozen=True)
class SynthFrame:
    """One rendered and labelled view (world-order targets)."""

    rgb: np.ndarray  # (480, 640, 3) uint8
    depth: np.ndarray  # (480, 640) float32, metres (camera z)
    classes: np.ndarray  # (480, 640) uint8, SSC class of the surface seen at each pixel
    camera: Camera
    raw_fine: np.ndarray | None  # (240, 240, 144) uint8 raw NYU ids, world order (only when asked for)
    target_1_4: np.ndarray  # (60, 60, 36) uint8, world order
    target_1_16: np.ndarray  # (15, 15, 9) uint8, world order


@dataclass(frozen=True)
class SynthSummary:
    """What :func:`generate_dataset` wrote."""

    root: Path
    config: SynthConfig
    frames: dict[str, int]  # split -> frame count
    seconds: float


def _acceptable(target: np.ndarray) -> bool:
    n = target.size
    empty_or_unknown = int(np.count_nonzero((target == 0) | (target == 255)))
    present = np.unique(target[(target > 0) & (target < 255)])
    return empty_or_unknown <= MAX_EMPTY_FRACTION * n and present.size >= MIN_SEMANTIC_CLASSES


def scene_rng(seed: int, scene_index: int) -> np.random.Generator:
    """The random stream of one room: ``default_rng([seed, scene_index])``."""
    return np.random.default_rng([seed, scene_index])


def synth_scene_frames(seed: int, scene_index: int, n_views: int, cam_k: np.ndarray, *, keep_raw: bool = False
                       ) -> tuple[Scene, list[SynthFrame]]:
    """Generate one room and render/label ``n_views`` accepted views of it.

    ``keep_raw`` also returns each view's 0.02 m raw-id grid (needed for the NYU ``.bin``).
    """
    rng = scene_rng(seed, scene_index)
    scene, footprints = generate_scene(rng)
    frames: list[SynthFrame] = []
    for _ in range(n_views):
        for attempt in range(CAMERA_RETRIES):
            (cam,) = sample_cameras(rng, scene, footprints, 1, cam_k)
            fine = raw_fine_grid(scene, cam.voxel_origin, classes=True)
            t4, t16 = targets_from_fine(fine, mapped=True)
            if _acceptable(t4) or attempt == CAMERA_RETRIES - 1:
                break
        raw = raw_fine_grid(scene, cam.voxel_origin) if keep_raw else None
        rgb, depth, classes = render(scene, cam.cam_pose, cam_k, salt=seed * 100003 + scene_index)
        frames.append(SynthFrame(rgb, depth, classes, cam, raw, t4, t16))
    return scene, frames


def encode_jpeg(rgb: np.ndarray) -> bytes:
    """Baseline JPEG with fixed settings (quality, 4:2:0, no optimisation, no metadata): deterministic."""
    buf = io.BytesIO()
    Image.fromarray(rgb, mode="RGB").save(buf, format="JPEG", quality=JPEG_QUALITY, subsampling=2,
                                          optimize=False, progressive=False)
    return buf.getvalue()


def encode_png16(values: np.ndarray) -> bytes:
    """16-bit greyscale PNG (PIL mode ``I;16``) of a uint16 array, no metadata."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(values, dtype=np.uint16)).save(
        buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()


def depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres (rounded, clipped to 0..65535), as ScanNet's depth PNGs."""
    return np.clip(np.rint(np.asarray(depth_m, dtype=np.float64) * 1000.0), 0, 65535).astype(np.uint16)


def _write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)  # inside the temporary dataset directory: the final rename makes it atomic


# ------------------------------------------------------------------------------------------ Occ-ScanNet
def occscannet_scene_id(scene_index: int) -> str:
    """``scene0000_00`` style id of a room."""
    return f"scene{scene_index:04d}_00"


def occscannet_pickle(frame: SynthFrame, scene_id: str, frame_name: str) -> bytes:
    """The per-frame pickle with the keys ISO's loader reads, float64 camera arrays as ScanNet's text files."""
    intrinsic = np.eye(4)
    intrinsic[:3, :3] = frame.camera.cam_k
    obj = {
        "img": f"{AUTHOR_PREFIX}/{scene_id}/{frame_name}.jpg",
        "depth_gt": f"{AUTHOR_PREFIX}/{scene_id}/{frame_name}.png",
        "cam_pose": frame.camera.cam_pose.astype(np.float64),
        "intrinsic": intrinsic,
        "voxel_origin": frame.camera.voxel_origin.astype(np.float64),
        "target_1_4": np.ascontiguousarray(frame.target_1_4, dtype=np.uint8),
        "target_1_16": np.ascontiguousarray(frame.target_1_16, dtype=np.uint8),
    }
    return pickle.dumps(obj, protocol=PICKLE_PROTOCOL)


def split_views(rng: np.random.Generator, n_views: int, train_fraction: float = 0.7) -> np.ndarray:
    """Boolean (n_views,) "is train": a random ``round(0.7 n)`` of the views, as ISO's 7/3 per-scene split."""
    n_train = int(round(train_fraction * n_views))
    if n_views >= 2:
        n_train = min(max(n_train, 1), n_views - 1)  # both splits see every room, as ISO's lists
    is_train = np.zeros(n_views, dtype=bool)
    is_train[rng.permutation(n_views)[:n_train]] = True
    return is_train


def write_occscannet(root: Path, config: SynthConfig, progress: Callable[[int, int], None] | None = None
                     ) -> dict[str, int]:
    """Write a synthetic Occ-ScanNet into ``root`` (an empty directory); returns split -> frame count."""
    lines: dict[str, list[str]] = {"train": [], "val": []}
    total = config.scenes * config.views_per_scene
    done = 0
    for s in range(config.scenes):
        scene_id = occscannet_scene_id(s)
        _, frames = synth_scene_frames(config.seed, s, config.views_per_scene, OCCSCANNET_CAM_K)
        is_train = split_views(np.random.default_rng([config.seed, s, 1]), len(frames))
        for v, frame in enumerate(frames):
            name = f"{v:05d}"
            _write_bytes(root / "posed_images" / scene_id / f"{name}.jpg", encode_jpeg(frame.rgb))
            _write_bytes(root / "posed_images" / scene_id / f"{name}.png", encode_png16(depth_mm(frame.depth)))
            _write_bytes(root / "gathered_data" / scene_id / f"{name}.pkl", occscannet_pickle(frame, scene_id, name))
            lines["train" if is_train[v] else "val"].append(f"gathered_data/{scene_id}/{name}.pkl")
            done += 1
            if progress is not None:
                progress(done, total)
    for split, file in (("train", "train_subscenes.txt"), ("val", "val_subscenes.txt")):
        (root / file).write_text("".join(line + "\n" for line in lines[split]))
    return {split: len(v) for split, v in lines.items()}


# ----------------------------------------------------------------------------------------------- NYUv2
def nyu_pickle(frame: SynthFrame, name: str) -> bytes:
    """MonoScene's preprocessed pickle (``monoscene/data/NYU/preprocess.py``): float32 pose/origin, (X, Z, Y)
    targets."""
    obj = {
        "cam_pose": frame.camera.cam_pose.astype(np.float32),
        "voxel_origin": frame.camera.voxel_origin.astype(np.float32),
        "name": name,
        "target_1_4": np.ascontiguousarray(frame.target_1_4.transpose(0, 2, 1), dtype=np.uint8),
        "target_1_16": np.ascontiguousarray(frame.target_1_16.transpose(0, 2, 1), dtype=np.uint8),
    }
    return pickle.dumps(obj, protocol=PICKLE_PROTOCOL)


def nyu_split_of_scenes(seed: int, n_scenes: int, train_fraction: float = 2.0 / 3.0) -> np.ndarray:
    """Boolean (n_scenes,) "is train": a random ``round(2/3 n)`` of the rooms (all views of a room together)."""
    n_train = int(round(train_fraction * n_scenes))
    if n_scenes >= 2:
        n_train = min(max(n_train, 1), n_scenes - 1)
    is_train = np.zeros(n_scenes, dtype=bool)
    is_train[np.random.default_rng([seed, 2**31 - 1]).permutation(n_scenes)[:n_train]] = True
    return is_train


def write_nyuv2(root: Path, config: SynthConfig, progress: Callable[[int, int], None] | None = None
                ) -> dict[str, int]:
    """Write a synthetic NYUv2 (raw + preprocessed) into ``root``; returns split -> frame count."""
    is_train = nyu_split_of_scenes(config.seed, config.scenes)
    counts = {"train": 0, "test": 0}
    total = config.scenes * config.views_per_scene
    number = 0
    for s in range(config.scenes):
        _, frames = synth_scene_frames(config.seed, s, config.views_per_scene, NYU_CAM_K, keep_raw=True)
        split = "train" if is_train[s] else "test"
        sub = "NYUtrain" if is_train[s] else "NYUtest"
        for frame in frames:
            assert frame.raw_fine is not None
            number += 1
            name = f"NYU{number:04d}_0000"
            raw_stored = np.ascontiguousarray(frame.raw_fine.transpose(0, 2, 1))  # (X, Z, Y) = (240, 144, 240)
            _write_bytes(root / sub / f"{name}.bin",
                         encode_sscnet_bin(frame.camera.voxel_origin, frame.camera.cam_pose, raw_stored))
            _write_bytes(root / sub / f"{name}_color.jpg", encode_jpeg(frame.rgb))
            _write_bytes(root / sub / f"{name}.png", encode_png16(encode_depth_png_values(frame.depth)))
            _write_bytes(root / "base" / sub / f"{name}.pkl", nyu_pickle(frame, name))
            counts[split] += 1
            if progress is not None:
                progress(number, total)
    return counts


# ---------------------------------------------------------------------------------------------- driver
def check_output_dir(out: Path) -> None:
    """Raise :class:`UsageError` unless ``out`` is absent or an empty directory, in a place where files can
    be created (:func:`occbench.io.outputs.check_output_dir`)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"{out}: output exists and is not an empty directory; choose a new --out")
    check_writable_dir(out)


def generate_dataset(config: SynthConfig, out: str | Path,
                     progress: Callable[[int, int], None] | None = None) -> SynthSummary:
    """Generate the dataset of ``config`` into ``out`` (must not exist, or be an empty directory).

    Written into ``.<out>.tmp-<pid>`` beside ``out`` and renamed into place when complete.

    Raises:
        UsageError: bad config, or ``out`` exists and is not empty.
    """
    config.validate()
    out = Path(out)
    check_output_dir(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    start = time.perf_counter()
    try:
        writer = write_occscannet if config.format == "occscannet" else write_nyuv2
        frames = writer(tmp, config, progress)
        info = {"generator": "occbench.synth", "version": SYNTH_VERSION, "config": asdict(config),
                "frames": frames}
        atomic_write_text(tmp / INFO_FILE, json.dumps(info, indent=1, sort_keys=True) + "\n")
        if out.exists():
            out.rmdir()  # empty (checked above)
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return SynthSummary(out, config, frames, time.perf_counter() - start)


def read_info(root: str | Path) -> dict:
    """The ``synth.json`` of a generated dataset (config, version, frame counts)."""
    return json.loads((Path(root) / INFO_FILE).read_text())


__all__ = ["AUTHOR_PREFIX", "FORMATS", "NYU_CAM_K", "OCCSCANNET_CAM_K", "SYNTH_VERSION", "SynthConfig",
           "SynthFrame", "SynthSummary", "check_output_dir", "generate_dataset", "read_info",
           "synth_scene_frames"]
