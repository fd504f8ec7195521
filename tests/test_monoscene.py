"""MonoScene: shapes on both grids, official checkpoint layout, training falls / is reproducible, end to end,
resume after a kill."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from reference_data import REFERENCE_DIR, reference_file  # noqa: E402
from room_fixture import FixtureReader  # noqa: E402

from occbench_baselines.common.data import DataConfig, SSCDataset, collate  # noqa: E402
from occbench_baselines.monoscene.model import MonoScene, MonoSceneConfig  # noqa: E402

MANIFEST = REFERENCE_DIR / "checkpoints" / "monoscene_nyu_state_dict.json"
needs_manifest = pytest.mark.golden

TINY = MonoSceneConfig(encoder="efficientnet_b0", decoder_features=64, feature=8, head_dilations=(),
                       crp_dilations=(1,), process_dilations=(1,))
TINY_SET = ["--set", "data.image_size=64x48", "--set", "model.feature=8", "--set", "model.decoder_features=64",
            "--set", "train.batch_size=1"]
OCCBENCH = [sys.executable, "-m", "occbench"]


def fake_batch(grid: tuple[int, int, int], image: tuple[int, int] = (64, 48), b: int = 1) -> dict:
    w, h = image
    n = int(np.prod(grid))
    gen = torch.Generator().manual_seed(0)
    pix = torch.stack([torch.randint(-5, w + 5, (b, n), generator=gen), torch.randint(-5, h + 5, (b, n), generator=gen)], -1)
    fov = (pix[..., 0] >= 0) & (pix[..., 0] < w) & (pix[..., 1] >= 0) & (pix[..., 1] < h)
    return {"img": torch.randn(b, 3, h, w, generator=gen), "projected_pix": pix, "fov_mask": fov}


@pytest.mark.parametrize("grid", [(60, 36, 60), (60, 60, 36)])
def test_output_shapes_both_grids(grid: tuple[int, int, int]) -> None:
    torch.manual_seed(0)
    model = MonoScene(TINY, grid).eval()
    with torch.no_grad():
        out = model(fake_batch(grid))
    assert out["ssc_logit"].shape == (1, 12, *grid)
    assert out["P_logits"].shape == (1, 4, 196, 2025)
    pred = model.predict(out)
    assert pred.shape == (1, *grid) and pred.dtype == torch.uint8


@needs_manifest
def test_paper_model_reproduces_the_official_state_dict_layout() -> None:
    """Every key, shape and dtype of the released checkpoint, in the same order (built on the meta device)."""
    manifest = json.loads(reference_file(MANIFEST).read_text())
    with torch.device("meta"):
        model = MonoScene(MonoSceneConfig(), (60, 36, 60))
    state = model.state_dict()
    assert list(state) == [e["key"] for e in manifest]
    for entry in manifest:
        t = state[entry["key"]]
        assert list(t.shape) == entry["shape"], entry["key"]
        assert str(t.dtype).removeprefix("torch.") == entry["dtype"], entry["key"]
    assert sum(p.numel() for p in model.parameters()) == 298_347_156  # checkpoints/README.md


def _manifest_state(manifest: list[dict]) -> dict[str, torch.Tensor]:
    """Every manifest entry at its shape, entry i holding the value i everywhere (a zero-stride view of one
    element, so the file stays a few hundred kB while names, shapes, dtypes and order are the release's)."""
    return {e["key"]: torch.tensor(i, dtype=getattr(torch, e["dtype"])).expand(e["shape"])
            for i, e in enumerate(manifest)}


@needs_manifest
def test_released_lightning_149_checkpoint_loads_strictly_executing_nothing(tmp_path: Path, monkeypatch) -> None:
    """MonoScene's release as Lightning 1.4.9 writes it (class-keyed callbacks, AdamW / MultiStepLR state with
    its Counter, AttributeDict hparams), written here without Lightning, loads all 1,825 entries strictly."""
    from lightning_layout import CALLS, fake_lightning, lightning_149_blob

    from occbench_baselines.common.checkpoint_io import load_weights

    manifest = json.loads(reference_file(MANIFEST).read_text())
    path = tmp_path / "monoscene_nyu.ckpt"
    torch.save(lightning_149_blob(_manifest_state(manifest), fake_lightning(monkeypatch)), path)
    assert path.stat().st_size < 5_000_000
    model = MonoScene(MonoSceneConfig(), (60, 36, 60))
    info = load_weights(model, path)
    assert CALLS == []  # no Lightning class, reduction or state path ran
    assert info.layout == "lightning" and info.metadata["pytorch-lightning_version"] == "1.4.9"
    state = model.state_dict()
    assert len(state) == len(manifest) == 1825
    for i, e in enumerate(manifest):
        t = state[e["key"]]
        assert t.flatten()[0].item() == i and t.flatten()[-1].item() == i, e["key"]
    # the same file with one entry dropped and one mis-shaped: one line naming them
    broken = _manifest_state(manifest)
    broken.pop(manifest[-1]["key"])
    broken[manifest[0]["key"]] = torch.zeros(2)
    torch.save(lightning_149_blob(broken, fake_lightning(monkeypatch)), tmp_path / "broken.ckpt")
    from occbench.errors import UsageError

    with pytest.raises(UsageError) as err:
        load_weights(model, tmp_path / "broken.ckpt")
    (line,) = err.value.problems
    assert f"1 keys missing (first: {manifest[-1]['key']})" in line
    assert f"1 shape mismatches (first: {manifest[0]['key']} (2,) vs {tuple(manifest[0]['shape'])})" in line


@needs_manifest
def test_official_style_checkpoint_loads_strictly(tmp_path: Path) -> None:
    """A plain ``{"state_dict": ...}`` with every manifest key loads strictly (and with torch's weights_only)."""
    from occbench_baselines.common.checkpoint_io import load_weights

    manifest = json.loads(reference_file(MANIFEST).read_text())
    path = tmp_path / "monoscene_nyu.ckpt"
    torch.save({"state_dict": _manifest_state(manifest), "epoch": 29, "pytorch-lightning_version": "1.4.9"}, path)
    model = MonoScene(MonoSceneConfig(), (60, 36, 60))
    load_weights(model, path)
    key = "net_3d_decoder.ssc_head_1_4.conv_classes.bias"
    ref = torch.load(path, weights_only=True)["state_dict"][key]
    assert torch.equal(model.state_dict()[key], ref)


def _train_steps(n_steps: int, seed: int) -> tuple[list[float], dict]:
    reader = FixtureReader(n_train=2, n_val=1)
    ds = SSCDataset(reader, reader.frame_ids(_split("train")), DataConfig(image_size=(64, 48)), train=True, seed=seed)
    batch = collate([ds[0], ds[1]])
    torch.manual_seed(seed)
    model = MonoScene(TINY, reader.stored_grid)
    opt = torch.optim.AdamW(model.param_groups(3e-3), lr=3e-3, weight_decay=1e-4)
    losses = []
    for _ in range(n_steps):
        terms = model.losses(model(batch), batch)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
        losses.append(float(terms["total"].detach()))
    return losses, model.state_dict()


def _split(name: str):  # noqa: ANN202
    from occbench.protocols import SplitSpec

    return SplitSpec(name=name, frames={}, expected_frames=None)


def test_loss_falls_and_training_is_reproducible() -> None:
    losses, state = _train_steps(6, seed=1)
    assert losses[-1] < 0.8 * losses[0], losses
    losses2, state2 = _train_steps(6, seed=1)
    assert losses == losses2
    assert all(torch.equal(state[k], state2[k]) for k in state)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("synth") / "tiny"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=3, seed=0), root)
    return root


def _run(args: list[str], cwd: Path, **kw) -> subprocess.CompletedProcess:  # noqa: ANN003
    env = {**os.environ, "OMP_NUM_THREADS": "2"}
    return subprocess.run(OCCBENCH + args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600, **kw)


def test_run_baseline_monoscene_end_to_end(tiny_root: Path, tmp_path: Path) -> None:
    from occbench.results import load_result, verify_result

    out = tmp_path / "run"
    proc = _run(["run-baseline", "monoscene", "--data-root", str(tiny_root), "--epochs", "1", "--out", str(out),
                 *TINY_SET, "--set", "train.validate_every=1"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "mIoU" in proc.stdout and "furniture" in proc.stdout
    result = load_result(out / "results.json")
    assert verify_result(result) == []
    assert result["n_frames"] == 2 and result["extra"]["training"]["steps"] == 4
    assert (out / "checkpoints" / "last.ckpt").is_file()
    # in-training validation (occbench.metrics on all-reduced counts) agrees with the final evaluation
    (val,) = result["extra"]["training"]["validation"]
    assert val["miou"] == pytest.approx(result["miou"], abs=1e-12)
    # the predictions are a valid submission that `occbench eval` scores to the same numbers
    proc = _run(["eval", "--pred", str(out / "predictions"), "--dataset", "synth-occscannet", "--data-root", str(tiny_root),
                 "--split", "val", "--partial", "--out", str(tmp_path / "eval.json")], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    again = load_result(tmp_path / "eval.json")
    assert again["confusion_matrix"] == result["confusion_matrix"]
    # --weights: load the checkpoint instead of training, same predictions
    proc = _run(["run-baseline", "monoscene", "--data-root", str(tiny_root), "--weights",
                 str(out / "checkpoints" / "last.ckpt"), "--out", str(tmp_path / "w"), *TINY_SET], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert load_result(tmp_path / "w" / "results.json")["confusion_matrix"] == result["confusion_matrix"]


def test_bad_weights_is_a_one_line_error(tiny_root: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"not a checkpoint")
    proc = _run(["run-baseline", "monoscene", "--data-root", str(tiny_root), "--weights", str(bad),
                 "--out", str(tmp_path / "o"), *TINY_SET], tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "bad.ckpt" in proc.stderr
    # a directory (or FIFO, device) given as --weights exists: it is named as not a regular file, not "not found"
    (tmp_path / "dir.ckpt").mkdir()
    proc = _run(["run-baseline", "monoscene", "--data-root", str(tiny_root), "--weights", str(tmp_path / "dir.ckpt"),
                 "--out", str(tmp_path / "o"), *TINY_SET], tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"{tmp_path / 'dir.ckpt'}: is not a regular file" in proc.stderr
    proc = _run(["run-baseline", "monoscene", "--set", "train.bogus=1"], tmp_path)
    assert proc.returncode == 2 and "unknown option" in proc.stderr


def test_diverged_training_is_one_line_exit_1_and_writes_no_result(tiny_root: Path, tmp_path: Path) -> None:
    """A loss that turns NaN stopped the run with a FloatingPointError traceback; now one line, exit status 1
    (not bad input), and no predictions or results.json."""
    out = tmp_path / "run"
    proc = _run(["run-baseline", "monoscene", "--data-root", str(tiny_root), "--epochs", "1", "--out", str(out),
                 *TINY_SET, "--set", "train.lr=1e30"], tmp_path)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    (line,) = [x for x in proc.stderr.splitlines() if x.startswith("error:")]
    assert "training diverged: non-finite loss at step " in line and "(epoch 1; " in line and "--set train.lr=" in line
    assert not (out / "results.json").exists() and not list(out.glob("predictions/*"))


def _position(ckpt: Path) -> int:
    try:
        return int(torch.load(ckpt, weights_only=True)["position"]["step"])
    except Exception:  # noqa: BLE001 - not there yet
        return -1


@pytest.mark.slow
def test_resume_after_kill_continues_from_the_checkpoint(tiny_root: Path, tmp_path: Path) -> None:
    """Kill a training subprocess mid-epoch, rerun: it resumes at the checkpoint and ends with the weights
    of an uninterrupted run."""
    args = ["run-baseline", "monoscene", "--data-root", str(tiny_root), "--epochs", "2", *TINY_SET,
            "--set", "train.checkpoint_every=1"]
    ref = _run(args + ["--out", str(tmp_path / "ref")], tmp_path)
    assert ref.returncode == 0, ref.stderr[-2000:]
    out = tmp_path / "killed"
    ckpt = out / "checkpoints" / "last.ckpt"
    env = {**os.environ, "OMP_NUM_THREADS": "2"}
    proc = subprocess.Popen(OCCBENCH + args + ["--out", str(out)], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while _position(ckpt) < 3 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = _position(ckpt)
    assert 3 <= killed_at < 8, killed_at  # mid-epoch 2 (4 steps per epoch), before the end
    assert not (out / "results.json").exists()
    resumed = _run(args + ["--out", str(out)], tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    result = json.loads((out / "results.json").read_text())
    assert result["extra"]["training"]["resumed_from_step"] == killed_at
    assert result["extra"]["training"]["steps"] == 8
    a = torch.load(ckpt, weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "ref" / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in b)
    assert result["confusion_matrix"] == json.loads((tmp_path / "ref" / "results.json").read_text())["confusion_matrix"]
