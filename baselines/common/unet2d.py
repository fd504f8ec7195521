"""The 2D UNet of MonoScene/ISO: an EfficientNet encoder (timm) and the AdaBins-style ``DecoderBN``.

Module names reproduce the official state-dict layout (``encoder.original_model.*``, ``decoder.*``;
``tests/data/reference/checkpoints/README.md``): timm's ``tf_efficientnet_b7`` has exactly gen-efficientnet's
parameter names, so the key map is the identity.

Encoder taps (``Encoder.forward`` of ``monoscene/models/unet2d.py``): the input, stage 0 (1/2), stage 1 (1/4), stage 2
(1/8), stage 4 (1/16) and the ``conv_head`` output (1/32) taken *before* ``bn2``/``act2``. Decoder (``DecoderBN``),
with ``nf`` features: ``conv2`` 1x1 nf->nf (padding 1 in MonoScene, 0 in ISO), then ``up16 .. up1`` = [bilinear resize
(align_corners=True) to the skip, concat, (conv3x3-BN-LeakyReLU) x2] with nf/2 .. nf/32 channels, and a 1x1
``resize_output_1_s`` to ``out_features`` at each scale.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from occbench.errors import UsageError
from occbench.integrations.torch_compat import import_beside_cpu_torch

#: ``model.encoder_weights`` words: timm's pretrained weights, or random initialisation (else a file path)
ENCODER_WEIGHT_WORDS = ("timm", "none")

#: the pretrained weights of the official encoders, as timm tags them: the release's geffnet
#: ``tf_efficientnet_b7_ns`` (ImageNet, noisy student) is timm's ``tf_efficientnet_b7.ns_jft_in1k`` (the
#: ``torch.hub`` load in ``monoscene/models/unet2d.py``); other encoders get timm's default tag
OFFICIAL_PRETRAINED_TAGS: dict[str, str] = {"tf_efficientnet_b7": "ns_jft_in1k"}


def import_timm():  # noqa: ANN201 - returns the timm module
    """Import timm, which imports torchvision, beside the CPU torch (:mod:`occbench.integrations.torch_compat`
    says why)."""
    return import_beside_cpu_torch("timm")


@dataclass(frozen=True)
class EncoderConfig:
    """Which EfficientNet and which weights.

    Attributes:
        name: a timm EfficientNet name (``tf_efficientnet_b7`` for the paper preset, ``efficientnet_b0`` ...).
        weights: ``"timm"`` (timm's pretrained weights through timm's own mechanism: downloaded by timm into its
            cache, the Hugging Face hub's, on first use; :data:`OFFICIAL_PRETRAINED_TAGS`), a local file in
            timm's layout (a state dict, ``.pth`` / ``.bin`` read by occbench's restricted checkpoint reader, or
            ``.safetensors``; the classifier, if any, is dropped as timm does), or ``"none"`` / None for random
            initialisation.
        skip_stages: the stage indices tapped at 1/2, 1/4, 1/8, 1/16 (official: 0, 1, 2, 4).
    """

    name: str = "tf_efficientnet_b7"
    weights: str | Path | None = None
    skip_stages: tuple[int, int, int, int] = (0, 1, 2, 4)


def encoder_weights_problem(weights: str | Path | None, what: str) -> str | None:
    """The one line refusing to *train* with ``model.encoder_weights=weights``, or None.

    None (not given) is refused: the official runs start from ImageNet weights, so a preset that leaves the
    choice open (the paper presets) trains only once the user said which: ``timm``, a file, or ``none``
    (random initialisation, then recorded as such). ``what`` names the run (``--preset paper``).
    """
    if weights is None:
        return (f"{what} trains its encoder from pretrained weights, as the official runs do: give --set "
                f"model.encoder_weights=timm (timm's ImageNet noisy-student tf_efficientnet_b7.ns_jft_in1k, "
                f"downloaded by timm), =PATH (a local file in timm's layout) or =none (random initialisation, not "
                f"the paper's recipe); --weights loads a whole model instead")
    if str(weights) not in ENCODER_WEIGHT_WORDS and not Path(weights).is_file():
        return f"{weights}: encoder weights file not found"
    return None


def _sha256(path: Path) -> str:
    with open(path, "rb") as fh:
        return f"sha256:{hashlib.file_digest(fh, 'sha256').hexdigest()}"


def read_encoder_file(path: Path) -> dict[str, torch.Tensor]:
    """A state dict from a local weights file: ``.safetensors`` by safetensors, anything else by occbench's
    restricted checkpoint reader (nothing in the file is executed)."""
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    from occbench_baselines.common.checkpoints import read_state_dict

    return read_state_dict(path)[0]


def create_encoder(config: EncoderConfig) -> tuple[nn.Module, dict[str, Any]]:
    """The timm trunk of ``config`` with its weights, and how it was initialised (the result records it:
    ``{"source": "random"}``, ``{"source": "timm", "name": "<model>.<tag>"}`` or ``{"source": "file", "path",
    "sha256"}``).

    Raises:
        UsageError: a file that is missing or not a state dict of this encoder, or timm failing to fetch its
            weights (no internet and nothing cached), in one line.
    """
    timm = import_timm()
    kwargs: dict[str, Any] = {"pretrained": False, "num_classes": 0, "global_pool": ""}
    weights = config.weights
    name = config.name
    if weights is None or str(weights) == "none":
        return timm.create_model(name, **kwargs), {"source": "random"}
    if str(weights) == "timm":
        tag = OFFICIAL_PRETRAINED_TAGS.get(name)
        name = f"{name}.{tag}" if tag else name
        try:
            model = timm.create_model(name, pretrained=True, num_classes=0, global_pool="")
        except Exception as exc:  # noqa: BLE001 - network and hub errors come in many classes; one line for each
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise UsageError(f"model.encoder_weights=timm: timm could not load the pretrained weights of {name} "
                             f"({type(exc).__name__}: {first}); on a machine without internet, fetch them where "
                             f"there is one (timm keeps them in the Hugging Face cache, $HF_HOME) or give --set "
                             f"model.encoder_weights=PATH") from None
        tag_name = getattr(model, "pretrained_cfg", {}).get("tag")
        return model, {"source": "timm", "name": f"{config.name}.{tag_name}" if tag_name else name}
    path = Path(weights)
    if not path.is_file():
        raise UsageError(f"{weights}: encoder weights file not found")
    state = read_encoder_file(path)
    try:
        # timm's own loading of a state dict (classifier dropped for num_classes=0, input conv adapted, strict)
        model = timm.create_model(name, pretrained=True, num_classes=0, global_pool="",
                                  pretrained_cfg_overlay={"state_dict": state})
    except (RuntimeError, KeyError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsageError(f"{path}: not the weights of timm's {name} ({first})") from None
    return model, {"source": "file", "path": str(path), "sha256": _sha256(path)}


class Encoder(nn.Module):
    """EfficientNet trunk returning ``[input, s2, s4, s8, s16, head]`` (see the module docstring)."""

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.original_model, init = create_encoder(config)
        #: how the trunk's weights were initialised (:func:`create_encoder`; not part of the state dict)
        self.init_record: dict[str, Any] = init
        self.skip_stages = config.skip_stages
        blocks = self.original_model.blocks
        self.channels: tuple[int, ...] = (
            3, *(self._stage_channels(blocks[i]) for i in config.skip_stages),
            self.original_model.conv_head.out_channels,
        )

    @staticmethod
    def _stage_channels(stage: nn.Module) -> int:
        """Output channels of a stage: its last block's point-wise projection (``conv_pwl``, or the
        ``conv_pw`` of a depthwise-separable block)."""
        last = list(stage.children())[-1]
        conv = getattr(last, "conv_pwl", None)
        if conv is None:
            conv = getattr(last, "conv_pw")
        return int(conv.out_channels)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The six feature maps used by the decoder."""
        m = self.original_model
        feats = [x]
        y = m.bn1(m.conv_stem(x))  # timm's bn1 includes the activation (act1 in geffnet)
        stage_out = []
        for stage in m.blocks:
            y = stage(y)
            stage_out.append(y)
        feats.extend(stage_out[i] for i in self.skip_stages)
        feats.append(m.conv_head(y))  # before bn2/act2, as the official encoder's features[11]
        return feats


class UpSampleBN(nn.Module):
    """Resize to the skip (bilinear, align_corners=True), concat, (conv3x3-BN-LeakyReLU) x2."""

    def __init__(self, skip_input: int, output_features: int) -> None:
        super().__init__()
        self._net = nn.Sequential(
            nn.Conv2d(skip_input, output_features, kernel_size=3, stride=1, padding=1),
            nn.BatchNorm2d(output_features), nn.LeakyReLU(),
            nn.Conv2d(output_features, output_features, kernel_size=3, stride=1, padding=1),
            nn.BatchNorm2d(output_features), nn.LeakyReLU(),
        )

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=True)
        return self._net(torch.cat([up, skip], dim=1))


class DecoderBN(nn.Module):
    """The official 2D decoder; returns ``{"1_1", "1_2", "1_4", "1_8", "1_16"}`` with ``out_features``."""

    def __init__(self, encoder_channels: tuple[int, ...], num_features: int, out_features: int,
                 conv2_padding: int = 1) -> None:
        super().__init__()
        c_in, c2, c4, c8, c16, c_head = encoder_channels
        nf = num_features
        self.conv2 = nn.Conv2d(c_head, nf, kernel_size=1, stride=1, padding=conv2_padding)
        # registration order = the official state-dict order (resize_output_* before up*)
        self.resize_output_1_1 = nn.Conv2d(nf // 32, out_features, kernel_size=1)
        self.resize_output_1_2 = nn.Conv2d(nf // 16, out_features, kernel_size=1)
        self.resize_output_1_4 = nn.Conv2d(nf // 8, out_features, kernel_size=1)
        self.resize_output_1_8 = nn.Conv2d(nf // 4, out_features, kernel_size=1)
        self.resize_output_1_16 = nn.Conv2d(nf // 2, out_features, kernel_size=1)
        self.up16 = UpSampleBN(nf + c16, nf // 2)
        self.up8 = UpSampleBN(nf // 2 + c8, nf // 4)
        self.up4 = UpSampleBN(nf // 4 + c4, nf // 8)
        self.up2 = UpSampleBN(nf // 8 + c2, nf // 16)
        self.up1 = UpSampleBN(nf // 16 + c_in, nf // 32)

    def forward(self, feats: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        x_in, x2, x4, x8, x16, x_head = feats
        d0 = self.conv2(x_head)
        x_1_16 = self.up16(d0, x16)
        x_1_8 = self.up8(x_1_16, x8)
        x_1_4 = self.up4(x_1_8, x4)
        x_1_2 = self.up2(x_1_4, x2)
        x_1_1 = self.up1(x_1_2, x_in)
        return {"1_1": self.resize_output_1_1(x_1_1), "1_2": self.resize_output_1_2(x_1_2),
                "1_4": self.resize_output_1_4(x_1_4), "1_8": self.resize_output_1_8(x_1_8),
                "1_16": self.resize_output_1_16(x_1_16)}


class UNet2D(nn.Module):
    """Encoder + decoder: image (B, 3, H, W), ImageNet-normalised -> dict of (B, out_features, H/s, W/s).

    Args:
        encoder: which EfficientNet.
        out_features: channels of every output scale (200 in the paper).
        num_features: decoder width ``nf`` (official: the head's 2560 channels); None = the head's width.
        conv2_padding: 1 for MonoScene, 0 for ISO.
    """

    def __init__(self, encoder: EncoderConfig, out_features: int, num_features: int | None = None,
                 conv2_padding: int = 1) -> None:
        super().__init__()
        self.encoder = Encoder(encoder)
        nf = num_features or self.encoder.channels[-1]
        self.decoder = DecoderBN(self.encoder.channels, nf, out_features, conv2_padding)

    def forward(self, img: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.decoder(self.encoder(img))
