"""MonoScene baseline: ``occbench run-baseline monoscene`` (entry point ``occbench_baselines.monoscene:SPEC``).

Presets:

* ``paper``: the published configuration (``monoscene/config/monoscene.yaml``): 640x480 input, EfficientNet-B7
  (``tf_efficientnet_b7``, trained from ImageNet weights: ``--set model.encoder_weights=timm`` fetches timm's
  ``tf_efficientnet_b7.ns_jft_in1k``, the release's noisy-student weights, ``=PATH`` reads a local file, ``=none``
  starts from random weights; training refuses to start until one is chosen), 200 features, CRP with 4
  relations, AdamW lr 1e-4 / wd 1e-4, x0.1 at epoch 20 of 30 (NYUv2) or 40 of 60 (Occ-ScanNet), colour jitter
  0.4 as torchvision's ``ColorJitter`` on the 8-bit image (random op order per sample) + flip, a total batch of
  4 split over the GPUs (the release: 2 GPUs x 2), SyncBatchNorm, 3 loader workers per GPU, fp32 with TF32
  matmuls on CUDA (``train.matmul_precision=high``: ISO's ``train_iso.py`` sets it, MonoScene's torch 1.7 did
  by default); ``--weights`` loads the released Lightning 1.4.9 checkpoint (1,825 entries, strictly; its
  callback / optimiser / scheduler state is read as inert data and ignored);
* ``cpu`` (default): a small randomly initialised model that trains on the synthetic default in minutes on
  two cores: timm ``tinynet_e`` trunk (an EfficientNet, same tap points), decoder width 128, 160x120 input
  (intrinsics scaled), 16 3D features, no bottleneck in the ``Process`` blocks (only the downsampling
  ones), SSC head without its ASPP, CRP (4 relations) with a single-dilation ASPP, batch 2, AdamW lr 1e-3
  (a higher rate for a short schedule), colour jitter in a fixed order on the float image; a fixed budget
  of :data:`CPU_STEPS` optimisation steps for every training fraction, lr x0.1 after 2/3 of them.
  Measured CPU time per step (batch 2, one thread, idle core): forward ~0.4 s, losses ~0.17 s, backward +
  AdamW ~0.7 s; the full-resolution 3D part dominates on a CPU;
* ``cpu-ranks``: the cpu preset against competitors of the same session: batch 4 in forward passes of one frame
  (``train.micro_batch=1``: BatchNorm statistics and loss per frame, gradients and running statistics
  averaged), which ``run-baseline`` runs as 4 single-threaded ranks (:mod:`occbench_baselines.common.ranks`),
  AdamW lr 2e-3 (1e-3 at batch 2, scaled linearly), :data:`CPU_RANKS_STEPS` steps (the cpu preset's frames
  per run and wall time). It holds up against competing processes (docs/benchmarks.md) but measured lower
  and more seed-dependent mIoU than ``cpu`` (baselines/README.md), so it is not the default.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from occbench_baselines.common.data import DataConfig
from occbench_baselines.common.presets import Preset
from occbench_baselines.common.runner import TorchBaseline
from occbench_baselines.common.trainer import TrainConfig


#: the cpu preset's step budget (batch 2), from the time budget of the default run (at most 6 minutes on
#: two idle cores, first use included): an ISO step takes 0.76-0.78 s there, so 300 steps (~4 minutes)
#: leave ~1 minute for data generation, the derived-tensor cache and prediction, and a margin
#: (baselines/README.md, "Budget")
CPU_STEPS = 300

#: the cpu-ranks preset's step budget (batch 4): the cpu preset's 600 frames per run, ~4 minutes on two idle
#: cores (a step of 4 ranks takes 1.57-1.66 s there)
CPU_RANKS_STEPS = 150


def _is_occscannet(dataset: str) -> bool:
    return "occscannet" in dataset


def paper_preset(dataset: str) -> Preset:
    """The published MonoScene configuration for ``dataset``."""
    from occbench_baselines.monoscene.model import MonoSceneConfig

    long = _is_occscannet(dataset)
    return Preset(
        name="paper",
        model=MonoSceneConfig(),
        data=DataConfig(image_size=(640, 480), color_jitter_mode="torchvision"),  # ColorJitter(.4, .4, .4) on PIL
        # batch_size is the total over the GPUs (the release: 4 = 2 GPUs x 2); num_workers None = 3 per GPU
        train=TrainConfig(epochs=60 if long else 30, batch_size=4, lr=1e-4, weight_decay=1e-4,
                          milestones=(40,) if long else (20,), gamma=0.1, validate_every=1,
                          matmul_precision="high"),
        eval_batch_size=1,
    )


def cpu_preset(dataset: str) -> Preset:
    """A small configuration that trains on the synthetic default in a few minutes on two CPU cores."""
    from occbench_baselines.monoscene.model import MonoSceneConfig

    return Preset(
        name="cpu",
        # random initialisation, as this preset's measured results were made (said explicitly: a run that has
        # not chosen its encoder weights refuses to train)
        model=MonoSceneConfig(encoder="tinynet_e", encoder_weights="none", decoder_features=128, feature=16,
                              head_dilations=(), crp_dilations=(1,), process_dilations=()),
        # the jitter this preset's measured results were made with (fixed order on floats); the paper
        # preset's is torchvision's on the 8-bit image (common/data.py)
        data=DataConfig(image_size=(160, 120), color_jitter_mode="float"),
        # a fixed budget of optimisation steps, the same for every --train-fraction (a data-scaling study
        # compares fractions at equal compute), lr x0.1 after 2/3 of it as the paper's 20 of 30 epochs
        train=TrainConfig(epochs=1, batch_size=2, lr=1e-3, weight_decay=1e-4, milestones=(1000,), gamma=0.1,
                          steps=CPU_STEPS, decay_at=(2 / 3,)),
        eval_batch_size=2,
    )


def cpu_ranks_preset(dataset: str) -> Preset:
    """The cpu preset in one-frame passes over 4 ranks, for a machine whose cores are shared (module docstring)."""
    cpu = cpu_preset(dataset)
    return replace(cpu, name="cpu-ranks",
                   train=replace(cpu.train, batch_size=4, micro_batch=1, lr=2e-3, steps=CPU_RANKS_STEPS))


def build_model(preset: Preset, grid_shape: tuple[int, int, int], extra: dict[str, str]) -> Any:
    """A :class:`MonoScene` for the preset and the dataset's stored grid."""
    from occbench_baselines.monoscene.model import MonoScene

    return MonoScene(preset.model, grid_shape)


SPEC = TorchBaseline(
    name="monoscene",
    description="MonoScene (CVPR 2022) re-implemented in current PyTorch: 2D UNet, FLoSP, 3D UNet + CRP",
    presets={"cpu": cpu_preset, "paper": paper_preset, "cpu-ranks": cpu_ranks_preset},
    build_model=build_model,
)

__all__ = ["CPU_RANKS_STEPS", "CPU_STEPS", "SPEC", "build_model", "cpu_preset", "cpu_ranks_preset",
           "paper_preset"]
