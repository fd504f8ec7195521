"""Ground-truth cache: packs on first pass, memory-maps later, invalidates on source change, rebuilds corrupt."""

from __future__ import annotations

import json
import os
import pickle
import time
from pathlib import Path

import numpy as np
import pytest

from datasets_fixtures import call_within, occscannet_record, random_occ_target, write_occscannet
from occbench.datasets.cache import cache_key, clear_cache, default_cache_root, iter_targets
from occbench.datasets.occscannet import OccScanNetReader

IDS = [f"scene{s:04d}_00/{f:05d}" for s in range(2) for f in range(3)]


@pytest.fixture()
def root(tmp_path: Path) -> Path:
    frames = {fid: occscannet_record(random_occ_target(i)) for i, fid in enumerate(IDS)}
    write_occscannet(tmp_path / "data", frames, {"val_subscenes.txt": IDS}, media=False)
    return tmp_path / "data"


class CountingReader(OccScanNetReader):
    """Counts how many targets are read from the sources."""

    def __init__(self, root: Path) -> None:
        super().__init__(root)
        self.loads = 0

    def load_target(self, frame_id: str) -> np.ndarray:
        self.loads += 1
        return super().load_target(frame_id)


def _entries(cache: Path) -> list[str]:
    return sorted(p.name for p in (cache / "gt").iterdir())


def test_first_pass_packs_later_passes_mmap(root: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    reader = CountingReader(root)
    first = [(fid, t.copy()) for fid, t in iter_targets(reader, IDS, cache_dir=cache)]
    assert [fid for fid, _ in first] == IDS and reader.loads == len(IDS)
    for i, (_, t) in enumerate(first):
        assert np.array_equal(t, random_occ_target(i))
    names = _entries(cache)
    assert len(names) == 2 and {Path(n).suffix for n in names} == {".npy", ".json"}  # no pickle, no tmp
    packed = np.load(cache / "gt" / [n for n in names if n.endswith(".npy")][0], allow_pickle=False)
    assert packed.shape == (len(IDS), 60, 60, 36) and packed.dtype == np.uint8
    second = list(iter_targets(reader, IDS, cache_dir=cache))
    assert reader.loads == len(IDS), "warm pass must not read the sources"
    for (fid, t), (fid1, t1) in zip(second, first):
        assert fid == fid1 and np.array_equal(t, t1)
        assert not t.flags.writeable


def test_changed_source_invalidates(root: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    reader = CountingReader(root)
    list(iter_targets(reader, IDS, cache_dir=cache))
    key_before = cache_key(reader, IDS)
    pkl = root / "gathered_data" / "scene0001_00" / "00002.pkl"
    new_target = random_occ_target(99)
    pkl.write_bytes(pickle.dumps(occscannet_record(new_target)))
    st = pkl.stat()
    os.utime(pkl, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # make sure mtime_ns differs
    assert cache_key(reader, IDS) != key_before
    loads = reader.loads
    got = dict((fid, t.copy()) for fid, t in iter_targets(reader, IDS, cache_dir=cache))
    assert reader.loads == loads + len(IDS), "rebuilt from the sources"
    assert np.array_equal(got[IDS[-1]], new_target)
    # a different frame list or a different root is a different key
    assert cache_key(reader, IDS[:3]) != cache_key(reader, IDS)


def test_same_size_rewrite_with_restored_mtime_invalidates(root: Path, tmp_path: Path) -> None:
    """A source rewritten in place at the same size with its mtime put back (as ``touch -r`` or ``rsync -t``
    leave it) is served from the sources, not from the old entry (size and mtime alone kept the old key)."""
    cache = tmp_path / "cache"
    reader = CountingReader(root)
    list(iter_targets(reader, IDS, cache_dir=cache))
    pkl = root / "gathered_data" / "scene0001_00" / "00002.pkl"
    old = pkl.read_bytes()
    st = pkl.stat()
    time.sleep(0.01)  # the change time moves on with the clock
    new_target = random_occ_target(99)
    data = pickle.dumps(occscannet_record(new_target))
    assert len(data) == len(old), "the fixture's records pickle to one size"
    with open(pkl, "r+b") as f:  # same inode, same size
        f.write(data)
    os.utime(pkl, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert pkl.stat().st_size == st.st_size and pkl.stat().st_mtime_ns == st.st_mtime_ns
    got = dict((fid, t.copy()) for fid, t in iter_targets(reader, IDS, cache_dir=cache))
    assert np.array_equal(got[IDS[-1]], new_target)


def test_corrupt_cache_is_never_trusted(root: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    reader = CountingReader(root)
    list(iter_targets(reader, IDS, cache_dir=cache))
    npy = next((cache / "gt").glob("*.npy"))
    # flip bytes inside frame 3's data: the checksum catches it, the frame comes from its source
    raw = bytearray(npy.read_bytes())
    offset = len(raw) - (len(IDS) - 3) * 60 * 60 * 36 + 1000
    raw[offset:offset + 10] = bytes([7] * 10)
    npy.write_bytes(bytes(raw))
    got = [(fid, t.copy()) for fid, t in iter_targets(reader, IDS, cache_dir=cache)]
    for i, (_, t) in enumerate(got):
        assert np.array_equal(t, random_occ_target(i))
    assert not list((cache / "gt").iterdir()), "corrupt entry removed"
    list(iter_targets(reader, IDS, cache_dir=cache))  # rebuilt
    assert len(_entries(cache)) == 2
    # truncated array and garbage index: rebuilt, correct
    npy = next((cache / "gt").glob("*.npy"))
    npy.write_bytes(npy.read_bytes()[:5000])
    loads = reader.loads
    got = [t.copy() for _, t in iter_targets(reader, IDS, cache_dir=cache)]
    assert reader.loads == loads + len(IDS) and np.array_equal(got[0], random_occ_target(0))
    npy = next((cache / "gt").glob("*.npy"))
    npy.write_bytes(npy.read_bytes()[:20])  # not even a whole .npy header
    got = [t.copy() for _, t in iter_targets(reader, IDS, cache_dir=cache)]
    assert np.array_equal(got[1], random_occ_target(1))
    index = next((cache / "gt").glob("*.json"))
    index.write_text(json.dumps({"version": 1, "frame_ids": IDS, "checksums": "x"}))
    got = [t.copy() for _, t in iter_targets(reader, IDS, cache_dir=cache)]
    assert np.array_equal(got[2], random_occ_target(2))
    index.write_text("{not json")
    got = [t.copy() for _, t in iter_targets(reader, IDS, cache_dir=cache)]
    assert np.array_equal(got[5], random_occ_target(5))
    assert json.loads(index.read_text())["frame_ids"] == IDS


def test_interrupted_first_pass_leaves_nothing(root: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    reader = CountingReader(root)
    it = iter_targets(reader, IDS, cache_dir=cache)
    next(it)
    it.close()
    assert _entries(cache) == []
    # a missing source fails loudly and leaves no entry
    (root / "gathered_data" / "scene0000_00" / "00001.pkl").unlink()
    with pytest.raises(Exception, match="00001.pkl"):
        list(iter_targets(reader, IDS, cache_dir=cache))
    assert _entries(cache) == []


def test_default_cache_root_from_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, root: Path) -> None:
    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "envcache"))
    assert default_cache_root() == tmp_path / "envcache"
    list(iter_targets(OccScanNetReader(root), IDS))
    assert len(list((tmp_path / "envcache" / "gt").iterdir())) == 2
    assert clear_cache() == 2


def test_unwritable_cache_still_streams(root: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")  # a file where the cache folder should be
    got = [fid for fid, _ in iter_targets(OccScanNetReader(root), IDS, cache_dir=blocker)]
    assert got == IDS


def test_cache_folder_without_room_streams_and_leaves_nothing(root: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """Old code mapped a sparse packed file and wrote into it: on a disk with less room than the split (a 3 MB
    tmpfs, 172 kB free) `occbench eval` died of SIGBUS (exit 135, no message) and left the partial file behind,
    and when even creating the map failed it left an empty ``.npy.tmp`` on every run."""
    import errno

    import occbench.datasets.cache as cache_module

    def no_room(fd: int, offset: int, length: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(cache_module.os, "posix_fallocate", no_room)  # the disk cannot hold the entry
    cache = tmp_path / "cache"
    got = [(fid, t.copy()) for fid, t in iter_targets(OccScanNetReader(root), IDS, cache_dir=cache)]
    assert [fid for fid, _ in got] == IDS
    assert all(np.array_equal(t, random_occ_target(i)) for i, (_, t) in enumerate(got))
    assert _entries(cache) == []  # streamed, nothing built, no temporary file left

    def no_map(*args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np.lib.format, "open_memmap", no_map)
    assert [fid for fid, _ in iter_targets(OccScanNetReader(root), IDS, cache_dir=cache)] == IDS
    assert _entries(cache) == []


def test_next_build_removes_what_a_killed_build_left(root: Path, tmp_path: Path) -> None:
    """Old code: an eval killed (SIGKILL, OOM killer) while building an entry left its packed temporary file,
    as large as the split, in the cache folder for good. A build in progress (its flock held) is left alone."""
    import fcntl
    import time

    gt = tmp_path / "cache" / "gt"
    gt.mkdir(parents=True)
    killed, running = gt / ".0123abcd.killed.npy.tmp", gt / ".4567cdef.running.npy.tmp"
    for path in (killed, running):
        path.write_bytes(b"\0" * 1000)
        old = time.time() - 3600
        os.utime(path, (old, old))
    with open(running, "rb") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX)  # what a live build holds
        assert [fid for fid, _ in iter_targets(OccScanNetReader(root), IDS, cache_dir=tmp_path / "cache")] == IDS
    assert not killed.exists() and running.exists()
    assert sorted(Path(n).suffix for n in _entries(tmp_path / "cache")) == [".json", ".npy", ".tmp"]


def test_checksum_sees_flips_and_moves() -> None:
    from occbench.datasets.cache import _checksum

    target = random_occ_target(0)
    base = _checksum(target)
    flipped = target.copy()
    flipped[10, 20, 30] ^= 1
    moved = target.copy().reshape(-1)
    moved[:4], moved[4:8] = target.reshape(-1)[4:8], target.reshape(-1)[:4]
    assert not np.array_equal(moved, target.reshape(-1))
    assert _checksum(flipped) != base and _checksum(moved.reshape(target.shape)) != base
    same_lane = target.copy().reshape(-1)  # words 0 and 4 share a Fletcher lane: the second sum sees the move
    same_lane[:4], same_lane[16:20] = target.reshape(-1)[16:20], target.reshape(-1)[:4]
    assert not np.array_equal(same_lane, target.reshape(-1))
    assert _checksum(same_lane.reshape(target.shape)) != base
    assert _checksum(target.copy()) == base


def test_ground_truth_dirs_name_the_root_and_the_cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """What the output-path checks treat as ground-truth input: the root (found or to be generated) and the
    cache folder."""
    from occbench.paths import ground_truth_cache_dir
    from occbench.datasets import ground_truth_dirs
    from occbench.synth import default_root_path

    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "c"))
    monkeypatch.delenv("OCCBENCH_SYNTH_OCCSCANNET_ROOT", raising=False)
    assert ground_truth_cache_dir() == tmp_path / "c" / "gt"
    assert ground_truth_dirs("synth-occscannet") == [default_root_path("synth-occscannet"), tmp_path / "c" / "gt"]
    assert default_root_path("synth-occscannet").parent == tmp_path / "c" / "synth"  # not generated
    assert ground_truth_dirs("occscannet", tmp_path / "r") == [tmp_path / "r", tmp_path / "c" / "gt"]
    assert ground_truth_dirs("not-registered", tmp_path / "r") == [tmp_path / "r", tmp_path / "c" / "gt"]
    assert ground_truth_dirs("not-registered") == [tmp_path / "c" / "gt"]


def test_the_gt_cache_and_the_synthetic_data_share_one_cache_root(monkeypatch: pytest.MonkeyPatch) -> None:
    """`OCCBENCH_CACHE=~/c` (a literal tilde) put the synthetic data under the home folder but the packed ground
    truth under a folder named "~", so the output checks guarded another folder than the one read."""
    from occbench.paths import default_cache_root, ground_truth_cache_dir
    from occbench.synth import cache_dir

    monkeypatch.setenv("OCCBENCH_CACHE", "~/occbench-test-cache")
    assert default_cache_root() == cache_dir() == Path.home() / "occbench-test-cache"
    assert ground_truth_cache_dir() == Path.home() / "occbench-test-cache" / "gt"


def test_non_utf8_root_gets_a_cache_entry(tmp_path: Path) -> None:
    frames = {fid: occscannet_record(random_occ_target(i)) for i, fid in enumerate(IDS[:2])}
    root = tmp_path / os.fsdecode(b"data\xff")
    write_occscannet(root, frames, {"val_subscenes.txt": IDS[:2]}, media=False)
    reader = OccScanNetReader(root)
    key = cache_key(reader, IDS[:2])  # the path's own bytes go into the key (it used to raise UnicodeEncodeError)
    assert key != cache_key(OccScanNetReader(tmp_path / "data"), IDS[:2])
    for _ in range(2):  # build, then a warm pass
        got = [fid for fid, _ in iter_targets(reader, IDS[:2], cache_dir=tmp_path / "cache")]
        assert got == IDS[:2]
    assert _entries(tmp_path / "cache") == [f"{key}.json", f"{key}.npy"]



def test_deep_check_skips_index_names_that_are_not_regular_files(root: Path, tmp_path: Path) -> None:
    from occbench.datasets.cache import verify_cache_sources

    cache = tmp_path / "cache"
    reader = OccScanNetReader(root)
    list(iter_targets(reader, IDS, cache_dir=cache))
    fifo = cache / "gt" / "fifo.json"
    os.mkfifo(fifo)  # opened for reading, it waits for a writer
    assert call_within(lambda: verify_cache_sources(reader, cache_dir=cache), fifo) == (1, len(IDS), [])
    (cache / "gt" / "zero.json").symlink_to("/dev/zero")  # read whole, it never ends
    assert verify_cache_sources(reader, cache_dir=cache) == (1, len(IDS), [])
