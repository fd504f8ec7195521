"""SyncBatchNorm for multi-GPU training that keeps every layer's own forward (the official ``sync_batchnorm``).

The official runs synchronise BatchNorm over the GPUs (Lightning ``sync_batchnorm=True`` in
``monoscene/scripts/train_monoscene.py``), which calls ``torch.nn.SyncBatchNorm.convert_sync_batchnorm``. Their
encoder was gen-efficientnet's, whose BatchNorm and activation are separate modules (``bn1``, ``act1``), so that
converter was enough there. timm's EfficientNet fuses them: ``BatchNormAct2d`` subclasses ``nn.BatchNorm2d`` and
applies its activation (SiLU) inside its own ``forward``. torch's converter rebuilds every ``_BatchNorm`` as a plain
``SyncBatchNorm``, whose forward never calls the activation: each such layer of the B7 silently loses its SiLU, with
the checkpoint layout unchanged. timm ships the converter for its layers (``timm.layers.convert_sync_batchnorm``:
``BatchNormAct2d`` -> ``SyncBatchNormAct``, activation and drop modules carried over); :func:`convert_sync_batchnorm`
uses it and refuses any other subclass of ``_BatchNorm`` (one whose ``forward`` neither converter knows would lose its
difference the same way).

Without a process group (or in eval mode) a ``SyncBatchNorm`` computes as a plain batch norm, so the converted
model's eval-mode outputs equal the original's bit for bit (``tests/test_sync_bn.py``).
"""

from __future__ import annotations

from torch import nn

from occbench_baselines.common.unet2d import import_timm

#: BatchNorm classes whose forward is exactly what torch's ``SyncBatchNorm`` computes (the plain ones)
PLAIN_BATCHNORMS: tuple[type[nn.Module], ...] = (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d, nn.SyncBatchNorm)


def batchnorm_subclasses(model: nn.Module) -> dict[str, type[nn.Module]]:
    """``module name -> class`` of every ``_BatchNorm`` in ``model`` that is not one of the plain classes."""
    return {name: type(m) for name, m in model.named_modules()
            if isinstance(m, nn.modules.batchnorm._BatchNorm) and type(m) not in PLAIN_BATCHNORMS}


def convert_sync_batchnorm(model: nn.Module) -> nn.Module:
    """``model`` with every BatchNorm synchronised over the default process group, each keeping its forward.

    Plain BatchNorm layers become ``nn.SyncBatchNorm``; timm's ``BatchNormAct2d`` becomes timm's
    ``SyncBatchNormAct`` (norm, then the same drop and activation modules). Parameters and buffers are the same
    tensors, so the state dict keys, shapes and values are unchanged.

    Raises:
        TypeError: a BatchNorm subclass that neither converter preserves (the module docstring says why).
    """
    timm = import_timm()
    act_norm = timm.layers.BatchNormAct2d
    unknown = {name: cls for name, cls in batchnorm_subclasses(model).items() if cls is not act_norm}
    if unknown:
        first = next(iter(unknown))
        raise TypeError(f"SyncBatchNorm conversion would drop the forward of {len(unknown)} BatchNorm subclass "
                        f"layer(s) (first: {first}, {unknown[first].__qualname__}); teach "
                        f"occbench_baselines.common.sync_bn to convert it")
    return timm.layers.convert_sync_batchnorm(model)


__all__ = ["PLAIN_BATCHNORMS", "batchnorm_subclasses", "convert_sync_batchnorm"]
