"""Side-by-side PNG of one frame of a dataset root: image | depth | label volume from the camera | top view.

The label panels are drawn from the *stored* target read through the dataset's reader, so the picture
shows what an evaluator sees: the camera view ray-marches the 0.08 m label volume (first voxel of class
1..11 along each pixel ray, 0.02 m steps, shaded by depth) and the top view shows, per (x, y) column,
the highest occupied class below the ceiling (ceiling-only columns grey, unknown-only columns dark),
with the camera position and heading marked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit
from PIL import Image, ImageDraw

from occbench.datasets import open_dataset
from occbench.datasets.base import DatasetReader
from occbench.errors import DataError
from occbench.geometry import VOXEL_SIZE, stored_to_world
from occbench.io.outputs import atomic_write_bytes
from occbench.labels import CLASS_COLORS

PANEL_W, PANEL_H = 320, 240


def _palette() -> np.ndarray:
    pal = np.zeros((256, 3), dtype=np.uint8)
    for c, rgb in CLASS_COLORS.items():
        pal[c] = rgb
    return pal


@njit(cache=True, nogil=True)
def _march(target: np.ndarray, origin: np.ndarray, c2w: np.ndarray, fx: float, fy: float, cx: float, cy: float,
           width: int, height: int, scale: float, step: float, max_t: float,
           out_cls: np.ndarray, out_t: np.ndarray) -> None:  # pragma: no cover - jit
    nx, ny, nz = target.shape
    for v in range(height):
        for u in range(width):
            dcx = ((u + 0.5) * scale - 0.5 - cx) / fx
            dcy = ((v + 0.5) * scale - 0.5 - cy) / fy
            d0 = c2w[0, 0] * dcx + c2w[0, 1] * dcy + c2w[0, 2]
            d1 = c2w[1, 0] * dcx + c2w[1, 1] * dcy + c2w[1, 2]
            d2 = c2w[2, 0] * dcx + c2w[2, 1] * dcy + c2w[2, 2]
            out_cls[v, u] = 0
            out_t[v, u] = 0.0
            t = step
            while t < max_t:
                i = int(np.floor((c2w[0, 3] + t * d0 - origin[0]) / 0.08))
                j = int(np.floor((c2w[1, 3] + t * d1 - origin[1]) / 0.08))
                k = int(np.floor((c2w[2, 3] + t * d2 - origin[2]) / 0.08))
                if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                    c = target[i, j, k]
                    if 0 < c < 255:
                        out_cls[v, u] = c
                        out_t[v, u] = t
                        break
                t += step


def camera_label_view(target_world: np.ndarray, voxel_origin: np.ndarray, cam_pose: np.ndarray,
                      cam_k: np.ndarray, image_size: tuple[int, int] = (640, 480),
                      panel: tuple[int, int] = (PANEL_W, PANEL_H)) -> tuple[np.ndarray, np.ndarray]:
    """(class map, z-depth) of the label volume seen from the camera, at ``panel`` resolution."""
    scale = image_size[0] / panel[0]
    k = np.asarray(cam_k, dtype=np.float64)
    cls = np.zeros((panel[1], panel[0]), dtype=np.uint8)
    depth = np.zeros((panel[1], panel[0]), dtype=np.float64)
    _march(np.ascontiguousarray(target_world, dtype=np.uint8), np.asarray(voxel_origin, dtype=np.float64),
           np.asarray(cam_pose, dtype=np.float64), float(k[0, 0]), float(k[1, 1]), float(k[0, 2]),
           float(k[1, 2]), panel[0], panel[1], scale, 0.02, 12.0, cls, depth)
    return cls, depth


def _top_view(target_world: np.ndarray, voxel_origin: np.ndarray, cam_pose: np.ndarray) -> Image.Image:
    pal = _palette()
    nx, ny, nz = target_world.shape
    occupied = (target_world > 0) & (target_world < 255) & (target_world != 1)
    top_k = np.where(occupied.any(axis=2), nz - 1 - np.argmax(occupied[:, :, ::-1], axis=2), -1)
    cls = np.take_along_axis(target_world, np.clip(top_k, 0, nz - 1)[:, :, None], axis=2)[:, :, 0]
    rgb = pal[cls].copy()
    ceiling_only = (top_k < 0) & (target_world == 1).any(axis=2)
    unknown = (top_k < 0) & ~ceiling_only & (target_world == 255).all(axis=2)
    rgb[top_k < 0] = (235, 235, 235)
    rgb[ceiling_only] = (200, 200, 200)
    rgb[unknown] = (60, 60, 60)
    # image rows = +y going up, columns = +x
    img = Image.fromarray(np.ascontiguousarray(np.transpose(rgb, (1, 0, 2))[::-1]), "RGB").resize(
        (PANEL_H, PANEL_H), Image.NEAREST)
    draw = ImageDraw.Draw(img)
    s = PANEL_H / nx
    cam = np.asarray(cam_pose, dtype=np.float64)
    px = (cam[0, 3] - voxel_origin[0]) / VOXEL_SIZE * s
    py = PANEL_H - (cam[1, 3] - voxel_origin[1]) / VOXEL_SIZE * s
    fwd = cam[:3, 2]
    draw.ellipse([px - 4, py - 4, px + 4, py + 4], outline=(0, 0, 0), fill=(255, 0, 0))
    draw.line([px, py, px + 30 * fwd[0], py - 30 * fwd[1]], fill=(0, 0, 0), width=2)
    return img


def render_frame(reader: DatasetReader, frame_id: str) -> Image.Image:
    """The four panels of one frame as a PIL image (see the module docstring)."""
    frame = reader.load_frame(frame_id)
    target_world = np.ascontiguousarray(stored_to_world(frame.target, reader.stored_axis_order))
    panels: list[Image.Image] = []
    blank = Image.new("RGB", (PANEL_W, PANEL_H), (0, 0, 0))
    panels.append(Image.fromarray(frame.image).resize((PANEL_W, PANEL_H), Image.BILINEAR)
                  if frame.image is not None else blank)
    if frame.depth is not None:
        import matplotlib

        d = np.asarray(frame.depth, dtype=np.float64)
        valid = d > 0
        dmax = float(d[valid].max()) if valid.any() else 1.0
        colour = (matplotlib.colormaps["turbo"](np.clip(d / max(dmax, 1e-6), 0, 1))[:, :, :3] * 255).astype(np.uint8)
        colour[~valid] = 0
        panels.append(Image.fromarray(colour).resize((PANEL_W, PANEL_H), Image.NEAREST))
    else:
        panels.append(blank)
    cls, t = camera_label_view(target_world, np.asarray(frame.voxel_origin), frame.cam_pose, frame.cam_k)
    shade = np.where(t > 0, np.clip(1.15 - 0.08 * t, 0.45, 1.0), 1.0)
    rgb = (_palette()[cls].astype(np.float64) * shade[:, :, None])
    rgb[cls == 0] = (255, 255, 255)
    panels.append(Image.fromarray(rgb.astype(np.uint8)))
    panels.append(_top_view(target_world, np.asarray(frame.voxel_origin, dtype=np.float64), frame.cam_pose))
    width = sum(p.width for p in panels) + 4 * (len(panels) - 1)
    canvas = Image.new("RGB", (width, PANEL_H + 16), (255, 255, 255))
    x = 0
    draw = ImageDraw.Draw(canvas)
    for p, title in zip(panels, ("image", "depth", "labels (camera view)", "labels (top view)")):
        canvas.paste(p, (x, 16))
        draw.text((x + 2, 2), title, fill=(0, 0, 0))
        x += p.width + 4
    draw.text((width - 8 * len(frame_id) - 4, 2), frame_id, fill=(0, 0, 0))
    return canvas


def detect_dataset(root: str | Path) -> str:
    """``synth-occscannet``-style layout (``train_subscenes.txt``) -> ``occscannet``; NYU folders -> ``nyuv2``."""
    root = Path(root)
    if (root / "train_subscenes.txt").is_file() or (root / "val_subscenes.txt").is_file():
        return "occscannet"
    if any((root / d).is_dir() for d in ("NYUtrain", "NYUtest", "base")):
        return "nyuv2"
    raise DataError(f"{root}: neither an Occ-ScanNet layout (train_subscenes.txt) nor a NYUv2 one (NYUtrain/)")


def preview_frame_png(root: str | Path, frame_id: str, out_png: str | Path) -> Path:
    """Write the side-by-side PNG of ``frame_id`` of the dataset at ``root`` to ``out_png`` (atomically)."""
    reader = open_dataset(detect_dataset(root), root)
    import io

    buf = io.BytesIO()
    render_frame(reader, frame_id).save(buf, format="PNG")
    out = Path(out_png)
    atomic_write_bytes(out, buf.getvalue())
    return out
