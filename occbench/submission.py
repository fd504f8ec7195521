"""Prediction submissions: reading, validating and writing them.

A submission is one of (formats.md §5, design-notes.md §8.3):

* a **directory** with one file per frame, named by frame id: ``<frame_id>.npy`` or ``<frame_id>.npz``
  (exactly one array). NYUv2 ids are stems (``NYU0003_0000.npy``); Occ-ScanNet ids have a scene folder
  (``scene0000_00/00000.npy``);
* **one HDF5 file** (``.h5`` / ``.hdf5``, given directly or as the only data file of a directory) holding
  all frames: datasets named by frame id, groups for scene folders (``/scene0000_00/00000``);
* the **official MonoScene/ISO output pickles** ``<name>.pkl`` (``generate_output.py``: a dict whose
  ``y_pred`` is a uint16 array), possibly under a ``NYU/`` subfolder. They are read only through
  :mod:`occbench.safe_pickle`, which refuses anything but numpy arrays and plain containers and never runs
  a payload.

An optional manifest ``submission.json`` at the top describes it (``dataset``, ``protocol``, ``split``,
``method`` and free-form fields); an HDF5 file may carry it as a JSON string attribute ``submission.json``
of its root group.

A prediction is an integer array in the protocol's grid (``protocol.grid_shape``) with class ids 0..11
(any integer dtype; 255 "unknown" is a ground-truth value, never a prediction). :func:`check_prediction`
lists every problem of one array; :func:`check_coverage` lists missing, unknown and duplicated frames.
Every problem is one line naming the file and what is wrong.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from occbench.errors import SubmissionError, UnsafePickleError
from occbench.io_utils import atomic_write_bytes, atomic_write_text

MANIFEST_FILE = "submission.json"
ARRAY_SUFFIXES: tuple[str, ...] = (".npy", ".npz", ".pkl")
HDF5_SUFFIXES: tuple[str, ...] = (".h5", ".hdf5")
#: the folder MonoScene's / ISO's generate_output.py writes its NYU pickles into
OFFICIAL_PKL_FOLDER = "NYU"
#: names of known grids, for the "axes swapped" hint
GRID_NAMES: dict[tuple[int, int, int], str] = {(60, 36, 60): "NYUv2", (60, 60, 36): "Occ-ScanNet"}
#: at most this many frame names are listed one per line per kind of coverage problem
MAX_LISTED_FRAMES = 20

_FRAME_ID = re.compile(r"^[A-Za-z0-9_\-.]+(/[A-Za-z0-9_\-.]+)?$")

SourceKind = Literal["npy", "npz", "pkl", "hdf5"]


@dataclass(frozen=True)
class FrameSource:
    """Where one frame's prediction is stored: a file (``npy``/``npz``/``pkl``) or an HDF5 dataset."""

    frame_id: str
    kind: SourceKind
    path: Path
    dataset: str | None = None  # HDF5 dataset path

    def describe(self) -> str:
        """The file (and HDF5 dataset) named in messages."""
        return f"{self.path}:/{self.dataset}" if self.dataset is not None else str(self.path)


@dataclass
class Submission:
    """A scanned submission: frame id -> source, the manifest, and structural problems found while scanning.

    Build it with :func:`open_submission`. ``problems`` holds what is wrong with the layout (duplicates,
    symlinks leaving the submission, directories where files belong, unexpected files, a bad manifest);
    per-array problems are found when frames are loaded.
    """

    root: Path
    sources: dict[str, FrameSource]
    manifest: dict[str, Any] | None
    problems: list[str] = field(default_factory=list)

    def frame_ids(self) -> list[str]:
        """Frame ids present, sorted."""
        return sorted(self.sources)

    def load_raw(self, frame_id: str) -> np.ndarray:
        """The stored array of one frame, unvalidated (:class:`SubmissionError` if unreadable)."""
        return load_array(self.sources[frame_id])

    def load(self, frame_id: str, grid_shape: tuple[int, ...], n_classes: int = 12) -> np.ndarray:
        """The prediction of one frame as a C-contiguous uint8 array, validated.

        Raises:
            SubmissionError: unreadable file or any problem found by :func:`check_prediction`.
        """
        source = self.sources[frame_id]
        arr = load_array(source)
        problems = check_prediction(arr, grid_shape, source.describe(), n_classes=n_classes)
        if problems:
            raise SubmissionError(problems)
        return normalise_prediction(arr)


# ----------------------------------------------------------------------------------------------- reading


def load_array(source: FrameSource) -> np.ndarray:
    """Read one frame's array without executing anything (``allow_pickle=False``, restricted unpickler).

    Raises:
        SubmissionError: empty, truncated or corrupt file, object array, an npz with other than one array,
            a pickle without a ``y_pred`` array or refused by the restricted loader.
    """
    where = source.describe()
    if source.kind == "hdf5":
        return _load_hdf5_dataset(source)
    path = source.path
    if source.kind == "npy":  # one read, no stat: the hot path of a 20,000-frame evaluation
        return _load_npy(path, where)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise SubmissionError(f"{where}: cannot read ({exc.strerror})") from None
    if size == 0:
        raise SubmissionError(f"{where}: empty file")
    if source.kind == "npz":
        return _load_npz(path, where)
    return _load_official_pkl(path, where)


#: parsed ``.npy`` headers (header bytes -> dtype, shape, Fortran order): a submission's files share one
_NPY_HEADERS: dict[bytes, tuple[np.dtype, tuple[int, ...], bool]] = {}
_NPY_MAGIC = b"\x93NUMPY"


def _parse_npy_header(header: bytes, where: str) -> tuple[np.dtype, tuple[int, ...], bool]:
    """dtype, shape and order from a ``.npy`` header dict, with numpy's own (literal, safe) parser."""
    cached = _NPY_HEADERS.get(header)
    if cached is not None:
        return cached
    import ast

    try:
        meta = ast.literal_eval(header.decode("latin1"))
        dtype = np.lib.format.descr_to_dtype(meta["descr"])
        shape = tuple(int(n) for n in meta["shape"])
        fortran = bool(meta["fortran_order"])
    except (ValueError, SyntaxError, KeyError, TypeError) as exc:
        raise SubmissionError(f"{where}: not a readable .npy file, corrupt header ({exc})") from None
    if len(_NPY_HEADERS) < 64:
        _NPY_HEADERS[header] = (dtype, shape, fortran)
    return dtype, shape, fortran


def _load_npy(path: Path, where: str) -> np.ndarray:
    """Read a ``.npy`` in one read without pickles (as ``np.load(allow_pickle=False)``, with a header cache)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise SubmissionError(f"{where}: cannot read ({exc.strerror})") from None
    if not data:
        raise SubmissionError(f"{where}: empty file")
    if data[:6] != _NPY_MAGIC:  # np.load would take any other file for a pickle
        raise SubmissionError(f"{where}: not a readable .npy file, corrupt (no NumPy header)")
    major = data[6] if len(data) > 6 else 0
    if major == 1:
        hlen, start = int.from_bytes(data[8:10], "little"), 10
    elif major in (2, 3):
        hlen, start = int.from_bytes(data[8:12], "little"), 12
    else:
        raise SubmissionError(f"{where}: not a readable .npy file, truncated or corrupt (format version {major})")
    header = data[start:start + hlen]
    if len(header) != hlen:
        raise SubmissionError(f"{where}: not a readable .npy file, truncated or corrupt (short header)")
    dtype, shape, fortran = _parse_npy_header(header, where)
    if dtype.hasobject:
        raise SubmissionError(f"{where}: object array (pickled Python objects are refused); store an integer array")
    offset = start + hlen
    count = int(np.prod(shape, dtype=np.int64))
    nbytes = count * dtype.itemsize
    if len(data) - offset < nbytes:
        raise SubmissionError(f"{where}: not a readable .npy file, truncated or corrupt ({len(data) - offset} of "
                              f"{nbytes} data bytes)")
    arr = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)


def _load_npz(path: Path, where: str) -> np.ndarray:
    import zipfile
    import zlib

    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":  # np.load would take any other file for a .npy or a pickle
        raise SubmissionError(f"{where}: not a readable .npz file, corrupt (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = list(npz.files)
            if len(names) != 1:
                listed = ", ".join(names) if names else "none"
                raise SubmissionError(f"{where}: an .npz must hold exactly one array, it holds {len(names)} "
                                      f"({listed})")
            return np.asarray(npz[names[0]])
    except SubmissionError:
        raise
    except ValueError as exc:
        if "allow_pickle" in str(exc) or "Object arrays" in str(exc):
            raise SubmissionError(f"{where}: object array (pickled Python objects are refused); "
                                  "store an integer array") from None
        raise SubmissionError(f"{where}: not a readable .npz file, truncated or corrupt ({exc})") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as exc:
        raise SubmissionError(f"{where}: not a readable .npz file, truncated or corrupt ({exc})") from None


def _load_official_pkl(path: Path, where: str) -> np.ndarray:
    from occbench.safe_pickle import safe_load

    try:
        obj = safe_load(path)
    except UnsafePickleError as exc:
        raise SubmissionError(exc.problems) from None
    if not isinstance(obj, dict) or "y_pred" not in obj:
        what = f"a dict with keys {sorted(map(str, obj))}" if isinstance(obj, dict) else type(obj).__name__
        raise SubmissionError(f"{where}: expected the official output pickle (a dict with a 'y_pred' array), "
                              f"found {what}")
    arr = obj["y_pred"]
    if not isinstance(arr, np.ndarray):
        raise SubmissionError(f"{where}: 'y_pred' is a {type(arr).__name__}, expected a numpy array")
    return arr


#: open HDF5 submissions, one read-only handle per file (re-opening per frame costs ~1 ms), and its lock
_H5_HANDLES: dict[Path, Any] = {}
_H5_LOCK = threading.Lock()


def _load_hdf5_dataset(source: FrameSource) -> np.ndarray:
    import h5py

    where = source.describe()
    try:
        with _H5_LOCK:  # h5py serialises anyway; the lock also guards the handle table
            fh = _H5_HANDLES.get(source.path)
            if fh is None or not fh.id.valid:
                if len(_H5_HANDLES) >= 4:
                    for old in _H5_HANDLES.values():
                        old.close()
                    _H5_HANDLES.clear()
                fh = _H5_HANDLES[source.path] = h5py.File(source.path, "r")
            dset = fh[source.dataset]
            if dset.dtype.kind == "O" or dset.dtype.kind in "SUV":
                raise SubmissionError(f"{where}: dataset of dtype {dset.dtype} (objects/strings); "
                                      "store an integer array")
            return np.asarray(dset[()])
    except SubmissionError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise SubmissionError(f"{where}: cannot read the HDF5 dataset, truncated or corrupt ({exc})") from None


def close_hdf5_handles() -> None:
    """Close the HDF5 submission files kept open by :func:`load_array` (the evaluator calls it at the end)."""
    with _H5_LOCK:
        for fh in _H5_HANDLES.values():
            fh.close()
        _H5_HANDLES.clear()


# ---------------------------------------------------------------------------------------------- scanning


def open_submission(path: str | Path) -> Submission:
    """Scan a submission directory or HDF5 file (nothing is loaded yet).

    Raises:
        SubmissionError: the path does not exist, or is neither a directory nor an HDF5 file.
    """
    root = Path(path)
    if not root.exists():
        raise SubmissionError(f"{root}: submission not found")
    if root.is_file():
        if root.suffix.lower() in HDF5_SUFFIXES:
            sub = Submission(root=root, sources={}, manifest=None)
            _scan_hdf5(root, sub)
            return sub
        raise SubmissionError(f"{root}: a submission is a directory of per-frame files or one .h5 file")
    sub = Submission(root=root, sources={}, manifest=None)
    manifest_path = root / MANIFEST_FILE
    if manifest_path.is_file():
        sub.manifest = _read_manifest(manifest_path, sub.problems)
    data_files = _scan_directory(root, sub.problems)
    h5_files = [(p, r) for p, r in data_files if p.suffix.lower() in HDF5_SUFFIXES]
    if h5_files:
        others = [r for p, r in data_files if p.suffix.lower() not in HDF5_SUFFIXES]
        if len(h5_files) > 1:
            sub.problems.append(f"{root}: more than one HDF5 file ({', '.join(r for _, r in h5_files)}); "
                                "put all frames in one file")
        if others:
            sub.problems.append(f"{root}: an HDF5 file and per-frame files together ({others[0]}, ...); "
                                "use one format")
        _scan_hdf5(h5_files[0][0], sub)
        return sub
    for full, rel in data_files:
        stem, suffix = os.path.splitext(rel)
        suffix = suffix.lower()
        if suffix not in ARRAY_SUFFIXES:
            sub.problems.append(f"{full}: unexpected file; a submission holds <frame_id>.npy / .npz / .pkl files "
                                f"(or one .h5) and an optional {MANIFEST_FILE}")
            continue
        frame_id = stem
        if suffix == ".pkl" and frame_id.startswith(OFFICIAL_PKL_FOLDER + "/"):
            frame_id = frame_id[len(OFFICIAL_PKL_FOLDER) + 1:]
        kind: SourceKind = suffix[1:]  # type: ignore[assignment]
        _add_source(sub, FrameSource(frame_id=frame_id, kind=kind, path=full))
    return sub


def _scan_directory(root: Path, problems: list[str]) -> list[tuple[Path, str]]:
    """Every data file under ``root`` as ``(path, relative posix name)``, sorted; layout problems appended.

    ``os.scandir`` entries carry the file type, so a 20,000-file submission costs no per-file ``stat``
    (only symlinks are resolved, and checked to stay inside the submission).
    """
    resolved_root = root.resolve()
    found: list[tuple[Path, str]] = []
    suffixes = ARRAY_SUFFIXES + HDF5_SUFFIXES
    pending: list[tuple[str, str]] = [(str(root), "")]  # (directory path, relative prefix)
    while pending:
        directory, prefix = pending.pop()
        with os.scandir(directory) as it:
            entries = sorted(it, key=lambda e: e.name)
        for entry in entries:
            name = entry.name
            rel = prefix + name
            if name.startswith(".") or rel == MANIFEST_FILE:
                continue
            if entry.is_symlink():
                target = Path(entry.path).resolve()
                if not _inside(target, resolved_root):
                    problems.append(f"{entry.path}: symlink pointing outside the submission (-> {target})")
                elif target.is_dir():
                    problems.append(f"{entry.path}: symlinked directory; store the files themselves")
                elif not target.is_file():
                    problems.append(f"{entry.path}: symlink to something that is not a file")
                else:
                    found.append((Path(entry.path), rel))
            elif entry.is_dir(follow_symlinks=False):
                if os.path.splitext(name)[1].lower() in suffixes:
                    problems.append(f"{entry.path}: is a directory where a prediction file was expected")
                else:
                    pending.append((entry.path, rel + "/"))
            elif entry.is_file(follow_symlinks=False):
                found.append((Path(entry.path), rel))
            else:
                problems.append(f"{entry.path}: not a regular file")
    found.sort(key=lambda item: item[1])
    return found


def _inside(target: Path, root: Path) -> bool:
    try:
        target.relative_to(root)
    except ValueError:
        return False
    return True


def _add_source(sub: Submission, source: FrameSource) -> None:
    previous = sub.sources.get(source.frame_id)
    if previous is not None:
        sub.problems.append(f"frame {source.frame_id} given twice: {previous.describe()} and {source.describe()}")
        return
    sub.sources[source.frame_id] = source


def _scan_hdf5(path: Path, sub: Submission) -> None:
    import h5py

    try:
        size = path.stat().st_size
    except OSError as exc:
        sub.problems.append(f"{path}: cannot read ({exc.strerror})")
        return
    if size == 0:
        sub.problems.append(f"{path}: empty file")
        return
    names: list[tuple[str, bool]] = []  # (name, is_dataset)
    try:
        with h5py.File(path, "r") as fh:
            if sub.manifest is None and MANIFEST_FILE in fh.attrs:
                try:
                    sub.manifest = _check_manifest(json.loads(fh.attrs[MANIFEST_FILE]), f"{path}:@{MANIFEST_FILE}",
                                                   sub.problems)
                except (json.JSONDecodeError, TypeError) as exc:
                    sub.problems.append(f"{path}:@{MANIFEST_FILE}: not valid JSON ({exc})")

            def visit(name: str, obj: Any) -> None:
                names.append((name, isinstance(obj, h5py.Dataset)))

            fh.visititems(visit)
    except OSError as exc:
        sub.problems.append(f"{path}: not a readable HDF5 file, truncated or corrupt ({exc})")
        return
    for name, is_dataset in sorted(names):
        if is_dataset:
            _add_source(sub, FrameSource(frame_id=name, kind="hdf5", path=path, dataset=name))
        elif name.count("/") >= 1:
            sub.problems.append(f"{path}:/{name}: nested group; frames are /<frame> or /<scene>/<frame>")


#: manifest fields with a fixed type; other fields are free-form
_MANIFEST_TYPES: dict[str, tuple[type, ...]] = {"dataset": (str,), "protocol": (str, list), "split": (str,),
                                                "method": (str,)}


def _read_manifest(path: Path, problems: list[str]) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        problems.append(f"{path}: not valid JSON ({exc})")
        return None
    return _check_manifest(data, str(path), problems)


def _check_manifest(data: Any, where: str, problems: list[str]) -> dict[str, Any] | None:
    if not isinstance(data, dict):
        problems.append(f"{where}: the manifest must be a JSON object")
        return None
    for key, types in _MANIFEST_TYPES.items():
        if key in data and not isinstance(data[key], types):
            problems.append(f"{where}: field {key!r} must be {' or '.join(t.__name__ for t in types)}")
    return data


# -------------------------------------------------------------------------------------------- validation


def check_prediction(arr: np.ndarray, grid_shape: tuple[int, ...], where: str, *,
                     n_classes: int = 12) -> list[str]:
    """Every problem of one prediction array (empty list = valid).

    Checks: 0-d, dtype (integer; not bool, float or object), shape (with a hint when only the axis order
    or a leading length-1 axis differs), NaN, labels outside ``0..n_classes-1`` (255 named specially).
    """
    problems: list[str] = []
    grid = tuple(int(s) for s in grid_shape)
    if arr.ndim == 0:
        return [f"{where}: 0-d array (a single value), expected shape {grid}"]
    kind = arr.dtype.kind
    if kind == "b":
        problems.append(f"{where}: bool dtype; expected integer class ids 0..{n_classes - 1}")
    elif kind in "fc":
        nan = bool(np.isnan(arr).any()) if arr.size else False
        problems.append(f"{where}: {arr.dtype} dtype{' with NaN values' if nan else ''}; expected integer "
                        f"class ids 0..{n_classes - 1} (take the argmax over classes)")
    elif kind not in "iu":
        problems.append(f"{where}: dtype {arr.dtype} is not an integer type")
    if tuple(arr.shape) != grid:
        problems.append(f"{where}: {_shape_problem(tuple(arr.shape), grid)}")
    if kind in "iu" and arr.size:
        problems.extend(_range_problems(arr, where, n_classes))
    return problems


def _shape_problem(shape: tuple[int, ...], grid: tuple[int, ...]) -> str:
    name = GRID_NAMES.get(grid, "protocol")
    base = f"shape {shape}, expected {grid}"
    if len(shape) == len(grid) and sorted(shape) == sorted(grid):
        swapped = [i for i in range(len(grid)) if shape[i] != grid[i]]
        if len(swapped) == 2:
            a, b = swapped
            return f"shape {shape} looks like the {name} grid {grid} with axes {a} and {b} swapped"
        return f"shape {shape} looks like the {name} grid {grid} with its axes permuted"
    if len(shape) == len(grid) + 1 and shape[0] == 1 and shape[1:] == grid:
        return f"{base}: drop the leading batch axis of length 1"
    if len(shape) == len(grid) + 1 and shape[1:] == grid:
        return f"{base}: one file per frame, not a batch of {shape[0]}"
    return base


def _range_problems(arr: np.ndarray, where: str, n_classes: int) -> list[str]:
    lo = 0 if arr.dtype.kind == "u" else int(arr.min())  # one reduction for unsigned dtypes
    hi = int(arr.max())
    if lo >= 0 and hi < n_classes:
        return []
    flat = arr.reshape(-1)
    bad_mask = (flat < 0) | (flat >= n_classes)
    bad_values, counts = np.unique(flat[bad_mask], return_counts=True)
    problems: list[str] = []
    if 255 in bad_values:
        n255 = int(counts[list(bad_values).index(255)])
        problems.append(f"{where}: 255 (unknown) in {n255} voxels; a prediction must be a class "
                        f"0..{n_classes - 1} everywhere (unknown is a ground-truth label, not a prediction)")
    others = [(int(v), int(c)) for v, c in zip(bad_values, counts, strict=True) if v != 255]
    if others:
        shown = ", ".join(f"{v} ({c} voxels)" for v, c in others[:8])
        more = f" and {len(others) - 8} more values" if len(others) > 8 else ""
        problems.append(f"{where}: labels out of range 0..{n_classes - 1}: {shown}{more}")
    return problems


def normalise_prediction(arr: np.ndarray) -> np.ndarray:
    """A validated prediction as a C-contiguous uint8 array (the dtype the digest and the kernel use)."""
    if arr.dtype == np.uint8 and arr.flags.c_contiguous:
        return arr
    return np.ascontiguousarray(arr, dtype=np.uint8)


def check_coverage(sub: Submission, expected: list[str], *, allowed_extra: set[str] | None = None,
                   ignore_extra: bool = False) -> list[str]:
    """Missing and unknown frames of ``sub`` against the ``expected`` frame ids.

    Args:
        expected: the frames that must have a prediction.
        allowed_extra: further frame ids that may be present without being scored (the rest of the split
            when evaluating one shard).
        ignore_extra: do not report frames outside ``expected`` (``--partial``).
    """
    problems: list[str] = []
    present = set(sub.sources)
    missing = [f for f in expected if f not in present]
    problems.extend(_listed(missing, "missing frame", lambda f: f"{sub.root}: missing frame {f} "
                                                                 f"(no {f}.npy / .npz / .pkl)"))
    if not ignore_extra:
        known = set(expected) | (allowed_extra or set())
        extra = sorted(present - known)
        problems.extend(_listed(extra, "unknown frame", lambda f: f"{sub.sources[f].describe()}: unknown extra "
                                                                   f"frame {f} (not in the split)"))
    return problems


def _listed(frames: list[str], what: str, line: Any) -> list[str]:
    out = [line(f) for f in frames[:MAX_LISTED_FRAMES]]
    if len(frames) > MAX_LISTED_FRAMES:
        out.append(f"... and {len(frames) - MAX_LISTED_FRAMES} more {what}s ({len(frames)} in all)")
    return out


def frame_digest(frame_id: str, pred_u8: np.ndarray) -> bytes:
    """SHA-256 of one frame: its id, a NUL, then the uint8 C-order prediction bytes."""
    h = hashlib.sha256(frame_id.encode("utf-8"))
    h.update(b"\0")
    h.update(np.ascontiguousarray(pred_u8, dtype=np.uint8).data)
    return h.digest()


def predictions_digest(frame_digests: Iterator[bytes] | list[bytes]) -> str:
    """``sha256:<hex>`` over the per-frame digests (:func:`frame_digest`) in frame order."""
    h = hashlib.sha256()
    for d in frame_digests:
        h.update(d)
    return "sha256:" + h.hexdigest()


# ----------------------------------------------------------------------------------------------- writing


def _check_frame_id(frame_id: str) -> None:
    if not _FRAME_ID.match(frame_id) or ".." in frame_id.split("/"):
        raise SubmissionError(f"frame id {frame_id!r}: expected NYU0003_0000 or scene0000_00/00000")


class SubmissionWriter:
    """Writes a submission directory frame by frame: ``<out_dir>/<frame_id>.npy`` as uint8, each atomically.

    Used by the baselines: ``with SubmissionWriter(out, manifest={...}) as w: w.add(fid, pred)``. The manifest
    is written (atomically) when the writer is closed, so a directory with a manifest is a finished one.

    Args:
        out_dir: the submission directory (created).
        manifest: fields of ``submission.json`` (dataset, protocol, split, method, ...), or None.
        grid_shape: when given, every array must have this shape.
        n_classes: class ids must lie in ``0..n_classes-1``.
    """

    def __init__(self, out_dir: str | Path, manifest: Mapping[str, Any] | None = None, *,
                 grid_shape: tuple[int, int, int] | None = None, n_classes: int = 12) -> None:
        self.out_dir = Path(out_dir)
        self.manifest = dict(manifest) if manifest is not None else None
        self.grid_shape = grid_shape
        self.n_classes = n_classes
        self.frame_ids: list[str] = []
        self.out_dir.mkdir(parents=True, exist_ok=True)

    def add(self, frame_id: str, pred: np.ndarray) -> Path:
        """Validate and write one frame; returns the file written."""
        import io

        _check_frame_id(frame_id)
        arr = np.asarray(pred)
        where = f"frame {frame_id}"
        problems = check_prediction(arr, self.grid_shape or tuple(arr.shape), where, n_classes=self.n_classes)
        if problems:
            raise SubmissionError(problems)
        buf = io.BytesIO()
        np.save(buf, normalise_prediction(arr), allow_pickle=False)
        path = self.out_dir / f"{frame_id}.npy"
        atomic_write_bytes(path, buf.getvalue())
        self.frame_ids.append(frame_id)
        return path

    def close(self) -> None:
        """Write the manifest (if any)."""
        if self.manifest is not None:
            atomic_write_text(self.out_dir / MANIFEST_FILE, json.dumps(self.manifest, indent=2, sort_keys=True)
                              + "\n")

    def __enter__(self) -> SubmissionWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()


def write_submission(out_dir: str | Path, predictions: Mapping[str, np.ndarray],
                     manifest: Mapping[str, Any] | None = None, *,
                     grid_shape: tuple[int, int, int] | None = None) -> Path:
    """Write ``{frame_id: array}`` as a submission directory (uint8 ``.npy`` per frame); returns ``out_dir``."""
    with SubmissionWriter(out_dir, manifest, grid_shape=grid_shape) as writer:
        for frame_id, pred in predictions.items():
            writer.add(frame_id, pred)
    return Path(out_dir)
