"""Named, versioned evaluation protocols, loaded from the JSON data files in ``occbench/protocols/``.

A protocol holds everything that differs between papers (protocols.md §7): class list, empty and ignore
ids, the unknown policy (``ignore`` as MonoScene on NYUv2 and EmbodiedOcc; ``as_empty`` as ISO on
Occ-ScanNet), grid shape and axis order, the permutation applied to stored ground truth, split lists with
their expected frame counts, the classes of the mIoU, the absent-class rule and the per-class epsilon.
A change of semantics means a new file (or version); files are never edited in place.

Adding a protocol = adding one JSON file to ``occbench/protocols/``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from occbench.errors import ProtocolError, UsageError

UnknownPolicy = Literal["ignore", "as_empty"]

#: the protocol fields that define scoring semantics; they enter the fingerprint
SEMANTIC_FIELDS: tuple[str, ...] = (
    "classes", "empty_id", "ignore_id", "unknown_policy", "grid_shape", "axis_order",
    "gt_axes_transform", "miou_classes", "absent_class_policy", "class_iou_epsilon",
)


@dataclass(frozen=True)
class SplitSpec:
    """One split of a protocol: how its frame list is found and how many frames it must have.

    ``frames`` is ``{"kind": "directory", "dir": "NYUtest"}`` (frame ids = sorted ``*.bin`` / ``*.pkl``
    stems) or ``{"kind": "list_file", "file": "val_subscenes.txt", "head": 2007}`` (frame ids = the list's
    lines without ``gathered_data/`` and ``.pkl``, in file order, optionally the first ``head`` lines).
    """

    name: str
    frames: dict[str, Any]
    expected_frames: int | None


@dataclass(frozen=True)
class Protocol:
    """A loaded protocol file. See the module docstring for the meaning of each field."""

    name: str
    version: int
    id: str
    dataset: str
    title: str
    source: str
    classes: tuple[str, ...]
    empty_id: int
    ignore_id: int
    unknown_policy: UnknownPolicy
    grid_shape: tuple[int, int, int]
    axis_order: tuple[str, str, str]
    gt_axes_transform: tuple[int, int, int] | None
    miou_classes: tuple[int, ...]
    absent_class_policy: str
    class_iou_epsilon: float
    main_score: str
    splits: dict[str, SplitSpec]
    split_aliases: dict[str, str] = field(default_factory=dict)
    checkpoint_selected_on_eval_split: bool = False
    notes: tuple[str, ...] = ()
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_classes(self) -> int:
        """Number of classes, empty included (12)."""
        return len(self.classes)

    def resolve_split(self, split: str) -> SplitSpec:
        """Return the split spec for ``split`` or an alias of it (``val`` -> ``test`` on NYUv2).

        Raises:
            UsageError: unknown split, naming the known ones.
        """
        name = self.split_aliases.get(split, split)
        if name not in self.splits:
            known = sorted(set(self.splits) | set(self.split_aliases))
            raise UsageError(f"unknown split {split!r} for protocol {self.name!r}; known: {', '.join(known)}")
        return self.splits[name]

    def semantics_hash(self) -> str:
        """SHA-256 (hex, first 16) of the canonical JSON of the scoring semantics (``SEMANTIC_FIELDS``)."""
        semantic = {k: self.raw.get(k) for k in SEMANTIC_FIELDS}
        blob = json.dumps(semantic, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def fingerprint(self, frame_ids: list[str] | tuple[str, ...]) -> str:
        """Fingerprint of this protocol applied to one frame list: ``<semantics hash>-<frames hash>``.

        Two results are comparable only when their fingerprints are equal.
        """
        return f"{self.semantics_hash()}-{frame_list_hash(frame_ids)}"

    def prepare_gt(self, stored: np.ndarray) -> np.ndarray:
        """Turn a stored ground-truth grid into the evaluation grid of this protocol.

        Applies ``gt_axes_transform`` (EmbodiedOcc swaps axes 0 and 1) and, for ``as_empty``, replaces
        ``ignore_id`` by ``empty_id`` (ISO on Occ-ScanNet). The result is a new uint8 array in C order.
        """
        gt = stored
        if self.gt_axes_transform is not None:
            gt = np.transpose(gt, self.gt_axes_transform)
        gt = np.ascontiguousarray(gt, dtype=np.uint8)
        if self.unknown_policy == "as_empty":
            gt = np.where(gt == self.ignore_id, np.uint8(self.empty_id), gt)
        return gt

    def summary(self) -> dict[str, Any]:
        """The fields a result records about its protocol (without the frame-list hash)."""
        return {"name": self.name, "version": self.version, "id": self.id,
                "semantics_hash": self.semantics_hash()}


def frame_list_hash(frame_ids: list[str] | tuple[str, ...]) -> str:
    """SHA-256 (hex, first 16) of the newline-joined frame ids, in the given order."""
    return hashlib.sha256("\n".join(frame_ids).encode()).hexdigest()[:16]


_REQUIRED = ("name", "version", "id", "dataset", "classes", "empty_id", "ignore_id", "unknown_policy",
             "grid_shape", "axis_order", "miou_classes", "absent_class_policy", "class_iou_epsilon", "splits")


def parse_protocol(data: dict[str, Any], origin: str) -> Protocol:
    """Validate a protocol dict (from a JSON file named ``origin``) and build a :class:`Protocol`."""
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise ProtocolError(f"{origin}: missing fields {', '.join(missing)}")
    if data["unknown_policy"] not in ("ignore", "as_empty"):
        raise ProtocolError(f"{origin}: unknown_policy must be 'ignore' or 'as_empty'")
    if len(data["grid_shape"]) != 3:
        raise ProtocolError(f"{origin}: grid_shape must have 3 entries")
    splits = {
        name: SplitSpec(name=name, frames=dict(spec["frames"]), expected_frames=spec.get("expected_frames"))
        for name, spec in data["splits"].items()
    }
    transform = data.get("gt_axes_transform")
    return Protocol(
        name=data["name"], version=int(data["version"]), id=data["id"], dataset=data["dataset"],
        title=data.get("title", data["name"]), source=data.get("source", ""),
        classes=tuple(data["classes"]), empty_id=int(data["empty_id"]), ignore_id=int(data["ignore_id"]),
        unknown_policy=data["unknown_policy"], grid_shape=tuple(data["grid_shape"]),  # type: ignore[arg-type]
        axis_order=tuple(data["axis_order"]),  # type: ignore[arg-type]
        gt_axes_transform=tuple(transform) if transform is not None else None,  # type: ignore[arg-type]
        miou_classes=tuple(data["miou_classes"]), absent_class_policy=data["absent_class_policy"],
        class_iou_epsilon=float(data["class_iou_epsilon"]), main_score=data.get("main_score", "miou"),
        splits=splits, split_aliases=dict(data.get("split_aliases", {})),
        checkpoint_selected_on_eval_split=bool(data.get("checkpoint_selected_on_eval_split", False)),
        notes=tuple(data.get("notes", ())), raw=data,
    )


def _protocol_dir() -> Path:
    return Path(str(resources.files("occbench") / "protocols"))


@cache
def _all_protocols() -> dict[str, Protocol]:
    out: dict[str, Protocol] = {}
    for path in sorted(_protocol_dir().glob("*.json")):
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ProtocolError(f"{path}: not valid JSON ({exc})") from None
        proto = parse_protocol(data, str(path))
        out[proto.name] = proto
    return out


def list_protocols() -> list[str]:
    """Names of all shipped protocols, sorted."""
    return sorted(_all_protocols())


def load_protocol(name_or_path: str) -> Protocol:
    """Load a shipped protocol by name (``nyuv2``), by id (``nyuv2_monoscene_v1``), or a JSON file path.

    Raises:
        UsageError: unknown name.
    """
    protocols = _all_protocols()
    if name_or_path in protocols:
        return protocols[name_or_path]
    for proto in protocols.values():
        if proto.id == name_or_path:
            return proto
    path = Path(name_or_path)
    if path.suffix == ".json" and path.is_file():
        try:
            return parse_protocol(json.loads(path.read_text()), str(path))
        except json.JSONDecodeError as exc:
            raise ProtocolError(f"{path}: not valid JSON ({exc})") from None
    raise UsageError(f"unknown protocol {name_or_path!r}; known: {', '.join(sorted(protocols))}")


def protocols_for_dataset(dataset: str) -> list[Protocol]:
    """All shipped protocols whose ``dataset`` field is ``dataset``."""
    return [p for p in _all_protocols().values() if p.dataset == dataset]
