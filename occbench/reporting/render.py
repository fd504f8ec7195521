"""Voxel renders: input image, prediction and ground truth side by side, in the ISO paper's class colours.

The 3D views are drawn by isometric splatting (no matplotlib 3D, which takes minutes on 60x60x36 grids):

1. the grid is put into world order (X, Y, Z-up) with the protocol's ``axis_order``;
2. only occupied voxels (classes 1..11; 0 empty and 255 unknown are not drawn) with at least one free
   neighbour on a side facing the viewer are kept (the others cannot be seen);
3. an orthographic camera with azimuth ``a`` and elevation ``e`` (looking down) has forward
   ``f = (cos e cos a, cos e sin a, -sin e)``, right ``r = (sin a, -cos a, 0)`` and up ``u = r x f``; a voxel
   centre ``p`` lands at pixel ``(s * p.r, -s * p.u)`` with depth ``p.f``;
4. every voxel stamps the same pre-rasterised cube sprite (three shaded faces with darkened edges, found by
   a ray-box test per sprite pixel); a z-buffer (sort by pixel, then depth) keeps the nearest surface.

The viewpoint is *camera-facing*: the azimuth is the horizontal direction the frame's camera looks in
(``cam_pose @ [0, 0, 1]``), so the view is seen from behind and above the camera, as in the papers' figures.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from occbench.datasets import dataset_info, open_dataset, resolve_root
from occbench.errors import DataError, SubmissionError, UsageError
from occbench.evaluation.choose import guess_dataset
from occbench.labels import CLASS_COLORS, CLASS_NAMES
from occbench.protocols import load_protocol
from occbench.submissions.hdf5 import close_hdf5_handles
from occbench.submissions.scan import open_submission
from occbench.submissions.submission import Submission

#: RGB lookup table (256, 3) uint8; index = class id
PALETTE = np.zeros((256, 3), dtype=np.uint8)
for _cid, _rgb in CLASS_COLORS.items():
    PALETTE[_cid] = _rgb

#: shading of the faces whose normal is along x, y and z (top faces brightest, as lit from above)
FACE_SHADE = (0.78, 0.62, 1.0)
EDGE_SHADE = 0.55
EDGE_WIDTH = 0.09  # fraction of the face width drawn as an edge line
BACKGROUND = (255, 255, 255)


def to_world_order(grid: np.ndarray, axis_order: tuple[str, ...] | list[str]) -> np.ndarray:
    """Transpose a grid whose axes are named by ``axis_order`` (e.g. ``("x", "z", "y")``) to (X, Y, Z)."""
    order = [list(axis_order).index(a) for a in ("x", "y", "z")]
    return np.transpose(np.asarray(grid), order)


def camera_basis(azimuth_deg: float, elevation_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) unit vectors of the orthographic view camera (see the module docstring)."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    forward = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), -math.sin(e)])
    right = np.array([math.sin(a), -math.cos(a), 0.0])
    up = np.cross(right, forward)
    return forward, right, up


def _cube_sprite(forward: np.ndarray, right: np.ndarray, up: np.ndarray, scale: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Offsets (dy, dx), depth offsets and shades of the pixels a unit cube at the origin covers.

    Each sprite pixel casts an orthographic ray ``o + t f`` through the cube ``[-h, h]^3`` (slab method);
    the entry face is the axis of the largest ``t_near``. ``h`` is slightly above 0.5 to close cracks
    left by rounding voxel positions to whole pixels.
    """
    h = 0.52
    reach = int(math.ceil(scale * h * math.sqrt(3))) + 1
    dy, dx = np.mgrid[-reach:reach + 1, -reach:reach + 1]
    dy, dx = dy.ravel().astype(np.float64), dx.ravel().astype(np.float64)
    # ray origin in world units, far in front of the cube
    origin = (dx / scale)[:, None] * right[None] - (dy / scale)[:, None] * up[None] - 4.0 * forward[None]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / forward
        t1 = (-h - origin) * inv
        t2 = (h - origin) * inv
    t_near = np.where(np.isfinite(t1), np.minimum(t1, t2), -np.inf)
    t_far = np.where(np.isfinite(t1), np.maximum(t1, t2), np.inf)
    # a ray parallel to a slab is inside it only when its origin is
    inside = np.all(np.where(np.isfinite(t1), True, np.abs(origin) <= h), axis=1)
    entry = t_near.max(axis=1)
    hit = inside & (entry <= t_far.min(axis=1))
    face = t_near.argmax(axis=1)
    point = origin + entry[:, None] * forward[None]
    # distance to the nearest edge of the entry face, in face units: the two in-face coordinates
    in_face = np.abs(point) / h
    in_face[np.arange(len(face)), face] = 0.0
    near_edge = np.sort(in_face, axis=1)[:, -1] > 1.0 - 2.0 * EDGE_WIDTH
    shade = np.asarray(FACE_SHADE)[face] * np.where(near_edge, EDGE_SHADE, 1.0)
    return (dy[hit].astype(np.int64), dx[hit].astype(np.int64), entry[hit] - 4.0, shade[hit])


def visible_voxels(occupied: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Occupied voxels with a free (or out-of-grid) neighbour on a side facing the viewer, as (N, 3) indices."""
    keep = np.zeros_like(occupied)
    for axis in range(3):
        if abs(forward[axis]) < 1e-9:
            continue
        # the viewer sees the face on the -sign(forward) side of each voxel
        step = -1 if forward[axis] > 0 else 1
        neighbour = np.roll(occupied, -step, axis=axis)
        edge = [slice(None)] * 3
        edge[axis] = -1 if step == 1 else 0
        neighbour[tuple(edge)] = False  # outside the grid counts as free
        keep |= occupied & ~neighbour
    return np.argwhere(keep)


def render_voxels(grid_xyz: np.ndarray, *, azimuth_deg: float = 60.0, elevation_deg: float = 35.0,
                  scale: float = 7.0, margin: int = 6, hidden_classes: tuple[int, ...] = ()) -> np.ndarray:
    """Render a world-order (X, Y, Z-up) label grid to an RGB image (H, W, 3) uint8.

    Classes 1..11 are drawn in :data:`occbench.labels.CLASS_COLORS`; 0, 255 and ``hidden_classes`` are not
    drawn (seen from above, the ceiling would hide the room). The image size depends only on the grid
    shape and the view, so views of one frame line up side by side.
    """
    grid = np.asarray(grid_xyz)
    if grid.ndim != 3:
        raise UsageError(f"render_voxels needs a 3D grid, got shape {grid.shape}")
    forward, right, up = camera_basis(azimuth_deg, elevation_deg)
    # image bounds from the 8 corners of the grid box
    corners = np.array([[x, y, z] for x in (0, grid.shape[0]) for y in (0, grid.shape[1])
                        for z in (0, grid.shape[2])], dtype=np.float64) - 0.5
    sx, sy = scale * corners @ right, -scale * corners @ up
    reach = int(math.ceil(scale * 0.52 * math.sqrt(3))) + 1
    x0, y0 = math.floor(sx.min()) - margin - reach, math.floor(sy.min()) - margin - reach
    width = int(math.ceil(sx.max())) - x0 + margin + reach + 1
    height = int(math.ceil(sy.max())) - y0 + margin + reach + 1
    image = np.empty((height, width, 3), dtype=np.uint8)
    image[:] = BACKGROUND
    occupied = (grid >= 1) & (grid <= 11)
    for hidden in hidden_classes:
        occupied &= grid != hidden
    idx = visible_voxels(occupied, forward)
    if len(idx) == 0:
        return image
    centres = idx.astype(np.float64)
    cx = np.rint(scale * centres @ right).astype(np.int64) - x0
    cy = np.rint(-scale * centres @ up).astype(np.int64) - y0
    depth = centres @ forward
    dy, dx, ddepth, shade = _cube_sprite(forward, right, up, scale)
    pix = ((cy[:, None] + dy[None]) * width + (cx[:, None] + dx[None])).ravel()
    z = (depth[:, None] + ddepth[None]).ravel()
    # z-buffer: the first entry per pixel after sorting by (pixel, depth) is the nearest surface
    order = np.lexsort((z, pix))
    pix_sorted = pix[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = pix_sorted[1:] != pix_sorted[:-1]
    winners = order[first]
    voxel_of, sprite_of = np.divmod(winners, len(dy))
    labels = grid[idx[voxel_of, 0], idx[voxel_of, 1], idx[voxel_of, 2]]
    colours = PALETTE[labels].astype(np.float64) * shade[sprite_of][:, None]
    flat = image.reshape(-1, 3)
    flat[pix_sorted[first]] = np.clip(np.rint(colours), 0, 255).astype(np.uint8)
    return image


def camera_facing_azimuth(cam_pose: np.ndarray | None, default: float = 60.0) -> float:
    """Azimuth (degrees) of the camera's horizontal viewing direction ``cam_pose[:3, :3] @ [0, 0, 1]``."""
    if cam_pose is None:
        return default
    forward = np.asarray(cam_pose, dtype=np.float64)[:3, :3] @ np.array([0.0, 0.0, 1.0])
    if math.hypot(forward[0], forward[1]) < 1e-6:
        return default  # looking straight down: any azimuth is as good
    return math.degrees(math.atan2(forward[1], forward[0]))


def compose_png(panels: list[tuple[str, np.ndarray | None]], *, title: str = "") -> bytes:
    """Side-by-side panels (title, RGB image or None = "not available") plus a class legend, as PNG bytes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    fig = Figure(figsize=(5.0 * len(panels), 5.0), dpi=100)
    FigureCanvasAgg(fig)
    for i, (name, img) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1)
        if img is None:
            ax.text(0.5, 0.5, "not available", ha="center", va="center", fontsize=12, color="grey")
        else:
            ax.imshow(img, interpolation="nearest")
        ax.set_title(name)
        ax.set_axis_off()
    handles = [Patch(facecolor=np.asarray(CLASS_COLORS[c]) / 255, edgecolor="black", linewidth=0.5,
                     label=CLASS_NAMES[c]) for c in range(1, 12)]
    fig.legend(handles=handles, loc="lower center", ncol=11, fontsize=9, frameon=False)
    if title:
        fig.suptitle(title)
    fig.subplots_adjust(left=0.01, right=0.99, top=0.84 if title else 0.9, bottom=0.1, wspace=0.03)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def render_grids_png(image: np.ndarray | None, pred: np.ndarray | None, gt: np.ndarray | None,
                     axis_order: tuple[str, ...], *, cam_pose: np.ndarray | None = None, title: str = "",
                     scale: float = 7.0, show_ceiling: bool = False) -> bytes:
    """Input image, prediction and ground truth (grids in the protocol's axis order) as one PNG.

    The ceiling (class 1) is left out unless ``show_ceiling``: from the elevated viewpoint it would cover
    everything below it. The panel titles say so.
    """
    azimuth = camera_facing_azimuth(cam_pose)
    hidden = () if show_ceiling else (1,)
    note = "" if show_ceiling else " (ceiling hidden)"
    views: list[tuple[str, np.ndarray | None]] = [("input image", image)]
    for name, grid in (("prediction", pred), ("ground truth", gt)):
        views.append((name + note, None if grid is None else
                      render_voxels(to_world_order(grid, axis_order), azimuth_deg=azimuth, scale=scale,
                                    hidden_classes=hidden)))
    return compose_png(views, title=title)


def _listed_in_splits(reader: Any, protocol: Any, frame_id: str) -> bool | None:
    """Whether ``frame_id`` is in one of ``protocol``'s split lists at the reader's root; None when a list
    cannot be read (the frame is then looked up as before, and its own error names what is missing)."""
    for spec in protocol.splits.values():
        try:
            if frame_id in reader.frame_ids(spec):
                return True
        except DataError:
            return None
    return False


def render_frame_png(*, dataset: str | None = None, frame_id: str, pred_dir: Any = None,
                     data_root: str | Path | None = None, protocol_name: str | None = None,
                     show_ceiling: bool = False) -> bytes:
    """Render one frame of ``dataset``: its image, the prediction in ``pred_dir`` (optional) and its GT.

    Args:
        dataset: registry name; when None, guessed from the submission exactly as ``occbench eval`` does
            (:func:`occbench.evaluation.choose.guess_dataset`), or ``synth-occscannet`` without a submission.
        pred_dir: any submission ``occbench eval`` accepts (a directory of per-frame files, one ``.h5``,
            official pickles) or an opened :class:`occbench.submissions.submission.Submission`; optional.

    Raises:
        UsageError: unknown dataset/protocol, or no ground-truth root.
        DataError / SubmissionError: unreadable frame or prediction (naming the file).
    """
    sub = None
    if pred_dir is not None:
        sub = pred_dir if isinstance(pred_dir, Submission) else open_submission(pred_dir)
    if dataset is None:
        if sub is not None:
            dataset = guess_dataset(sub).name
        else:
            dataset = "synth-occscannet"
    info = dataset_info(dataset)
    protocol = load_protocol(protocol_name or info.default_protocol, allow_path=True)  # the operator's --protocol
    root = resolve_root(dataset, data_root)  # a synthetic dataset's default data, generated on first use
    if root is None:
        raise UsageError(f"no ground-truth root for {dataset!r}: pass --data-root or set {info.root_env}")
    reader = open_dataset(dataset, root)
    if _listed_in_splits(reader, protocol, frame_id) is False:  # a typo is not a "missing file" of a listed frame
        raise DataError(f"{root}: frame {frame_id!r} is in none of the split lists of protocol {protocol.name} "
                        f"({', '.join(protocol.splits)})")
    try:
        frame = reader.load_frame(frame_id, with_image=True)
    except KeyError:
        raise DataError(f"{root}: no frame {frame_id!r}") from None
    gt = protocol.prepare_gt(frame.target)
    pred = None
    if sub is not None:
        if frame_id not in sub.sources:
            reason = sub.refusal_reasons.get(frame_id)
            if reason is not None:  # present but refused by the scan (a FIFO, a symlink leaving it ...): say why
                raise SubmissionError(f"{sub.root}: no usable prediction for frame {frame_id!r}: {reason}")
            raise DataError(f"{sub.root}: no prediction for frame {frame_id!r}")
        try:
            pred = sub.load(frame_id, protocol.grid_shape)
        finally:
            close_hdf5_handles()
    return render_grids_png(frame.image, pred, gt, protocol.axis_order, cam_pose=frame.cam_pose,
                            title=f"{dataset} {frame_id} (protocol {protocol.name})", show_ceiling=show_ceiling)
