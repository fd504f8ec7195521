"""Per-frame derived tensors of MonoScene/ISO, computed vectorized (numpy only, no torch).

Conventions are those of MonoScene's data helpers (``monoscene/data/utils/helpers.py``: ``vox2pix``,
``compute_local_frustums``, ``compute_CP_mega_matrix``):

* projection: :func:`occbench.geometry.vox2pix` (world enumeration order, ``flat = i*2160 + j*36 + k``);
* frustums (``frustum_size`` s = 8): image cell (r, c) covers ``x in [c*W/s, (c+1)*W/s)`` and
  ``y in [r*H/s, (r+1)*H/s)``, rows outer; a voxel is in a frustum when its centre projects into the cell,
  ``pix_z > 0`` and its target is not 255. Stored here as one ``frustum_index`` per voxel
  (``r*s + c``, -1 = in no frustum), from which the 64 masks follow (:func:`frustum_masks_from_index`);
* CRP relation matrix (4, N, M) from ``target_1_16`` (stored order): for row voxel i with label L != 255
  and each non-255 label l among the 8 children ``(2x+dx, 2y+dy, 2z+dz)`` of super-voxel j (C order):
  rel0 ``L == l != 0``, rel1 ``L != l`` both non-zero, rel2 ``L == l == 0``, rel3 ``L != l`` and one is 0.

Every function is a pure function of its inputs; :class:`FrameCache` stores the results per frame as
``.npz`` keyed by the frame id and a hash of the inputs (never pickle), in the folder and within the size bound
of :mod:`occbench.runs.cache`.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from occbench.geometry import WORLD_GRID, vox2pix
from occbench.runs import atomic_write_bytes
from occbench.runs.cache import ENTRY_SUFFIX, entries, frame_key_of

#: bump when a derived tensor's definition changes (invalidates every cache entry)
CACHE_VERSION = 1
FRUSTUM_SIZE = 8
N_RELATIONS = 4


def scale_intrinsics(cam_k: np.ndarray, factor_x: float, factor_y: float) -> np.ndarray:
    """Intrinsics of the image resized by (factor_x, factor_y): rows 0 and 1 of K scaled (ISO's rescaling)."""
    k = np.array(cam_k, dtype=np.float64, copy=True)
    k[0] *= factor_x
    k[1] *= factor_y
    k[2] = (0.0, 0.0, 1.0)
    return k


def world_to_stored_flat(values: np.ndarray, stored_axis_order: tuple[str, str, str],
                         grid: tuple[int, int, int] = WORLD_GRID) -> np.ndarray:
    """Reorder per-voxel values (N, ...) from world enumeration order to the stored grid's C order."""
    perm = tuple("xyz".index(a) for a in stored_axis_order)
    vol = values.reshape(grid + values.shape[1:])
    vol = np.transpose(vol, perm + tuple(range(3, vol.ndim)))
    return np.ascontiguousarray(vol).reshape(values.shape)


def frustum_index(projected_pix: np.ndarray, pix_z: np.ndarray, target_world_flat: np.ndarray,
                  image_size: tuple[int, int], frustum_size: int = FRUSTUM_SIZE) -> np.ndarray:
    """Frustum id per voxel, ``r*s + c`` or -1 (see the module docstring); world enumeration order.

    Integer division ``c = u*s // W`` is the exact form of the official float test
    ``c*W/s <= u < (c+1)*W/s`` for integer pixels.
    """
    width, height = image_size
    u = projected_pix[:, 0]
    v = projected_pix[:, 1]
    valid = (u >= 0) & (u < width) & (v >= 0) & (v < height) & (pix_z > 0) & (target_world_flat != 255)
    col = (u * frustum_size) // width
    row = (v * frustum_size) // height
    idx = np.where(valid, row * frustum_size + col, -1)
    return idx.astype(np.int16)


def frustum_class_dists(index: np.ndarray, target: np.ndarray, frustum_size: int = FRUSTUM_SIZE,
                        n_classes: int = 12) -> np.ndarray:
    """(s*s, n_classes) float64 histogram of the target labels inside each frustum (empty included).

    ``index`` and ``target`` are in the same voxel order (any); voxels with index -1 do not count.
    """
    n_frustums = frustum_size * frustum_size
    idx = index.reshape(-1).astype(np.int64)
    lab = target.reshape(-1).astype(np.int64)
    keep = idx >= 0
    flat = idx[keep] * n_classes + lab[keep]
    counts = np.bincount(flat, minlength=n_frustums * n_classes)
    return counts.reshape(n_frustums, n_classes).astype(np.float64)


def frustum_masks_from_index(index: np.ndarray, frustum_size: int = FRUSTUM_SIZE) -> np.ndarray:
    """(s*s, *index.shape) bool masks from a frustum index volume (the official ``frustums_masks``)."""
    ids = np.arange(frustum_size * frustum_size).reshape((-1,) + (1,) * index.ndim)
    return index[None] == ids


def cp_mega_matrix(target_1_16: np.ndarray, n_relations: int = N_RELATIONS) -> np.ndarray:
    """The CRP relation matrix (4, N, M) uint8 from ``target_1_16`` (stored order; see module docstring).

    Super-voxel j = (x, y, z) over ``(d0//2, d1//2, d2//2)`` in C order covers children ``2x + {0,1}`` per
    axis (the last index of an odd axis is never covered). ``n_relations = 2`` gives the binary variant
    (rel0 = different label, rel1 = same label, as the official ``is_binary`` branch).
    """
    t = np.asarray(target_1_16)
    sx, sy, sz = (d // 2 for d in t.shape)
    label_row = t.reshape(-1).astype(np.int16)
    # children (M, 8); their order does not matter: any child with label l sets the relation
    blocks = t[: 2 * sx, : 2 * sy, : 2 * sz].reshape(sx, 2, sy, 2, sz, 2)
    children = blocks.transpose(0, 2, 4, 1, 3, 5).reshape(sx * sy * sz, 8).astype(np.int16)
    # presence of each class among the valid children of each super-voxel: (M, n_classes)
    n_cls = 256
    present = np.zeros((children.shape[0], n_cls), dtype=bool)
    rows = np.repeat(np.arange(children.shape[0]), 8)
    present[rows, children.reshape(-1)] = True
    present[:, 255] = False
    labels_present = np.nonzero(present.any(axis=0))[0]
    row_valid = label_row != 255
    lr = label_row[:, None]  # (N, 1)
    out = np.zeros((n_relations, label_row.size, children.shape[0]), dtype=bool)
    for lab in labels_present:  # at most 12 distinct labels: a loop over classes, vectorized over N x M
        has = present[:, lab][None, :]  # (1, M)
        same = (lr == lab) & row_valid[:, None]
        diff = (lr != lab) & row_valid[:, None]
        if n_relations == 2:
            out[0] |= diff & has
            out[1] |= same & has
            continue
        if lab != 0:
            out[0] |= same & has
            out[1] |= diff & (lr != 0) & has
            out[3] |= diff & (lr == 0) & has
        else:
            out[2] |= same & has
            out[3] |= diff & has
    return out.astype(np.uint8)


@dataclass
class FrameTensors:
    """Derived tensors of one frame; voxel arrays are in the *stored* grid's C order (network grid).

    Attributes:
        projected_pix: (N, 2) int64 (u, v) in the network input image (intrinsics scaled to it).
        fov_mask: (N,) bool, in the network input image.
        pix_z: (N,) float32 camera depth.
        frustum_index: (N,) int16 frustum id in the full 640x480 image, or -1.
        frustum_dists: (s*s, 12) float64.
        cp_matrix: (4, 2025, 196) uint8, or None when the frame has no ``target_1_16``.
    """

    projected_pix: np.ndarray
    fov_mask: np.ndarray
    pix_z: np.ndarray
    frustum_index: np.ndarray
    frustum_dists: np.ndarray
    cp_matrix: np.ndarray | None


def compute_frame_tensors(cam_pose: np.ndarray, cam_k: np.ndarray, voxel_origin: np.ndarray,
                          target: np.ndarray, target_1_16: np.ndarray | None,
                          stored_axis_order: tuple[str, str, str], net_image_size: tuple[int, int],
                          full_image_size: tuple[int, int] = (640, 480),
                          frustum_size: int = FRUSTUM_SIZE, with_cp: bool = True) -> FrameTensors:
    """All derived tensors of a frame (``cam_k`` for the full image; ``target`` stored, labels as trained)."""
    full = vox2pix(cam_pose, cam_k, voxel_origin, image_size=full_image_size)
    fx = net_image_size[0] / full_image_size[0]
    fy = net_image_size[1] / full_image_size[1]
    if net_image_size == full_image_size:
        net = full
    else:
        net = vox2pix(cam_pose, scale_intrinsics(cam_k, fx, fy), voxel_origin, image_size=net_image_size)
    perm = tuple("xyz".index(a) for a in stored_axis_order)
    inverse = tuple(int(i) for i in np.argsort(perm))
    target_world = np.transpose(target, inverse).reshape(-1)  # stored -> world order
    f_idx = frustum_index(full.projected_pix, full.pix_z, target_world, full_image_size, frustum_size)
    to_stored = lambda a: world_to_stored_flat(a, stored_axis_order)  # noqa: E731
    f_idx_s = to_stored(f_idx)
    dists = frustum_class_dists(f_idx_s, target.reshape(-1), frustum_size)
    cp = cp_mega_matrix(target_1_16) if (with_cp and target_1_16 is not None) else None
    return FrameTensors(projected_pix=to_stored(net.projected_pix), fov_mask=to_stored(net.fov_mask),
                        pix_z=to_stored(net.pix_z), frustum_index=f_idx_s, frustum_dists=dists, cp_matrix=cp)


def input_digest(*arrays: np.ndarray | None, extra: str = "") -> str:
    """SHA-256 (hex, first 20) of the bytes, dtypes and shapes of the inputs plus ``extra``."""
    h = hashlib.sha256(f"v{CACHE_VERSION}|{extra}".encode())
    for a in arrays:
        if a is None:
            h.update(b"none")
            continue
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:20]


class FrameCache:
    """A directory of ``<frame id>__<digest>.npz`` files (frame ids with ``/`` become ``__``).

    A changed input changes the digest, so a stale entry is never read; writes are atomic. Reading an entry
    sets its modification time to now (the least-recently-used order of :func:`occbench.runs.cache.prune`).
    With ``max_bytes``, a write that would take the folder past it is skipped (the frame is computed again when
    read): the folder's size is measured on the first write and again every ``rescan_every`` writes, so
    several processes writing at once (loader workers, ranks) overshoot by at most their writes in between.
    """

    def __init__(self, root: str | Path, max_bytes: int | None = None, rescan_every: int = 256) -> None:
        self.root = Path(root)
        self.max_bytes = max_bytes
        self.rescan_every = max(1, int(rescan_every))
        self._bytes: int | None = None
        self._writes = 0

    def path(self, frame_id: str, digest: str) -> Path:
        """The cache file of one frame and input digest."""
        return self.root / f"{frame_key_of(frame_id)}__{digest}{ENTRY_SUFFIX}"

    def load(self, frame_id: str, digest: str) -> FrameTensors | None:
        """The cached tensors, or None when absent or unreadable (then recomputed)."""
        p = self.path(frame_id, digest)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                cp = (unpack_cp(z["cp_matrix"], tuple(int(d) for d in z["cp_shape"]))
                      if "cp_shape" in z.files else None)
                hit = FrameTensors(z["projected_pix"], z["fov_mask"], z["pix_z"], z["frustum_index"],
                                   z["frustum_dists"], cp)
        except (OSError, ValueError, KeyError):
            return None
        try:
            os.utime(p)  # used now: the entry moves to the back of the eviction order
        except OSError:  # a read-only cache still serves
            pass
        return hit

    @staticmethod
    def encode(tensors: FrameTensors) -> bytes:
        """The bytes of one entry (``.npz``, compressed; the relation matrix bit-packed)."""
        import io

        arrays = {"projected_pix": tensors.projected_pix, "fov_mask": tensors.fov_mask,
                  "pix_z": tensors.pix_z, "frustum_index": tensors.frustum_index,
                  "frustum_dists": tensors.frustum_dists}
        if tensors.cp_matrix is not None:
            arrays["cp_matrix"] = np.packbits(tensors.cp_matrix, axis=-1)
            arrays["cp_shape"] = np.array(tensors.cp_matrix.shape)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        return buf.getvalue()

    def save(self, frame_id: str, digest: str, tensors: FrameTensors) -> bool:
        """Write one entry atomically; False (nothing written) when the cache is full, or its folder has no room
        or cannot be written: the run goes on uncached, as with the ground-truth cache."""
        if self.max_bytes is not None and self._bytes is not None and self._bytes >= self.max_bytes:
            return False  # full: not even worth compressing
        data = self.encode(tensors)
        if self.max_bytes is not None:
            if self._bytes is None or self._writes % self.rescan_every == 0:
                self._bytes = sum(e.size for e in entries(self.root))
            if self._bytes + len(data) > self.max_bytes:
                return False  # full: this frame is computed when read (occbench data cache --prune makes room)
        try:
            atomic_write_bytes(self.path(frame_id, digest), data)
        except OSError:  # occbench.errors.OutputError: disk full, file-size limit, read-only
            return False
        self._writes += 1
        if self._bytes is not None:
            self._bytes += len(data)
        return True


def unpack_cp(packed: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Inverse of the bit packing of the CP matrix in :meth:`FrameCache.save`."""
    return np.unpackbits(packed, axis=-1, count=shape[-1]).reshape(shape)
