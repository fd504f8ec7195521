"""The ground-truth reader contract every dataset implements.

A reader knows one on-disk layout under one root. It lists frames for a protocol split, loads a frame's
stored target (in the dataset's *stored* axis order; the protocol applies its own transform and remap),
and loads the full frame (image, depth, camera) for baselines and breakdowns. Readers never print.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from occbench.errors import OccbenchError
from occbench.protocols import SplitSpec


@dataclass
class Frame:
    """One frame with everything the baselines and the breakdowns need.

    Attributes:
        frame_id: ``NYU0003_0000`` or ``scene0000_00/00000``.
        scene_id: the room the frame belongs to (NYUv2: the frame id; Occ-ScanNet: ``scene0000_00``).
        image: (480, 640, 3) uint8 RGB, resized to 640x480 when stored larger (ISO's rule), or None.
        depth: (480, 640) float32 metres, 0 = no reading, or None when absent.
        cam_k: (3, 3) float64 intrinsics for the 640x480 image (rescaled as ISO does).
        cam_pose: (4, 4) float32 camera->world.
        voxel_origin: (3,) world position of the corner of voxel (0, 0, 0).
        target: stored ``target_1_4`` (uint8, stored axis order, 255 kept).
        target_1_16: stored ``target_1_16`` (uint8) or None.
    """

    frame_id: str
    scene_id: str
    image: np.ndarray | None
    depth: np.ndarray | None
    cam_k: np.ndarray
    cam_pose: np.ndarray
    voxel_origin: np.ndarray
    target: np.ndarray
    target_1_16: np.ndarray | None


class DatasetReader(ABC):
    """Reads one dataset layout under ``root``. Subclasses are registered in :mod:`occbench.datasets`."""

    #: the stored grid shape of ``target_1_4``
    stored_grid: tuple[int, int, int]
    #: stored axis order of ``target_1_4`` in world terms, e.g. ("x", "z", "y") for NYUv2
    stored_axis_order: tuple[str, str, str]

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    @abstractmethod
    def frame_ids(self, split: SplitSpec) -> list[str]:
        """Frame ids of ``split`` that this root holds, in the protocol's order.

        Raises:
            DataError: the root or its list file is missing or malformed.
        """

    @abstractmethod
    def load_target(self, frame_id: str) -> np.ndarray:
        """The stored ``target_1_4`` of one frame (uint8, stored axis order, 255 kept)."""

    @abstractmethod
    def load_frame(self, frame_id: str, *, with_image: bool = True) -> Frame:
        """Everything about one frame (see :class:`Frame`)."""

    def source_files(self, frame_id: str) -> list[Path]:
        """The files a frame's target is read from (for cache keys); default: none known."""
        return []

    def target_origin(self, frame_id: str) -> str:
        """Where a frame's target comes from, for messages: its source file, else ``<root>: frame <id>``."""
        try:
            files = self.source_files(frame_id)
        except OccbenchError:
            files = []
        return str(files[0]) if files else f"{self.root}: frame {frame_id}"

    def scene_of(self, frame_id: str) -> str:
        """The scene (room) id of a frame: the part before ``/``, else the frame id itself."""
        return frame_id.split("/", 1)[0] if "/" in frame_id else frame_id
