"""A protocol as data: :class:`Protocol` and :class:`SplitSpec`, the validation of a protocol file
(:func:`parse_protocol`: every field type-checked and bounded, split paths kept inside the ground-truth root),
and the hashes that identify a protocol in a result (semantics hash, frame-list hash, fingerprint).

The fields and their meaning are described in :mod:`occbench.protocols`.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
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
    #: False for a protocol file given on the command line (``--protocol path.json``); results record it
    registered: bool = field(default=True, compare=False)
    #: the file an unregistered protocol was read from
    origin: str = field(default="", compare=False)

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

    def canonical_split(self, split: str) -> str:
        """``split`` with an alias resolved (``val`` -> ``test`` on NYUv2); unknown names are returned as given."""
        return self.split_aliases.get(split, split)

    @property
    def evaluation_split(self) -> str:
        """The split a result is ranked on and ``run-baseline`` predicts: ``val`` where the protocol has it (as a
        split or an alias), else ``test``."""
        return "val" if "val" in self.splits or "val" in self.split_aliases else "test"

    def semantics_hash(self) -> str:
        """SHA-256 (hex, first 16) of the canonical JSON of the scoring semantics (``SEMANTIC_FIELDS``)."""
        semantic = {k: self.raw.get(k) for k in SEMANTIC_FIELDS}
        blob = json.dumps(semantic, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def fingerprint(self, frame_ids: list[str] | tuple[str, ...]) -> str:
        """Fingerprint of this protocol applied to one frame list: ``<identity hash>-<frames hash>``.

        The identity hash covers the protocol id, the dataset and the scoring semantics, so two protocols with
        the same semantics on the same frame ids (``synth-occscannet`` and ``occscannet``) still differ.
        Two results are comparable only when their fingerprints are equal. (Result schema 1 used
        ``<semantics hash>-<frames hash>``: :func:`fingerprint_v1`.)
        """
        return fingerprint_from_fields(self.id, self.dataset, self.semantics_hash(), frame_list_hash(frame_ids))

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
        """The fields a result records about its protocol (without the frame-list hash).

        A protocol read from a file on the command line adds ``"registered": false`` (results of registered
        protocols do not carry the field, so they stay byte-identical); ``leaderboard render --check``
        refuses such results.
        """
        out: dict[str, Any] = {"name": self.name, "version": self.version, "id": self.id,
                               "semantics_hash": self.semantics_hash()}
        if not self.registered:
            out["registered"] = False
        return out


def frame_list_hash(frame_ids: list[str] | tuple[str, ...]) -> str:
    """SHA-256 (hex, first 16) of the newline-joined frame ids, in the given order."""
    return hashlib.sha256("\n".join(frame_ids).encode()).hexdigest()[:16]


def protocol_identity_hash(protocol_id: str, dataset: str, semantics_hash: str) -> str:
    """SHA-256 (hex, first 16) of the canonical JSON ``{"dataset", "id", "semantics_hash"}``."""
    blob = json.dumps({"dataset": dataset, "id": protocol_id, "semantics_hash": semantics_hash},
                      sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def fingerprint_from_fields(protocol_id: str, dataset: str, semantics_hash: str, frames_hash: str) -> str:
    """The fingerprint :meth:`Protocol.fingerprint` gives, from the fields a result records."""
    return f"{protocol_identity_hash(protocol_id, dataset, semantics_hash)}-{frames_hash}"


def fingerprint_v1(semantics_hash: str, frames_hash: str) -> str:
    """The fingerprint of result schema 1: ``<semantics hash>-<frames hash>`` (no protocol id, no dataset)."""
    return f"{semantics_hash}-{frames_hash}"


_REQUIRED = ("name", "version", "id", "dataset", "classes", "empty_id", "ignore_id", "unknown_policy",
             "grid_shape", "axis_order", "miou_classes", "absent_class_policy", "class_iou_epsilon", "splits")

#: names, ids, dataset and split names: letters, digits, ``_ - .``, starting with a letter or digit
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,99}$")
#: the largest grid a protocol may declare (voxels); the published grids have 129,600
MAX_GRID_VOXELS = 1 << 24
#: the size bound of a protocol file given on the command line
MAX_PROTOCOL_BYTES = 1024 * 1024


def split_path_problem(value: Any) -> str | None:
    """Why ``value`` cannot name a split's list file or folder (None when it can).

    A split's ``file`` / ``dir`` is resolved inside the ground-truth root, so it must be a relative POSIX
    path that stays there: not absolute, no ``..`` (or ``.``) component, no empty component, no
    backslash, no control character. ``/etc/passwd`` or ``../../x`` are refused before anything is read.
    (A symlink *inside* the root is the data owner's choice, e.g. list files shared between roots, and is
    followed.)
    """
    if not isinstance(value, str) or not value:
        return "must be a non-empty relative path"
    if value.startswith(("/", "~")) or "\\" in value or not value.isprintable():
        return "must be a relative path inside the ground-truth root"
    parts = value.split("/")
    if any(part in ("", ".", "..") for part in parts):
        return "must be a relative path inside the ground-truth root (no '..', '.' or empty components)"
    return None


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _protocol_problems(data: Any, origin: str) -> list[str]:
    """Every problem of a protocol dict (one line each); the checks that keep a protocol file from a stranger
    from crashing the evaluator or reading outside the data root."""
    if not isinstance(data, dict):
        return [f"{origin}: a protocol file holds a JSON object"]
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        return [f"{origin}: missing fields {', '.join(missing)}"]
    problems: list[str] = []

    def bad(name: str, what: str) -> None:
        problems.append(f"{origin}: {name} {what}")

    for key in ("name", "id", "dataset"):
        if not isinstance(data[key], str) or not _NAME.match(data[key]):
            bad(key, "must be a name of letters, digits, '_', '-' and '.'")
    if not _is_int(data["version"]) or data["version"] < 1:
        bad("version", "must be a positive integer")
    classes = data["classes"]
    if (not isinstance(classes, list) or not 2 <= len(classes) <= 255
            or not all(isinstance(c, str) and c.isprintable() and 0 < len(c) <= 64 for c in classes)):
        bad("classes", "must be a list of 2..255 class names")
        classes = None
    n_classes = len(classes) if classes else 256
    for key in ("empty_id", "ignore_id"):
        if not _is_int(data[key]) or not 0 <= data[key] <= 255:
            bad(key, "must be an integer 0..255")
    if _is_int(data["empty_id"]) and classes and not data["empty_id"] < n_classes:
        bad("empty_id", "must be one of the classes")
    if data["unknown_policy"] not in ("ignore", "as_empty"):
        bad("unknown_policy", "must be 'ignore' or 'as_empty'")
    grid = data["grid_shape"]
    if not isinstance(grid, list) or len(grid) != 3:
        bad("grid_shape", "must have 3 entries")
    elif not all(_is_int(n) and n >= 1 for n in grid) or grid[0] * grid[1] * grid[2] > MAX_GRID_VOXELS:
        bad("grid_shape", f"must be 3 positive integers, at most {MAX_GRID_VOXELS} voxels in all")
    axes = data["axis_order"]
    if not isinstance(axes, list) or len(axes) != 3 or not all(isinstance(a, str) and len(a) <= 8 for a in axes):
        bad("axis_order", "must be 3 axis names")
    transform = data.get("gt_axes_transform")
    if transform is not None and (not isinstance(transform, list) or sorted(transform) != [0, 1, 2]
                                  or not all(_is_int(t) for t in transform)):
        bad("gt_axes_transform", "must be null or a permutation of [0, 1, 2]")
    miou = data["miou_classes"]
    if (not isinstance(miou, list) or not miou or not all(_is_int(c) and 0 <= c < n_classes for c in miou)
            or len(set(miou)) != len(miou)):
        bad("miou_classes", "must be a non-empty list of distinct class ids")
    if not isinstance(data["absent_class_policy"], str):
        bad("absent_class_policy", "must be a string")
    eps = data["class_iou_epsilon"]
    if not isinstance(eps, (int, float)) or isinstance(eps, bool) or not 0 <= eps < 1:
        bad("class_iou_epsilon", "must be a number in [0, 1)")
    for key in ("title", "source", "main_score"):
        if key in data and not isinstance(data[key], str):
            bad(key, "must be a string")
    if "checkpoint_selected_on_eval_split" in data and not isinstance(data["checkpoint_selected_on_eval_split"],
                                                                      bool):
        bad("checkpoint_selected_on_eval_split", "must be true or false")
    if "notes" in data and (not isinstance(data["notes"], list) or not all(isinstance(n, str) for n in data["notes"])):
        bad("notes", "must be a list of strings")
    splits = data["splits"]
    if not isinstance(splits, dict) or not splits:
        bad("splits", "must be an object of split name -> split")
        splits = {}
    for name, spec in splits.items():
        where = f"splits.{name}" if _NAME.match(name) else "splits"
        if not _NAME.match(name):
            bad(where, "names a split with characters other than letters, digits, '_', '-' and '.'")
            continue
        frames = spec.get("frames") if isinstance(spec, dict) else None
        if not isinstance(frames, dict):
            bad(where, "must be an object with a 'frames' object")
            continue
        kind = frames.get("kind")
        key = {"list_file": "file", "directory": "dir"}.get(kind) if isinstance(kind, str) else None
        if key is None:
            bad(f"{where}.frames.kind", "must be 'list_file' or 'directory'")
        else:
            problem = split_path_problem(frames.get(key))
            if problem is not None:
                bad(f"{where}.frames.{key}", problem)
        if "head" in frames and (not _is_int(frames["head"]) or frames["head"] < 0):
            bad(f"{where}.frames.head", "must be a non-negative integer")
        expected = spec.get("expected_frames")
        if expected is not None and (not _is_int(expected) or expected < 0):
            bad(f"{where}.expected_frames", "must be null or a non-negative integer")
    aliases = data.get("split_aliases", {})
    if not isinstance(aliases, dict) or not all(isinstance(k, str) and _NAME.match(k) and v in splits
                                                for k, v in aliases.items()):
        bad("split_aliases", "must map names to splits of the protocol")
    return problems


def parse_protocol(data: dict[str, Any], origin: str, *, registered: bool = True) -> Protocol:
    """Validate a protocol dict (from a JSON file named ``origin``) and build a :class:`Protocol`.

    Every field is type-checked and bounded (:func:`_protocol_problems`); a split's list file or folder
    must be a relative path inside the ground-truth root (:func:`split_path_problem`).

    Args:
        registered: False for a protocol file given on the command line (recorded in results).

    Raises:
        ProtocolError: one line per problem.
    """
    problems = _protocol_problems(data, origin)
    if problems:
        raise ProtocolError(problems)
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
        notes=tuple(data.get("notes", ())), raw=data, registered=registered, origin="" if registered else origin,
    )
