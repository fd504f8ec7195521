"""Pretrained encoders as users get them (occbench_baselines.common.unet2d): ``model.encoder_weights=timm``
through timm's own pretrained mechanism (its fetch mocked here: nothing is downloaded), a local file in timm's
layout, or an explicit ``none``; a run that trains without having chosen is refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from occbench.errors import UsageError  # noqa: E402
from occbench_baselines.common.unet2d import (  # noqa: E402
    Encoder,
    EncoderConfig,
    encoder_weights_problem,
    import_timm,
)


def _timm_state(name: str, marker: float) -> dict[str, torch.Tensor]:
    """What timm's pretrained file of ``name`` holds (classifier included), ``conv_stem.weight`` set to
    ``marker``."""
    torch.manual_seed(1)
    state = import_timm().create_model(name).state_dict()
    state["conv_stem.weight"] = torch.full_like(state["conv_stem.weight"], marker)
    return state


def test_a_local_file_in_timm_layout_is_loaded(tmp_path: Path) -> None:
    state = _timm_state("tinynet_e", 0.125)
    path = tmp_path / "tinynet_e.pth"
    torch.save(state, path)
    encoder = Encoder(EncoderConfig("tinynet_e", str(path)))
    got = encoder.original_model.state_dict()
    assert all(torch.equal(got[k], state[k]) for k in got)  # every trunk tensor, the classifier dropped
    assert "classifier.weight" in state and "classifier.weight" not in got
    record = encoder.init_record
    assert record["source"] == "file" and record["path"] == str(path) and record["sha256"].startswith("sha256:")


def test_a_file_of_another_model_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "b0.pth"
    torch.save(_timm_state("efficientnet_b0", 0.5), path)
    with pytest.raises(UsageError) as info:
        Encoder(EncoderConfig("tinynet_e", str(path)))
    (line,) = info.value.problems
    assert line.startswith(f"{path}: not the weights of timm's tinynet_e (")
    with pytest.raises(UsageError, match="encoder weights file not found"):
        Encoder(EncoderConfig("tinynet_e", str(tmp_path / "missing.pth")))


@pytest.fixture()
def timm_fetch(monkeypatch: pytest.MonkeyPatch) -> list:
    """timm's pretrained loading with the function that would fetch from the Hugging Face hub (and the one for
    plain URLs) replaced: it returns the state dict timm's file of that model holds."""
    timm = import_timm()
    calls: list = []

    def from_hf(model_id: str, *args: object, **kwargs: object) -> dict:
        calls.append(model_id)
        return _timm_state(model_id.split("/")[-1].split(".")[0], 0.25)

    def no_url(*args: object, **kwargs: object) -> str:
        raise AssertionError("timm should fetch from the Hugging Face hub")

    monkeypatch.setattr(timm.models._builder, "load_state_dict_from_hf", from_hf)
    monkeypatch.setattr(timm.models._builder, "download_cached_file", no_url)
    return calls


def test_timm_loads_the_official_noisy_student_b7(timm_fetch: list) -> None:
    """``timm`` on the paper preset's encoder asks timm for ``tf_efficientnet_b7.ns_jft_in1k`` (the release's
    geffnet ``tf_efficientnet_b7_ns``) and loads what timm's loader returns."""
    encoder = Encoder(EncoderConfig("tf_efficientnet_b7", "timm"))
    assert timm_fetch == ["timm/tf_efficientnet_b7.ns_jft_in1k"]
    assert torch.equal(encoder.original_model.conv_stem.weight,
                       torch.full_like(encoder.original_model.conv_stem.weight, 0.25))
    assert encoder.init_record == {"source": "timm", "name": "tf_efficientnet_b7.ns_jft_in1k"}
    assert encoder.channels == (3, 32, 48, 80, 224, 2560)  # the official taps (monoscene/models/unet2d.py)


def test_timm_failing_to_fetch_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    timm = import_timm()

    def offline(*args: object, **kwargs: object) -> dict:
        raise OSError("We couldn't connect to 'https://huggingface.co' to load the files, and couldn't find them "
                      "in the cached files.\nCheck your internet connection")

    monkeypatch.setattr(timm.models._builder, "load_state_dict_from_hf", offline)
    with pytest.raises(UsageError) as info:
        Encoder(EncoderConfig("tinynet_e", "timm"))
    (line,) = info.value.problems
    assert "timm could not load the pretrained weights of tinynet_e (OSError: We couldn't connect" in line
    assert line.endswith("or give --set model.encoder_weights=PATH")


def test_training_needs_a_choice() -> None:
    line = encoder_weights_problem(None, "--preset paper")
    assert line is not None and line.startswith("--preset paper trains its encoder from pretrained weights")
    assert "model.encoder_weights=timm" in line and "=none" in line
    assert encoder_weights_problem("none", "x") is None and encoder_weights_problem("timm", "x") is None
    assert encoder_weights_problem("/no/such.pth", "x") == "/no/such.pth: encoder weights file not found"


def test_none_is_the_word_not_none() -> None:
    from occbench_baselines.common.presets import apply_overrides
    from occbench_baselines.monoscene import cpu_preset, paper_preset

    assert paper_preset("nyuv2").model.encoder_weights is None  # not chosen
    assert cpu_preset("nyuv2").model.encoder_weights == "none"  # random initialisation, said so
    preset = apply_overrides(paper_preset("nyuv2"), {"model.encoder_weights": "none"})
    assert preset.model.encoder_weights == "none"


# --------------------------------------------------------------------------------- through run-baseline

#: the paper preset at toy size (its schedule, validation, colour jitter and batch semantics kept)
TOY_PAPER = ["--preset", "paper", "--set", "model.encoder=tinynet_e", "--set", "model.decoder_features=32",
             "--set", "model.feature=4", "--set", "data.image_size=64x48", "--set", "model.context_prior=false",
             "--set", "data.with_cp=false", "--set", "train.batch_size=2", "--set", "train.max_steps=1",
             "--epochs", "1", "--threads", "1"]


@pytest.fixture(scope="module")
def nyu_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("weights") / "nyu"
    generate_dataset(SynthConfig("nyuv2", scenes=2, views_per_scene=2, seed=0), root)
    return root


def _run(tmp_path: Path, root: Path, baseline: str, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "occbench", "run-baseline", baseline, "--dataset", "synth-nyuv2",
                           "--data-root", str(root), "--out", str(tmp_path / "run"), *TOY_PAPER, *extra],
                          cwd=tmp_path, capture_output=True, text=True, timeout=900)


@pytest.mark.parametrize("baseline", ["monoscene", "iso"])
def test_the_paper_preset_refuses_to_train_without_encoder_weights(tmp_path: Path, nyu_root: Path,
                                                                   baseline: str) -> None:
    proc = _run(tmp_path, nyu_root, baseline)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("error: --preset paper trains its encoder from pretrained weights")
    assert not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.slow
def test_random_initialisation_when_asked_and_a_file_are_recorded(tmp_path: Path, nyu_root: Path) -> None:
    proc = _run(tmp_path, nyu_root, "monoscene", "--set", "model.encoder_weights=none")
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "run" / "results.json").read_text())
    assert result["extra"]["training"]["encoder_init"] == {"source": "random"}
    assert result["extra"]["run"]["preset"]["model"]["encoder_weights"] == "none"
    path = tmp_path / "tinynet_e.pth"
    torch.save(_timm_state("tinynet_e", 0.125), path)
    proc = _run(tmp_path, nyu_root, "monoscene", "--set", f"model.encoder_weights={path}", "--out",
                str(tmp_path / "file"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    record = json.loads((tmp_path / "file" / "results.json").read_text())["extra"]["training"]["encoder_init"]
    assert record["source"] == "file" and record["path"] == str(path)
