"""Two-process DDP on CPU (gloo) through torchrun: sharded training and eval, merged exactly."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")


def test_torchrun_two_processes_cpu(tmp_path: Path) -> None:
    from occbench.results import load_result, verify_result
    from occbench.synth import SynthConfig, generate_dataset

    torchrun = shutil.which("torchrun") or str(Path(sys.executable).with_name("torchrun"))
    root = tmp_path / "tiny"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=3, seed=0), root)
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [torchrun, "--standalone", "--nproc_per_node", "2", "-m", "occbench", "run-baseline", "monoscene",
         "--data-root", str(root), "--epochs", "1", "--out", str(out), "--set", "data.image_size=64x48",
         "--set", "model.feature=8", "--set", "model.decoder_features=64", "--set", "train.batch_size=2",
         "--set", "train.validate_every=1"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = load_result(out / "results.json")
    assert verify_result(result) == []
    assert result["extra"]["world_size"] == 2
    assert result["n_frames"] == 2  # both eval frames, each predicted by exactly one rank
    assert result["extra"]["training"]["steps"] == 2  # 4 frames / (2 ranks x 1 per rank)
    # the in-training validation (occbench.integrations.torchmetrics.SSCMetric, one frame per rank, all-reduced) is
    # exact
    (val,) = result["extra"]["training"]["validation"]
    assert val["miou"] == result["miou"]
    # only rank 0 reports: one score table and one headline line ("IoU x  mIoU y ...")
    assert proc.stdout.count("wrote ") == 1
    assert sum(line.startswith("IoU ") for line in proc.stdout.splitlines()) == 1
