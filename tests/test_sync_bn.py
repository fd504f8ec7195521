"""SyncBatchNorm conversion keeps every layer's forward (occbench_baselines.common.sync_bn).

Without a process group a ``SyncBatchNorm`` in eval mode computes as a plain batch norm, so a conversion that
keeps each layer's forward leaves the eval-mode outputs bit for bit the same. torch's own converter does not:
it turns timm's ``BatchNormAct2d`` (BatchNorm + SiLU in one module) into a plain ``SyncBatchNorm`` and every
encoder activation is lost; the same assertions run on it are expected to fail (``xfail(strict=True)``: the
test suite fails if they ever pass).
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import pytest

torch = pytest.importorskip("torch")

from torch import nn  # noqa: E402

from occbench_baselines.common.sync_bn import convert_sync_batchnorm  # noqa: E402

Converter = Callable[[nn.Module], nn.Module]
TORCH_CONVERTER = pytest.param(nn.SyncBatchNorm.convert_sync_batchnorm, id="torch-converter",
                               marks=pytest.mark.xfail(strict=True, reason="torch's converter drops the SiLU of "
                                                       "timm's BatchNormAct2d"))
CONVERTERS = [pytest.param(convert_sync_batchnorm, id="occbench"), TORCH_CONVERTER]


@pytest.fixture(scope="module")
def nyu_frame(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, str]:
    """(reader, frame id) of one synthetic NYUv2 frame (640x480, the paper presets' input)."""
    from occbench.datasets import open_dataset
    from occbench.protocols import load_protocol
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("synth-nyuv2")
    generate_dataset(SynthConfig("nyuv2", scenes=1, views_per_scene=1, seed=0), root)
    reader = open_dataset("synth-nyuv2", root)
    return reader, reader.frame_ids(load_protocol("synth-nyuv2").resolve_split("train"))[0]


def _model_and_batch(baseline: str, preset_name: str, nyu_frame: tuple) -> tuple[nn.Module, dict]:
    from occbench_baselines.common.data import SSCDataset, collate
    from occbench_baselines.iso import SPEC as ISO_SPEC
    from occbench_baselines.monoscene import SPEC as MONO_SPEC

    reader, frame_id = nyu_frame
    spec = {"monoscene": MONO_SPEC, "iso": ISO_SPEC}[baseline]
    preset = spec.preset(preset_name, "synth-nyuv2")
    torch.manual_seed(0)
    model = spec.build_model(preset, tuple(reader.stored_grid), {}).eval()
    batch = collate([SSCDataset(reader, [frame_id], preset.data, train=False)[0]])
    return model, batch


def _assert_conversion_keeps_outputs(model: nn.Module, batch: dict, converter: Converter) -> None:
    converted = converter(copy.deepcopy(model)).eval()
    assert any(isinstance(m, nn.SyncBatchNorm) for m in converted.modules())  # something was converted
    assert not any(type(m) in (nn.BatchNorm2d, nn.BatchNorm3d) for m in converted.modules())
    # the same tensors under the same names: the official checkpoint layout is unchanged
    before, after = model.state_dict(), converted.state_dict()
    assert list(before) == list(after) and all(torch.equal(before[k], after[k]) for k in before)
    with torch.no_grad():
        ref, out = model(batch), converted(batch)
        assert ref.keys() == out.keys()
        for key in ref:
            assert torch.equal(ref[key], out[key]), f"{key}: max |diff| {(ref[key] - out[key]).abs().max():.4g}"
        # the encoder's six feature maps (where timm's BatchNormAct2d lives) bit for bit as well
        enc_ref = model.net_rgb.encoder(batch["img"])
        enc_out = converted.net_rgb.encoder(batch["img"])
        assert all(torch.equal(a, b) for a, b in zip(enc_ref, enc_out, strict=True))


@pytest.mark.parametrize("converter", CONVERTERS)
@pytest.mark.parametrize("baseline", ["monoscene", "iso"])
def test_cpu_preset_keeps_its_eval_outputs(baseline: str, converter: Converter, nyu_frame: tuple) -> None:
    model, batch = _model_and_batch(baseline, "cpu", nyu_frame)
    _assert_conversion_keeps_outputs(model, batch, converter)


@pytest.mark.slow
@pytest.mark.parametrize("baseline", ["monoscene", "iso"])
def test_paper_preset_keeps_its_eval_outputs(baseline: str, nyu_frame: tuple) -> None:
    """EfficientNet-B7 (55 blocks of BatchNormAct2d), the 3D UNet + CRP at 200 features, ISO's DepthNet and
    official prior: ~40 s per forward at 640x480 on two cores (torch's converter is shown failing on the cpu
    presets above, the same layers)."""
    model, batch = _model_and_batch(baseline, "paper", nyu_frame)
    _assert_conversion_keeps_outputs(model, batch, convert_sync_batchnorm)


def test_torch_converter_loses_the_encoder_activation(nyu_frame: tuple) -> None:
    """What the defect looks like: torch's converter changes the cpu preset encoder's features by a lot (the
    SiLU after every timm BatchNormAct2d is gone), timm-aware conversion by nothing."""
    model, batch = _model_and_batch("monoscene", "cpu", nyu_frame)
    with torch.no_grad():
        ref = model.net_rgb.encoder(batch["img"])
        torch_feats = nn.SyncBatchNorm.convert_sync_batchnorm(copy.deepcopy(model)).eval().net_rgb.encoder(batch["img"])
        ours = convert_sync_batchnorm(copy.deepcopy(model)).eval().net_rgb.encoder(batch["img"])
    assert max(float((a - b).abs().max()) for a, b in zip(ref, torch_feats, strict=True)) > 1.0
    assert max(float((a - b).abs().max()) for a, b in zip(ref, ours, strict=True)) == 0.0


def test_an_unknown_batchnorm_subclass_is_refused() -> None:
    class ScaledBN(nn.BatchNorm2d):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return 2 * super().forward(x)

    model = nn.Sequential(nn.Conv2d(3, 4, 1), ScaledBN(4))
    with pytest.raises(TypeError, match="1 BatchNorm subclass layer.*first: 1, .*ScaledBN"):
        convert_sync_batchnorm(model)


@pytest.mark.parametrize("converter", CONVERTERS)
def test_the_trainer_setup_converts_keeping_the_outputs(converter: Converter, nyu_frame: tuple,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The trainer's own multi-GPU setup (``setup_training``, forced to synchronise here: on CPU it never does)
    leaves the eval outputs as they were; with torch's converter in its place it would not."""
    from occbench_baselines.common import trainer
    from occbench_baselines.common.distributed import DistInfo

    monkeypatch.setattr(trainer, "convert_sync_batchnorm", converter)
    model, batch = _model_and_batch("monoscene", "cpu", nyu_frame)
    with torch.no_grad():
        ref = model(batch)["ssc_logit"]
    config = trainer.TrainConfig(batch_size=1)
    setup = trainer.setup_training(copy.deepcopy(model), config, device=torch.device("cpu"), dist_info=DistInfo(),
                                   sync_batchnorm=True)
    assert setup.sync_batchnorm and any(isinstance(m, nn.SyncBatchNorm) for m in setup.base.modules())
    with torch.no_grad():
        assert torch.equal(setup.base.eval()(batch)["ssc_logit"], ref)


def test_the_trainer_synchronises_on_several_cuda_ranks_only() -> None:
    from occbench_baselines.common.trainer import TrainConfig, wants_sync_batchnorm

    cuda, cpu = torch.device("cuda", 0), torch.device("cpu")
    assert wants_sync_batchnorm(cuda, TrainConfig(), 2)
    assert not wants_sync_batchnorm(cuda, TrainConfig(), 1)
    assert not wants_sync_batchnorm(cpu, TrainConfig(), 2)  # gloo: no SyncBatchNorm
    assert not wants_sync_batchnorm(cuda, TrainConfig(micro_batch=1), 2)  # per-micro-batch statistics asked for
