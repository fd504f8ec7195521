"""Running a trained model over a split: :func:`predict` (each rank its share of the frames, in batches, every
prediction handed to a sink: the submission writer) and :func:`validation_miou` (the in-training validation,
scored by :class:`occbench.integrations.torchmetrics.SSCMetric` exactly as ``occbench eval`` scores). Frames come
through the run's DataLoader settings (:mod:`.loader`); :func:`eval_loader` makes a loader that validation
reuses every epoch (its workers persist).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn

from occbench_baselines.common.data import SSCDataset, to_device
from occbench_baselines.common.distributed import DistInfo, unwrap
from occbench_baselines.common.loader import LoaderSettings, checked, close_loader, eval_batches, make_loader
from occbench_baselines.common.trainer import progress

#: frames in this process, no workers (the default of a call without the run's settings)
IN_PROCESS = LoaderSettings(0, False, "default")


def eval_loader(dataset: Any, *, batch_size: int, dist_info: DistInfo, loader: LoaderSettings | None = None,
                seed: int = 0) -> torch.utils.data.DataLoader:
    """A DataLoader of this rank's shard ``range(rank, n, world)`` of ``dataset`` in batches of ``batch_size``."""
    return make_loader(dataset, eval_batches(len(dataset), batch_size, dist_info), loader or IN_PROCESS, seed)


@torch.no_grad()
def predict(model: nn.Module, dataset: SSCDataset, *, device: torch.device, batch_size: int,
            dist_info: DistInfo, show_progress: bool = True,
            sink: Callable[[str, np.ndarray], None] | None = None,
            on_batch: Callable[[], None] | None = None, loader: LoaderSettings | None = None,
            seed: int = 0) -> dict[str, np.ndarray]:
    """Predictions (stored grid, uint8) of this rank's shard ``range(rank, n, world)`` of ``dataset``.

    With ``sink``, each prediction is handed to ``sink(frame_id, pred)`` and not kept in memory;
    ``on_batch()`` is called after each batch (the runner's thread governor); ``loader``: the DataLoader's
    workers and pinning (None: in this process).
    """
    base = unwrap(model)
    base.eval()
    out: dict[str, np.ndarray] = {}
    frames = eval_loader(dataset, batch_size=batch_size, dist_info=dist_info, loader=loader, seed=seed)
    n_batches = len(frames)
    try:
        for batch in progress(checked(frames), n_batches, "predict", show_progress and dist_info.is_main):
            batch = to_device(batch, device)
            pred = base.predict(base(batch)).cpu().numpy()
            for fid, p in zip(batch["frame_id"], pred, strict=True):
                if sink is not None:
                    sink(fid, p)
                else:
                    out[fid] = p
            if on_batch is not None:
                on_batch()
    finally:
        close_loader(frames)
    return out


@torch.no_grad()
def validation_miou(model: nn.Module, dataset: SSCDataset, protocol: Any, *, device: torch.device,
                    batch_size: int, dist_info: DistInfo,
                    frames: torch.utils.data.DataLoader | None = None) -> float:
    """mIoU of ``dataset`` under ``protocol`` with :class:`occbench.integrations.torchmetrics.SSCMetric`: the number
    ``occbench eval`` gives on the same predictions.

    Each rank counts its shard ``range(rank, n, world)`` (no padding duplicates) on ``device``: predictions
    (stored grid, as the models make them) go into the protocol's grid with
    :func:`occbench.integrations.torchmetrics.to_protocol_grid`, targets go in as stored (read with the dataset's
    reader);
    ``compute()`` sums the int64 confusion matrices over ranks, a collective, so every rank calls this.
    ``protocol`` is a :class:`occbench.protocols.spec.Protocol` or a protocol name. ``frames``: a loader of
    ``dataset`` from :func:`eval_loader` (reused every epoch, its workers persist; None: one made here, loading in
    this process). Items holding ``stored_target`` (``SSCDataset(..., with_stored_target=True)``) bring their
    target with them, read in the workers; otherwise it is read here through ``dataset.reader``.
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
    own = frames is None
    loader = eval_loader(dataset, batch_size=batch_size, dist_info=dist_info) if frames is None else frames
    try:
        for batch in checked(loader):
            stored = batch.pop("stored_target", None)
            batch = to_device(batch, device)
            labels = base.predict(base(batch))
            if stored is None:
                stored = torch.from_numpy(np.stack([np.asarray(dataset.reader.load_target(fid))
                                                    for fid in batch["frame_id"]]))
            metric.update(to_protocol_grid(labels, metric.protocol), stored.to(device))
    finally:
        if own:
            close_loader(loader)
    base.train()
    return float(metric.compute()["miou"])


__all__ = [
    "IN_PROCESS", "eval_loader", "predict", "validation_miou",
]
