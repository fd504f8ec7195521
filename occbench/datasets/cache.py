"""Ground-truth cache: a split's stored targets packed into one memory-mapped ``.npy``.

The first pass over a split reads every target through its reader and packs them into
``<cache>/gt/<key>.npy`` (uint8, shape (N, *grid), the targets in frame order) with a JSON index
``<key>.json`` (frame ids, shape, one checksum and one SHA-256 digest per frame). Later passes read the
``.npy`` in chunks; no pickle is involved. ``<cache>`` is ``cache_dir`` if given, else ``$OCCBENCH_CACHE``,
else ``~/.cache/occbench``. Both files get the mode a plain new file gets (``0666 & ~umask``).

The key is a SHA-256 of the reader class, the resolved root, the frame ids in order and each source file's
path, size, ``mtime_ns``, inode and ``ctime_ns`` (``reader.source_files``, :func:`cache_key`), so a changed,
touched, replaced, added or removed source gives a new key, also one rewritten with its mtime put back. What
file metadata cannot show (a change below the file system) :func:`verify_cache_sources` (``occbench data
check --deep``) finds: it re-reads the sources of every entry of a root and compares their content digests
with the index. The packed file's blocks are allocated before it is written (``posix_fallocate``): a cache
folder without room for it serves the targets uncached instead of dying of SIGBUS mid-build. A build holds an
``flock`` on its temporary file; one left by a killed build (unlocked, a minute old) is deleted by the next
build in that folder (:func:`remove_abandoned_builds`). The JSON index is written last, and both files
atomically: an interrupted build leaves no index and is simply rebuilt. A cache whose index or array does not match
(truncated, wrong shape,
bad JSON) is rebuilt; each yielded frame's checksum is checked, and on a mismatch the frame comes from its
source instead, the cache files are deleted and the next pass rebuilds them: a corrupt cache is never
trusted. A directory (or anything but a file) where a cache file belongs is an error, not silently skipped.
A reader whose ``source_files`` names nothing is never cached (no edit could change its key).

Per frame the index holds two numbers: ``checksums``, a fast non-cryptographic checksum
(:func:`_checksum`, a 4-lane Fletcher-64 over uint32 words) that every warm pass recomputes to make sure the
bytes it serves are the bytes that were packed, and ``digests``, the SHA-256 :func:`target_digest` computed
once when the entry is built. :func:`iter_targets_with_digests` yields the digest with each target, so the
evaluator records which ground truth it scored against (``gt_digest`` in a result) without hashing
2.6 GB of targets again on every warm pass.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import tempfile
import zlib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
from numba import njit

from occbench.datasets.base import DatasetReader
from occbench.digests import target_digest
from occbench.errors import DataError
from occbench.io.outputs import atomic_write_text, default_file_mode
from occbench.io.safe_io import read_regular
from occbench.paths import default_cache_root, ground_truth_cache_dir

CACHE_FORMAT_VERSION = 2  # 2: per-frame SHA-256 digests in the index


def cache_key(reader: DatasetReader, frame_ids: Sequence[str]) -> str:
    """SHA-256 (hex, first 32) of reader class, resolved root, frame ids and each source file's (path, size,
    mtime_ns, inode, ctime_ns).

    Size and mtime alone miss a file rewritten in place at the same size whose mtime was put back (``touch -r``,
    ``rsync -t``, ``cp -p`` over it, an archive extracted again); the inode catches a file replaced by a rename
    and the change time, which no user tool can set back, any later write or metadata change. A copied data
    set therefore builds its cache once more. A source file that is missing enters the key as
    ``(path, -1, -1, -1, -1)`` (the build will then fail loudly).
    """
    def enc(text: str) -> bytes:  # a path from a non-UTF-8 file name holds surrogate escapes: its own bytes
        return text.encode("utf-8", "surrogateescape")

    h = hashlib.sha256()
    cls = type(reader)
    h.update(enc(f"v{CACHE_FORMAT_VERSION}\0{cls.__module__}.{cls.__qualname__}\0{reader.root.resolve()}\0"))
    for fid in frame_ids:
        h.update(enc(fid))
        h.update(b"\0")
        for path in reader.source_files(fid):
            try:
                st = os.stat(path)
                h.update(enc(f"{path}\0{st.st_size}\0{st.st_mtime_ns}\0{st.st_ino}\0{st.st_ctime_ns}\0"))
            except OSError:
                h.update(enc(f"{path}\0-1\0-1\0-1\0-1\0"))
        h.update(b"\n")
    return h.hexdigest()[:32]


@njit(cache=True, nogil=True)
def _fletcher_words(words: np.ndarray) -> np.uint64:  # pragma: no cover - jit
    # four independent Fletcher lanes (a_j running sum, b_j sum of running sums) over interleaved
    # uint32 words, written as scalars so the adds pipeline; folded with distinct odd weights
    a0 = a1 = a2 = a3 = np.uint64(0)
    b0 = b1 = b2 = b3 = np.uint64(0)
    n = words.size // 4
    for i in range(n):
        a0 += np.uint64(words[4 * i])
        b0 += a0
        a1 += np.uint64(words[4 * i + 1])
        b1 += a1
        a2 += np.uint64(words[4 * i + 2])
        b2 += a2
        a3 += np.uint64(words[4 * i + 3])
        b3 += a3
    for i in range(4 * n, words.size):  # tail words
        a0 += np.uint64(words[i])
        b0 += a0
    a = a0 + a1 * np.uint64(3) + a2 * np.uint64(5) + a3 * np.uint64(7)
    b = b0 + b1 * np.uint64(11) + b2 * np.uint64(13) + b3 * np.uint64(17)
    return b * np.uint64(0x9E3779B97F4A7C15) + a


def _checksum(target: np.ndarray) -> int:
    """Per-frame checksum: a 4-lane Fletcher-64 over uint32 words (numba), zlib's CRC-32 for a grid whose size is
    not a multiple of 4 bytes (none of the published ones).

    Fletcher's running second sum makes it sensitive to bit flips and to moved data alike; it runs about twice as
    fast as CRC-32 here (docs/benchmarks.md), which matters because every warm pass checks every frame. The index
    records the checksum's name (``checksum``), so a cache built with another one is rebuilt.
    """
    flat = np.ascontiguousarray(target).reshape(-1)
    if flat.size % 4 == 0:
        return int(_fletcher_words(flat.view(np.uint32)))
    return zlib.crc32(memoryview(flat).cast("B"))


CHECKSUM_NAME = "fletcher64x4-u32"


#: the largest index read (45,755 Occ-ScanNet train frames take about 6 MB)
MAX_INDEX_BYTES: int = 256 << 20


def _read_index(index: Path) -> str:
    """The text of an index: a regular file of at most :data:`MAX_INDEX_BYTES` (a FIFO of that name would
    hang the reader, a link to ``/dev/zero`` would be read without end).

    Raises:
        DataError: not a regular file, too large, unreadable.
    """
    return read_regular(index, str(index), DataError, max_bytes=MAX_INDEX_BYTES,
                        what="ground-truth cache index").decode("utf-8")


def _open_cached(npy: Path, index: Path, frame_ids: Sequence[str],
                 grid: tuple[int, ...]) -> tuple[np.ndarray, list[int], list[bytes]] | None:
    """Memory-map a cache entry if its index and array agree with what is asked; else None."""
    try:
        meta = json.loads(_read_index(index))
        if (meta.get("version") != CACHE_FORMAT_VERSION or meta.get("checksum") != CHECKSUM_NAME
                or meta.get("frame_ids") != list(frame_ids)
                or tuple(meta.get("shape", ())) != (len(frame_ids), *grid)
                or len(meta.get("checksums", ())) != len(frame_ids)
                or len(meta.get("digests", ())) != len(frame_ids)):
            return None
        digests = [bytes.fromhex(d) for d in meta["digests"]]
        if any(len(d) != 32 for d in digests):
            return None
        packed = np.load(npy, mmap_mode="r", allow_pickle=False)
    except Exception:  # noqa: BLE001 - whatever is wrong with a cache entry, it is rebuilt, never trusted
        return None
    if packed.dtype != np.uint8 or packed.shape != (len(frame_ids), *grid):
        return None
    return packed, [int(c) for c in meta["checksums"]], digests


def _refuse_non_files(*paths: Path) -> None:
    """DataError when something that is not a regular file sits where a cache file belongs."""
    problems = [f"{p}: a {'directory' if p.is_dir() else 'non-file'} where a ground-truth cache file belongs; "
                "remove it (or point OCCBENCH_CACHE elsewhere)"
                for p in paths if os.path.lexists(p) and not (p.is_file() and not p.is_symlink())]
    if problems:
        raise DataError(problems)


#: frames read per chunk on warm passes (256 Occ-ScanNet frames = 33 MB)
_READ_CHUNK_FRAMES = 256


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
        DataError: from the reader (missing or malformed source), a target whose shape is not the reader's
            ``stored_grid``, or a directory where a cache file belongs.
    """
    for fid, target, _ in _iter(reader, frame_ids, cache_dir, with_digests=False):
        yield fid, target


def iter_targets_with_digests(reader: DatasetReader, frame_ids: Sequence[str], *,
                              cache_dir: str | Path | None = None) -> Iterator[tuple[str, np.ndarray, bytes]]:
    """:func:`iter_targets` yielding ``(frame_id, target, target_digest(frame_id, target))``.

    Warm passes take the digest from the index (computed when the entry was built, from the same bytes,
    which the per-frame checksum re-confirms); frames served from their sources are hashed as they are read.
    """
    yield from _iter(reader, frame_ids, cache_dir, with_digests=True)


def _entry_paths(reader: DatasetReader, frame_ids: list[str],
                 cache_dir: str | Path | None) -> tuple[Path, str, Path, Path]:
    """(folder, key, packed .npy, index .json) of the cache entry of ``frame_ids``; refuses non-files there."""
    folder = ground_truth_cache_dir(cache_dir)
    key = cache_key(reader, frame_ids)
    npy, index = folder / f"{key}.npy", folder / f"{key}.json"
    _refuse_non_files(npy, index)
    return folder, key, npy, index


def _iter(reader: DatasetReader, frame_ids: Sequence[str], cache_dir: str | Path | None, *,
          with_digests: bool) -> Iterator[tuple[str, np.ndarray, bytes]]:
    frame_ids = list(frame_ids)
    grid = tuple(reader.stored_grid)
    folder, key, npy, index = _entry_paths(reader, frame_ids, cache_dir)

    def from_source(fid: str) -> tuple[str, np.ndarray, bytes]:
        target = _checked(reader, fid, grid)
        return fid, target, (target_digest(fid, target) if with_digests else b"")

    if frame_ids and not reader.source_files(frame_ids[0]):
        # a reader that names no source files gives a key that no edit could ever change: never cache it
        for fid in frame_ids:
            yield from_source(fid)
        return

    cached = _open_cached(npy, index, frame_ids, grid) if index.is_file() else None
    if cached is not None:
        packed, checksums, digests = cached
        # Read the packed file in chunks with plain reads instead of serving memory-mapped pages: mapped
        # pages count in the process's resident memory, which would then grow with the split size.
        data_offset = int(packed.offset)
        del packed
        frame_size = int(np.prod(grid))
        with open(npy, "rb") as fh:
            for start in range(0, len(frame_ids), _READ_CHUNK_FRAMES):
                count = min(_READ_CHUNK_FRAMES, len(frame_ids) - start)
                fh.seek(data_offset + start * frame_size)
                chunk = np.fromfile(fh, dtype=np.uint8, count=count * frame_size)
                if chunk.size != count * frame_size:
                    chunk = None
                else:
                    chunk = chunk.reshape(count, *grid)
                    chunk.flags.writeable = False
                for j in range(count):
                    i = start + j
                    target = chunk[j] if chunk is not None else None
                    if target is None or _checksum(target) != checksums[i]:
                        # corrupt entry: never trust it; serve the rest from the sources, rebuild next time
                        _remove(index, npy)
                        for fid2 in frame_ids[i:]:
                            yield from_source(fid2)
                        return
                    yield frame_ids[i], target, digests[i]
        return

    yield from _build(reader, frame_ids, grid, folder, npy, index, key, with_digests)


def target_digests(reader: DatasetReader, frame_ids: Sequence[str], *,
                   cache_dir: str | Path | None = None) -> list[bytes]:
    """The :func:`target_digest` of each frame: from a valid cache entry's index without reading the packed
    targets, else through :func:`iter_targets_with_digests` (which builds the entry)."""
    frame_ids = list(frame_ids)
    if frame_ids and reader.source_files(frame_ids[0]):
        _, _, npy, index = _entry_paths(reader, frame_ids, cache_dir)
        cached = _open_cached(npy, index, frame_ids, tuple(reader.stored_grid)) if index.is_file() else None
        if cached is not None:
            return cached[2]
    return [d for _, _, d in iter_targets_with_digests(reader, frame_ids, cache_dir=cache_dir)]


def _checked(reader: DatasetReader, frame_id: str, grid: tuple[int, ...]) -> np.ndarray:
    target = reader.load_target(frame_id)
    if target.shape != grid or target.dtype != np.uint8:
        raise DataError(f"frame {frame_id}: target has shape {target.shape} dtype {target.dtype}, "
                        f"expected {grid} uint8")
    return target


#: a temporary packed file untouched this long and locked by no process is a killed build's (seconds)
ABANDONED_AFTER_S: float = 60.0


def remove_abandoned_builds(folder: Path) -> int:
    """Delete the temporary packed files (``.<key>.*.npy.tmp``) in ``folder`` that a killed build left (SIGKILL,
    OOM killer, power loss: as large as the split, e.g. GBs); returns how many.

    A build holds an ``flock`` on its file until it ends; one that nobody holds and that is older than
    :data:`ABANDONED_AFTER_S` (not one just created, before its lock) is abandoned.
    """
    import time

    removed = 0
    for path in folder.glob(".*.npy.tmp"):
        try:
            with open(path, "rb") as fh:
                if time.time() - os.fstat(fh.fileno()).st_mtime < ABANDONED_AFTER_S:
                    continue
                try:
                    fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    continue  # a build in progress
                path.unlink()
                removed += 1
        except OSError:
            continue
    return removed


def _reserve(path: Path) -> None:
    """Allocate the disk blocks of the (sparse) file ``path`` now, so that a full disk is an OSError here and
    not a SIGBUS that kills the process at the first memory-mapped write to a page it cannot back."""
    import errno

    with open(path, "r+b") as fh:
        size = os.fstat(fh.fileno()).st_size
        try:
            if size:
                os.posix_fallocate(fh.fileno(), 0, size)
        except OSError as exc:
            if exc.errno not in (errno.EINVAL, errno.EOPNOTSUPP, errno.ENOSYS):
                raise  # no room (ENOSPC), over the file-size limit (EFBIG): not cached
            # a file system that cannot reserve blocks: written as before, unreserved


def _build(reader: DatasetReader, frame_ids: list[str], grid: tuple[int, ...], folder: Path, npy: Path,
           index: Path, key: str, with_digests: bool) -> Iterator[tuple[str, np.ndarray, bytes]]:
    """First pass: stream from the reader while packing into a temporary .npy, then publish atomically."""
    tmp: Path | None = None
    held = None  # the builder's flock on its temporary file: a file nobody holds was left by a killed build
    try:
        folder.mkdir(parents=True, exist_ok=True)
        remove_abandoned_builds(folder)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{key}.", suffix=".npy.tmp", dir=folder)
        tmp = Path(tmp_name)
        held = os.fdopen(fd, "rb")
        fcntl.flock(held.fileno(), fcntl.LOCK_EX)
        os.chmod(tmp, default_file_mode())  # mkstemp makes it 0600; the index is a plain 0666 & ~umask file
        packed = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=(len(frame_ids), *grid))
        _reserve(tmp)
    except OSError:  # read-only or full cache folder: serve without caching
        if tmp is not None:
            packed = None  # unmap before the file goes
            _remove(tmp)
        if held is not None:
            held.close()
        for fid in frame_ids:
            target = _checked(reader, fid, grid)
            yield fid, target, (target_digest(fid, target) if with_digests else b"")
        return
    checksums: list[int] = []
    digests: list[str] = []
    complete = False
    try:
        for i, fid in enumerate(frame_ids):
            target = _checked(reader, fid, grid)
            packed[i] = target
            checksums.append(_checksum(target))
            digest = target_digest(fid, target)  # always: the index must hold every frame's digest
            digests.append(digest.hex())
            yield fid, target, digest
        packed.flush()
        del packed
        _refuse_non_files(npy, index)  # something may have appeared there while we were building
        meta = {"version": CACHE_FORMAT_VERSION, "reader": f"{type(reader).__module__}.{type(reader).__qualname__}",
                "root": str(reader.root.resolve()), "shape": [len(frame_ids), *grid], "frame_ids": frame_ids,
                "checksum": CHECKSUM_NAME, "checksums": checksums, "digests": digests}
        try:
            os.replace(tmp, npy)
            atomic_write_text(index, json.dumps(meta))  # written last: the index is the commit marker
        except OSError:  # no room for the index: every frame was served; the entry is simply not kept
            _remove(npy)
        complete = True
    finally:
        if not complete:  # error, or the consumer stopped early: leave nothing half-written behind
            _remove(tmp)
        held.close()


def verify_cache_sources(reader: DatasetReader, *, cache_dir: str | Path | None = None,
                         on_frame: Callable[[], None] | None = None) -> tuple[int, int, list[str]]:
    """Re-read, from the sources, every frame of every cache entry built from ``reader``'s root, and compare
    its :func:`target_digest` with the one the entry recorded (``occbench data check --deep``).

    An entry with a changed frame is removed (the next evaluation rebuilds it from the sources); a frame
    whose source cannot be read any more is reported too.

    Returns:
        ``(entries checked, frames checked, problems)``; one problem line per changed frame.
    """
    folder = ground_truth_cache_dir(cache_dir)
    reader_name = f"{type(reader).__module__}.{type(reader).__qualname__}"
    root = str(reader.root.resolve())
    grid = tuple(reader.stored_grid)
    entries = frames = 0
    problems: list[str] = []
    current: dict[str, bytes | DataError] = {}  # a frame held by several entries is read once
    if not folder.is_dir():
        return 0, 0, []
    for index in sorted(folder.glob("*.json")):
        try:
            meta = json.loads(_read_index(index))
        except (DataError, ValueError):  # not a regular file, too large, not JSON: never served, nothing to verify
            continue
        if not isinstance(meta, dict) or meta.get("reader") != reader_name or meta.get("root") != root:
            continue
        ids, recorded = meta.get("frame_ids"), meta.get("digests")
        if meta.get("version") != CACHE_FORMAT_VERSION or not isinstance(ids, list) \
                or not isinstance(recorded, list) or len(recorded) != len(ids):
            continue  # an entry of another format is never served: nothing to verify
        entries += 1
        changed = False
        for fid, want in zip(ids, recorded, strict=True):
            frames += 1
            if on_frame is not None:
                on_frame()
            if fid not in current:
                try:
                    current[fid] = target_digest(fid, _checked(reader, fid, grid))
                except DataError as exc:
                    current[fid] = exc
            got = current[fid]
            if isinstance(got, DataError):
                problems.append(f"frame {fid}: its source cannot be read any more ({got.problems[0]})")
                changed = True
                continue
            if got.hex() != want:
                problems.append(f"frame {fid}: ground truth differs from the cache entry {index.stem} built from "
                                "it; entry removed (rebuilt on the next evaluation)")
                changed = True
        if changed:
            _remove(index, index.with_suffix(".npy"))
    return entries, frames, problems


def empty_frames(reader: DatasetReader, frame_ids: Sequence[str], *,
                 cache_dir: str | Path | None = None) -> list[str]:
    """Frames whose stored target has no voxel of a class 1..254 (0 = empty and 255 = unknown do not count),
    in order; read through :func:`iter_targets`.

    Under ISO's 255 -> 0 such a frame is all empty and makes ``geo_scal_loss`` NaN (ISO issue #10).
    """
    out = []
    for fid, target in iter_targets(reader, frame_ids, cache_dir=cache_dir):
        flat = target.reshape(-1)
        if not np.any((flat != 0) & (flat != 255)):
            out.append(fid)
    return out


def clear_cache(cache_dir: str | Path | None = None) -> int:
    """Delete every ground-truth cache entry; return the number of files removed."""
    folder = ground_truth_cache_dir(cache_dir)
    removed = 0
    if folder.is_dir():
        for p in folder.iterdir():
            if p.suffix in (".npy", ".json", ".tmp"):
                _remove(p)
                removed += 1
    return removed


__all__ = [
    "cache_key", "clear_cache", "default_cache_root", "empty_frames", "iter_targets", "iter_targets_with_digests",
    "target_digests", "verify_cache_sources",
]
