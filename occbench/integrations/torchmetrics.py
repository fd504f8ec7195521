"""occbench's SSC metric inside a training loop: a ``torchmetrics.Metric`` and a drop-in for ``SSCMetrics``.

Optional extra (``pip install "occbench[torch]"``); this is the only module of occbench that imports torch
or torchmetrics, and nothing in occbench imports it. Two classes:

* :class:`SSCMetric` (``torchmetrics.Metric``), protocol-aware: ``SSCMetric(protocol="nyuv2")``. Its only
  state is the int64 confusion matrix ``confusion`` (C x C, rows = ground truth, columns = prediction) with
  ``dist_reduce_fx="sum"``, so under DDP ``compute()`` sums the matrices of all ranks before any ratio is
  taken (the official class keeps per-rank numpy counts that are never reduced) and gives the numbers
  ``occbench eval`` gives on the same predictions.

  - ``update(preds, target)``: ``preds`` are integer labels with the shape of the target in the protocol's
    grid, or floating logits with the class axis right before the three grid axes (``(B, C, *grid)``,
    ``(C, *grid)``), reduced by ``argmax`` (first maximal index, as ``torch.argmax``). Any batch shape.
  - ``target`` is, by default, **as stored** (``target_grid="stored"``): as the dataset files hold it and as
    MonoScene / ISO loaders give it. The protocol's ``gt_axes_transform`` is applied to its last three axes
    exactly as :meth:`occbench.protocols.spec.Protocol.prepare_gt` applies it (EmbodiedOcc: axes 0 and 1 of the
    grid swapped). ``target_grid="protocol"`` takes targets already in the protocol's grid (EmbodiedOcc's
    own loader transposes them). Predictions are always in the protocol's grid (what ``occbench eval``
    scores); :func:`to_protocol_grid` moves stored-grid predictions there.
  - Unknown voxels (``ignore_id``, 255) are ignored (``unknown_policy = "ignore"``: NYUv2, EmbodiedOcc) or
    scored as empty ground truth (``"as_empty"``: ISO's Occ-ScanNet), as the protocol file says.
  - ``compute()`` returns the score fields of an ``occbench eval`` result as plain Python values, through
    :func:`occbench.results.scores_dict` / :func:`occbench.metrics.scores_from_confusion`: ``iou``,
    ``precision``, ``recall``, ``miou`` (floats in [0, 1]), ``per_class_iou`` / ``per_class_precision`` /
    ``per_class_recall`` (class name -> float) and ``confusion_matrix`` (list of lists of int).

* :class:`SSCMetrics`: the interface of MonoScene's ``monoscene/loss/sscMetrics.py`` (ISO's copy is
  byte-identical), so switching is a one-line import change: ``SSCMetrics(n_classes)``,
  ``add_batch(y_pred, y_true, nonempty=None, nonsurface=None)`` with numpy arrays or tensors, ``get_stats()``
  -> ``{precision, recall, iou, iou_ssc, iou_ssc_mean}``, ``reset()``. Same numbers as the official class
  (valid = ``y_true != 255``, ANDed with ``nonempty``; the completion counts are also ANDed
  with ``nonsurface``; per-class IoU with ε = 1e-5; ``iou_ssc_mean`` over classes 1..C-1), but on DDP
  ``get_stats()`` sums the counts of all ranks first (the official class reports each rank's shard).

How counts are made (no host synchronisation, no copy to the host, no Python loop over voxels): every voxel
gets the code ``(g + 1) * (C + 2) + (p + 1)`` with the ground truth ``g`` clamped to [-1, 256] and the
prediction ``p`` to [-1, C], in int16, and one histogram of 258 x (C + 2) bins counts them: rows 1..C /
columns 1..C are the confusion matrix, row ``ignore_id + 1`` the unknown voxels, everything else a value
outside the classes. On CPU the histogram is one ``torch.bincount`` (measured faster than ``scatter_add_``,
``benchmarks/bench_torchmetric.py``); on other devices ``scatter_add_`` into a fixed-size tensor, because
``bincount`` there reads the maximum back to the host to size its output. Values outside the classes raise
:class:`MetricInputError` instead of being counted under another class: at once on CPU; on an accelerator
through ``torch._assert_async``, which does not synchronise, so the error surfaces at the next synchronising
call (``compute()`` at the latest) as a device-side assertion.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import torch

from occbench.errors import OccbenchError
from occbench.integrations.torch_compat import import_beside_cpu_torch
from occbench.metrics import scores_from_confusion
from occbench.protocols import Protocol, load_protocol
from occbench.results import scores_dict

# torchmetrics imports torchvision when installed; see occbench.integrations.torch_compat for why this is not a plain
# import
_torchmetrics = import_beside_cpu_torch("torchmetrics")

TargetGrid = Literal["stored", "protocol"]
Histogram = Literal["auto", "bincount", "scatter_add"]

#: ground-truth rows of the code histogram: -1 (any negative value), 0..255, 256 (anything above 255)
_GT_ROWS = 258
#: the int16 codes address 258 * (C + 2) bins, which must stay below 2**15
_MAX_CLASSES = (2**15 - 1) // _GT_ROWS - 2


class MetricInputError(OccbenchError, ValueError):
    """Predictions or targets handed to :class:`SSCMetric` / :class:`SSCMetrics` are malformed (shape,
    dtype, a value outside the classes). Also a ``ValueError``, as torch code expects."""


def _check_classes(n_classes: int, ignore_id: int, where: str) -> None:
    if not 1 <= n_classes <= _MAX_CLASSES:
        raise MetricInputError(f"{where}: n_classes must be in 1..{_MAX_CLASSES}, got {n_classes}")
    if not n_classes <= ignore_id <= 255:
        raise MetricInputError(f"{where}: the ignore id must be in {n_classes}..255, got {ignore_id}")


def _as_tensor(x: Any, name: str, where: str) -> torch.Tensor:
    """A tensor view of a tensor or numpy array (no copy; read-only arrays are only read)."""
    if isinstance(x, torch.Tensor):
        return x.detach()
    if isinstance(x, np.ndarray):
        if x.dtype.byteorder == ">" or x.dtype.kind not in "biuf":
            raise MetricInputError(f"{where}: {name} has dtype {x.dtype}; expected a native integer array")
        with warnings.catch_warnings():  # torch warns on read-only arrays; nothing here writes to them
            warnings.simplefilter("ignore", UserWarning)
            return torch.from_numpy(x)
    raise MetricInputError(f"{where}: {name} must be a torch.Tensor or numpy.ndarray, got {type(x).__name__}")


def _pred_and_target(pred: Any, target: Any, names: tuple[str, str], where: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Both inputs as tensors (:func:`_as_tensor`), the target of an integer type, both on one device;
    ``names``: the two arguments' names in messages."""
    pred, target = _as_tensor(pred, names[0], where), _as_tensor(target, names[1], where)
    if not _is_integer(target):
        raise MetricInputError(f"{where}: {names[1]} must hold integer labels, got {target.dtype}")
    if pred.device != target.device:
        raise MetricInputError(f"{where}: {names[0]} on {pred.device} but {names[1]} on {target.device}")
    return pred, target


def _is_integer(t: torch.Tensor) -> bool:
    return not (t.is_floating_point() or t.is_complex() or t.dtype == torch.bool)


def _clamped_int16(x: torch.Tensor, low: int, high: int) -> torch.Tensor:
    """``x`` clamped to ``[low, high]`` as a new int16 tensor (``x`` is never modified)."""
    if x.dtype == torch.uint8:
        y = x.to(torch.int16)
        return y if high >= 255 else y.clamp_(max=high)
    if x.dtype in (torch.int8, torch.int16):
        return x.to(torch.int16).clamp(low, high)
    if x.dtype not in (torch.int32, torch.int64):  # torch's uint16/32/64 support few ops
        x = x.to(torch.int64)
    return x.clamp(low, high).to(torch.int16)


def confusion_counts(labels: torch.Tensor, target: torch.Tensor, *, n_classes: int, ignore_id: int,
                     histogram: Histogram = "auto") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Counts of one batch on the device of the inputs, without a host synchronisation.

    Args:
        labels: integer predictions, any integer dtype; same shape as ``target`` (elementwise pairs).
        target: integer ground truth in the evaluation grid.
        n_classes: C; valid labels are ``0..C-1``.
        ignore_id: the unknown id of the ground truth (255); must lie in ``C..255``.
        histogram: ``"bincount"``, ``"scatter_add"`` or ``"auto"`` (bincount on CPU, scatter_add elsewhere).

    Returns:
        ``(cm, unknown, invalid)``: ``cm[g, p]`` (C, C) int64 over voxels with ``target != ignore_id``;
        ``unknown[p]`` (C,) int64 = predictions on the ``ignore_id`` voxels; ``invalid`` (0-d int64) = voxels
        whose label is outside ``0..C-1`` or whose target is neither a class nor ``ignore_id``.
    """
    _check_classes(n_classes, ignore_id, "confusion_counts")
    width = n_classes + 2
    g = _clamped_int16(target, -1, 256)
    p = _clamped_int16(labels, -1, n_classes)
    code = torch.mul(g, width)  # new tensor; the in-place adds below never touch the inputs
    code.add_(p).add_(width + 1)  # (g + 1) * width + (p + 1)
    code = code.reshape(-1)
    bins = _GT_ROWS * width
    if histogram == "auto":
        histogram = "bincount" if code.device.type == "cpu" else "scatter_add"
    if histogram == "bincount":
        hist = torch.bincount(code, minlength=bins)
    elif histogram == "scatter_add":
        hist = torch.zeros(bins, dtype=torch.int64, device=code.device)
        hist.scatter_add_(0, code.to(torch.int64), torch.ones((), dtype=torch.int64, device=code.device)
                          .expand(code.numel()))
    else:
        raise ValueError(f"histogram must be 'auto', 'bincount' or 'scatter_add', got {histogram!r}")
    hist = hist.view(_GT_ROWS, width)
    cm = hist[1:n_classes + 1, 1:n_classes + 1]
    unknown = hist[ignore_id + 1, 1:n_classes + 1]
    invalid = code.numel() - cm.sum() - unknown.sum()
    return cm, unknown, invalid


def _invalid_problems(labels: torch.Tensor, target: torch.Tensor, n_classes: int, ignore_id: int,
                      where: str) -> list[str]:
    """One line per kind of bad value, with a few examples (only on the error path: it synchronises)."""
    problems = []
    bad_p = labels[(labels < 0) | (labels >= n_classes)]
    if bad_p.numel():
        examples = ", ".join(str(v) for v in torch.unique(bad_p)[:5].tolist())
        problems.append(f"{where}: {bad_p.numel()} predicted labels outside 0..{n_classes - 1} (e.g. {examples})")
    bad_t = target[((target < 0) | (target >= n_classes)) & (target != ignore_id)]
    if bad_t.numel():
        examples = ", ".join(str(v) for v in torch.unique(bad_t)[:5].tolist())
        problems.append(f"{where}: {bad_t.numel()} target voxels that are neither a class 0..{n_classes - 1} "
                        f"nor the ignore id {ignore_id} (e.g. {examples})")
    return problems or [f"{where}: values outside the classes"]


def _raise_if_invalid(invalid: torch.Tensor, labels: torch.Tensor, target: torch.Tensor, n_classes: int,
                      ignore_id: int, where: str) -> None:
    if invalid.device.type == "cpu":
        if int(invalid):
            raise MetricInputError(_invalid_problems(labels, target, n_classes, ignore_id, where))
    else:  # no host synchronisation: the assertion fails asynchronously on the device
        torch._assert_async(invalid == 0, f"{where}: labels outside 0..{n_classes - 1} or target values that "
                                          f"are neither a class nor the ignore id {ignore_id}")


def _labels_of(preds: torch.Tensor, target_shape: Sequence[int], n_classes: int, where: str) -> torch.Tensor:
    """Integer labels from labels or logits (class axis right before the three grid axes)."""
    target_shape = tuple(target_shape)
    if preds.is_floating_point():
        axis = preds.ndim - 4
        if axis < 0 or preds.shape[axis] != n_classes or \
                tuple(preds.shape[:axis]) + tuple(preds.shape[axis + 1:]) != target_shape:
            raise MetricInputError(f"{where}: logits of shape {tuple(preds.shape)} do not fit the target shape "
                                   f"{target_shape}: expected (*batch, {n_classes}, *grid)")
        if preds.device.type == "cpu":
            # the same argmax over a contiguous last axis: ~3x faster on CPU than over the strided class axis
            # (benchmarks/bench_torchmetric.py); ties and NaN resolve as torch.argmax resolves them
            return preds.movedim(axis, -1).contiguous().argmax(dim=-1).to(torch.uint8)
        return preds.argmax(dim=axis).to(torch.uint8)
    if not _is_integer(preds):
        raise MetricInputError(f"{where}: predictions must be integer labels or floating logits, got {preds.dtype}")
    if tuple(preds.shape) != target_shape:
        raise MetricInputError(f"{where}: labels of shape {tuple(preds.shape)} do not match the target shape "
                               f"{target_shape}")
    return preds


def _permute_grid(x: torch.Tensor, transform: Sequence[int] | None) -> torch.Tensor:
    """Apply a grid-axes permutation to the last three axes of ``x`` (a view), as ``np.transpose`` does."""
    if transform is None:
        return x
    lead = x.ndim - 3
    return x.permute(*range(lead), *(lead + int(a) for a in transform))


def to_protocol_grid(x: torch.Tensor, protocol: str | Protocol) -> torch.Tensor:
    """A stored-grid tensor (``(..., *stored grid)``) in the protocol's grid: the protocol's
    ``gt_axes_transform`` on the last three axes (a view; identity for protocols without one). Use it for
    predictions a model makes in the stored grid, as the occbench baselines do."""
    proto = protocol if isinstance(protocol, Protocol) else load_protocol(protocol, allow_path=True)
    if x.ndim < 3:
        raise MetricInputError(f"to_protocol_grid: need at least 3 axes, got shape {tuple(x.shape)}")
    return _permute_grid(x, proto.gt_axes_transform)


def _stored_grid(proto: Protocol) -> tuple[int, int, int]:
    """The stored grid whose ``gt_axes_transform`` is the protocol's grid."""
    grid = tuple(proto.grid_shape)
    if proto.gt_axes_transform is None:
        return grid  # type: ignore[return-value]
    stored = [0, 0, 0]
    for out_axis, in_axis in enumerate(proto.gt_axes_transform):
        stored[in_axis] = grid[out_axis]
    return tuple(stored)  # type: ignore[return-value]


class SSCMetric(_torchmetrics.Metric):
    """Split-level SSC scores of a protocol, exact and DDP-correct (see the module docstring).

    Args:
        protocol: a protocol name (``nyuv2``, ``occscannet``, ``occscannet-embodiedocc``, ...), id, a loaded
            :class:`occbench.protocols.spec.Protocol`, or a JSON file (the person writing the training loop chooses
            the rules, as ``--protocol path.json`` on the command line; such a protocol is unregistered).
        target_grid: ``"stored"`` (default): targets as stored, the protocol's axis transform is applied;
            ``"protocol"``: targets already in the protocol's grid.
        histogram: see :func:`confusion_counts` (``"auto"``: bincount on CPU, scatter_add elsewhere).
        **kwargs: passed to ``torchmetrics.Metric`` (``process_group``, ``dist_sync_fn``, ...).

    Example (a MonoScene-style validation step)::

        metric = SSCMetric("nyuv2").to(device)
        for batch in loader:
            metric.update(model(batch)["ssc_logit"], batch["target"])   # logits (B, 12, 60, 36, 60)
        scores = metric.compute()   # same numbers as `occbench eval`, summed over all DDP ranks
        scores["miou"], scores["iou"], scores["per_class_iou"]["chair"]
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False
    confusion: torch.Tensor

    def __init__(self, protocol: str | Protocol = "nyuv2", *, target_grid: TargetGrid = "stored",
                 histogram: Histogram = "auto", **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.protocol = protocol if isinstance(protocol, Protocol) else load_protocol(protocol, allow_path=True)
        if target_grid not in ("stored", "protocol"):
            raise MetricInputError(f"SSCMetric: target_grid must be 'stored' or 'protocol', got {target_grid!r}")
        if histogram not in ("auto", "bincount", "scatter_add"):
            raise MetricInputError(f"SSCMetric: histogram must be 'auto', 'bincount' or 'scatter_add', "
                                   f"got {histogram!r}")
        self.n_classes = self.protocol.n_classes
        _check_classes(self.n_classes, self.protocol.ignore_id, f"SSCMetric(protocol={self.protocol.name!r})")
        self.target_grid: TargetGrid = target_grid
        self.histogram: Histogram = histogram
        self._target_transform = self.protocol.gt_axes_transform if target_grid == "stored" else None
        self._grid = tuple(self.protocol.grid_shape)
        self._target_grid_shape = _stored_grid(self.protocol) if target_grid == "stored" else self._grid
        self.add_state("confusion", default=torch.zeros(self.n_classes, self.n_classes, dtype=torch.int64),
                       dist_reduce_fx="sum")

    def update(self, preds: torch.Tensor, target: torch.Tensor) -> None:
        """Add a batch: ``preds`` labels or logits in the protocol's grid, ``target`` as ``target_grid`` says."""
        proto = self.protocol
        where = f"SSCMetric.update (protocol {proto.name})"
        preds, target = _pred_and_target(preds, target, ("preds", "target"), where)
        if target.ndim < 3 or tuple(target.shape[-3:]) != self._target_grid_shape:
            raise MetricInputError(f"{where}: target of shape {tuple(target.shape)}; its last three axes must be "
                                   f"the {self.target_grid} grid {self._target_grid_shape}")
        gt = _permute_grid(target, self._target_transform)
        labels = _labels_of(preds, gt.shape, self.n_classes, where)
        cm, unknown, invalid = confusion_counts(labels, gt, n_classes=self.n_classes, ignore_id=proto.ignore_id,
                                                histogram=self.histogram)
        _raise_if_invalid(invalid, labels, gt, self.n_classes, proto.ignore_id, where)
        if proto.unknown_policy == "as_empty":  # ISO on Occ-ScanNet: unknown ground truth scored as empty
            cm = cm.clone()
            cm[proto.empty_id] += unknown
        self.confusion += cm.to(self.confusion.device)

    def merge_state(self, incoming_state: dict[str, Any] | _torchmetrics.Metric) -> None:
        """Add another metric's counts (``torchmetrics.Metric.merge_state``), refusing one of another protocol's
        semantics, and dropping the cached ``compute()`` value (torchmetrics 1.9 keeps it, stale)."""
        if isinstance(incoming_state, SSCMetric) and \
                incoming_state.protocol.semantics_hash() != self.protocol.semantics_hash():
            raise MetricInputError(f"SSCMetric.merge_state: protocol {incoming_state.protocol.name} does not score "
                                   f"like {self.protocol.name}; their counts cannot be added")
        super().merge_state(incoming_state)
        self._computed = None

    def compute(self) -> dict[str, Any]:
        """The score fields of an ``occbench eval`` result (:func:`occbench.results.scores_dict`), as Python
        floats / ints, from the confusion matrix summed over all processes."""
        proto = self.protocol
        cm = self.confusion.detach().cpu().numpy().astype(np.int64)
        return scores_dict(cm, proto.classes, empty_id=proto.empty_id, miou_classes=proto.miou_classes,
                           epsilon=proto.class_iou_epsilon)


def _mask_tensor(mask: Any, name: str, where: str) -> torch.Tensor:
    """A boolean keep-mask from a boolean or 0/1 integer mask (official: ``mask & nonempty``, then ``== 1``)."""
    m = _as_tensor(mask, name, where)
    if m.dtype == torch.bool:
        return m
    if not _is_integer(m):
        raise MetricInputError(f"{where}: {name} must be boolean or 0/1 integers, got {m.dtype}")
    if m.device.type == "cpu":
        if m.numel() and (int(m.min()) < 0 or int(m.max()) > 1):
            raise MetricInputError(f"{where}: {name} must hold only 0 and 1")
    else:
        torch._assert_async(((m == 0) | (m == 1)).all(), f"{where}: {name} must hold only 0 and 1")
    return m == 1


class SSCMetrics:
    """Drop-in for MonoScene's / ISO's ``SSCMetrics`` (``from occbench.integrations.torchmetrics import SSCMetrics``).

    The official counts (``monoscene/loss/sscMetrics.py``, astra-vision/MonoScene f52bbb1): a voxel is scored where
    ``y_true != 255`` and ``nonempty`` (when given); the completion counts additionally need ``nonsurface``
    (when given). Completion precision / recall / IoU over occupied (label > 0) without epsilon, all 0 when
    TP = 0; ``iou_ssc[c] = TP_c / (TP_c + FP_c + FN_c + 1e-5)``; ``iou_ssc_mean`` = mean over classes 1..C-1.
    No protocol is applied: the loader's remaps (ISO's 255 -> 0 on Occ-ScanNet, EmbodiedOcc's transpose)
    happen before ``add_batch``, as in those repositories.

    Differences from the official class, all deliberate: labels outside 0..C-1 and target values that are
    neither a class nor 255 raise :class:`MetricInputError` (the official class counts them under other
    classes); masks must be boolean or 0/1; and when ``torch.distributed`` is initialised with more than one
    process, ``get_stats()`` first sums the counts of all ranks (``sync_dist=False`` keeps each rank's own,
    as the official class does). Every rank must then call ``get_stats()``.

    Args:
        n_classes: C, empty included (12).
        ignore_id: the unknown id (255).
        sync_dist: sum the counts over processes in ``get_stats()`` when running distributed.
    """

    def __init__(self, n_classes: int, *, ignore_id: int = 255, sync_dist: bool = True) -> None:
        _check_classes(n_classes, ignore_id, "SSCMetrics")
        self.n_classes = n_classes
        self.ignore_id = ignore_id
        self.sync_dist = sync_dist
        self.reset()

    def reset(self) -> None:
        """Forget all counts (the official ``reset``)."""
        self._cm: torch.Tensor | None = None  # semantic counts (valid & nonempty)
        self._cm_completion: torch.Tensor | None = None  # completion counts (valid & nonempty & nonsurface)
        self.count = 1e-8  # as the official class: the number of add_batch calls (+ 1e-8)

    def add_batch(self, y_pred: Any, y_true: Any, nonempty: Any = None, nonsurface: Any = None) -> None:
        """Add a batch of integer labels ``y_pred`` (or logits, class axis before the 3 grid axes) and targets
        ``y_true`` of the same shape (numpy arrays or tensors, any batch shape); masks broadcast to it."""
        where = "SSCMetrics.add_batch"
        pred, true = _pred_and_target(y_pred, y_true, ("y_pred", "y_true"), where)
        labels = _labels_of(pred, true.shape, self.n_classes, where)
        if true.dtype == torch.int8 and (nonempty is not None or nonsurface is not None):
            true = true.to(torch.int16)  # room for the ignore id on masked-out voxels
        sem_target = self._masked(true, nonempty, "nonempty", where)
        cm, _unknown, invalid = confusion_counts(labels, sem_target, n_classes=self.n_classes,
                                                 ignore_id=self.ignore_id)
        _raise_if_invalid(invalid, labels, sem_target, self.n_classes, self.ignore_id, where)
        cm_completion = cm
        if nonsurface is not None:
            comp_target = self._masked(sem_target, nonsurface, "nonsurface", where)
            cm_completion = confusion_counts(labels, comp_target, n_classes=self.n_classes,
                                             ignore_id=self.ignore_id)[0]
        if self._cm is None or self._cm_completion is None:
            self._cm = torch.zeros_like(cm)
            self._cm_completion = torch.zeros_like(cm)
        self._cm += cm.to(self._cm.device)
        self._cm_completion += cm_completion.to(self._cm.device)
        self.count += 1

    def _masked(self, target: torch.Tensor, mask: Any, name: str, where: str) -> torch.Tensor:
        """``target`` with the voxels outside ``mask`` set to the ignore id (not scored)."""
        if mask is None:
            return target
        keep = _mask_tensor(mask, name, where).to(target.device)
        try:
            fits = torch.broadcast_shapes(keep.shape, target.shape) == target.shape
        except RuntimeError:
            fits = False
        if not fits:
            raise MetricInputError(f"{where}: {name} of shape {tuple(keep.shape)} does not broadcast to y_true "
                                   f"{tuple(target.shape)}")
        return torch.where(keep, target, torch.tensor(self.ignore_id, dtype=target.dtype, device=target.device))

    def _counts(self, sync: bool) -> tuple[np.ndarray, np.ndarray]:
        """(semantic, completion) confusion matrices as int64 numpy, summed over ranks when ``sync``."""
        c = self.n_classes
        if self._cm is None or self._cm_completion is None:
            cms = torch.zeros(2, c, c, dtype=torch.int64)
        else:
            cms = torch.stack([self._cm, self._cm_completion])
        if sync and self.sync_dist and torch.distributed.is_available() and torch.distributed.is_initialized() \
                and torch.distributed.get_world_size() > 1:
            dist = torch.distributed
            if dist.get_backend() == "nccl" and not cms.is_cuda:
                cms = cms.to(torch.device("cuda", torch.cuda.current_device()))
            cms = cms.clone()
            dist.all_reduce(cms, op=dist.ReduceOp.SUM)
        out = cms.cpu().numpy().astype(np.int64)
        return out[0], out[1]

    def get_stats(self) -> dict[str, Any]:
        """``{precision, recall, iou, iou_ssc, iou_ssc_mean}`` as the official class returns them (Python
        floats, ``iou_ssc`` a float64 array, ``iou_ssc_mean`` a numpy float64), over all ranks on DDP."""
        cm, cm_completion = self._counts(sync=True)
        classes = tuple(range(1, self.n_classes))
        completion = scores_from_confusion(cm_completion, miou_classes=classes)
        semantic = scores_from_confusion(cm, miou_classes=classes)
        return {
            "precision": completion.precision,
            "recall": completion.recall,
            "iou": completion.iou,
            "iou_ssc": np.array(semantic.per_class_iou, dtype=np.float64),
            "iou_ssc_mean": np.float64(semantic.miou),
        }

    # the official class's counters, for code that reads them (this process's counts)
    @property
    def completion_tp(self) -> int:
        return int(self._counts(sync=False)[1][1:, 1:].sum())

    @property
    def completion_fp(self) -> int:
        return int(self._counts(sync=False)[1][0, 1:].sum())

    @property
    def completion_fn(self) -> int:
        return int(self._counts(sync=False)[1][1:, 0].sum())

    @property
    def tps(self) -> np.ndarray:
        return np.diag(self._counts(sync=False)[0]).astype(np.float64)

    @property
    def fps(self) -> np.ndarray:
        cm = self._counts(sync=False)[0]
        return (cm.sum(axis=0) - np.diag(cm)).astype(np.float64)

    @property
    def fns(self) -> np.ndarray:
        cm = self._counts(sync=False)[0]
        return (cm.sum(axis=1) - np.diag(cm)).astype(np.float64)


__all__ = ["MetricInputError", "SSCMetric", "SSCMetrics", "confusion_counts", "to_protocol_grid"]
