"""Low-level codecs of the official on-disk formats, shared by the readers and the synthetic writer.

- SSCNet ``.bin`` (writer ``matlab_code/perpareNYUdata.m``, reader ``readRLEfile.m``): float32[3] voxel origin,
  float32[16] row-major camera->world pose, then little-endian uint32 ``(value, count)`` runs expanding to
  240*144*240 labels in C order (axes: world X, world Z (height), world Y).
- Block downsampling: MonoScene ``_downsample_label`` / SSCNet ``downSample.m`` rule.
- Bit-rotated NYU depth PNG values (SSCNet ``matlab_code/utils/readDepth.m``).

All functions are pure numpy and vectorised; errors are :class:`occbench.errors.DataError` with one line
naming the source.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from occbench.errors import DataError

#: the full-resolution SSCNet grid, stored order (X, Z, Y) at 0.02 m
SSCNET_GRID: tuple[int, int, int] = (240, 144, 240)
SSCNET_VOXELS: int = 240 * 144 * 240  # 8,294,400
_HEADER_BYTES = 4 * (3 + 16)  # 76
#: the largest valid ``.bin``: the header and one (value, count) run per voxel (66 MB)
SSCNET_BIN_MAX_BYTES: int = _HEADER_BYTES + 8 * SSCNET_VOXELS

#: MonoScene's empty threshold: a block is "empty-or-unknown" when n0 + n255 > 0.95 * n (strictly)
EMPTY_FRACTION: float = 0.95


# --------------------------------------------------------------------------------------------- SSCNet .bin
def decode_sscnet_bin_runs(data: bytes, origin: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Decode an SSCNet ``.bin`` up to its run table: ``(voxel_origin, cam_pose, run values uint8, run counts)``.

    Raises:
        DataError: truncated header, a run table that is not whole (value, count) pairs, run lengths that
            do not add up to 240*144*240, or a value that does not fit in uint8.
    """
    if len(data) < _HEADER_BYTES:
        raise DataError(f"{origin}: truncated SSCNet .bin ({len(data)} bytes, header needs {_HEADER_BYTES})")
    header = np.frombuffer(data, dtype="<f4", count=19)
    voxel_origin = header[:3].astype(np.float32)
    cam_pose = header[3:19].reshape(4, 4).astype(np.float32)
    body_len = len(data) - _HEADER_BYTES
    if body_len % 8 != 0:
        raise DataError(f"{origin}: run table of {body_len} bytes is not whole uint32 (value, count) pairs")
    runs = np.frombuffer(data, dtype="<u4", offset=_HEADER_BYTES).reshape(-1, 2)
    values, counts = runs[:, 0], runs[:, 1]
    total = int(counts.sum(dtype=np.uint64))
    if total != SSCNET_VOXELS:
        raise DataError(f"{origin}: run lengths add up to {total} labels, expected {SSCNET_VOXELS} (240x144x240)")
    if values.size and int(values.max()) > 255:
        raise DataError(f"{origin}: run value {int(values.max())} does not fit a label id (0..255)")
    return voxel_origin, cam_pose, values.astype(np.uint8), counts.astype(np.int64)


def decode_sscnet_bin(data: bytes, origin: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode an SSCNet/MonoScene ``.bin`` file.

    Args:
        data: the file's bytes.
        origin: the file name, used in error messages.

    Returns:
        ``(voxel_origin (3,) float32, cam_pose (4, 4) float32 camera->world, labels (240, 144, 240) uint8)``
        where labels are the *raw* ids (0..36 and 255; not yet mapped to the 12 SSC classes).

    Raises:
        DataError: see :func:`decode_sscnet_bin_runs`.
    """
    voxel_origin, cam_pose, values, counts = decode_sscnet_bin_runs(data, origin)
    return voxel_origin, cam_pose, np.repeat(values, counts).reshape(SSCNET_GRID)


def decode_sscnet_bin_mapped(data: bytes, origin: str,
                             table: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """As :func:`decode_sscnet_bin`, with labels mapped through the 256-entry ``table`` (e.g. NYU 36->11).

    The map is applied to the run values before they are expanded, so it costs nothing per voxel.
    """
    voxel_origin, cam_pose, values, counts = decode_sscnet_bin_runs(data, origin)
    mapped = np.asarray(table, dtype=np.uint8)[values]
    return voxel_origin, cam_pose, np.repeat(mapped, counts).reshape(SSCNET_GRID)


def encode_sscnet_bin(voxel_origin: np.ndarray, cam_pose: np.ndarray, labels_raw: np.ndarray) -> bytes:
    """Encode the exact SSCNet ``.bin`` layout (inverse of :func:`decode_sscnet_bin`).

    Runs are maximal (consecutive equal values in C order are merged), as SSCNet's writer produces.

    Args:
        voxel_origin: (3,) world position of voxel (0, 0, 0).
        cam_pose: (4, 4) camera->world, written row-major.
        labels_raw: (240, 144, 240) uint8 raw ids.
    """
    origin = np.asarray(voxel_origin, dtype="<f4").reshape(3)
    pose = np.asarray(cam_pose, dtype="<f4").reshape(4, 4)
    labels = np.asarray(labels_raw)
    if labels.shape != SSCNET_GRID:
        raise ValueError(f"labels must have shape {SSCNET_GRID}, got {labels.shape}")
    flat = labels.astype(np.uint8, copy=False).ravel()
    # run starts: index 0 and every position whose value differs from its predecessor
    starts = np.flatnonzero(np.concatenate(([True], flat[1:] != flat[:-1])))
    counts = np.diff(np.append(starts, flat.size))
    runs = np.empty((starts.size, 2), dtype="<u4")
    runs[:, 0] = flat[starts]
    runs[:, 1] = counts
    return origin.tobytes() + pose.tobytes() + runs.tobytes()


# ------------------------------------------------------------------------------------------ downsampling
@njit(cache=True, nogil=True)
def _downsample_kernel(labels: np.ndarray, words: np.ndarray, words_per_row: int, ds: int,
                       out: np.ndarray) -> None:  # pragma: no cover - jit
    n = ds * ds * ds
    threshold = 0.95 * n
    hist = np.zeros(256, dtype=np.int32)
    touched = np.empty(n, dtype=np.int32)
    for x in range(out.shape[0]):
        for y in range(out.shape[1]):
            for z in range(out.shape[2]):
                # Labels come in long runs, so counts are added per run of equal values: one histogram
                # update per run instead of per voxel (the per-voxel update chain on one bin is slow).
                # The argmax over 1..254 (ties -> smallest id) is kept up to date at each update: after
                # hist[v] += r only v's count grew, so the argmax is the old best or v.
                best = 0
                best_count = 0
                n_touched = 0
                run_value = labels[x * ds, y * ds, z * ds]
                run_length = 0
                run_word = np.uint32(run_value) * np.uint32(0x01010101)
                for i in range(x * ds, (x + 1) * ds):
                    for j in range(y * ds, (y + 1) * ds):
                        if words_per_row > 0:
                            # a row of ds bytes read as ds/4 uint32 words: whole rows equal to the current
                            # run (the common case) are counted without a per-byte loop
                            w0 = z * words_per_row
                            uniform = True
                            for w in range(w0, w0 + words_per_row):
                                if words[i, j, w] != run_word:
                                    uniform = False
                                    break
                            if uniform:
                                run_length += ds
                                continue
                        for k in range(z * ds, (z + 1) * ds):
                            v = labels[i, j, k]
                            if v == run_value:
                                run_length += 1
                                continue
                            c = hist[run_value] + run_length
                            if c == run_length:
                                touched[n_touched] = run_value
                                n_touched += 1
                            hist[run_value] = c
                            if run_value != 0 and run_value != 255:
                                if c > best_count or (c == best_count and run_value < best):
                                    best = run_value
                                    best_count = c
                            run_value = v
                            run_word = np.uint32(v) * np.uint32(0x01010101)
                            run_length = 1
                c = hist[run_value] + run_length
                if c == run_length:
                    touched[n_touched] = run_value
                    n_touched += 1
                hist[run_value] = c
                if run_value != 0 and run_value != 255:
                    if c > best_count or (c == best_count and run_value < best):
                        best = run_value
                n0 = hist[0]
                n255 = hist[255]
                if n0 + n255 > threshold:
                    out[x, y, z] = 0 if n0 > n255 else 255
                else:
                    out[x, y, z] = best
                for t in range(n_touched):  # reset only the bins this block used
                    hist[touched[t]] = 0


def downsample_labels(labels: np.ndarray, ds: int) -> np.ndarray:
    """Block-downsample a label grid by ``ds`` on every axis (MonoScene ``_downsample_label``, SSC rule).

    For each ds x ds x ds block (n = ds^3), with n0 = #(label == 0) and n255 = #(label == 255):
    if ``n0 + n255 > 0.95 * n`` (strictly) the output is ``0 if n0 > n255 else 255`` (tie -> 255);
    otherwise it is the most frequent label among 1..254, ties broken toward the smallest id
    (MATLAB ``mode`` / numpy argmax of bincount).

    Compiled (numba) one pass with a 256-bin histogram per block; without numba, a vectorised numpy
    path gives the same output: labels are re-indexed to the K distinct values present, and one ``bincount`` over
    ``block * K + value_index`` gives every block's histogram at once.

    Args:
        labels: (A, B, C) integer labels in 0..255, each dimension divisible by ``ds``.
        ds: block edge (4 gives 240x144x240 -> 60x36x60, 16 gives -> 15x9x15).

    Returns:
        (A/ds, B/ds, C/ds) uint8.
    """
    arr = np.asarray(labels)
    if arr.ndim != 3 or any(s % ds for s in arr.shape):
        raise ValueError(f"labels of shape {arr.shape} cannot be split into {ds}^3 blocks")
    if arr.dtype != np.uint8:
        if arr.size and (int(arr.min()) < 0 or int(arr.max()) > 255):
            raise ValueError("labels must lie in 0..255")
        arr = arr.astype(np.uint8)
    out = np.empty(tuple(s // ds for s in arr.shape), dtype=np.uint8)
    arr = np.ascontiguousarray(arr)
    if ds % 4 == 0:  # rows of a block are whole uint32 words (the last axis is a multiple of ds)
        words, words_per_row = arr.view(np.uint32), ds // 4
    else:
        words, words_per_row = np.zeros((1, 1, 1), np.uint32), 0
    _downsample_kernel(arr, words, words_per_row, ds, out)
    return out


def _downsample_labels_numpy(arr: np.ndarray, ds: int) -> np.ndarray:
    """:func:`downsample_labels` in plain numpy (``arr`` uint8, dimensions divisible by ``ds``): the independent
    reference its kernel is tested and benchmarked against."""
    a, b, c = (s // ds for s in arr.shape)
    n = ds**3
    # (a, ds, b, ds, c, ds) -> (a, b, c, ds, ds, ds): each block's voxels become contiguous
    blocks = arr.reshape(a, ds, b, ds, c, ds).transpose(0, 2, 4, 1, 3, 5).reshape(-1, n)
    # a 256-entry lookup re-indexes the values present (ascending) to 0..K-1, faster than np.unique
    present = np.flatnonzero(np.bincount(blocks.ravel(), minlength=256))
    k = present.size
    lut = np.zeros(256, dtype=np.int64)
    lut[present] = np.arange(k)
    index = lut[blocks]
    block_ids = np.arange(blocks.shape[0], dtype=np.int64)[:, None]
    hist = np.bincount((block_ids * k + index).ravel(), minlength=blocks.shape[0] * k).reshape(-1, k)

    zero_col = np.flatnonzero(present == 0)
    unk_col = np.flatnonzero(present == 255)
    n0 = hist[:, zero_col[0]] if zero_col.size else np.zeros(hist.shape[0], dtype=np.int64)
    n255 = hist[:, unk_col[0]] if unk_col.size else np.zeros(hist.shape[0], dtype=np.int64)

    semantic = (present > 0) & (present < 255)
    out = np.empty(hist.shape[0], dtype=np.uint8)
    if semantic.any():
        sem_values = present[semantic].astype(np.uint8)
        # argmax returns the first maximum; sem_values is ascending, so ties go to the smallest id
        out[:] = sem_values[np.argmax(hist[:, semantic], axis=1)]
    else:
        out[:] = 0
    empty_like = (n0 + n255) > EMPTY_FRACTION * n
    out[empty_like] = np.where(n0[empty_like] > n255[empty_like], 0, 255).astype(np.uint8)
    return out.reshape(a, b, c)


# -------------------------------------------------------------------------------------------- depth png
def decode_depth_png_values(v: np.ndarray) -> np.ndarray:
    """Decode SSCNet's bit-rotated 16-bit depth PNG values to metres.

    ``depth_m = (((v >> 3) | (v << 13)) & 0xFFFF) / 1000`` (16-bit rotate right by 3; SSCNet ``readDepth.m``).
    0 stays 0 (no reading).
    """
    u = np.asarray(v).astype(np.uint32)
    mm = ((u >> 3) | (u << 13)) & 0xFFFF
    return (mm.astype(np.float32) / np.float32(1000.0)).astype(np.float32)


def encode_depth_png_values(depth_m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`decode_depth_png_values`: metres -> bit-rotated uint16 (rotate left by 3).

    Depth is rounded to whole millimetres and clipped to 0..65535 mm.
    """
    mm = np.clip(np.rint(np.asarray(depth_m, dtype=np.float64) * 1000.0), 0, 0xFFFF).astype(np.uint32)
    return (((mm << 3) | (mm >> 13)) & 0xFFFF).astype(np.uint16)


__all__ = ["EMPTY_FRACTION", "SSCNET_BIN_MAX_BYTES", "SSCNET_GRID", "SSCNET_VOXELS", "decode_depth_png_values",
           "decode_sscnet_bin", "decode_sscnet_bin_mapped", "decode_sscnet_bin_runs", "downsample_labels",
           "encode_depth_png_values", "encode_sscnet_bin"]
