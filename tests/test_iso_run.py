"""``occbench run-baseline iso`` end to end on a tiny synthetic dataset (real data path, real training step)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

from occbench.cli import cli  # noqa: E402
from occbench.synth.generator import SynthConfig, generate_dataset  # noqa: E402

#: shrink the cpu preset to seconds: tiny image, 4 features, no CRP, one step (2 train, 2 eval frames)
TINY = ["--set", "data.image_size=64x48", "--set", "model.feature=4", "--set", "model.decoder_features=32",
        "--set", "model.depthnet_mid=8", "--set", "model.context_prior=false", "--set", "data.with_cp=false",
        "--set", "train.max_steps=1", "--set", "train.checkpoint_every=1", "--set", "preset.eval_batch_size=2",
        "--epochs", "1"]


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "occscannet"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=2, seed=0), root)
    return root


def _run(args: list[str]):
    return CliRunner().invoke(cli, ["run-baseline", "iso", *[str(a) for a in args]], catch_exceptions=False)


def test_run_baseline_iso_tiny_end_to_end(tiny_root, tmp_path):
    out = tmp_path / "run"
    res = _run(["--data-root", tiny_root, "--out", out, *TINY, "--set", "fusion=paper", "--set", "multi_scale=true"])
    assert res.exit_code == 0, res.output
    assert "mIoU" in res.output
    result = json.loads((out / "results.json").read_text())
    assert 0.0 <= result["miou"] <= 1.0 and 0.0 <= result["iou"] <= 1.0
    assert result["n_frames"] == 2
    training = result["extra"]["training"]
    assert training["steps"] == 1
    assert "depth" in training["final_losses"] and training["final_losses"]["depth"] > 0  # depth BCE trained
    assert result["extra"]["run"]["extra"] == {"fusion": "paper", "multi_scale": "true"}
    assert result["extra"]["run"]["preset"]["model"]["depth_source"] == "simulated"
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)
    assert any(k.startswith("depthnet_1_1.") for k in ckpt["state_dict"])
    # the checkpoint loads strictly into the model the spec builds for the same settings
    from occbench_baselines.common.runner import apply_overrides
    from occbench_baselines.iso import SPEC, build_model

    preset = apply_overrides(SPEC.preset("cpu", "synth-occscannet"),
                             {k: v for k, v in (p.split("=", 1) for p in TINY[1::2] if "=" in p) if "." in k})
    model = build_model(preset, (60, 60, 36), {"fusion": "paper", "multi_scale": "true"})
    model.load_state_dict(ckpt["state_dict"], strict=True)


def test_run_baseline_iso_bad_switches_are_one_line_errors(tiny_root, tmp_path):
    for bad, expect in ((["--set", "fusion=sum"], "must be one of"),
                        (["--set", "depth_sourc=gt"], "unknown option"),
                        (["--set", "depth_source=depth-anything"], "depth_model_dir")):
        res = _run(["--data-root", tiny_root, "--out", tmp_path / "bad", *TINY, *bad])
        assert res.exit_code == 2, res.output
        assert expect in res.output and "Traceback" not in res.output
        assert not (tmp_path / "bad" / "results.json").exists()


def test_bench_iso_gpu_script_runs_tiny_on_cpu():
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_iso_gpu.py"
    proc = subprocess.run([sys.executable, str(script), "--tiny", "--device", "cpu", "--steps", "1", "--warmup", "0"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "train step" in proc.stdout and "peak memory" in proc.stdout
