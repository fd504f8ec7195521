"""``occbench run-baseline`` interrupted, repeated or pointed at other data: what a rerun into the same --out does."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

from occbench.cli import cli  # noqa: E402
from occbench.synth.generator import SynthConfig, generate_dataset  # noqa: E402

#: the cpu ISO preset shrunk to seconds (tests/test_iso_run.py): one step, 2 train and 2 eval frames
TINY = ["--set", "data.image_size=64x48", "--set", "model.feature=4", "--set", "model.decoder_features=32",
        "--set", "model.depthnet_mid=8", "--set", "model.context_prior=false", "--set", "data.with_cp=false",
        "--set", "train.max_steps=1", "--set", "train.checkpoint_every=1", "--set", "preset.eval_batch_size=2",
        "--epochs", "1"]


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
