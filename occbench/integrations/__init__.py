"""The only place occbench imports torch: what training code uses (extra ``torch``; nothing else in occbench
imports these modules, so ``import occbench`` stays torch-free).

* :mod:`.torchmetrics`: :class:`SSCMetric`, the metric for training loops (a ``torchmetrics.Metric`` on one int64
  confusion matrix, summed across DDP ranks, equal to ``occbench eval``), and :class:`SSCMetrics`, a drop-in for
  the MonoScene / ISO class;
* :mod:`.torch_compat`: importing timm and torchmetrics beside a CPU build of torch.

This package's ``__init__`` imports neither (importing ``occbench.integrations`` imports no torch).
"""
