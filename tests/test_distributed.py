"""How a run's processes share its work (occbench_baselines.common.distributed): the total batch split over the
ranks, gradient accumulation, and the device and batch checks made before any process group exists."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from occbench.errors import UsageError  # noqa: E402
from occbench.runs import RankStopped, RunOptions  # noqa: E402
from occbench_baselines.common.distributed import batch_plan, check_device, pass_chunks  # noqa: E402


def test_the_total_batch_splits_evenly_over_the_ranks() -> None:
    """The official 4 frames per step: 4 on one GPU, 2 per GPU on 2, 1 per GPU on 4; 3 or 8 GPUs are refused
    (the old rule trained 8 GPUs at batch 8 and 3 GPUs at batch 3 without a word)."""
    assert [batch_plan(4, w).per_rank for w in (1, 2, 4)] == [4, 2, 1]
    for world in (3, 8):
        with pytest.raises(UsageError) as info:
            batch_plan(4, world)
        (line,) = info.value.problems
        assert f"train.batch_size=4 (the total batch over all ranks) does not split evenly over {world} ranks" in line
        assert "start 1, 2, 4 ranks" in line


def test_accumulation_cuts_a_rank_share_into_passes() -> None:
    plan = batch_plan(4, 1, accumulate=2)
    assert (plan.per_rank, plan.passes, plan.per_pass) == (4, 2, 2)
    assert pass_chunks([7, 8, 9, 10], plan) == [[7, 8], [9, 10]]
    assert pass_chunks([7, 8, 9, 10], batch_plan(4, 1)) == [[7, 8, 9, 10]]
    assert batch_plan(4, 2, micro_batch=1).as_dict() == {"total": 4, "world": 2, "per_rank": 2, "passes": 2,
                                                          "per_pass": 1, "accumulate": 1, "micro_batch": 1}
    for kwargs, match in [({"accumulate": 3}, "train.accumulate=3: does not divide the per-rank batch of 4"),
                          ({"accumulate": 0}, "train.accumulate=0: must be a positive integer"),
                          ({"accumulate": 2, "micro_batch": 1}, "give one of them"),
                          ({"micro_batch": 3}, "train.micro_batch=3")]:
        with pytest.raises(UsageError, match=match):
            batch_plan(4, 1, **kwargs)


@pytest.fixture()
def two_gpus(monkeypatch: pytest.MonkeyPatch) -> None:
    """A machine with 2 CUDA devices, as far as the device check can tell."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)


def test_device_strings_and_gpu_indices(two_gpus: None) -> None:
    check_device("cpu", 1, 0)
    check_device("cuda", 1, 0)
    check_device("cuda:1", 1, 0)
    check_device("cuda", 2, 1)  # torchrun's LOCAL_RANK 1 of 2
    cases = [("cuda:7", 1, 0, "--device cuda:7: this machine has 2 GPUs (cuda:0 to cuda:1)"),
             ("cuda:abc", 1, 0, "--device must be cpu or cuda (cuda:N for GPU N), got 'cuda:abc'"),
             ("tpu", 1, 0, "--device must be cpu or cuda (cuda:N for GPU N), got 'tpu'"),
             ("cuda:1", 2, 0, "--device cuda:1: under torchrun each rank uses GPU LOCAL_RANK; give --device cuda"),
             ("cuda", 4, 2, "rank 2 of this machine has no GPU (the machine has 2)")]
    for device, world, local, line in cases:
        with pytest.raises(UsageError) as info:
            check_device(device, world, local)
        assert len(info.value.problems) == 1 and line in info.value.problems[0]


def test_cuda_without_cuda(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(UsageError, match=r"--device cuda: no CUDA device is available \(use --device cpu\)"):
        check_device("cuda", 2, 0)


@pytest.mark.parametrize(("device", "env", "expected"), [
    ("cuda", {"WORLD_SIZE": "2", "LOCAL_RANK": "0", "RANK": "0"}, "no CUDA device is available"),
    ("cpu", {"WORLD_SIZE": "3", "LOCAL_RANK": "0", "RANK": "0"}, "does not split evenly over 3 ranks"),
])
def test_the_checks_run_before_any_process_group(device: str, env: dict, expected: str,
                                                 monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Under torchrun, NCCL's process group was set up before the device was looked at (a raw NCCL error on a
    machine without CUDA) and the batch split was checked only for CPU ranks; now both fail first."""
    import torch.distributed as dist

    from occbench_baselines.monoscene import SPEC

    def no_group(*args: object, **kwargs: object) -> None:
        raise AssertionError("a process group was set up before the checks")

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(dist, "init_process_group", no_group)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    options = RunOptions(device=device, out=tmp_path / "out")
    with pytest.raises(UsageError, match=expected):
        SPEC.run(options)
    monkeypatch.setenv("RANK", "1")  # the other ranks stop without a word: rank 0 says it once
    with pytest.raises(RankStopped) as info:
        SPEC.run(options)
    assert info.value.exit_status == 2


def test_a_bad_device_is_one_line_exit_2(tmp_path: Path) -> None:
    for device in ("cuda:abc", "tpu"):
        proc = subprocess.run([sys.executable, "-m", "occbench", "run-baseline", "monoscene", "--device", device,
                               "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr
        assert proc.stderr.strip().splitlines() == [
            f"error: --device must be cpu or cuda (cuda:N for GPU N), got {device!r}"]


def test_an_uneven_torchrun_world_is_refused_on_rank_0_only(tmp_path: Path) -> None:
    """As torchrun would start rank 0 and rank 1 of 3 (no rendezvous address set: had a process group been
    set up, it would have failed differently)."""
    base = {k: v for k, v in os.environ.items() if k not in ("MASTER_ADDR", "MASTER_PORT")}
    outs = {}
    for rank in ("0", "1"):
        env = {**base, "WORLD_SIZE": "3", "RANK": rank, "LOCAL_RANK": rank}
        outs[rank] = subprocess.run([sys.executable, "-m", "occbench", "run-baseline", "monoscene", "--preset",
                                     "paper", "--out", str(tmp_path / "o")], env=env, capture_output=True, text=True,
                                    timeout=300)
    assert outs["0"].returncode == outs["1"].returncode == 2
    assert outs["0"].stderr.strip().splitlines() == [
        "error: train.batch_size=4 (the total batch over all ranks) does not split evenly over 3 ranks: start "
        "1, 2, 4 ranks, or give a total that 3 divides"]
    assert outs["1"].stderr.strip() == "" and outs["1"].stdout.strip() == ""


@pytest.mark.slow
def test_accumulation_is_the_mean_of_its_passes(tmp_path: Path) -> None:
    """``train.accumulate=2`` over a batch of 2 on one CPU process = 2 passes of 1 frame, gradients averaged,
    running statistics moved once per step: the cpu-ranks recipe's micro-batches of 1 (``train.micro_batch=1``)
    compute exactly that, so the two runs train the same weights bit for bit; the plain batch of 2 does not."""
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path / "tiny"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=3, seed=0), root)
    tiny = ["--epochs", "1", "--set", "data.image_size=64x48", "--set", "model.feature=8",
            "--set", "model.decoder_features=64", "--set", "train.batch_size=2", "--threads", "1", "--ranks", "1"]

    def run(name: str, *extra: str) -> dict:
        proc = subprocess.run([sys.executable, "-m", "occbench", "run-baseline", "monoscene", "--data-root",
                               str(root), "--out", str(tmp_path / name), *tiny, *extra],
                              cwd=tmp_path, capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return {"state": torch.load(tmp_path / name / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"],
                "result": json.loads((tmp_path / name / "results.json").read_text())}

    acc, micro, whole = run("acc", "--set", "train.accumulate=2"), run("micro", "--set", "train.micro_batch=1"), \
        run("whole")
    assert acc["result"]["extra"]["training"]["batch"] == {"total": 2, "world": 1, "per_rank": 2, "passes": 2,
                                                           "per_pass": 1, "accumulate": 2, "micro_batch": None}
    assert all(torch.equal(acc["state"][k], micro["state"][k]) for k in acc["state"])
    assert not all(torch.equal(acc["state"][k], whole["state"][k]) for k in acc["state"])
