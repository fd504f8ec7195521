"""Tiny mock ground-truth datasets and submissions, for tests and benchmarks (no download, seconds to build).

A mock root holds the targets of a few frames in the stored grid of a real dataset (NYUv2 (60, 36, 60) or
Occ-ScanNet (60, 60, 36)), split lists like the real ones, and one protocol JSON per real protocol it
imitates (a copy of the shipped protocol with its name, id, dataset and expected counts changed), so the
evaluator runs on it exactly as on real data::

    bench = make_mock_benchmark(tmp / "gt", "occscannet", n_frames=8)
    register_mock_dataset(bench)                 # tests: inside monkeypatch / a fresh process
    write_submission(tmp / "pred", mock_predictions(bench))

Layout of a mock root::

    mock.json                   {"name", "like", "frame_ids": {split: [...]}}
    <split>.txt                 one frame id per line (the protocols' list files)
    targets/<frame_id>.npy      stored target_1_4, uint8 with 255 (or packed: targets.u8 + targets.txt)
    protocols/<name>.json       the mock protocols

``packed=True`` stores all targets in one flat uint8 file read with ``os.pread`` (the benchmark's fast reader:
no per-frame file opening and nothing mapped, so the resident memory stays flat).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from occbench.datasets import DATASETS, DatasetInfo, register_dataset
from occbench.datasets.base import DatasetReader, Frame
from occbench.errors import DataError
from occbench.io.outputs import atomic_write_text
from occbench.protocols import SplitSpec, load_protocol, register_protocol_file, unregister_protocol

MockKind = Literal["nyuv2", "occscannet"]
STORED_GRID: dict[str, tuple[int, int, int]] = {"nyuv2": (60, 36, 60), "occscannet": (60, 60, 36)}
#: the real protocols each mock kind imitates
IMITATED_PROTOCOLS: dict[str, tuple[str, ...]] = {
    "nyuv2": ("nyuv2",),
    "occscannet": ("occscannet", "occscannet-embodiedocc"),
}


@dataclass(frozen=True)
class MockBenchmark:
    """What :func:`make_mock_benchmark` built: the root, the dataset name and the protocol files."""

    root: Path
    name: str
    like: str
    protocol_paths: tuple[str, ...]
    frame_ids: dict[str, list[str]]

    def info(self) -> DatasetInfo:
        """The registry entry of this mock dataset."""
        env = "OCCBENCH_" + self.name.upper().replace("-", "_") + "_ROOT"
        return DatasetInfo(self.name, "occbench.testing.mocks:MockReader", self.protocol_paths[0], self.protocol_paths,
                           env)


def mock_frame_ids(like: MockKind, n_frames: int, *, scenes: int = 3, offset: int = 0) -> list[str]:
    """Frame ids in the dataset's style: ``NYU0001_0000`` or ``scene0000_00/00000`` spread over scenes."""
    if like == "nyuv2":
        return [f"NYU{offset + i + 1:04d}_0000" for i in range(n_frames)]
    per_scene = max(1, -(-n_frames // scenes))
    return [f"scene{offset + i // per_scene:04d}_00/{i % per_scene:05d}" for i in range(n_frames)]


def mock_target(like: MockKind, seed: int, *, frac_unknown: float = 0.1) -> np.ndarray:
    """A structured random stored target: floor, walls, a few boxes of random classes, unknown patches."""
    rng = np.random.default_rng(seed)
    shape = STORED_GRID[like]
    t = np.zeros(shape, dtype=np.uint8)
    height_axis = 1 if like == "nyuv2" else 2
    idx = [slice(None)] * 3
    idx[height_axis] = slice(0, 2)
    t[tuple(idx)] = 2  # floor
    idx[height_axis] = slice(shape[height_axis] - 2, shape[height_axis])
    t[tuple(idx)] = 1  # ceiling
    t[:2] = 3  # a wall
    for _ in range(int(rng.integers(3, 9))):
        lo = [int(rng.integers(0, s - 4)) for s in shape]
        hi = [min(s, a + int(rng.integers(2, 15))) for a, s in zip(lo, shape, strict=True)]
        t[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = np.uint8(rng.integers(4, 12))
    unknown = rng.random(shape) < frac_unknown
    t[unknown] = 255
    return t


def make_mock_benchmark(root: str | Path, like: MockKind = "nyuv2", *, n_frames: int = 6,
                        split: str | None = None, seed: int = 0, name: str | None = None,
                        frac_unknown: float = 0.1, packed: bool = False,
                        expected_frames: int | None = None, scenes: int = 3,
                        distinct_targets: int | None = None) -> MockBenchmark:
    """Write a mock ground-truth root with ``n_frames`` frames in the evaluation split.

    Args:
        like: which real dataset (grid, frame ids, protocols) to imitate.
        split: the split name (default: ``test`` for NYUv2, ``val`` for Occ-ScanNet).
        expected_frames: the count the mock protocols expect (default ``n_frames``; larger = partial root).
        scenes: Occ-ScanNet-style ids are spread over this many scene folders.
        distinct_targets: when given, targets cycle through this many distinct grids (fast for big mocks).
    """
    root = Path(root)
    name = name or f"mock-{like}"
    split = split or ("test" if like == "nyuv2" else "val")
    frame_ids = mock_frame_ids(like, n_frames, scenes=scenes)
    pool = distinct_targets or n_frames
    seeds = [seed * 1_000_003 + (i % pool) for i in range(n_frames)]
    (root / "protocols").mkdir(parents=True, exist_ok=True)
    atomic_write_text(root / f"{split}.txt", "".join(f + "\n" for f in frame_ids))
    if packed:
        made: dict[int, bytes] = {}
        with open(root / "targets.u8", "wb") as fh:
            for s in seeds:
                if s not in made:
                    made[s] = mock_target(like, s, frac_unknown=frac_unknown).tobytes()
                fh.write(made[s])
        atomic_write_text(root / "targets.txt", "".join(f + "\n" for f in frame_ids))
    else:
        for s, fid in zip(seeds, frame_ids, strict=True):
            path = root / "targets" / f"{fid}.npy"
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path, mock_target(like, s, frac_unknown=frac_unknown))
    protocol_paths: list[str] = []
    for base_name in IMITATED_PROTOCOLS[like]:
        raw = dict(load_protocol(base_name).raw)
        suffix = base_name.removeprefix(like)
        raw["name"] = f"{name}{suffix}"
        raw["id"] = f"{name}{suffix}_v1".replace("-", "_")
        raw["dataset"] = name
        raw["title"] = f"mock of {base_name}"
        raw["splits"] = {split: {"frames": {"kind": "list_file", "file": f"{split}.txt"},
                                 "expected_frames": expected_frames or n_frames}}
        raw["split_aliases"] = {"val" if split == "test" else "test": split}
        path = root / "protocols" / f"{raw['name']}.json"
        atomic_write_text(path, json.dumps(raw, indent=2, sort_keys=True) + "\n")
        protocol_paths.append(str(path))
    atomic_write_text(root / "mock.json", json.dumps({"name": name, "like": like, "packed": packed,
                                                      "frame_ids": {split: frame_ids}}, indent=2) + "\n")
    return MockBenchmark(root=root, name=name, like=like, protocol_paths=tuple(protocol_paths),
                         frame_ids={split: frame_ids})


def register_mock_dataset(bench: MockBenchmark) -> None:
    """Add (or replace) the mock dataset and its protocol files in the registries of this process."""
    register_dataset(bench.info(), protocol_files=bench.protocol_paths, replace=True)


@contextmanager
def mock_dataset_registered(bench: MockBenchmark) -> Iterator[MockBenchmark]:
    """Register the mock dataset and its protocols for the duration of a ``with`` block (tests), then remove
    them again: a mock must not outlive its test."""
    names = [register_protocol_file(path, replace=True).name for path in bench.protocol_paths]
    try:
        with DATASETS.registered(bench.name, bench.info()):
            yield bench
    finally:
        for name in names:
            unregister_protocol(name)


def mock_predictions(bench: MockBenchmark, *, split: str | None = None, seed: int = 1,
                     flip: float = 0.2) -> dict[str, np.ndarray]:
    """Predictions near the ground truth: 255 -> empty, then a fraction ``flip`` of voxels set at random."""
    reader = MockReader(bench.root)
    split = split or next(iter(bench.frame_ids))
    rng = np.random.default_rng(seed)
    out: dict[str, np.ndarray] = {}
    for fid in bench.frame_ids[split]:
        gt = reader.load_target(fid)
        pred = np.where(gt == 255, 0, gt).astype(np.uint8)
        noise = rng.random(pred.shape) < flip
        pred[noise] = rng.integers(0, 12, int(noise.sum()), dtype=np.uint8)
        out[fid] = pred
    return out


class MockReader(DatasetReader):
    """Reads a mock root written by :func:`make_mock_benchmark` (targets only; frames are synthetic)."""

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        meta_path = self.root / "mock.json"
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"{meta_path}: not a mock ground-truth root ({exc})") from None
        self.like: MockKind = meta["like"]
        self.stored_grid = STORED_GRID[self.like]
        self.stored_axis_order = ("x", "z", "y") if self.like == "nyuv2" else ("x", "y", "z")
        self._voxels = int(np.prod(self.stored_grid))
        self._packed_index: dict[str, int] | None = None
        self._fd: int | None = None
        if meta.get("packed"):
            ids = (self.root / "targets.txt").read_text().split()
            self._packed_index = {f: i for i, f in enumerate(ids)}
            self._fd = os.open(self.root / "targets.u8", os.O_RDONLY)  # pread is thread-safe

    def frame_ids(self, split: SplitSpec) -> list[str]:
        """Lines of the split's list file (``list_file`` specs; ``head`` honoured)."""
        spec = split.frames
        if spec.get("kind") != "list_file":
            raise DataError(f"{self.root}: mock roots hold list-file splits only")
        path = self.root / spec["file"]
        if not path.is_file():
            raise DataError(f"{path}: split list not found in the ground-truth root")
        ids = [line.strip() for line in path.read_text().splitlines() if line.strip()]
        ids = [i.removeprefix("gathered_data/").removesuffix(".pkl") for i in ids]
        head = spec.get("head")
        return ids[:head] if head else ids

    def source_files(self, frame_id: str) -> list[Path]:
        """The file a frame's target is read from (the ground-truth cache keys on its metadata)."""
        if self._packed_index is not None:
            return [self.root / "targets.u8"]
        return [self.root / "targets" / f"{frame_id}.npy"]

    def load_target(self, frame_id: str) -> np.ndarray:
        """The stored target of one frame (uint8, stored grid, 255 kept)."""
        if self._packed_index is not None:
            if frame_id not in self._packed_index:
                raise DataError(f"{self.root}: no target for frame {frame_id}")
            assert self._fd is not None  # noqa: S101 - opened with the index
            data = os.pread(self._fd, self._voxels, self._packed_index[frame_id] * self._voxels)
            return np.frombuffer(data, dtype=np.uint8).reshape(self.stored_grid)
        path = self.root / "targets" / f"{frame_id}.npy"
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DataError(f"{path}: cannot read the target ({exc})") from None

    def __del__(self) -> None:
        if getattr(self, "_fd", None) is not None:
            os.close(self._fd)  # type: ignore[arg-type]
            self._fd = None

    def load_frame(self, frame_id: str, *, with_image: bool = True) -> Frame:
        """A frame with the target and a fixed camera (no image or depth)."""
        return Frame(frame_id=frame_id, scene_id=self.scene_of(frame_id), image=None, depth=None,
                     cam_k=np.array([[518.8579, 0, 320], [0, 518.8579, 240], [0, 0, 1]], dtype=np.float64),
                     cam_pose=np.eye(4, dtype=np.float32), voxel_origin=np.zeros(3, dtype=np.float64),
                     target=self.load_target(frame_id), target_1_16=None)
