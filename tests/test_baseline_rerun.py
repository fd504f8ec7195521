"""``occbench run-baseline`` interrupted, repeated or pointed at other data: what a rerun into the same --out does."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

from baseline_fixtures import TINY_ISO  # noqa: E402
from occbench.cli import cli  # noqa: E402
from occbench.synth.generator import SynthConfig, generate_dataset  # noqa: E402

TINY = TINY_ISO


@pytest.fixture(scope="module")
def two_roots(tmp_path_factory) -> tuple[Path, Path]:
    """Two tiny Occ-ScanNet roots with the same frame ids (same split files) but different rooms."""
    base = tmp_path_factory.mktemp("synth")
    first, second = base / "a", base / "b"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=2, seed=0), first)
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=2, seed=1), second)
    for name in ("train_subscenes.txt", "val_subscenes.txt"):
        shutil.copy(first / name, second / name)
    return first, second


def _run(args: list) -> object:
    return CliRunner().invoke(cli, ["run-baseline", "iso", *[str(a) for a in args]], catch_exceptions=False)


def test_finished_run_on_other_data_with_the_same_frame_ids_is_refused(two_roots, tmp_path):
    """A user reruns into a finished run's --out with --data-root at other data whose frame ids are the
    same: the old code resumed the checkpoint (trained nothing) and reported the other data's scores as
    this model's training on it."""
    first, second = two_roots
    out = tmp_path / "run"
    assert _run(["--data-root", first, "--out", out, *TINY]).exit_code == 0
    before = (out / "results.json").read_bytes()
    res = _run(["--data-root", second, "--out", out, *TINY])
    assert res.exit_code == 2, res.output
    assert "trained on other data" in res.output and "Traceback" not in res.output
    assert (out / "results.json").read_bytes() == before  # nothing of the first run was replaced
    # the same data again (moved elsewhere: content, not the path, decides) resumes and trains no further
    moved = tmp_path / "moved"
    shutil.copytree(first, moved, ignore=shutil.ignore_patterns(".occbench-cache"))
    res = _run(["--data-root", moved, "--out", out, *TINY])
    assert res.exit_code == 0, res.output
    assert json.loads((out / "results.json").read_text())["extra"]["training"]["resumed_from_step"] == 1


def test_rerun_replaces_predictions_whole_and_an_interrupted_one_leaves_the_old_run(two_roots, tmp_path,
                                                                                     monkeypatch):
    """Old code wrote a rerun's frames over the old predictions/ under the old (finished-looking) manifest:
    a rerun stopped mid-prediction left old and new frames mixed beside the old results.json, and frames the
    new run does not predict stayed there for good."""
    from occbench.submissions.writer import SubmissionWriter

    first, _ = two_roots
    out = tmp_path / "run"
    assert _run(["--data-root", first, "--out", out, *TINY]).exit_code == 0
    stale = out / "predictions" / "scene0099_00" / "00000.npy"
    stale.parent.mkdir()
    shutil.copy(out / "predictions" / "scene0000_00" / "00000.npy", stale)
    frame = out / "predictions" / "scene0000_00" / "00000.npy"
    inode, results = frame.stat().st_ino, (out / "results.json").read_bytes()

    real_add = SubmissionWriter.add

    def add_then_stop(self: SubmissionWriter, frame_id: str, pred: object) -> Path:
        path = real_add(self, frame_id, pred)
        raise KeyboardInterrupt  # Ctrl-C after the first new frame

    monkeypatch.setattr(SubmissionWriter, "add", add_then_stop)
    assert _run(["--data-root", first, "--out", out, *TINY]).exit_code == 130
    assert frame.stat().st_ino == inode and (out / "results.json").read_bytes() == results  # the old run, whole
    monkeypatch.setattr(SubmissionWriter, "add", real_add)
    assert _run(["--data-root", first, "--out", out, *TINY]).exit_code == 0
    assert not stale.exists() and not (out / ".predictions.partial").exists()
    assert sorted(p.name for p in (out / "predictions").iterdir()) == ["scene0000_00", "scene0001_00",
                                                                       "submission.json"]


def test_second_run_into_a_folder_in_use_is_refused(two_roots, tmp_path):
    """Old code let two runs write one --out at once (both trained, checkpointed and predicted into it)."""
    import fcntl

    first, _ = two_roots
    out = tmp_path / "run"
    out.mkdir()
    with open(out / ".run-baseline.lock", "a+b") as held:  # what a running run-baseline holds
        fcntl.flock(held.fileno(), fcntl.LOCK_EX)
        res = _run(["--data-root", first, "--out", out, *TINY])
    assert res.exit_code == 2 and "another run-baseline is writing this folder" in res.output
    assert not (out / "checkpoints").exists()
    assert _run(["--data-root", first, "--out", out, *TINY]).exit_code == 0  # free again: it runs


class _TwoFrames:
    """The least a dataset must do for ``trainer.train``: two frames of one constant input."""

    def __len__(self) -> int:
        return 2

    def set_epoch(self, epoch: int) -> None:
        pass

    def __getitem__(self, i: int) -> dict:
        return {"x": torch.ones(3), "frame_id": f"f{i}"}


class _Linear(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lin = torch.nn.Linear(3, 1)

    def forward(self, batch: dict) -> dict:
        return {"y": self.lin(batch["x"])}

    def losses(self, outputs: dict, batch: dict, *, training: bool = True) -> dict:
        return {"total": outputs["y"].pow(2).mean()}

    def param_groups(self, lr: float) -> list[dict]:
        return [{"params": list(self.parameters())}]


def test_resumed_run_keeps_best_ckpt_the_best_of_the_whole_run(tmp_path):
    """Old code forgot the validations before an interruption: after a resume the first validation, however
    bad, replaced best.ckpt (here epoch 2's mIoU 0.2 replaced epoch 1's 0.5) and predictions used it."""
    from occbench_baselines.common import trainer as T
    from occbench_baselines.common.checkpoint_io import load_checkpoint
    from occbench_baselines.common.distributed import DistInfo

    config = T.TrainConfig(epochs=3, batch_size=2, milestones=(10,), validate_every=1)
    scores = iter([0.5, "stop", 0.2, 0.3])

    def validator(model: torch.nn.Module) -> float:
        value = next(scores)
        if value == "stop":
            raise KeyboardInterrupt  # Ctrl-C while epoch 2 is validated
        return value

    def run() -> T.TrainReport:
        return T.train(_Linear(), _TwoFrames(), config, tmp_path, device=torch.device("cpu"), seed=0,
                       dist_info=DistInfo(), meta={"config_hash": "h"}, show_progress=False, validator=validator)

    with pytest.raises(KeyboardInterrupt):
        run()
    report = run()
    best = load_checkpoint(tmp_path / "checkpoints" / "best.ckpt")
    assert best["meta"]["val_miou"] == 0.5 and best["position"]["epoch"] == 1
    assert [v["epoch"] for v in report.validation] == [1, 2, 3] and report.resumed_from_step == 1


def test_run_refuses_to_replace_a_predictions_folder_holding_other_files_and_cleans_leftovers(two_roots,
                                                                                            tmp_path):
    """A run replaces DIR/predictions whole: a folder there with the user's own files (here a nested run) is
    refused before any work; what a killed run left (partial predictions, a half-written checkpoint) goes."""
    first, _ = two_roots
    out = tmp_path / "run"
    (out / "predictions" / "mine").mkdir(parents=True)
    (out / "predictions" / "mine" / "results.json").write_text("{}")
    res = _run(["--data-root", first, "--out", out, *TINY])
    assert res.exit_code == 2 and "not predictions (e.g. mine/results.json)" in res.output
    assert (out / "predictions" / "mine" / "results.json").is_file() and not (out / "checkpoints").exists()
    shutil.rmtree(out / "predictions")
    (out / ".predictions.partial" / "scene0000_00").mkdir(parents=True)
    (out / "checkpoints").mkdir()
    half = out / "checkpoints" / ".last.ckpt.abc123.tmp"
    half.write_bytes(b"half a checkpoint")
    assert _run(["--data-root", first, "--out", out, *TINY]).exit_code == 0
    assert not half.exists() and not (out / ".predictions.partial").exists()
