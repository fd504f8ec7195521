"""Where a method gains or loses: the split's confusion matrix broken down by voxel group and by scene.

:class:`BreakdownAccumulator` receives each frame's prediction and ground truth in the protocol's
evaluation grid (GT after ``prepare_gt``), loads the frame's camera with the dataset reader, and adds the
frame's voxels into one 12x12 confusion matrix per group. Every group is scored with the protocol's own
formulas (:func:`occbench.results.scores_dict`, i.e. MonoScene's ``SSCMetrics``, ``monoscene/loss/sscMetrics.py``), over
the same voxels the protocol scores (``gt != ignore_id`` after its remap). Groups:

* **visibility** (a partition): ``observed_surface`` / ``occluded`` / ``observed_free`` / ``outside_frustum``
  from :func:`occbench.geometry.voxel_visibility`: the voxel centre is projected with the official
  ``vox2pix`` and its camera-frame depth ``z`` is compared with the depth map ``d`` at its pixel:
  ``|z - d| <= tol`` surface, ``z > d + tol`` occluded, ``z < d - tol`` observed free; behind the camera,
  outside the image or no depth reading (``d = 0``) -> outside_frustum. ``tol`` defaults to half the voxel
  diagonal (0.069 m). Frames without a depth map put all their voxels into ``no_depth``.
* **distance** (a partition): Euclidean distance from the camera centre (``cam_pose[:3, 3]``) to the voxel
  centre, bands ``[0, 1) [1, 2) [2, 3) [3, 4) [4, inf)`` m by default. Euclidean rather than camera-frame
  depth so that voxels behind the camera fall into a band too.
* **height** (a partition): height of the voxel centre above the grid's bottom face (the voxel origin's
  z: world ``Z - origin_z = 0.08 * (k + 0.5)``), bands ``[0, 0.5) ... [2, inf)`` m. NYUv2's origin lies
  0.05 m below the floor (SSCNet ``height_belowfloor``), so there this is height above the floor + 0.05 m.
* **room size** (a partition of scenes): a scene's floor area in the grid, the largest over its frames of
  (number of vertical voxel columns holding GT ``floor``) x 0.08^2 m^2, bands ``[0, 6) [6, 12) [12, inf)``
  m^2 (the grid is 4.8 x 4.8 = 23 m^2). A proxy: it sees only the floor inside the 4.8 m grid and labelled
  in the GT; a room whose floor is out of view ranks as small.
* **per scene**: each scene's matrix, its mIoU under the protocol's rule (absent classes count 0, so a
  scene with few classes has a low ceiling), and ``miou_present``: the mean IoU over the classes 1..11
  that occur in the scene's GT. Worst scenes are listed by ``miou_present`` so that a scene is not ranked
  worst merely for containing few classes.

Axis orders: the group maps are computed in world order (X, Y, Z) = (60, 60, 36) as ``vox2pix``
enumerates voxels, reordered to the dataset's stored order with
:func:`occbench.geometry.world_to_stored` (``reader.stored_axis_order``; NYUv2 (X, Z, Y)), then permuted with
the protocol's ``gt_axes_transform`` (EmbodiedOcc swaps axes 0 and 1), i.e. exactly the path the GT takes
to the evaluation grid, so each group voxel lines up with its GT voxel.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from occbench.errors import DataError, ResultError, SubmissionError
from occbench.geometry import (
    VISIBILITY_NAMES,
    VOXEL_SIZE,
    WORLD_GRID,
    default_visibility_tolerance,
    vox2pix,
    voxel_indices,
    voxel_visibility,
    world_to_stored,
)
from occbench.protocols import Protocol
from occbench.result_schema import MAX_MATRIX_TOTAL
from occbench.results import decode_frame_confusions, encode_frame_confusions, scores_dict

#: visibility groups in print order; ``no_depth`` holds every voxel of frames without a depth map
VISIBILITY_GROUPS: tuple[str, ...] = ("observed_surface", "occluded", "observed_free", "outside_frustum",
                                      "no_depth")
DEFAULT_DISTANCE_EDGES_M: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0)
DEFAULT_HEIGHT_EDGES_M: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0)
DEFAULT_ROOM_EDGES_M2: tuple[float, ...] = (6.0, 12.0)


def band_names(edges: Sequence[float], unit: str) -> list[str]:
    """Names of the bands ``[0, e0) [e0, e1) ... [e_last, inf)``: ``"0-1 m"``, ..., ``">=4 m"``."""
    bounds = [0.0, *edges]
    names = [f"{lo:g}-{hi:g} {unit}" for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]
    return [*names, f">={bounds[-1]:g} {unit}"]


def _group_entry(cm: np.ndarray, protocol: Protocol) -> dict[str, Any]:
    """Scores of one group's matrix plus its voxel counts (GT-occupied, predicted-occupied)."""
    entry = scores_dict(cm, protocol.classes, empty_id=protocol.empty_id, miou_classes=protocol.miou_classes,
                        epsilon=protocol.class_iou_epsilon)
    occupied = np.ones(cm.shape[0], dtype=bool)
    occupied[protocol.empty_id] = False
    entry["voxels"] = int(cm.sum())
    entry["gt_occupied"] = int(cm[occupied].sum())
    entry["pred_occupied"] = int(cm[:, occupied].sum())
    return entry


def miou_present(cm: np.ndarray, protocol: Protocol) -> float | None:
    """Mean IoU over the mIoU classes that occur in the GT of ``cm`` (None when none occurs).

    Per-class IoU as the protocol (``TP/(TP+FP+FN+eps)``); only the set of classes averaged differs.
    """
    cm = np.asarray(cm, dtype=np.float64)
    tp = np.diag(cm)
    iou = tp / (cm.sum(axis=0) + cm.sum(axis=1) - tp + protocol.class_iou_epsilon)
    present = [c for c in protocol.miou_classes if cm[c].sum() > 0]
    return float(np.mean(iou[present])) if present else None


class BreakdownAccumulator:
    """Accumulates the breakdowns of one evaluation run (groups and formulas: module docstring).

    Args:
        protocol: the protocol being scored (grid shape, ignore id, axis transform, classes).
        reader: the dataset reader of the GT; ``load_frame(frame_id, with_image=False)`` gives the camera.
        distance_edges_m, height_edges_m, room_edges_m2: upper edges of all bands but the last.
        visibility_tolerance_m: surface band half-width (default half the voxel diagonal).
        n_worst: how many worst scenes ``to_dict`` lists.
    """

    def __init__(self, protocol: Protocol, reader: Any, *,
                 distance_edges_m: Sequence[float] = DEFAULT_DISTANCE_EDGES_M,
                 height_edges_m: Sequence[float] = DEFAULT_HEIGHT_EDGES_M,
                 room_edges_m2: Sequence[float] = DEFAULT_ROOM_EDGES_M2,
                 visibility_tolerance_m: float | None = None, n_worst: int = 10) -> None:
        for label, edges in (("distance", distance_edges_m), ("height", height_edges_m), ("room", room_edges_m2)):
            if list(edges) != sorted(edges) or any(e <= 0 for e in edges) or len(set(edges)) != len(edges):
                raise ValueError(f"{label} band edges must be positive and increasing, got {list(edges)}")
        self.protocol = protocol
        self.reader = reader
        self.n_classes = protocol.n_classes
        self.distance_edges = tuple(float(e) for e in distance_edges_m)
        self.height_edges = tuple(float(e) for e in height_edges_m)
        self.room_edges = tuple(float(e) for e in room_edges_m2)
        self.tolerance = (default_visibility_tolerance() if visibility_tolerance_m is None
                          else float(visibility_tolerance_m))
        self.n_worst = n_worst
        self.stored_axis_order: tuple[str, str, str] = tuple(  # type: ignore[assignment]
            getattr(reader, "stored_axis_order", None) or protocol.axis_order)
        transform = protocol.gt_axes_transform
        self.gt_axes_transform: tuple[int, ...] = tuple(transform) if transform else (0, 1, 2)
        # world axis (0 = X, 1 = Y, 2 = Z) held by each evaluation-grid axis
        stored_world_axes = tuple("xyz".index(a) for a in self.stored_axis_order)
        self.eval_world_axes = tuple(stored_world_axes[t] for t in self.gt_axes_transform)
        expected = tuple(WORLD_GRID[a] for a in self.eval_world_axes)
        if expected != tuple(protocol.grid_shape):
            raise DataError(f"protocol {protocol.name}: grid {tuple(protocol.grid_shape)} does not match the "
                            f"world grid {WORLD_GRID} reordered as {self.stored_axis_order} then "
                            f"{self.gt_axes_transform} ({expected})")
        self.height_axis = self.eval_world_axes.index(2)
        # the height map depends on the grid index only (height above the grid's bottom face)
        heights = VOXEL_SIZE * (voxel_indices()[:, 2] + 0.5)
        self._height_groups = self.to_eval_grid(np.searchsorted(self.height_edges, heights, side="right"))
        self.visibility_names = list(VISIBILITY_GROUPS)
        self.distance_names = band_names(self.distance_edges, "m")
        self.height_names = band_names(self.height_edges, "m")
        self.room_names = band_names(self.room_edges, "m2")
        c2 = self.n_classes * self.n_classes
        self._cms = {
            "visibility": np.zeros((len(self.visibility_names), c2), dtype=np.int64),
            "distance": np.zeros((len(self.distance_names), c2), dtype=np.int64),
            "height": np.zeros((len(self.height_names), c2), dtype=np.int64),
        }
        self.total = np.zeros(c2, dtype=np.int64)
        self.scene_cms: dict[str, np.ndarray] = {}
        self.scene_frames: dict[str, int] = {}
        self.scene_floor_columns: dict[str, int] = {}
        self.n_frames = 0
        self.n_frames_without_depth = 0
        self.floor_id = protocol.classes.index("floor") if "floor" in protocol.classes else None
        # geometry's visibility codes -> index in VISIBILITY_GROUPS (our print order)
        self._visibility_lut = np.array([VISIBILITY_GROUPS.index(name) for name in VISIBILITY_NAMES],
                                        dtype=np.int64)

    def to_eval_grid(self, world_flat: np.ndarray) -> np.ndarray:
        """A per-voxel map in world enumeration order (N,) -> the protocol's evaluation grid (C order)."""
        grid = np.asarray(world_flat).reshape(WORLD_GRID)
        return np.ascontiguousarray(np.transpose(world_to_stored(grid, self.stored_axis_order),
                                                 self.gt_axes_transform))

    def frame_groups(self, frame: Any) -> np.ndarray:
        """Joint group index ``(vis * n_distance + distance) * n_height + height`` of every voxel of ``frame``.

        Returned in the evaluation grid (C order, int64), so one histogram gives all three partitions.
        """
        projection = vox2pix(frame.cam_pose, frame.cam_k, frame.voxel_origin)
        if frame.depth is None:
            visibility = np.full(WORLD_GRID, VISIBILITY_GROUPS.index("no_depth"), dtype=np.int64)
        else:
            codes = voxel_visibility(projection, frame.depth, tolerance=self.tolerance)
            visibility = self._visibility_lut[codes].reshape(WORLD_GRID)  # geometry's codes -> print order
        # Euclidean distance per axis, then broadcast: cheaper than building the (N, 3) centres again
        centre = np.asarray(frame.cam_pose, dtype=np.float64)[:3, 3]
        origin = np.asarray(frame.voxel_origin, dtype=np.float64).reshape(3)
        offsets = [(origin[a] + VOXEL_SIZE * (np.arange(WORLD_GRID[a]) + 0.5) - centre[a]) ** 2 for a in range(3)]
        distance = np.sqrt(offsets[0][:, None, None] + offsets[1][None, :, None] + offsets[2][None, None, :])
        distance_group = np.searchsorted(self.distance_edges, distance, side="right")
        joint = (visibility * len(self.distance_names) + distance_group) * len(self.height_names)
        return self.to_eval_grid(joint) + self._height_groups

    def add(self, frame_id: str, pred_eval: np.ndarray, gt_eval: np.ndarray) -> None:
        """Add one frame (prediction and GT in the evaluation grid, GT after ``prepare_gt``).

        Raises:
            SubmissionError / DataError: wrong shape or values outside the class range.
        """
        shape = tuple(self.protocol.grid_shape)
        if tuple(pred_eval.shape) != shape:
            raise SubmissionError(f"frame {frame_id}: prediction shape {tuple(pred_eval.shape)} != {shape}")
        if tuple(gt_eval.shape) != shape:
            raise DataError(f"frame {frame_id}: ground-truth shape {tuple(gt_eval.shape)} != {shape}")
        n = self.n_classes
        gt = np.asarray(gt_eval).astype(np.int64).ravel()
        valid = gt != self.protocol.ignore_id
        gt = gt[valid]
        pred = np.asarray(pred_eval).astype(np.int64).ravel()[valid]
        if pred.size and (pred.min() < 0 or pred.max() >= n):
            raise SubmissionError(f"frame {frame_id}: prediction values outside [0, {n})")
        if gt.size and (gt.min() < 0 or gt.max() >= n):
            raise DataError(f"frame {frame_id}: ground-truth values outside [0, {n}) other than "
                            f"{self.protocol.ignore_id}")
        frame = self.reader.load_frame(frame_id, with_image=False)
        code = gt * n + pred
        c2 = n * n
        n_v, n_d, n_h = len(self.visibility_names), len(self.distance_names), len(self.height_names)
        joint = self.frame_groups(frame).ravel()[valid]
        hist = np.bincount(joint * c2 + code, minlength=n_v * n_d * n_h * c2).reshape(n_v, n_d, n_h, c2)
        self._cms["visibility"] += hist.sum(axis=(1, 2))
        self._cms["distance"] += hist.sum(axis=(0, 2))
        self._cms["height"] += hist.sum(axis=(0, 1))
        frame_cm = hist.sum(axis=(0, 1, 2))
        self.total += frame_cm
        scene = frame.scene_id
        self.scene_cms[scene] = self.scene_cms.get(scene, 0) + frame_cm
        self.scene_frames[scene] = self.scene_frames.get(scene, 0) + 1
        if self.floor_id is not None:
            columns = int(np.count_nonzero(np.any(np.asarray(gt_eval) == self.floor_id, axis=self.height_axis)))
            self.scene_floor_columns[scene] = max(self.scene_floor_columns.get(scene, 0), columns)
        self.n_frames += 1
        if frame.depth is None:
            self.n_frames_without_depth += 1

    def floor_area_m2(self, scene: str) -> float:
        """The room-size proxy of ``scene``: its largest count of GT floor columns x 0.08^2 m^2."""
        return self.scene_floor_columns.get(scene, 0) * VOXEL_SIZE * VOXEL_SIZE

    def _groups(self, names: list[str], cms: np.ndarray) -> dict[str, Any]:
        n = self.n_classes
        return {name: _group_entry(cm.reshape(n, n), self.protocol) for name, cm in zip(names, cms, strict=True)}

    def to_dict(self) -> dict[str, Any]:
        """The ``result["breakdowns"]`` object (fractions in [0, 1]; matrices rows = GT)."""
        n = self.n_classes
        scenes = sorted(self.scene_cms)  # sorted: the same for an unsharded run and merged shards
        scene_cms = (np.stack([self.scene_cms[s].reshape(n, n) for s in scenes]) if scenes
                     else np.zeros((0, n, n), dtype=np.int64))
        room_groups = np.zeros((len(self.room_names), n * n), dtype=np.int64)
        room_scene_counts = [0] * len(self.room_names)
        for s in scenes:
            band = int(np.searchsorted(self.room_edges, self.floor_area_m2(s), side="right"))
            room_groups[band] += self.scene_cms[s]
            room_scene_counts[band] += 1
        room = self._groups(self.room_names, room_groups)
        for name, count in zip(self.room_names, room_scene_counts, strict=True):
            room[name]["n_scenes"] = count
        scene_scores = [scores_dict(cm, self.protocol.classes, empty_id=self.protocol.empty_id,
                                    miou_classes=self.protocol.miou_classes,
                                    epsilon=self.protocol.class_iou_epsilon) for cm in scene_cms]
        present = [miou_present(cm, self.protocol) for cm in scene_cms]
        per_scene = [{"scene": s, "n_frames": self.scene_frames[s], "miou": sc["miou"], "miou_present": p,
                      "iou": sc["iou"], "floor_columns": self.scene_floor_columns.get(s, 0),
                      "floor_area_m2": self.floor_area_m2(s)}
                     for s, sc, p in zip(scenes, scene_scores, present, strict=True)]
        ranked = sorted((e for e in per_scene if e["miou_present"] is not None),
                        key=lambda e: (e["miou_present"], e["scene"]))
        return {
            "n_frames": self.n_frames,
            "confusion_matrix": self.total.reshape(n, n).tolist(),
            "visibility": {
                "definition": "voxel centre depth z vs depth map d at its pixel: |z-d|<=tol surface, z>d+tol "
                              "occluded, z<d-tol observed free; outside image / behind camera / no depth "
                              "reading -> outside_frustum; frames without depth -> no_depth",
                "tolerance_m": self.tolerance,
                "n_frames_without_depth": self.n_frames_without_depth,
                "groups": self._groups(self.visibility_names, self._cms["visibility"]),
            },
            "distance": {
                "definition": "Euclidean distance camera centre -> voxel centre (m)",
                "edges_m": list(self.distance_edges),
                "groups": self._groups(self.distance_names, self._cms["distance"]),
            },
            "height": {
                "definition": "height of the voxel centre above the grid's bottom face (voxel origin z), m",
                "edges_m": list(self.height_edges),
                "groups": self._groups(self.height_names, self._cms["height"]),
            },
            "room_size": {
                "definition": "scene floor area in the grid: max over its frames of GT floor columns x 0.08^2 m^2",
                "edges_m2": list(self.room_edges),
                "groups": room,
            },
            "scenes": {
                "n_scenes": len(scenes),
                "per_scene": per_scene,
                "confusion": encode_frame_confusions(scene_cms),
                "worst": ranked[: self.n_worst],
                "worst_by": "miou_present (mean IoU over the classes 1..11 present in the scene's GT)",
            },
        }


def merge_breakdowns(parts: Sequence[dict[str, Any]], protocol: Protocol,
                     origins: Sequence[str] | None = None) -> dict[str, Any]:
    """Merge the ``breakdowns`` of shard results of one evaluation into those of the whole run.

    Group and scene matrices add; a scene seen in several shards keeps its largest floor-column count, so
    the room-size bands come out as in an unsharded run (tested).

    Raises:
        ResultError: the parts use different band edges or tolerances, or are malformed.
    """
    origins = list(origins) if origins is not None else [f"<breakdowns {i}>" for i in range(len(parts))]
    if not parts:
        raise ResultError("no breakdowns to merge")
    first = parts[0]
    current = origins[0]  # the part being read, for the message of a malformed one
    settings = lambda b: (b["visibility"]["tolerance_m"], b["distance"]["edges_m"],  # noqa: E731
                          b["height"]["edges_m"], b["room_size"]["edges_m2"])
    try:
        acc = BreakdownAccumulator(protocol, None, distance_edges_m=first["distance"]["edges_m"],
                                   height_edges_m=first["height"]["edges_m"],
                                   room_edges_m2=first["room_size"]["edges_m2"],
                                   visibility_tolerance_m=first["visibility"]["tolerance_m"],
                                   n_worst=max(len(first["scenes"]["worst"]), 10))
        problems = [f"{o}: breakdown settings {settings(b)} differ from {origins[0]}'s {settings(first)}"
                    for b, o in zip(parts, origins, strict=True) if settings(b) != settings(first)]
        if problems:
            raise ResultError(problems)
        n = acc.n_classes
        for b, current in zip(parts, origins, strict=True):
            for partition, names in (("visibility", acc.visibility_names), ("distance", acc.distance_names),
                                     ("height", acc.height_names)):
                groups = b[partition]["groups"]
                acc._cms[partition] += np.stack([np.asarray(groups[name]["confusion_matrix"], dtype=np.int64)
                                                 .reshape(n * n) for name in names])
            acc.total += np.asarray(b["confusion_matrix"], dtype=np.int64).reshape(n * n)
            acc.n_frames += int(b["n_frames"])
            acc.n_frames_without_depth += int(b["visibility"]["n_frames_without_depth"])
            per_scene = b["scenes"]["per_scene"]
            # a scene matrix spans many frames: bounded by the whole-result total, not one frame's grid
            cms = decode_frame_confusions(b["scenes"]["confusion"], len(per_scene), n, max_total=MAX_MATRIX_TOTAL)
            for entry, cm in zip(per_scene, cms, strict=True):
                scene = entry["scene"]
                acc.scene_cms[scene] = acc.scene_cms.get(scene, 0) + cm.reshape(n * n)
                acc.scene_frames[scene] = acc.scene_frames.get(scene, 0) + int(entry["n_frames"])
                acc.scene_floor_columns[scene] = max(acc.scene_floor_columns.get(scene, 0),
                                                     int(entry["floor_columns"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ResultError(f"{current}: malformed breakdowns ({type(exc).__name__}: {exc})") from None
    return acc.to_dict()


