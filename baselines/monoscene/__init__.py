"""MonoScene baseline: ``occbench run-baseline monoscene`` (entry point ``occbench_baselines.monoscene:SPEC``).

Presets:

* ``paper``: the published configuration (models.md §0, §6): 640x480 input, EfficientNet-B7
  (``tf_efficientnet_b7``; pretrained only from a local file: ``--set model.encoder_weights=PATH``), 200
  features, CRP with 4 relations, AdamW lr 1e-4 / wd 1e-4, x0.1 at epoch 20 of 30 (NYUv2) or 40 of 60
  (Occ-ScanNet), colour jitter 0.4 + flip, batch 4;
* ``cpu`` (default): a small randomly initialised model that trains on the synthetic default in minutes on
  two cores: timm ``tinynet_e`` trunk (an EfficientNet, same tap points), decoder width 128, 160x120 input
  (intrinsics scaled), 16 3D features, no bottleneck in the ``Process`` blocks (only the downsampling
  ones), SSC head without its ASPP, CRP (4 relations) with a single-dilation ASPP, one epoch at batch 2,
  AdamW lr 1e-3 (a higher rate for a short schedule). Measured CPU time per step (batch 2): 3D network
  ~3.7 s, 2D network ~2.1 s, losses ~1 s; the full-resolution 3D part dominates on a CPU.
"""

from __future__ import annotations

from typing import Any

from occbench_baselines.common.data import DataConfig
from occbench_baselines.common.runner import Preset, TorchBaseline
from occbench_baselines.common.trainer import TrainConfig


def _is_occscannet(dataset: str) -> bool:
    return "occscannet" in dataset


def paper_preset(dataset: str) -> Preset:
    """The published MonoScene configuration for ``dataset``."""
    from occbench_baselines.monoscene.model import MonoSceneConfig

    long = _is_occscannet(dataset)
    return Preset(
        name="paper",
        model=MonoSceneConfig(),
        data=DataConfig(image_size=(640, 480)),
        train=TrainConfig(epochs=60 if long else 30, batch_size=4, lr=1e-4, weight_decay=1e-4,
                          milestones=(40,) if long else (20,), gamma=0.1, validate_every=1),
        eval_batch_size=1,
    )


def cpu_preset(dataset: str) -> Preset:
    """A small configuration that trains on the synthetic default in a few minutes on two CPU cores."""
    from occbench_baselines.monoscene.model import MonoSceneConfig

    return Preset(
        name="cpu",
        model=MonoSceneConfig(encoder="tinynet_e", decoder_features=128, feature=16, head_dilations=(),
                              crp_dilations=(1,), process_dilations=()),
        data=DataConfig(image_size=(160, 120)),
        train=TrainConfig(epochs=1, batch_size=2, lr=1e-3, weight_decay=1e-4, milestones=(1000,), gamma=0.1),
        eval_batch_size=2,
    )


def build_model(preset: Preset, grid_shape: tuple[int, int, int], extra: dict[str, str]) -> Any:
    """A :class:`MonoScene` for the preset and the dataset's stored grid."""
    from occbench_baselines.monoscene.model import MonoScene

    return MonoScene(preset.model, grid_shape)


SPEC = TorchBaseline(
    name="monoscene",
    description="MonoScene (CVPR 2022) re-implemented in current PyTorch: 2D UNet, FLoSP, 3D UNet + CRP",
    presets={"cpu": cpu_preset, "paper": paper_preset},
    build_model=build_model,
)

__all__ = ["SPEC", "build_model", "cpu_preset", "paper_preset"]
