"""ISO's official metric depth prior: Depth-Anything V1 (DINOv2 ViT-L/14 + DPT) under a ZoeDepth metric-bins head.

* :mod:`.config`: the sizes (:data:`VITL`, the release; a tiny one for tests);
* :mod:`.blocks`: DINOv2, DPT and ZoeDepth building blocks;
* :mod:`.architecture`: the preprocessing and :class:`OfficialDepthPrior` (the forward, step by step), builders;
* :mod:`.weights`: the official key map, strict loaders of the released weights, seeded weights.
"""

from __future__ import annotations

from occbench_baselines.common.data import IMAGENET_MEAN, IMAGENET_STD
from occbench_baselines.iso.official_prior.architecture import (
    OfficialDepthPrior,
    PriorTrace,
    build_from_options,
    build_official_prior,
    official_preprocess,
    resize_to_multiple,
    zoedepth_padding,
)
from occbench_baselines.iso.official_prior.blocks import DinoVisionTransformer, ZoeDepthMetricHead
from occbench_baselines.iso.official_prior.config import CONFIGS, METRIC_INDOOR_FILENAME, VITL, OfficialPriorConfig
from occbench_baselines.iso.official_prior.weights import (
    KEY_MAP_PATH,
    check_state_dict,
    load_metric_indoor_checkpoint,
    load_release_prior,
    load_torch_file,
    metric_indoor_state,
    module_to_official,
    official_to_module,
    read_metric_indoor_checkpoint,
    release_prior_entries,
    seeded_state_dict,
)

__all__ = [
    "CONFIGS", "IMAGENET_MEAN", "IMAGENET_STD", "KEY_MAP_PATH", "METRIC_INDOOR_FILENAME", "VITL",
    "DinoVisionTransformer", "OfficialDepthPrior", "OfficialPriorConfig", "PriorTrace", "ZoeDepthMetricHead",
    "build_from_options", "build_official_prior", "check_state_dict", "load_metric_indoor_checkpoint",
    "load_release_prior", "load_torch_file", "metric_indoor_state", "module_to_official", "official_preprocess",
    "official_to_module", "read_metric_indoor_checkpoint", "release_prior_entries", "resize_to_multiple",
    "seeded_state_dict", "zoedepth_padding",
]
