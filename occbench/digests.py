"""Content digests: which predictions and which ground truth a result was scored on (one place).

* a prediction frame: ``sha256(frame_id + NUL + uint8 C-order bytes)`` (:func:`frame_digest`);
* a ground-truth frame: ``sha256(frame_id + NUL + "60x60x36" + NUL + uint8 C-order bytes)`` (:func:`target_digest`,
  the shape included: the stored grids of NYUv2 and Occ-ScanNet hold the same number of voxels);
* a split: ``sha256:<hex>`` over the per-frame digests in frame order (:func:`predictions_digest`,
  :func:`gt_digest`), recorded in a result as ``predictions_digest`` and ``gt_digest``;
* shard results carry the per-frame digests as base64 (:func:`encode_digests` / :func:`decode_digests`) so that
  ``occbench merge`` recomputes the split digests exactly.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
from collections.abc import Iterator, Sequence

import numpy as np

from occbench.errors import ResultError


def frame_digest(frame_id: str, pred_u8: np.ndarray) -> bytes:
    """SHA-256 of one frame: its id, a NUL, then the uint8 C-order prediction bytes."""
    h = hashlib.sha256(frame_id.encode("utf-8"))
    h.update(b"\0")
    h.update(np.ascontiguousarray(pred_u8, dtype=np.uint8).data)
    return h.digest()


def predictions_digest(frame_digests: Iterator[bytes] | list[bytes]) -> str:
    """``sha256:<hex>`` over the per-frame digests (:func:`frame_digest`) in frame order."""
    h = hashlib.sha256()
    for d in frame_digests:
        h.update(d)
    return "sha256:" + h.hexdigest()


def gt_digest(frame_digests: Sequence[bytes]) -> str:
    """``sha256:<hex>`` over the per-frame ground-truth digests in frame order (as ``predictions_digest``)."""
    return predictions_digest(frame_digests)


def encode_digests(digests: Sequence[bytes]) -> str:
    """32-byte digests -> base64 of their concatenation (``per_frame.frame_digests`` / ``gt_frame_digests``)."""
    return base64.b64encode(b"".join(digests)).decode("ascii")


def decode_digests(blob: str, n_frames: int) -> list[bytes]:
    """Inverse of :func:`encode_digests`; ResultError when it does not hold ``n_frames`` 32-byte digests."""
    try:
        raw = base64.b64decode(blob, validate=True)
    except (binascii.Error, TypeError, ValueError):
        raise ResultError("per-frame digests are not valid base64") from None
    if len(raw) != 32 * n_frames:
        raise ResultError(f"per-frame digests hold {len(raw)} bytes, expected {32 * n_frames} ({n_frames} frames)")
    return [raw[32 * i: 32 * (i + 1)] for i in range(n_frames)]


def target_digest(frame_id: str, target: np.ndarray) -> bytes:
    """SHA-256 of one stored target: frame id, NUL, the shape as ``60x60x36``, NUL, the uint8 C-order bytes.

    The identity of the ground truth a frame is scored against (``gt_digest`` of a result combines these in
    frame order, :func:`occbench.digests.gt_digest`).
    """
    arr = np.ascontiguousarray(target, dtype=np.uint8)
    h = hashlib.sha256(frame_id.encode("utf-8"))
    h.update(b"\0" + "x".join(str(n) for n in arr.shape).encode() + b"\0")
    h.update(memoryview(arr).cast("B"))
    return h.digest()


__all__ = ["decode_digests", "encode_digests", "frame_digest", "gt_digest", "predictions_digest", "target_digest"]
