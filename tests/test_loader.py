"""The DataLoader of training, validation and prediction (occbench_baselines.common.loader): the same frames and
batches whatever the number of workers, the official worker count on CUDA, frame errors kept one line."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from baseline_fixtures import TINY_ISO  # noqa: E402

from occbench.errors import DataError, UsageError  # noqa: E402
from occbench.runs.threads import cpu_loader_workers  # noqa: E402
from occbench_baselines.common.distributed import DistInfo, batch_plan, rank_batches  # noqa: E402
from occbench_baselines.common.loader import (  # noqa: E402
    LoaderSettings,
    StepSampler,
    checked,
    close_loader,
    epoch_order,
    eval_batches,
    loader_settings,
    make_loader,
)


class _Frames:
    """Items that record which (epoch, index) made them; frame 5 is broken."""

    def __len__(self) -> int:
        return 8

    def item(self, index: int, epoch: int) -> dict:
        if index == 5:
            raise DataError([f"frame f{index}: broken", "second line"])
        return {"frame_id": f"f{index}", "key": torch.tensor([epoch, index])}


def test_the_sampler_yields_the_rank_split_of_each_epoch_in_passes() -> None:
    """The frames of every rank and step are those of ``rank_batches(epoch_order(...))``, the split the trainer
    used before the DataLoader; the passes of a step (accumulation) are consecutive loader batches."""
    plan = batch_plan(4, 2, accumulate=2)
    for rank in (0, 1):
        dist_info = DistInfo(rank=rank, world=2)
        sampler = StepSampler(11, plan, seed=3, dist_info=dist_info)
        for epoch in (0, 1):
            sampler.set_epoch(epoch)
            expected = rank_batches(epoch_order(11, 3, epoch), 4, dist_info)
            assert [p for step in sampler.epoch_batches(epoch) for p in step] == [[i] for b in expected for i in b]
            assert list(sampler) == [[(epoch, i)] for b in expected for i in b]
        sampler.set_epoch(1, start=1)  # a resumed run starts at its next batch
        assert list(sampler)[0] == [(1, rank_batches(epoch_order(11, 3, 1), 4, dist_info)[1][0])]


def test_eval_batches_shard_without_duplicates() -> None:
    shards = [eval_batches(7, 2, DistInfo(rank=r, world=2)) for r in (0, 1)]
    assert shards[0] == [[(0, 0), (0, 2)], [(0, 4), (0, 6)]] and shards[1] == [[(0, 1), (0, 3)], [(0, 5)]]


@pytest.mark.parametrize("workers", [0, 2])
def test_a_frame_error_in_a_worker_keeps_its_class_and_lines(workers: int) -> None:
    """torch re-raises a worker's exception with the worker's traceback folded into the message; the loader
    brings the frame's error back as it was raised (one line per problem)."""
    loader = make_loader(_Frames(), [[(0, 0), (0, 1)], [(0, 4), (0, 5)]], LoaderSettings(workers, False, "t"), 0)
    try:
        batches = checked(loader)
        first = next(batches)
        assert first["frame_id"] == ["f0", "f1"] and first["key"].tolist() == [[0, 0], [0, 1]]
        with pytest.raises(DataError) as info:
            next(batches)
        assert info.value.problems == ["frame f5: broken", "second line"]
    finally:
        close_loader(loader)


def test_iterating_the_loader_leaves_the_global_random_stream_alone() -> None:
    """The loader's base seed comes from its own seeded generator: the model's initialisation and any stochastic
    layer see the same global stream with or without it (torch would draw from the global one)."""
    torch.manual_seed(0)
    before = torch.get_rng_state()
    loader = make_loader(_Frames(), [[(0, 0)], [(0, 1)]], LoaderSettings(0, False, "t"), seed=1)
    assert len(list(checked(loader))) == 2
    assert torch.equal(torch.get_rng_state(), before)


def test_worker_counts() -> None:
    cuda, cpu = torch.device("cuda", 0), torch.device("cpu")
    assert loader_settings(None, cuda, cores=16, others_busy=0.0, threads=16) == LoaderSettings(3, True, "official")
    assert loader_settings(5, cuda, cores=16, others_busy=0.0, threads=16) == LoaderSettings(5, True,
                                                                                          "train.num_workers")
    assert loader_settings(None, cpu, cores=2, others_busy=0.0, threads=2).workers == 0  # threads hold both cores
    assert loader_settings(None, cpu, cores=2, others_busy=0.0, threads=1).workers == 1  # --threads 1: one spare
    with pytest.raises(UsageError, match="train.num_workers=-1"):
        loader_settings(-1, cpu, cores=2, others_busy=0.0, threads=1)
    # the cores neither other processes nor the compute threads use, at most 3
    assert [cpu_loader_workers(2, 1.0, 1), cpu_loader_workers(16, 0.0, 8), cpu_loader_workers(16, 2.0, 10)] == [0, 3, 3]
    assert cpu_loader_workers(16, 0.0, 4, share=4) == 0 and cpu_loader_workers(16, 0.0, 3, share=4) == 1
    assert cpu_loader_workers(4, None, 2) == 2


# --------------------------------------------------------------------------------- end to end: bit-identical

#: ISO's cpu preset shrunk (tests/baseline_fixtures.py), for 2 epochs with validation: augmentation (jitter, flip)
#: in every epoch, a validation loader reused across epochs, prediction
RUN = [*TINY_ISO[:-2], "--set", "train.max_steps=none", "--epochs", "2", "--set", "train.validate_every=1",
       "--threads", "1"]


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("loader") / "tiny"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=4, seed=0), root)
    return root


def _run(tmp_path: Path, root: Path, name: str, workers: int, ranks: int) -> dict:
    out = tmp_path / name
    args = ["run-baseline", "iso", "--data-root", str(root), "--out", str(out), *RUN,
            "--set", f"train.num_workers={workers}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OCCBENCH_CACHE": str(tmp_path / "cache")}
    if ranks == 1:
        cmd = [sys.executable, "-m", "occbench", *args]
    else:
        torchrun = shutil.which("torchrun") or str(Path(sys.executable).with_name("torchrun"))
        cmd = [torchrun, "--standalone", "--nproc_per_node", str(ranks), "-m", "occbench", *args,
               "--set", "train.batch_size=2"]
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((out / "results.json").read_text())
    state = torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    return {"result": result, "state": state}


def _same(a: dict, b: dict) -> None:
    ra, rb = a["result"], b["result"]
    assert ra["predictions_digest"] == rb["predictions_digest"]
    assert ra["confusion_matrix"] == rb["confusion_matrix"] and ra["miou"] == rb["miou"]
    ta, tb = ra["extra"]["training"], rb["extra"]["training"]
    assert ta["final_losses"] == tb["final_losses"] and ta["validation"] == tb["validation"]
    assert ta["steps"] == tb["steps"] > 0
    assert a["state"].keys() == b["state"].keys()
    assert all(torch.equal(a["state"][k], b["state"][k]) for k in a["state"])


@pytest.mark.slow
@pytest.mark.parametrize("ranks", [1, 2])
def test_the_number_of_workers_never_changes_a_result(tmp_path: Path, tiny_root: Path, ranks: int) -> None:
    """0, 1 and 3 loader workers, one thread each (one process, and 2 gloo ranks under torchrun): the same
    weights, losses, validations and predictions, bit for bit."""
    runs = {w: _run(tmp_path, tiny_root, f"w{w}", w, ranks) for w in (0, 1, 3)}
    assert [runs[w]["result"]["extra"]["loader"]["workers"] for w in (0, 1, 3)] == [0, 1, 3]
    assert runs[3]["result"]["extra"]["world_size"] == ranks
    _same(runs[0], runs[1])
    _same(runs[0], runs[3])
