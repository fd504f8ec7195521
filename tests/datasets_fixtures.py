"""Writers of tiny official-format datasets for the dataset tests (NYUv2 raw, Occ-ScanNet ISO layout).

Everything is written with occbench's own encoders (occbench.datasets.formats) and plain pickle, exactly as
the official files are laid out (SSCNet / MonoScene NYUv2; ISO's Occ-ScanNet loader).
"""

from __future__ import annotations

import pickle
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
from PIL import Image

from occbench.datasets.formats import SSCNET_GRID, encode_depth_png_values, encode_sscnet_bin
from reference_data import REFERENCE_DIR

T = TypeVar("T")

REAL_NYU_ROOT = REFERENCE_DIR / "real-samples" / "nyuv2"
REAL_NYU_BIN = REAL_NYU_ROOT / "NYUtest" / "NYU0001_0000.bin"


def random_raw_labels(seed: int) -> np.ndarray:
    """A structured (240, 144, 240) raw-id volume: blocky regions of raw NYU ids 0..36 and 255."""
    rng = np.random.default_rng(seed)
    coarse = rng.choice(np.array([0, 0, 0, 255, 255, 1, 2, 3, 5, 6, 9, 16, 30, 36], np.uint8), size=(30, 18, 30))
    labels = np.repeat(np.repeat(np.repeat(coarse, 8, 0), 8, 1), 8, 2)
    noise = rng.random(SSCNET_GRID) < 0.05
    labels[noise] = rng.choice(np.array([0, 255, 4, 11], np.uint8), size=int(noise.sum()))
    return labels


def write_png16(path: Path, values: np.ndarray) -> None:
    """Write a 16-bit greyscale PNG (PIL mode I;16)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(values.astype(np.uint16)).save(path)


def write_nyu_raw_frame(root: Path, split_dir: str, name: str, labels_raw: np.ndarray, *,
                        origin: tuple[float, float, float] = (-1.5, 0.9, -0.05), pose: np.ndarray | None = None,
                        depth_m: np.ndarray | None = None, color: bool = True) -> Path:
    """Write ``<root>/<split_dir>/<name>.bin`` (+ ``.png`` bit-rotated depth, ``_color.jpg``)."""
    folder = root / split_dir
    folder.mkdir(parents=True, exist_ok=True)
    pose = np.eye(4, dtype=np.float32) if pose is None else pose
    path = folder / f"{name}.bin"
    path.write_bytes(encode_sscnet_bin(np.array(origin, np.float32), pose, labels_raw))
    if depth_m is not None:
        write_png16(folder / f"{name}.png", encode_depth_png_values(depth_m))
    if color:
        rgb = np.zeros((480, 640, 3), np.uint8)
        rgb[..., 0] = 200
        Image.fromarray(rgb).save(folder / f"{name}_color.jpg")
    return path


def occscannet_record(target: np.ndarray, *, seed: int = 0) -> dict:
    """An Occ-ScanNet frame pickle dict as ISO's gathered_data holds it (with author-machine paths)."""
    rng = np.random.default_rng(seed)
    t16 = target[::4, ::4, ::4].copy()
    k = np.array([[577.6, 0, 318.9, 0], [0, 578.7, 242.7, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float64)
    return {"img": "/home/hongxiao.yu/projects/mmdetection3d/data/scannet/posed_images/x/00000.jpg",
            "depth_gt": "/home/hongxiao.yu/projects/mmdetection3d/data/scannet/posed_images/x/00000.png",
            "cam_pose": np.eye(4) + rng.normal(0, 0.01, (4, 4)) * np.array([1, 1, 1, 0])[:, None],
            "intrinsic": k, "voxel_origin": np.array([0.5, 1.0, -0.1]),
            "target_1_4": target.astype(np.uint8), "target_1_16": t16.astype(np.uint8)}


def random_occ_target(seed: int, *, empty: bool = False) -> np.ndarray:
    """A (60, 60, 36) uint8 target with classes 0..11 and 255 (or only 0 and 255 when ``empty``)."""
    rng = np.random.default_rng(seed)
    values = np.array([0, 255], np.uint8) if empty else np.array([0, 0, 0, 255, 1, 2, 3, 5, 11], np.uint8)
    return rng.choice(values, size=(60, 60, 36)).astype(np.uint8)


def write_occscannet(root: Path, frames: dict[str, dict], lists: dict[str, list[str]], *,
                     media: bool = True, image_size: tuple[int, int] = (1296, 968)) -> None:
    """Write gathered_data pickles, the list files and (optionally) posed_images jpg + depth png."""
    for fid, record in frames.items():
        scene, frame = fid.split("/")
        pkl = root / "gathered_data" / scene / f"{frame}.pkl"
        pkl.parent.mkdir(parents=True, exist_ok=True)
        pkl.write_bytes(pickle.dumps(record, protocol=4))
        if media:
            img_dir = root / "posed_images" / scene
            img_dir.mkdir(parents=True, exist_ok=True)
            Image.fromarray(np.full((image_size[1], image_size[0], 3), 90, np.uint8)).save(img_dir / f"{frame}.jpg")
            depth_mm = np.full((480, 640), 2500, np.uint16)
            depth_mm[:10] = 0
            write_png16(img_dir / f"{frame}.png", depth_mm)
    for name, ids in lists.items():
        (root / name).write_text("".join(f"gathered_data/{fid}.pkl\n" for fid in ids))


def call_within(call: Callable[[], T], fifo: Path, seconds: float = 20.0) -> T:
    """``call()``, failing (not hanging) when it blocks on ``fifo``: a writer is then opened to release it."""
    import os
    import threading

    import pytest

    out: list[T] = []
    worker = threading.Thread(target=lambda: out.append(call()), daemon=True)
    worker.start()
    worker.join(seconds)
    if worker.is_alive():
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))  # the blocked reader sees EOF
        worker.join(seconds)
        pytest.fail(f"blocked reading the FIFO {fifo}")
    return out[0]
