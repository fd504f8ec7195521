"""CPU ranks started by run-baseline itself (occbench_baselines.common.ranks): splitting, errors, equivalence."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from occbench.errors import DataError, UsageError  # noqa: E402
from occbench_baselines.common.ranks import default_ranks, spawn_ranks  # noqa: E402
from occbench_baselines.common.trainer import micro_batches  # noqa: E402


def test_micro_batches_cut_a_batch_into_equal_passes() -> None:
    assert micro_batches([5, 6, 7, 8], None) == [[5, 6, 7, 8]]
    assert micro_batches([5, 6, 7, 8], 1) == [[5], [6], [7], [8]]
    assert micro_batches([5, 6, 7, 8], 2) == [[5, 6], [7, 8]]
    for bad in (0, 3, -1):
        with pytest.raises(UsageError, match="micro_batch"):
            micro_batches([5, 6, 7, 8], bad)


@pytest.mark.parametrize(("batch", "micro", "requested", "expected"), [
    (4, 1, None, 4), (4, 2, None, 2), (4, None, None, 1), (2, 1, None, 2),  # default: one per micro-batch
    (4, 1, 1, 1), (4, 1, 2, 2), (4, None, 2, 2), (4, 2, 2, 2),
])
def test_default_ranks(batch: int, micro: int | None, requested: int | None, expected: int) -> None:
    assert default_ranks(batch, micro, requested) == expected


@pytest.mark.parametrize(("batch", "micro", "requested"), [(4, 1, 3), (4, 2, 4), (2, None, 4), (4, 1, 0)])
def test_default_ranks_refuses_an_uneven_split(batch: int, micro: int | None, requested: int) -> None:
    with pytest.raises(UsageError, match="--ranks"):
        default_ranks(batch, micro, requested)


# --------------------------------------------------------------------------- spawned targets (module level)


def _raise_data_error(path: str) -> None:
    if os.environ["RANK"] == "1":
        raise DataError([f"{path}: broken on rank 1", "second line"])
    import time

    time.sleep(30)  # rank 0 would wait in a collective: it must be stopped, not waited for


def _crash(_: str) -> None:
    raise ZeroDivisionError("boom")


def _die(_: str) -> None:
    os._exit(3)


def _write_rank(path: str) -> None:
    Path(path, f"rank{os.environ['RANK']}of{os.environ['WORLD_SIZE']}").write_text(os.environ["MASTER_PORT"])


def test_spawn_ranks_sets_the_torchrun_environment(tmp_path: Path) -> None:
    spawn_ranks(_write_rank, 3, (str(tmp_path),))
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["rank0of3", "rank1of3", "rank2of3"]
    assert len({(tmp_path / n).read_text() for n in names}) == 1  # one rendezvous port


def test_a_failing_rank_raises_its_error_in_the_caller_and_stops_the_others(tmp_path: Path) -> None:
    import time

    t0 = time.perf_counter()
    with pytest.raises(DataError) as info:
        spawn_ranks(_raise_data_error, 2, ("x.h5",))
    assert info.value.problems == ["x.h5: broken on rank 1", "second line"]
    assert time.perf_counter() - t0 < 25  # rank 0 (sleeping 30 s) was terminated


def test_a_crash_or_a_silent_death_is_a_runtime_error() -> None:
    with pytest.raises(RuntimeError, match="ZeroDivisionError"):
        spawn_ranks(_crash, 2, ("",))
    with pytest.raises(RuntimeError, match="exit status 3"):
        spawn_ranks(_die, 2, ("",))


# --------------------------------------------------------------------------- the recipe does not depend on ranks

TINY = ["--epochs", "1", "--set", "data.image_size=64x48", "--set", "model.feature=8",
        "--set", "model.decoder_features=64", "--set", "train.batch_size=2", "--set", "train.micro_batch=1"]


def _run(tmp_path: Path, root: Path, name: str, *extra: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "occbench", "run-baseline", "monoscene", "--data-root", str(root),
                           "--out", str(tmp_path / name), *TINY, *extra],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)


def test_one_process_and_two_ranks_train_the_same_model(tmp_path: Path) -> None:
    """Micro-batches of one frame in one process = one frame per rank in two ranks: the same weights after
    training, up to the float order of the gradient sum (and one report, from rank 0)."""
    from occbench.results import load_result
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path / "tiny"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=3, seed=0), root)
    one = _run(tmp_path, root, "one", "--ranks", "1")
    two = _run(tmp_path, root, "two")  # default: batch 2 / micro-batch 1 = 2 ranks
    assert one.returncode == 0, one.stderr[-3000:]
    assert two.returncode == 0, two.stderr[-3000:]
    r1, r2 = load_result(tmp_path / "one" / "results.json"), load_result(tmp_path / "two" / "results.json")
    assert (r1["extra"]["world_size"], r2["extra"]["world_size"]) == (1, 2)
    assert r2["extra"]["ranks_started_by"] == "run-baseline" and r2["extra"]["threads"]["share"] == 2
    assert r1["extra"]["training"]["steps"] == r2["extra"]["training"]["steps"] == 2
    # the logged losses are the step's (both frames), not rank 0's frame only
    final1, final2 = r1["extra"]["training"]["final_losses"], r2["extra"]["training"]["final_losses"]
    assert final1.keys() == final2.keys()
    assert all(final2[k] == pytest.approx(final1[k], rel=1e-4, abs=1e-5) for k in final1)
    assert sum(line.startswith("IoU ") for line in two.stdout.splitlines()) == 1
    assert "Warning" not in two.stderr  # DDP's buffer switch is set the way this torch wants it
    weights = {name: torch.load(tmp_path / name / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
               for name in ("one", "two")}
    assert weights["one"].keys() == weights["two"].keys()
    assert all(torch.allclose(weights["one"][k], weights["two"][k], rtol=1e-4, atol=1e-5)
               for k in weights["one"] if weights["one"][k].is_floating_point())
    # the control: BatchNorm over both frames of the step (no micro-batches) is another computation, and the
    # comparison above sees it
    whole = _run(tmp_path, root, "whole", "--ranks", "1", "--set", "train.micro_batch=none")
    assert whole.returncode == 0, whole.stderr[-3000:]
    w3 = torch.load(tmp_path / "whole" / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert not all(torch.allclose(weights["one"][k], w3[k], rtol=1e-4, atol=1e-5)
                   for k in w3 if w3[k].is_floating_point())


def test_ranks_on_a_gpu_run_are_refused_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "occbench", "run-baseline", "monoscene", "--device", "cuda",
                           "--ranks", "2", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "--ranks 2" in proc.stderr or "--device cuda" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_running_statistics_of_a_step_are_the_mean_over_its_micro_batches() -> None:
    """Hand-computed: BatchNorm momentum m = 0.1, start r = 0; micro-batches with means 2 and 4 give
    r' = 0.9 * 0 + 0.1 * (2 + 4) / 2 = 0.3 (not the 0.1 * 4 + 0.9 * 0.2 = 0.58 of two updates in a row), and
    one tracked batch per step."""
    from torch import nn

    from occbench_baselines.common.trainer import MicroBatchNormStats

    bn = nn.BatchNorm1d(1, momentum=0.1)
    stats = MicroBatchNormStats(bn, world=1)
    stats.begin_step()
    for value in (2.0, 4.0):
        bn(torch.full((3, 1), value) + torch.tensor([[-1.0], [0.0], [1.0]]))  # mean value, unbiased var 1
        stats.after_pass()
    stats.end_step()
    assert bn.running_mean.item() == pytest.approx(0.3)
    assert bn.running_var.item() == pytest.approx(0.9 * 1.0 + 0.1 * 1.0)
    assert int(bn.num_batches_tracked) == 1
