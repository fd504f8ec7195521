"""Ground-truth cache: a split's stored targets packed into one memory-mapped ``.npy``.

The first pass over a split reads every target through its reader and packs them into
``<cache>/gt/<key>.npy`` (uint8, shape (N, *grid), the targets in frame order) with a JSON index
``<key>.json`` (frame ids, shape, one CRC-32 per frame). Later passes memory-map the ``.npy``; no pickle
is involved. ``<cache>`` is ``cache_dir`` if given, else ``$OCCBENCH_CACHE``, else ``~/.cache/occbench``.

The key is a SHA-256 of the reader class, the resolved root, the frame ids in order and each source file's
path, size and ``mtime_ns`` (``reader.source_files``), so a changed, touched, added or removed source gives a
new key. The JSON index is written last, and both files atomically: an interrupted build leaves no index
and is simply rebuilt. A cache whose index or array does not match (truncated, wrong shape, bad JSON) is
rebuilt; each yielded frame's CRC-32 is checked, and on a mismatch the frame comes from its source instead,
the cache files are deleted and the next pass rebuilds them: a corrupt cache is never trusted.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from occbench.datasets.base import DatasetReader
from occbench.errors import DataError
from occbench.io_utils import atomic_write_text

CACHE_FORMAT_VERSION = 1


def default_cache_root() -> Path:
    """``$OCCBENCH_CACHE`` or ``~/.cache/occbench``."""
    env = os.environ.get("OCCBENCH_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "occbench"


def cache_key(reader: DatasetReader, frame_ids: Sequence[str]) -> str:
    """SHA-256 (hex, first 32) of reader class, resolved root, frame ids and source files' (path, size, mtime_ns).

    A source file that is missing enters the key as ``(path, -1, -1)`` (the build will then fail loudly).
    """
    h = hashlib.sha256()
    cls = type(reader)
    h.update(f"v{CACHE_FORMAT_VERSION}\0{cls.__module__}.{cls.__qualname__}\0{reader.root.resolve()}\0".encode())
    for fid in frame_ids:
        h.update(fid.encode())
        h.update(b"\0")
        for path in reader.source_files(fid):
            try:
                st = os.stat(path)
                h.update(f"{path}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
            except OSError:
                h.update(f"{path}\0-1\0-1\0".encode())
        h.update(b"\n")
    return h.hexdigest()[:32]


def _crc(target: np.ndarray) -> int:
    return zlib.crc32(memoryview(np.ascontiguousarray(target)).cast("B"))


def _open_cached(npy: Path, index: Path, frame_ids: Sequence[str],
                 grid: tuple[int, ...]) -> tuple[np.ndarray, list[int]] | None:
    """Memory-map a cache entry if its index and array agree with what is asked; else None."""
    try:
        meta = json.loads(index.read_text())
        if (meta.get("version") != CACHE_FORMAT_VERSION or meta.get("frame_ids") != list(frame_ids)
                or tuple(meta.get("shape", ())) != (len(frame_ids), *grid)
                or len(meta.get("crc32", ())) != len(frame_ids)):
            return None
        packed = np.load(npy, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, TypeError, AttributeError):  # missing, truncated, or garbage files
        return None
    if packed.dtype != np.uint8 or packed.shape != (len(frame_ids), *grid):
        return None
    return packed, [int(c) for c in meta["crc32"]]


def _remove(*paths: Path) -> None:
    for p in paths:
        try:
            p.unlink()
        except OSError:
            pass


def iter_targets(reader: DatasetReader, frame_ids: Sequence[str], *,
                 cache_dir: str | Path | None = None) -> Iterator[tuple[str, np.ndarray]]:
    """Yield ``(frame_id, stored target)`` in order, through the ground-truth cache (module docstring).

    Yielded arrays are read-only (memory-mapped on warm passes); copy before modifying. When the cache
    folder cannot be written, targets are streamed from the reader without caching.

    Raises:
        DataError: from the reader (missing or malformed source), or a target whose shape is not the
            reader's ``stored_grid``.
    """
    frame_ids = list(frame_ids)
    grid = tuple(reader.stored_grid)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_root()
    folder = folder / "gt"
    key = cache_key(reader, frame_ids)
    npy, index = folder / f"{key}.npy", folder / f"{key}.json"

    cached = _open_cached(npy, index, frame_ids, grid) if index.is_file() else None
    if cached is not None:
        packed, crcs = cached
        for i, fid in enumerate(frame_ids):
            target = np.asarray(packed[i])
            if _crc(target) != crcs[i]:
                # corrupt entry: never trust it; serve the rest from the sources, rebuild next time
                del packed
                _remove(index, npy)
                for fid2 in frame_ids[i:]:
                    yield fid2, _checked(reader, fid2, grid)
                return
            yield fid, target
        return

    yield from _build(reader, frame_ids, grid, folder, npy, index, key)


def _checked(reader: DatasetReader, frame_id: str, grid: tuple[int, ...]) -> np.ndarray:
    target = reader.load_target(frame_id)
    if target.shape != grid or target.dtype != np.uint8:
        raise DataError(f"frame {frame_id}: target has shape {target.shape} dtype {target.dtype}, "
                        f"expected {grid} uint8")
    return target


def _build(reader: DatasetReader, frame_ids: list[str], grid: tuple[int, ...], folder: Path, npy: Path,
           index: Path, key: str) -> Iterator[tuple[str, np.ndarray]]:
    """First pass: stream from the reader while packing into a temporary .npy, then publish atomically."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{key}.", suffix=".npy.tmp", dir=folder)
        os.close(fd)
        tmp = Path(tmp_name)
        packed = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=(len(frame_ids), *grid))
    except OSError:  # read-only or full cache folder: serve without caching
        for fid in frame_ids:
            yield fid, _checked(reader, fid, grid)
        return
    crcs: list[int] = []
    complete = False
    try:
        for i, fid in enumerate(frame_ids):
            target = _checked(reader, fid, grid)
            packed[i] = target
            crcs.append(_crc(target))
            yield fid, target
        packed.flush()
        del packed
        os.replace(tmp, npy)
        meta = {"version": CACHE_FORMAT_VERSION, "reader": f"{type(reader).__module__}.{type(reader).__qualname__}",
                "root": str(reader.root.resolve()), "shape": [len(frame_ids), *grid], "frame_ids": frame_ids,
                "crc32": crcs}
        atomic_write_text(index, json.dumps(meta))  # written last: the index is the commit marker
        complete = True
    finally:
        if not complete:  # error, or the consumer stopped early: leave nothing half-written behind
            _remove(tmp)


def clear_cache(cache_dir: str | Path | None = None) -> int:
    """Delete every ground-truth cache entry; return the number of files removed."""
    folder = (Path(cache_dir) if cache_dir is not None else default_cache_root()) / "gt"
    removed = 0
    if folder.is_dir():
        for p in folder.iterdir():
            if p.suffix in (".npy", ".json", ".tmp"):
                _remove(p)
                removed += 1
    return removed


__all__ = ["cache_key", "clear_cache", "default_cache_root", "iter_targets"]
