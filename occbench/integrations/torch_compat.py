"""Importing torch-side packages (timm, torchmetrics) beside the CPU torch of these machines.

For torch users only: :mod:`occbench.integrations.torchmetrics` and the baselines import it; no other core module does
(tests/test_layering.py checks). timm and torchmetrics import torchvision when it is installed, and a
torchvision wheel built for another torch (PyPI's, beside the CPU build of torch) fails at import with
``operator torchvision::nms does not exist``: its fake-kernel registration needs the op schemas that its
missing compiled library would have declared. :func:`import_beside_cpu_torch` then declares the two schemas
torchvision registers unconditionally and imports again. No torchvision op is ever called.
"""

from __future__ import annotations

import importlib
import sys
from types import ModuleType
from typing import Any

#: the schemas of the torchvision ops that torchvision's import registers fake kernels for
_TORCHVISION_SCHEMAS = ("nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
                        "qnms(Tensor qdets, Tensor scores, float iou_threshold) -> Tensor")

#: the torch.library fragment that declares them, once per process (kept alive: dropping it undeclares them)
_SHIM: Any = None


def import_beside_cpu_torch(name: str) -> ModuleType:
    """``import name``, declaring torchvision's op schemas first when torchvision fails for want of them.

    Raises:
        RuntimeError: any other import failure, as the import raised it.
    """
    global _SHIM
    try:
        return importlib.import_module(name)
    except RuntimeError as exc:
        if "torchvision::" not in str(exc) or _SHIM is not None:
            raise
    import torch

    top = name.split(".")[0]
    for loaded in [m for m in sys.modules if m.split(".")[0] in ("torchvision", top)]:
        del sys.modules[loaded]  # half-imported modules from the failed attempt
    lib = torch.library.Library("torchvision", "FRAGMENT")
    for schema in _TORCHVISION_SCHEMAS:
        lib.define(schema)
    _SHIM = lib
    return importlib.import_module(name)
