"""The default synthetic datasets (generated into the cache on first use): counts, class coverage, check."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occbench.datasets import open_dataset
from occbench.datasets.check import check_dataset
from occbench.protocols import load_protocol
from occbench.synth import default_root

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", ["synth-occscannet", "synth-nyuv2"])
def test_default_dataset_matches_its_protocol_and_covers_every_class(name: str) -> None:
    root = default_root(name)
    proto = load_protocol(name)
    reader = open_dataset(name, root)
    seen = np.zeros(256, dtype=np.int64)
    scenes: dict[str, set[str]] = {}
    for split_name, split in proto.splits.items():
        ids = reader.frame_ids(split)
        assert len(ids) == split.expected_frames
        for fid in ids:
            seen += np.bincount(reader.load_target(fid).ravel(), minlength=256)
            scenes.setdefault(split_name, set()).add(reader.scene_of(fid))
    assert all(seen[c] > 0 for c in range(1, 12)), f"classes missing: {[c for c in range(1, 12) if seen[c] == 0]}"
    assert seen[255] > 0 and seen[0] > 0
    if name == "synth-occscannet":  # views of the same rooms in both splits, as ISO's 7/3 per-scene split
        assert scenes["train"] == scenes["val"] and len(scenes["train"]) == 30
    report = check_dataset(name, root, name, media=True)
    assert report.ok, report.lines()


def test_data_identity_names_the_default_data_and_not_its_folder(tmp_path: Path) -> None:
    """What a result records of its data: generator version and configuration, the default data's name when
    the configuration is a registered default's; None for a folder without synth.json (real data)."""
    from dataclasses import asdict

    from occbench import data_identity
    from occbench.synth import DEFAULT_CONFIGS, SYNTH_VERSION

    root = default_root("synth-occscannet")
    assert data_identity(root) == {"generator": "occbench.synth", "version": SYNTH_VERSION,
                                   "config": asdict(DEFAULT_CONFIGS["synth-occscannet"]),
                                   "default": f"synth-occscannet-v{SYNTH_VERSION}-seed0"}
    assert str(root) not in repr(data_identity(root))
    assert data_identity(tmp_path) is None
    (tmp_path / "synth.json").write_text("{not json")
    assert data_identity(tmp_path) is None
