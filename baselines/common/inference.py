"""Running a trained model over a split: :func:`predict` (each rank its share of the frames, in batches, every
prediction handed to a sink: the submission writer) and :func:`validation_miou` (the in-training validation,
scored by :class:`occbench.integrations.torchmetrics.SSCMetric` exactly as ``occbench eval`` scores).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn

from occbench_baselines.common.data import SSCDataset, collate, to_device
from occbench_baselines.common.distributed import DistInfo, unwrap
from occbench_baselines.common.trainer import progress


@torch.no_grad()
def predict(model: nn.Module, dataset: SSCDataset, *, device: torch.device, batch_size: int,
            dist_info: DistInfo, show_progress: bool = True,
            sink: Callable[[str, np.ndarray], None] | None = None,
            on_batch: Callable[[], None] | None = None) -> dict[str, np.ndarray]:
    """Predictions (stored grid, uint8) of this rank's shard ``range(rank, n, world)`` of ``dataset``.

    With ``sink``, each prediction is handed to ``sink(frame_id, pred)`` and not kept in memory;
    ``on_batch()`` is called after each batch (the runner's thread governor).
    """
    base = unwrap(model)
    base.eval()
    mine = list(range(dist_info.rank, len(dataset), dist_info.world))
    out: dict[str, np.ndarray] = {}
    n_batches = math.ceil(len(mine) / max(1, batch_size))
    for bi in progress(range(n_batches), n_batches, "predict", show_progress and dist_info.is_main):
        idx = mine[bi * batch_size:(bi + 1) * batch_size]
        batch = to_device(collate([dataset[i] for i in idx]), device)
        pred = base.predict(base(batch)).cpu().numpy()
        for fid, p in zip(batch["frame_id"], pred, strict=True):
            if sink is not None:
                sink(fid, p)
            else:
                out[fid] = p
        if on_batch is not None:
            on_batch()
    return out


@torch.no_grad()
def validation_miou(model: nn.Module, dataset: SSCDataset, protocol: Any, *, device: torch.device,
                    batch_size: int, dist_info: DistInfo) -> float:
    """mIoU of ``dataset`` under ``protocol`` with :class:`occbench.integrations.torchmetrics.SSCMetric`: the number
    ``occbench eval`` gives on the same predictions.

    Each rank counts its shard ``range(rank, n, world)`` (no padding duplicates) on ``device``: predictions
    (stored grid, as the models make them) go into the protocol's grid with
    :func:`occbench.integrations.torchmetrics.to_protocol_grid`, targets go in as stored (read with the dataset's
    reader);
    ``compute()`` sums the int64 confusion matrices over ranks, a collective, so every rank calls this.
    ``protocol`` is a :class:`occbench.protocols.spec.Protocol` or a protocol name.
    """
    from occbench.integrations.torchmetrics import SSCMetric, to_protocol_grid

    metric = SSCMetric(protocol).to(device)
    base = unwrap(model)
    if dist_info.world > 1:
        # calling the unwrapped module skips DDP's buffer broadcast, and each rank's BatchNorm running stats
        # moved with its own last batch: score every shard with rank 0's buffers, as DDP's next forward and
        # the checkpoints (written by rank 0) would
        import torch.distributed as dist

        for buffer in base.buffers():
            dist.broadcast(buffer, src=0)
    base.eval()
    mine = list(range(dist_info.rank, len(dataset), dist_info.world))
    step = max(1, batch_size)
    for start in range(0, len(mine), step):
        batch = to_device(collate([dataset[i] for i in mine[start:start + step]]), device)
        labels = base.predict(base(batch))
        stored = np.stack([np.asarray(dataset.reader.load_target(fid)) for fid in batch["frame_id"]])
        metric.update(to_protocol_grid(labels, metric.protocol), torch.from_numpy(stored).to(device))
    base.train()
    return float(metric.compute()["miou"])


__all__ = [
    "predict", "validation_miou",
]
