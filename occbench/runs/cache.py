"""The derived-tensor cache of the torch baselines, under the user's control (torch-free).

What it holds: per frame and input digest one ``.npz`` of the tensors the baselines derive from a frame's
geometry and targets (projection, frustums, the CRP relation matrix: ``occbench_baselines.common.pipeline``),
about 0.8-0.9 MB a frame (docs/benchmarks.md). Where: ``<cache>/derived`` with ``<cache>`` the run's
``--cache-dir``, else occbench's cache root (``$OCCBENCH_CACHE``, ``~/.cache/occbench``), never the data root
(Occ-ScanNet's 65,000 train and val frames would put about 50 GB there). ``--no-cache`` turns it off (every
frame's tensors are computed each time it is read; the packed ground truth of ``<cache>/gt``, which
``occbench eval`` shares, stays).

How big: at most ``max_bytes`` (``--cache-max``, default :data:`DEFAULT_MAX_BYTES`). Reading an entry marks it
used (its modification time is set to now), so the modification time orders entries by last use.
:func:`prune` removes the least recently used entries until the folder fits a size (``occbench data cache
--prune``, and a run before it starts, to make room for the entries it will write); a run that reaches the
bound writes no further entries (those frames are computed when read, :class:`occbench_baselines.common.pipeline
.FrameCache`). :class:`CachePlan` is what a run will add, printed before a run that will write more than
:data:`NOTICE_BYTES`.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from occbench.errors import UsageError
from occbench.paths import default_cache_root

#: the cache's folder under the cache root
DERIVED_DIRNAME = "derived"
#: what an entry's file name ends with
ENTRY_SUFFIX = ".npz"
#: the default size bound: all of NYUv2's 1,449 frames at every image size of the presets and about a third of
#: Occ-ScanNet's train and val frames at the paper preset's
DEFAULT_MAX_BYTES = 20 * 2**30
#: a run that will write more than this is announced before it starts, with the expected size
NOTICE_BYTES = 2**30

_SIZE = re.compile(r"\s*(\d+(?:\.\d+)?)\s*([kmgt]?)(i?b)?\s*", re.IGNORECASE)


def derived_cache_dir(cache_dir: str | Path | None = None) -> Path:
    """``<cache>/derived``, ``<cache>`` = ``cache_dir`` or occbench's cache root."""
    return (Path(cache_dir) if cache_dir is not None else default_cache_root()) / DERIVED_DIRNAME


def parse_size(text: str, where: str = "--cache-max") -> int:
    """Bytes of a size such as ``20G``, ``512M``, ``1.5T``, ``1000000`` (binary units: ``G`` = 2**30).

    Raises:
        UsageError: not a positive size.
    """
    match = _SIZE.fullmatch(str(text))
    if match is None:
        raise UsageError(f"{where} {text}: a size such as 20G, 512M or 1000000 (bytes)")
    value = float(match.group(1)) * 1024 ** " kmgt".index(match.group(2).lower() or " ")
    if value < 1:
        raise UsageError(f"{where} {text}: must be at least one byte")
    return int(value)


def format_size(n_bytes: float) -> str:
    """``1.5 GB``-style text (binary units, one decimal)."""
    value = float(n_bytes)
    for unit in ("B", "KB", "MB", "GB"):
        if value < 1024 or unit == "GB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{value:.1f} GB"  # pragma: no cover - the loop returns


@dataclass(frozen=True)
class Entry:
    """One cache file: its path, size in bytes and last use (modification time, ns)."""

    path: Path
    size: int
    used_ns: int


def entries(root: Path) -> list[Entry]:
    """The cache entries of ``root`` (regular ``*.npz`` files directly in it; nothing else is touched), least
    recently used first."""
    found: list[Entry] = []
    try:
        with os.scandir(root) as it:
            for item in it:
                if not item.name.endswith(ENTRY_SUFFIX) or item.name.startswith("."):
                    continue
                try:
                    st = item.stat(follow_symlinks=False)
                except OSError:
                    continue
                if item.is_file(follow_symlinks=False):
                    found.append(Entry(Path(item.path), st.st_size, st.st_mtime_ns))
    except FileNotFoundError:
        return []
    return sorted(found, key=lambda e: (e.used_ns, e.path.name))


@dataclass(frozen=True)
class PruneReport:
    """What :func:`prune` did: entries removed, bytes freed, bytes and entries left."""

    removed: int
    freed: int
    kept_bytes: int
    kept: int


def frame_key(entry_name: str) -> str:
    """The frame key of an entry's file name (``scene0000_00__00000__<digest>.npz`` -> ``scene0000_00__00000``)."""
    return entry_name[:-len(ENTRY_SUFFIX)].rsplit("__", 1)[0]


def frame_key_of(frame_id: str) -> str:
    """The key a frame's entries start with (``/`` in the frame id becomes ``__``)."""
    return frame_id.replace("/", "__")


def prune(root: Path, max_bytes: int, keep: set[str] | frozenset[str] = frozenset()) -> PruneReport:
    """Remove the least recently used entries of ``root`` until they add up to at most ``max_bytes``, never
    those of the frame keys in ``keep`` (the frames of the run about to start)."""
    found = entries(root)
    total = sum(e.size for e in found)
    removed = freed = 0
    for entry in found:
        if total <= max_bytes:
            break
        if keep and frame_key(entry.path.name) in keep:
            continue
        try:
            entry.path.unlink()
        except FileNotFoundError:  # another process pruned it first
            pass
        except OSError:
            continue
        total -= entry.size
        freed += entry.size
        removed += 1
    return PruneReport(removed, freed, total, len(found) - removed)


@dataclass(frozen=True)
class CachePlan:
    """What a run will add to the derived-tensor cache (estimated before it starts).

    ``new_frames`` frames have no entry in ``root`` yet; one entry takes about ``bytes_per_frame`` (measured on
    the run's first frame at its settings); ``current_bytes`` are there now, ``max_bytes`` is the bound;
    ``frame_keys`` (:func:`frame_key_of`) are those of every frame the run reads, which pruning for it keeps.
    """

    root: Path
    new_frames: int
    bytes_per_frame: int
    current_bytes: int
    max_bytes: int
    frame_keys: frozenset[str] = frozenset()

    @property
    def new_bytes(self) -> int:
        return self.new_frames * self.bytes_per_frame

    def notice(self) -> str | None:
        """The line printed before a run that will write more than :data:`NOTICE_BYTES`, else None."""
        if self.new_bytes <= NOTICE_BYTES:
            return None
        fits = min(self.new_bytes, self.max_bytes)
        bound = (f"bounded by --cache-max {format_size(self.max_bytes)} (least recently used entries go first"
                 f"{'; the frames beyond it are computed each time they are read' if fits < self.new_bytes else ''})")
        return (f"derived-tensor cache: about {format_size(self.new_bytes)} for {self.new_frames:,} frames "
                f"({format_size(self.bytes_per_frame)} each) will be written to {self.root}, {bound}; "
                f"--cache-dir DIR puts it elsewhere, --no-cache computes every frame each time instead")


__all__ = ["DEFAULT_MAX_BYTES", "DERIVED_DIRNAME", "ENTRY_SUFFIX", "NOTICE_BYTES", "CachePlan", "Entry",
           "PruneReport", "derived_cache_dir", "entries", "format_size", "frame_key",
           "frame_key_of", "parse_size", "prune"]
