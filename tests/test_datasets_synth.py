"""The readers and ``data check`` on the synthetic writer's output (cross-check of the two parts)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occbench.datasets import open_dataset
from occbench.datasets.check import check_dataset
from occbench.datasets.nyuv2 import targets_from_bin, targets_from_pkl
from occbench.protocols import load_protocol

synth = pytest.importorskip("occbench.synth")


@pytest.fixture(scope="module")
def synth_roots(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("synth")
    synth.generate_dataset(synth.SynthConfig("occscannet", scenes=1, views_per_scene=3, seed=3), base / "occ")
    synth.generate_dataset(synth.SynthConfig("nyuv2", scenes=3, views_per_scene=1, seed=3), base / "nyu")
    return base / "occ", base / "nyu"


def test_synth_nyuv2_bin_and_pkl_agree(synth_roots: tuple[Path, Path]) -> None:
    _, nyu = synth_roots
    reader = open_dataset("synth-nyuv2", nyu)
    proto = load_protocol("synth-nyuv2")
    ids = [fid for split in proto.splits.values() for fid in reader.frame_ids(split)]
    assert ids
    for fid in ids:
        from_pkl = targets_from_pkl(reader.target_source(fid))
        from_bin = targets_from_bin(next(nyu.glob(f"NYU*/{fid}.bin")))
        assert np.array_equal(from_pkl.target_1_4, from_bin.target_1_4)
        assert np.array_equal(from_pkl.target_1_16, from_bin.target_1_16)
        assert np.array_equal(from_pkl.cam_pose, from_bin.cam_pose)
        frame = reader.load_frame(fid)
        assert frame.image is not None and frame.image.shape == (480, 640, 3)
        assert frame.depth is not None and float(frame.depth.max()) > 0


@pytest.mark.parametrize("dataset, index", [("synth-occscannet", 0), ("synth-nyuv2", 1)])
def test_synth_check_finds_only_count_differences(synth_roots: tuple[Path, Path], dataset: str, index: int) -> None:
    report = check_dataset(dataset, synth_roots[index])
    # the tiny set has fewer frames than the default protocol expects; nothing else may be wrong
    assert report.problems
    assert all("protocol" in p and "expects" in p for p in report.problems), report.problems
