"""MonoScene (CVPR 2022) in current PyTorch, written from the release (astra-vision/MonoScene f52bbb1).

``net_rgb`` (2D UNet, EfficientNet encoder) -> FLoSP at scales 1, 2, 4, 8 (summed) -> ``net_3d_decoder``
(3D UNet + CRP + SSC head). The module tree reproduces the official state-dict layout, so the released
Lightning checkpoint (``{"state_dict": {"net_3d_decoder.*", "net_rgb.*"}}``) loads strictly into the
``paper`` configuration.

The model follows the generic contract of :mod:`occbench_baselines.common.model_api`:
``forward(batch) -> dict`` (``ssc_logit``, ``P_logits``), ``losses(outputs, batch) -> dict`` (``total`` is
optimised), ``predict(outputs) -> (B, *grid) uint8``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from occbench_baselines.common.losses import monoscene_losses
from occbench_baselines.common.unet2d import EncoderConfig, UNet2D
from occbench_baselines.common.unet3d import UNet3D, flosp


@dataclass(frozen=True)
class MonoSceneConfig:
    """Architecture switches (paper values as defaults).

    Attributes:
        encoder: timm EfficientNet name; ``encoder_weights`` ``timm`` (timm's pretrained weights, the official
            ImageNet noisy-student ones for the B7), a local file, ``none`` (random initialisation), or None (not
            chosen: a run refuses to train; :func:`occbench_baselines.common.unet2d.encoder_weights_problem`).
            Taken verbatim from ``--set`` (``none`` is the word, not None).
        decoder_features: 2D decoder width nf (None = the encoder head's width, 2560 for B7).
        feature: 2D output / 3D input channels (200).
        project_scales: FLoSP scales (1, 2, 4, 8).
        context_prior: run the CRP; ``n_relations`` 4.
        head_dilations, crp_dilations: ASPP dilations of the SSC head (empty = no ASPP) and the CRP (1, 2, 3).
        process_dilations: dilations of the 3D UNet's ``Process`` blocks (1, 2, 3).
        conv2_padding: the decoder's first 1x1 conv padding (1 in MonoScene).
        frustum_loss: include the frustum proportion loss in training.
    """

    encoder: str = "tf_efficientnet_b7"
    encoder_weights: str | None = field(default=None, metadata={"verbatim": True})
    decoder_features: int | None = None
    feature: int = 200
    project_scales: tuple[int, ...] = (1, 2, 4, 8)
    context_prior: bool = True
    n_relations: int = 4
    head_dilations: tuple[int, ...] = (1, 2, 3)
    crp_dilations: tuple[int, ...] = (1, 2, 3)
    process_dilations: tuple[int, ...] = (1, 2, 3)
    conv2_padding: int = 1
    frustum_loss: bool = True
    n_classes: int = 12
    class_weights: tuple[float, ...] = field(default=(0.05,) + (1.0,) * 11)


class MonoScene(nn.Module):
    """MonoScene for one network grid (``grid_shape`` = the stored grid: (60, 36, 60) or (60, 60, 36))."""

    def __init__(self, config: MonoSceneConfig, grid_shape: tuple[int, int, int]) -> None:
        super().__init__()
        self.config = config
        self.grid_shape = tuple(grid_shape)
        # same top-level order as the official state dict: net_3d_decoder, then net_rgb
        self.net_3d_decoder = UNet3D(config.feature, self.grid_shape, config.n_classes, config.context_prior,
                                     config.n_relations, head_dilations=config.head_dilations,
                                     crp_dilations=config.crp_dilations,
                                     process_dilations=config.process_dilations)
        self.net_rgb = UNet2D(EncoderConfig(config.encoder, config.encoder_weights), config.feature,
                              config.decoder_features, config.conv2_padding)

    def lift(self, feats2d: dict[str, torch.Tensor], batch: dict) -> torch.Tensor:
        """x3d = sum over scales s of FLoSP_s(F_s) (``monoscene/models/monoscene.py``; no averaging)."""
        x3d = None
        for s in self.config.project_scales:
            part = flosp(feats2d[f"1_{s}"], batch["projected_pix"], batch["fov_mask"], s, self.grid_shape)
            x3d = part if x3d is None else x3d + part
        assert x3d is not None
        return x3d

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        feats = self.net_rgb(batch["img"])
        return self.net_3d_decoder(self.lift(feats, batch))

    def losses(self, outputs: dict[str, torch.Tensor], batch: dict, *, training: bool = True) -> dict[str, torch.Tensor]:
        """All MonoScene terms; the frustum loss is skipped outside training (as at the official test step)."""
        return monoscene_losses(outputs, batch, with_frustum=self.config.frustum_loss and training,
                                class_weights=self.config.class_weights)

    @staticmethod
    def predict(outputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Argmax class per voxel, (B, *grid) uint8."""
        return outputs["ssc_logit"].argmax(dim=1).to(torch.uint8)

    def encoder_init(self) -> dict:
        """How the encoder's weights were initialised (``Encoder.init_record``; the result records it)."""
        return dict(self.net_rgb.encoder.init_record)

    def param_groups(self, lr: float) -> list[dict]:
        """One AdamW group with every parameter (the official ``configure_optimizers``)."""
        return [{"params": [p for p in self.parameters() if p.requires_grad], "lr": lr}]
