"""``occbench run-baseline iso`` end to end on a tiny synthetic dataset (real data path, real training step)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

from baseline_fixtures import TINY_ISO  # noqa: E402
from occbench.cli import cli  # noqa: E402
from occbench.synth.generator import SynthConfig, generate_dataset  # noqa: E402
from reference_data import REFERENCE_DIR, reference_file  # noqa: E402

TINY = TINY_ISO


def _run(args: list[str]):
    return CliRunner().invoke(cli, ["run-baseline", "iso", *[str(a) for a in args]], catch_exceptions=False)


def test_run_baseline_iso_tiny_end_to_end(tiny_occscannet_root, tmp_path):
    out = tmp_path / "run"
    res = _run(["--data-root", tiny_occscannet_root, "--out", out, *TINY, "--set", "fusion=paper",
                "--set", "multi_scale=true"])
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
    from occbench_baselines.common.presets import apply_overrides
    from occbench_baselines.iso import SPEC, build_model

    preset = apply_overrides(SPEC.preset("cpu", "synth-occscannet"),
                             {k: v for k, v in (p.split("=", 1) for p in TINY[1::2] if "=" in p) if "." in k})
    model = build_model(preset, (60, 60, 36), {"fusion": "paper", "multi_scale": "true"})
    model.load_state_dict(ckpt["state_dict"], strict=True)


def test_run_baseline_iso_bad_switches_are_one_line_errors(tiny_occscannet_root, tmp_path):
    for bad, expect in ((["--set", "fusion=sum"], "must be one of"),
                        (["--set", "depth_sourc=gt"], "unknown option"),
                        (["--set", "depth_source=depth-anything"], "depth_model_dir")):
        res = _run(["--data-root", tiny_occscannet_root, "--out", tmp_path / "bad", *TINY, *bad])
        assert res.exit_code == 2, res.output
        assert expect in res.output and "Traceback" not in res.output
        assert not (tmp_path / "bad" / "results.json").exists()


def test_bench_iso_gpu_script_runs_tiny_on_cpu():
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_iso_gpu.py"
    proc = subprocess.run([sys.executable, str(script), "--tiny", "--device", "cpu", "--steps", "1", "--warmup", "0",
                           "--batch", "1"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "train step" in proc.stdout and "peak memory" in proc.stdout
    assert "ISO: train step" in proc.stdout and "MonoScene: train step" in proc.stdout  # both, same batch
    assert "ISO / MonoScene: step time" in proc.stdout
    assert "MonoScene: peak memory reserved" in proc.stdout and ", allocated" in proc.stdout
    # the last figure: a real run-baseline --preset paper, its DataLoader included
    assert "MonoScene: real run-baseline --preset paper (synthetic NYUv2, data loading included): " in proc.stdout
    assert "s per step (2 steps of 1 frames, 3 loader workers" in proc.stdout
    # the trainer's setup and step, no global flag of the script's own (its times are run-baseline's)
    source = script.read_text()
    assert "setup_training(" in source and "train_step(" in source
    assert "cudnn.benchmark" not in source and "set_float32_matmul_precision" not in source


#: the paper preset shrunk to seconds (its semantics kept: official prior, frozen, DepthNet per sample)
TINY_PAPER = ["--preset", "paper", "--set", "model.encoder=efficientnet_b0", "--set", "data.image_size=64x48",
              "--set", "model.feature=4", "--set", "model.decoder_features=32", "--set", "model.depthnet_mid=8",
              "--set", "model.context_prior=false", "--set", "data.with_cp=false",
              "--set", "model.head_dilations=1", "--set", "model.process_dilations=1",
              "--set", "preset.eval_batch_size=2", "--set", "train.validate_every=0"]


@pytest.fixture()
def tiny_official_prior(monkeypatch):
    """``depth_source=official`` builds the tiny official prior (same structure; the ViT-L is tested elsewhere)."""
    from occbench_baselines.iso.official_prior import architecture as OP

    def build(model_dir=None, learned=False, seed=0):  # noqa: ANN001, ANN202, ARG001
        prior = OP.build_official_prior("tiny", frozen=not learned)
        if model_dir is not None:  # stands for the metric-indoor file: mark the weights as loaded
            prior.weights_source = str(model_dir)
        return prior

    monkeypatch.setattr(OP, "build_from_options", build)


def _tiny_paper_model():
    from occbench_baselines.common.presets import apply_overrides
    from occbench_baselines.iso import SPEC, build_model

    sets = dict(p.split("=", 1) for p in TINY_PAPER[3::2])
    preset = apply_overrides(SPEC.preset("paper", "synth-occscannet"), sets)
    return build_model(preset, (60, 60, 36), {})


def test_paper_preset_scores_a_lightning_checkpoint_and_refuses_a_partial_one(tiny_occscannet_root, tmp_path,
                                                                              tiny_official_prior):
    torch.manual_seed(3)
    model = _tiny_paper_model()
    state = model.state_dict()
    assert any(k.startswith("net_depth.core.core.pretrained.") for k in state)  # the official prior's names
    good = tmp_path / "iso_tiny.ckpt"
    torch.save({"state_dict": state, "epoch": 29, "global_step": 5970, "pytorch-lightning_version": "2.0.9",
                "callbacks": {"ModelCheckpoint{'monitor': 'val/mIoU'}": {}}, "loops": {}}, good)
    out = tmp_path / "scored"
    res = _run(["--data-root", tiny_occscannet_root, "--out", out, "--weights", good, *TINY_PAPER])
    assert res.exit_code == 0, res.output
    result = json.loads((out / "results.json").read_text())
    training = result["extra"]["training"]
    assert training["checkpoint"] == {"layout": "lightning", "epoch": 29, "global_step": 5970,
                                      "pytorch-lightning_version": "2.0.9"}
    assert "steps" not in training and not (out / "checkpoints").exists()  # no training happened
    # the predictions are the loaded model's: the same forward in this process gives the same labels
    from occbench.datasets import open_dataset
    from occbench.protocols import load_protocol
    from occbench_baselines.common.data import SSCDataset, collate
    from occbench_baselines.common.presets import apply_overrides
    from occbench_baselines.iso import SPEC

    preset = apply_overrides(SPEC.preset("paper", "synth-occscannet"), dict(p.split("=", 1) for p in TINY_PAPER[3::2]))
    reader = open_dataset("synth-occscannet", tiny_occscannet_root)
    frame_id = reader.frame_ids(load_protocol("synth-occscannet").resolve_split("val"))[0]
    ds = SSCDataset(reader, [frame_id], replace(preset.data, with_cp=False), train=False)
    with torch.no_grad():
        pred = model.eval().predict(model(collate([ds[0]])))[0].numpy()
    saved = np.load(out / "predictions" / f"{frame_id}.npy")
    assert np.array_equal(saved, pred)  # synth-occscannet evaluates in the stored grid (no axis transform)

    # a partial / mis-shaped / foreign file: one line naming the first keys, exit 2, nothing written
    bad_state = dict(state)
    bad_state.pop("net_depth.conditional_log_binomial.mlp.2.bias")
    bad_state["depthnet_1_1.depth_pred.weight"] = torch.zeros(3, 3)
    bad_state["net_depth.model.head.weight"] = torch.zeros(1)
    bad = tmp_path / "partial.ckpt"
    torch.save({"state_dict": bad_state}, bad)
    res = _run(["--data-root", tiny_occscannet_root, "--out", tmp_path / "bad", "--weights", bad, *TINY_PAPER])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if "partial.ckpt" in ln]
    assert len(lines) == 1 and "Traceback" not in res.output
    assert "1 keys missing (first: net_depth.conditional_log_binomial.mlp.2.bias)" in lines[0]
    assert "1 unexpected keys (first: net_depth.model.head.weight)" in lines[0]
    assert "depthnet_1_1.depth_pred.weight (3, 3) vs (64, 8, 1, 1)" in lines[0]
    assert not (tmp_path / "bad" / "results.json").exists()


def test_paper_preset_refuses_to_train_the_official_prior_without_its_weights(tiny_occscannet_root, tmp_path,
                                                                               tiny_official_prior):
    # (the encoder's weights chosen, random: that check comes first, tests/test_encoder_weights.py)
    res = _run(["--data-root", tiny_occscannet_root, "--out", tmp_path / "nope", *TINY_PAPER, "--epochs", "1",
                "--set", "train.max_steps=1", "--set", "model.encoder_weights=none"])
    assert res.exit_code == 2, res.output
    assert "depth_source=official has no weights" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "nope" / "results.json").exists()
    # with the metric-indoor file (stood in for here) it trains one step, prior frozen
    res = _run(["--data-root", tiny_occscannet_root, "--out", tmp_path / "yes", *TINY_PAPER, "--epochs", "1",
                "--set", "train.max_steps=1", "--set", f"depth_model_dir={tmp_path / 'metric.pt'}",
                "--set", "model.encoder_weights=none"])
    assert res.exit_code == 0, res.output
    ckpt = torch.load(tmp_path / "yes" / "checkpoints" / "last.ckpt", weights_only=True)
    optimised = sum(len(g["params"]) for g in ckpt["optimizer"]["param_groups"])
    named = [k for k, _ in _tiny_paper_model().named_parameters()]
    assert optimised == len([k for k in named if not k.startswith("net_depth.")])  # the prior is not optimised


RELEASE_RULES = REFERENCE_DIR / "golden" / "iso" / "weights_rules.json"


@pytest.mark.slow
@pytest.mark.golden
def test_release_layout_checkpoint_scores_end_to_end_at_paper_size(tmp_path):
    """``run-baseline iso --preset paper --weights`` on a release-layout random checkpoint (all 2,333 entries,
    official names, shapes and order; weights from the golden rule) and one synthetic NYUv2 test frame.

    The checkpoint's classifier bias favours class 7 by 1e4, so every voxel of the prediction must be 7 if,
    and only if, the file's weights are the ones the forward used.
    """
    from occbench_baselines.iso.official_prior.weights import seeded_state_dict

    root = tmp_path / "nyu"
    generate_dataset(SynthConfig("nyuv2", scenes=3, views_per_scene=1, seed=0), root)  # 2 train, 1 test frame
    state = seeded_state_dict(json.loads(reference_file(RELEASE_RULES).read_text()))
    assert len(state) == 2333
    state["net_3d_decoder.ssc_head_1_4.conv_classes.bias"][7] += 1e4
    ckpt = tmp_path / "iso_nyu_release_layout.ckpt"
    torch.save({"state_dict": state, "epoch": 29, "global_step": 5970, "pytorch-lightning_version": "2.0.9",
                "callbacks": {"ModelCheckpoint{'monitor': 'val/mIoU', 'mode': 'max'}": {}}, "loops": {},
                "optimizer_states": [], "lr_schedulers": []}, ckpt)
    del state
    out = tmp_path / "run"
    env = {**__import__("os").environ, "OMP_NUM_THREADS": "2"}
    try:
        proc = subprocess.run([sys.executable, "-m", "occbench", "run-baseline", "iso", "--preset", "paper",
                               "--dataset", "nyuv2", "--data-root", str(root), "--weights", str(ckpt),
                               "--out", str(out)], capture_output=True, text=True, timeout=900, env=env)
    finally:
        ckpt.unlink()  # 2.5 GB
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((out / "results.json").read_text())
    assert result["n_frames"] == 1
    assert result["extra"]["training"]["checkpoint"]["layout"] == "lightning"
    (pred_file,) = list((out / "predictions").rglob("*.npy"))
    pred = np.load(pred_file)
    assert pred.shape == (60, 36, 60) and (pred == 7).all()
