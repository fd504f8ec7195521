"""Tests of the training budget (fixed optimisation steps for every training fraction) and of what a run records."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")

from occbench.errors import UsageError  # noqa: E402
from occbench_baselines.common.trainer import TrainConfig, plan_budget  # noqa: E402


def test_fixed_steps_are_the_same_for_every_fraction() -> None:
    config = TrainConfig(batch_size=2, steps=240, decay_at=(2 / 3,), epochs=1, milestones=(1000,))
    plans = {n: plan_budget(config, n) for n in (21, 105, 210)}  # 10 %, 50 %, 100 % of the default 210 frames
    assert {p.steps for p in plans.values()} == {240}
    assert [(p.steps_per_epoch, p.epochs) for p in plans.values()] == [(10, 24), (52, 5), (105, 3)]
    assert {p.lr_milestones for p in plans.values()} == {(160,)}  # 2/3 of the steps, whatever the data size
    assert plans[210].rule == "fixed-steps" and plans[210].milestone_unit == "step"
    assert plans[21].as_dict() == {"rule": "fixed-steps", "steps": 240, "epochs": 24, "steps_per_epoch": 10,
                                   "lr_milestones": [160], "milestone_unit": "step"}


def test_epoch_budget_and_caps() -> None:
    config = TrainConfig(batch_size=4, epochs=3, milestones=(2,))
    plan = plan_budget(config, 10)  # 2 full batches per epoch (the last incomplete one dropped)
    assert (plan.rule, plan.steps, plan.epochs, plan.steps_per_epoch, plan.lr_milestones, plan.milestone_unit) == \
        ("epochs", 6, 3, 2, (2,), "epoch")
    assert plan_budget(TrainConfig(batch_size=4, epochs=3, max_steps=4), 10).steps == 4
    capped = plan_budget(TrainConfig(batch_size=2, steps=100, decay_at=(0.5, 0.0, 1.0), max_steps=7), 10)
    assert (capped.steps, capped.epochs, capped.lr_milestones) == (7, 2, (50,))  # 0 and 1 are no milestones
    assert plan_budget(TrainConfig(batch_size=4, steps=10), 3).steps_per_epoch == 1  # fewer frames than a batch
    assert plan_budget(TrainConfig(batch_size=4, steps=10), 10, world=2).steps_per_epoch == 2  # 2 per rank x 2


def test_fraction_of_scenes_keeps_whole_rooms_and_nests() -> None:
    from occbench.runs.frames import select_fraction

    ids = [f"scene{s:04d}_00/{v:05d}" for s in range(30) for v in range(7)]  # the default: 30 rooms x 7 views

    def scene(f: str) -> str:
        return f.split("/")[0]

    ten, half = select_fraction(ids, 0.1, 0, scene), select_fraction(ids, 0.5, 0, scene)
    assert len({scene(f) for f in ten}) == 3 and len(ten) == 21  # 3 whole rooms
    assert len({scene(f) for f in half}) == 15 and len(half) == 105 and set(ten) <= set(half)  # nested
    assert ten == [f for f in ids if f in set(ten)]  # original order
    assert select_fraction(ids, 0.1, 1, scene) != ten and select_fraction(ids, 1.0, 0, scene) == ids
    by_frame = select_fraction(ids, 0.1, 0, scene, "frame")
    assert len(by_frame) == 21 and len({scene(f) for f in by_frame}) == 21  # one view of 21 rooms
    assert set(by_frame) <= set(select_fraction(ids, 0.5, 0, scene, "frame"))
    with pytest.raises(UsageError, match="fraction-unit"):
        select_fraction(ids, 0.1, 0, scene, "room")


def test_budget_errors() -> None:
    with pytest.raises(UsageError, match="no training frame"):
        plan_budget(TrainConfig(steps=10), 0)
    with pytest.raises(UsageError, match="train.steps=0"):
        plan_budget(TrainConfig(steps=0), 10)


def test_cpu_presets_share_a_fixed_step_budget() -> None:
    from occbench_baselines.iso import cpu_preset as iso_cpu
    from occbench_baselines.monoscene import cpu_preset as mono_cpu

    mono, iso = mono_cpu("synth-occscannet").train, iso_cpu("synth-occscannet").train
    assert mono == iso and mono.steps is not None and mono.steps > 0 and mono.decay_at


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("synth") / "tiny"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=3, seed=0), root)
    return root


TINY = ["--set", "data.image_size=64x48", "--set", "model.feature=4", "--set", "model.decoder_features=32",
        "--set", "model.context_prior=false", "--set", "data.with_cp=false", "--set", "train.batch_size=1",
        "--set", "train.steps=5", "--set", "train.decay_at=0.6", "--threads", "1"]


def test_run_records_budget_threads_and_intervals_and_a_rerun_does_not_train_again(tiny_root: Path,
                                                                                  tmp_path: Path) -> None:
    """A fixed-step run on half the (4) training frames: 2 steps per epoch, 5 steps = 3 epochs, ending
    mid-epoch; rerunning the command finds the whole budget in the checkpoint and predicts the same."""
    out = tmp_path / "run"
    args = [sys.executable, "-m", "occbench", "run-baseline", "monoscene", "--data-root", str(tiny_root),
            "--train-fraction", "0.5", "--out", str(out), *TINY]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY")}
    first = subprocess.run(args, capture_output=True, text=True, timeout=600, env=env)
    assert first.returncode == 0, first.stderr[-2000:]
    result = json.loads((out / "results.json").read_text())
    training = result["extra"]["training"]
    assert training["budget"] == {"rule": "fixed-steps", "steps": 5, "epochs": 3, "steps_per_epoch": 2,
                                  "lr_milestones": [3], "milestone_unit": "step"}
    assert training["steps"] == 5 and training["n_train_frames"] == 2
    threads = result["extra"]["threads"]
    assert threads["source"] == "--threads" and threads["initial"] == threads["final"] == 1
    assert threads["omp_wait_policy"] is None  # the OpenMP runtime's default (occbench.runs.threads docstring)
    assert result["ci"]["unit"] == "scene" and result["ci"]["n_resamples"] == 10000  # as `occbench eval --ci`
    again = subprocess.run(args, capture_output=True, text=True, timeout=600, env=env)
    assert again.returncode == 0, again.stderr[-2000:]
    rerun = json.loads((out / "results.json").read_text())
    assert rerun["extra"]["training"]["resumed_from_step"] == 5 and rerun["extra"]["training"]["steps"] == 5
    assert rerun["confusion_matrix"] == result["confusion_matrix"]
