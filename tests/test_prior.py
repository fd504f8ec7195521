"""The non-learned prior: per-voxel mode, torch-free, end to end through ``occbench run-baseline prior``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from occbench_baselines.prior import voxel_mode


def test_voxel_mode_counts_per_position() -> None:
    a = np.array([[[0, 3, 255]]], dtype=np.uint8)
    b = np.array([[[2, 3, 255]]], dtype=np.uint8)
    c = np.array([[[2, 5, 4]]], dtype=np.uint8)
    ignore = voxel_mode([a, b, c], (1, 1, 3), unknown_as_empty=False)
    assert ignore.tolist() == [[[2, 3, 4]]]  # 255 not counted: position 2 has only the 4
    as_empty = voxel_mode([a, b, c], (1, 1, 3), unknown_as_empty=True)
    assert as_empty.tolist() == [[[2, 3, 0]]]  # 255 read as empty: two 0s beat one 4
    assert voxel_mode([], (1, 1, 2), unknown_as_empty=False).tolist() == [[[0, 0]]]  # unseen -> empty
    tie = voxel_mode([np.array([[[1]]], np.uint8), np.array([[[7]]], np.uint8)], (1, 1, 1), unknown_as_empty=False)
    assert tie.item() == 1  # ties -> the lower id


def test_prior_is_torch_free() -> None:
    code = ("import sys, occbench_baselines.prior, occbench.cli; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_run_baseline_prior_end_to_end(tmp_path: Path) -> None:
    from occbench.results import load_result, verify_result
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path / "tiny"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=3, seed=0), root)
    out = tmp_path / "prior"
    proc = subprocess.run([sys.executable, "-m", "occbench", "run-baseline", "prior", "--data-root", str(root),
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "mIoU" in proc.stdout
    result = load_result(out / "results.json")
    assert verify_result(result) == []
    assert result["n_frames"] == 2 and result["extra"]["training"]["n_train_frames"] == 4
    # every eval frame gets the same prediction: the mode of the training targets after 255 -> 0
    from occbench.datasets import open_dataset
    from occbench.protocols import load_protocol

    reader = open_dataset("synth-occscannet", root)
    proto = load_protocol("synth-occscannet")
    mode = voxel_mode([reader.load_target(f) for f in reader.frame_ids(proto.resolve_split("train"))],
                      (60, 60, 36), unknown_as_empty=True)
    for fid in reader.frame_ids(proto.resolve_split("val")):
        assert np.array_equal(np.load(out / "predictions" / f"{fid}.npy"), mode)
    bad = subprocess.run([sys.executable, "-m", "occbench", "run-baseline", "prior", "--data-root", str(root),
                          "--train-fraction", "2"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--train-fraction" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.parametrize("name", ["nope"])
def test_unknown_baseline_is_a_usage_error(name: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "occbench", "run-baseline", name], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "unknown baseline" in proc.stderr


def test_prior_rerun_replaces_old_predictions_whole_and_warns_of_a_partial_train_split(tmp_path: Path) -> None:
    """Old code wrote a rerun's frames over the old predictions/: frames it does not predict stayed there."""
    from click.testing import CliRunner

    from occbench.cli import cli
    from occbench.synth import SYNTH_VERSION, SynthConfig, generate_dataset

    root = tmp_path / "tiny"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=2, seed=0), root)
    out = tmp_path / "prior"
    args = ["run-baseline", "prior", "--data-root", str(root), "--out", str(out)]
    first = CliRunner().invoke(cli, args)
    assert first.exit_code == 0
    # trained on 2 of the 210 training frames the protocol expects: said, not silent (old code said nothing)
    assert ("warning: synth-occscannet: the training split holds 2 of the 210 frames protocol synth-occscannet "
            "expects" in first.stderr)
    # the result records what identifies the data it was scored on, not where it lay
    extra = json.loads((out / "results.json").read_text())["extra"]
    assert "data_root" not in extra and str(tmp_path) not in json.dumps(extra)
    assert extra["data"] == {"generator": "occbench.synth", "version": SYNTH_VERSION, "default": None,
                             "config": {"format": "occscannet", "scenes": 2, "views_per_scene": 2, "seed": 0}}
    stale = out / "predictions" / "scene0099_00" / "00000.npy"
    stale.parent.mkdir()
    stale.write_bytes(b"from an earlier run")
    assert CliRunner().invoke(cli, args).exit_code == 0
    assert not stale.exists() and not (out / ".predictions.partial").exists()
    assert (out / "results.json").is_file()
