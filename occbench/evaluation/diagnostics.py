"""Scoring diagnostics: warnings about a submission that scores, but probably not as meant.

:class:`AxisOrderCheck` scores the first frames of a square-grid protocol (Occ-ScanNet, 60x60x36) also with grid
axes 0 and 1 swapped; when the swapped order scores far better (mIoU above :data:`FAR_RATIO` times and
:data:`FAR_MARGIN` above the order as given), the result carries a one-line warning naming the fix (the
EmbodiedOcc family swaps those axes, ISO does not).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from occbench.metrics import confusion_matrix, scores_from_confusion
from occbench.protocols import Protocol, protocols_for_dataset

#: "far better": swapped mIoU > FAR_RATIO x given AND > given + FAR_MARGIN (fractions)
FAR_RATIO = 1.5
FAR_MARGIN = 0.05


class AxisOrderCheck:
    """Scores predictions as given and with grid axes 0 and 1 swapped, to catch the Occ-ScanNet transposition.

    A 60x60x36 grid transposed in its first two axes passes any shape check: ISO reads the stored target as
    [x, y, z], while the EmbodiedOcc family (protocol ``occscannet-embodiedocc``) swaps GT axes 0 and 1
    (EmbodiedOcc ``dataset/dataset_scannet_occ_openocc.py``, YkiWu/EmbodiedOcc 5443e5d; ISO issues #5 and #13
    report GT that does not line up with the image). Predictions written under one convention and scored
    under the other lose most of their mIoU. The evaluator feeds the first ``max_frames`` frames; if the
    swapped order scores *far* better (``miou_swapped > 1.5 * miou_given`` and
    ``miou_swapped > miou_given + 0.05``), :meth:`warning` says so. For a square-free grid (NYUv2's
    60x36x60) the swap is impossible and the check stays empty.
    """

    def __init__(self, protocol: Protocol, max_frames: int = 64) -> None:
        self.protocol = protocol
        self.max_frames = max_frames
        shape = tuple(protocol.grid_shape)
        self.applicable = shape[0] == shape[1]
        self.n_frames = 0
        self.cm_given = np.zeros((protocol.n_classes, protocol.n_classes), dtype=np.int64)
        self.cm_swapped = np.zeros_like(self.cm_given)

    @property
    def wants_more(self) -> bool:
        """True while the check is applicable and has seen fewer than ``max_frames`` frames."""
        return self.applicable and self.n_frames < self.max_frames

    def add(self, pred_eval: np.ndarray, gt_eval: np.ndarray) -> None:
        """Accumulate one frame (both in the protocol's evaluation grid, GT after ``prepare_gt``)."""
        if not self.wants_more:
            return
        kwargs = {"n_classes": self.protocol.n_classes, "ignore_id": self.protocol.ignore_id}
        self.cm_given += confusion_matrix(pred_eval, gt_eval, **kwargs)
        self.cm_swapped += confusion_matrix(np.swapaxes(pred_eval, 0, 1), gt_eval, **kwargs)
        self.n_frames += 1

    def _scores(self) -> tuple[Any, Any]:
        kwargs = {"empty_id": self.protocol.empty_id, "miou_classes": self.protocol.miou_classes,
                  "epsilon": self.protocol.class_iou_epsilon}
        return scores_from_confusion(self.cm_given, **kwargs), scores_from_confusion(self.cm_swapped, **kwargs)

    def to_dict(self) -> dict[str, Any]:
        """``{"miou_as_given", "miou_axes_swapped", "iou_as_given", "iou_axes_swapped", "n_frames"}``.

        The four scores are None when no frame was checked (grid not square, or no frame added).
        """
        if self.n_frames == 0:
            return {"miou_as_given": None, "miou_axes_swapped": None, "iou_as_given": None,
                    "iou_axes_swapped": None, "n_frames": 0}
        given, swapped = self._scores()
        return {"miou_as_given": given.miou, "miou_axes_swapped": swapped.miou, "iou_as_given": given.iou,
                "iou_axes_swapped": swapped.iou, "n_frames": self.n_frames}

    def warning(self) -> str | None:
        """A one-line warning when the swapped order scores far better (rule: class docstring), else None."""
        if self.n_frames == 0:
            return None
        given, swapped = self._scores()
        if not (swapped.miou > FAR_RATIO * given.miou and swapped.miou > given.miou + FAR_MARGIN):
            return None
        others = sorted(p.name for p in protocols_for_dataset(self.protocol.dataset)
                        if p.gt_axes_transform != self.protocol.gt_axes_transform
                        and tuple(p.grid_shape) == tuple(self.protocol.grid_shape))
        if self.protocol.gt_axes_transform is None:
            hint = "they look written in the EmbodiedOcc convention, which swaps GT axes 0 and 1"
        else:
            hint = (f"protocol {self.protocol.name} swaps GT axes 0 and 1 (EmbodiedOcc convention); they look "
                    "written in ISO's stored order")
        hint += ": transpose them with (1, 0, 2)"
        if others:
            hint += f" or score them under protocol {' / '.join(others)}"
        return (f"axis order: over the first {self.n_frames} frames the predictions score far better with grid "
                f"axes 0 and 1 swapped (mIoU {100 * swapped.miou:.2f} vs {100 * given.miou:.2f} as given, "
                f"IoU {100 * swapped.iou:.2f} vs {100 * given.iou:.2f}); {hint}")
