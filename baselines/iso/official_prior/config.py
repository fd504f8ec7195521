"""The sizes of ISO's official depth prior (:class:`OfficialPriorConfig`): the release (:data:`VITL`, ViT-L/14 at
392x518) and a tiny one for tests, and the name of the standalone metric-indoor weights file."""

from __future__ import annotations

from dataclasses import dataclass, replace

#: the standalone Depth-Anything V1 metric-indoor file the official ISO reads (``pretrained_resource``)
METRIC_INDOOR_FILENAME = "depth_anything_metric_depth_indoor.pt"


@dataclass(frozen=True)
class OfficialPriorConfig:
    """Sizes of the official prior (defaults: the release, :data:`VITL`).

    Attributes:
        embed_dim, depth, num_heads, mlp_ratio, patch_size: DINOv2 ViT (ViT-L/14: 1024, 24, 16, 4, 14).
        pos_grid: side of the stored position-embedding grid (DINOv2 ``img_size`` 518 / 14 = 37).
        layer_scale_init: LayerScale ``init_values`` (1.0; the released weights overwrite it).
        out_channels: DPT ``projects`` widths (256, 512, 1024, 1024); ``features``: DPT width (256).
        head_features_2: width of ``output_conv2``'s hidden layer = ZoeDepth ``N_MIDAS_OUT`` (32).
        n_bins, bin_embedding_dim, n_attractors, min_temp, max_temp, min_depth, max_depth: ZoeDepth's metric
            head (config ``zoedepth / infer / nyu`` of the Depth-Anything metric code: 64, 128, (16, 8, 4, 1),
            0.0212, 50, 1e-3, 10; ``bin_centers_type="softplus"``, ``attractor_kind="mean"``,
            ``attractor_type="inv"``).
        attractor_alpha, attractor_gamma: the attractor strength **as computed**: 300 and 2. The config says
            ``attractor_alpha=1000``, but ZoeDepth's ``AttractorLayerUnnormed.forward`` calls the scripted
            ``inv_attractor(dx)`` without passing alpha / gamma, so the function's defaults (300, 2) apply
            (``zoedepth/models/layers/attractor.py``; confirmed by the golden outputs: alpha 1000 is 0.66 %
            off in the bin centres, alpha 300 matches to 3e-8).
        seed_mlp_dim, projector_mlp_dim, attractor_mlp_dim: hidden widths of the seed bin regressor (256),
            projectors (128) and attractors (128), ZoeDepth's defaults.
        net_size: network input (H, W) for the keep-aspect resize (392, 518).
        pad_factor: ZoeDepth's padding factors ``fh = fw = 3``.
    """

    embed_dim: int = 1024
    depth: int = 24
    num_heads: int = 16
    mlp_ratio: float = 4.0
    patch_size: int = 14
    pos_grid: int = 37
    layer_scale_init: float = 1.0
    out_channels: tuple[int, int, int, int] = (256, 512, 1024, 1024)
    features: int = 256
    head_features_2: int = 32
    n_bins: int = 64
    bin_embedding_dim: int = 128
    n_attractors: tuple[int, ...] = (16, 8, 4, 1)
    attractor_alpha: float = 300.0  # not the config's 1000: see the docstring
    attractor_gamma: int = 2
    min_temp: float = 0.0212
    max_temp: float = 50.0
    min_depth: float = 1e-3
    max_depth: float = 10.0
    seed_mlp_dim: int = 256
    projector_mlp_dim: int = 128
    attractor_mlp_dim: int = 128
    net_size: tuple[int, int] = (392, 518)
    pad_factor: float = 3.0

    @staticmethod
    def tiny() -> OfficialPriorConfig:
        """The same structure, narrow and shallow (tests): 4 blocks of width 32, a 4x4 position grid."""
        return replace(OfficialPriorConfig(), embed_dim=32, depth=4, num_heads=2, pos_grid=4,
                       out_channels=(8, 16, 32, 32), features=16, head_features_2=8, n_bins=16,
                       bin_embedding_dim=8, seed_mlp_dim=16, projector_mlp_dim=8, attractor_mlp_dim=8,
                       net_size=(56, 70))


#: the released configuration (Depth-Anything V1 ViT-L + ZoeDepth NYU metric head)
VITL = OfficialPriorConfig()
CONFIGS: dict[str, OfficialPriorConfig] = {"vitl": VITL, "tiny": OfficialPriorConfig.tiny()}


__all__ = [
    "CONFIGS", "METRIC_INDOOR_FILENAME", "OfficialPriorConfig", "VITL",
]
