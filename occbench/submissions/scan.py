"""Prediction submissions: reading, validating and writing them.

A submission is one of (formats.md §5, design-notes.md §8.3):

* a **directory** with one file per frame, named by frame id: ``<frame_id>.npy`` or ``<frame_id>.npz``
  (exactly one array). NYUv2 ids are stems (``NYU0003_0000.npy``); Occ-ScanNet ids have a scene folder
  (``scene0000_00/00000.npy``);
* **one HDF5 file** (``.h5`` / ``.hdf5``, given directly or as the only data file of a directory) holding
  all frames: datasets named by frame id, groups for scene folders (``/scene0000_00/00000``);
* the **official MonoScene/ISO output pickles** ``<name>.pkl`` (``generate_output.py``: a dict whose
  ``y_pred`` is a uint16 array), possibly under a ``NYU/`` subfolder. They are read only through
  :mod:`occbench.io.safe_pickle`, which refuses anything but numpy arrays and plain containers and never runs
  a payload.

An optional manifest ``submission.json`` at the top describes it (``dataset``, ``protocol``, ``split``,
``method`` and free-form fields); an HDF5 file may carry it as a JSON string attribute ``submission.json``
of its root group. Its ``dataset``, ``protocol`` and ``split`` are declarations, checked against what the
person running the evaluation chose (:mod:`occbench.evaluation.score`); they never choose anything.

A prediction is an integer array in the protocol's grid (``protocol.grid_shape``) with class ids 0..11
(any integer dtype; 255 "unknown" is a ground-truth value, never a prediction). :func:`check_prediction`
lists every problem of one array; :func:`check_coverage` lists missing, unknown and duplicated frames.
Every problem is one line naming the file and what is wrong.

The reader treats every submission as possibly hostile (docs/evaluator.md, "What the reader refuses"):
only regular files inside the submission are opened (:mod:`occbench.io.safe_io`: FIFOs, devices, loops and
symlinks leaving it are refused by type, never opened), HDF5 links, external storage and virtual datasets
are refused, and what a file *declares* (``.npy`` header, ``.npz`` member header and size, HDF5 shape,
dtype, filters and chunks, each array of a pickle) is checked against the grid before its body is read,
so no file makes the evaluator allocate more than a few grids' worth of memory. The manifest is read
through :mod:`occbench.io.safe_json` and may only name registered protocols.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import re
import stat
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from occbench.errors import SubmissionError, UnsafePickleError, printable
from occbench.submissions.hdf5_extent import (MAX_HEADER_BYTES, ExtentUnknown, FileLayout, object_problems, read_layout,
                                  vlen_attribute_extent)
from occbench.io.outputs import atomic_write_bytes, atomic_write_text, is_inside
from occbench.io.safe_io import file_kind, open_regular, os_reason, read_fd, require_regular
from occbench.io.safe_json import load_json_file, loads_json

MANIFEST_FILE = "submission.json"
ARRAY_SUFFIXES: tuple[str, ...] = (".npy", ".npz", ".pkl")
HDF5_SUFFIXES: tuple[str, ...] = (".h5", ".hdf5")
#: the folder MonoScene's / ISO's generate_output.py writes its NYU pickles into
OFFICIAL_PKL_FOLDER = "NYU"
#: names of known grids, for the "axes swapped" hint
GRID_NAMES: dict[tuple[int, int, int], str] = {(60, 36, 60): "NYUv2", (60, 60, 36): "Occ-ScanNet"}
#: at most this many frame names are listed one per line per kind of coverage problem
MAX_LISTED_FRAMES = 20

# Bounds on what a submission may declare; each is checked before anything it governs is read or allocated.
#: widest element type read (complex128, longdouble); only integer types are scored
MAX_ITEMSIZE = 16
#: most dimensions a declared array may have (numpy allows 64)
MAX_NDIM = 32
#: largest ``.npy`` header dict (numpy's own reader refuses more than 10,000 bytes by default)
MAX_NPY_HEADER = 65536
#: element bound of :func:`load_array` without a grid: 16 of the published grids (129,600 voxels)
MAX_UNCHECKED_VOXELS = 16 * 129_600
#: bytes an ``.npz`` may have beyond its array: zip headers, the ``.npy`` header, deflate overhead
NPZ_OVERHEAD = MAX_NPY_HEADER + (1 << 20)
#: files and folders (HDF5: objects) one submission may hold: twice the largest split (45,755 frames)
MAX_SUBMISSION_ENTRIES = 100_000
#: largest ``submission.json``
MAX_MANIFEST_BYTES = 1 << 20
#: most chunks one HDF5 prediction dataset may be split into (h5py's automatic chunking uses a few dozen)
MAX_H5_CHUNKS = 4096

#: one part of a frame id the reader reads back as written: no leading dot (dotfiles are not frames), so
#: neither ``.`` nor ``..``; letters, digits, ``_ - .`` only (no control characters, no separators)
_FRAME_PART = re.compile(r"^[A-Za-z0-9_\-][A-Za-z0-9_\-.]{0,199}$")

SourceKind = Literal["npy", "npz", "pkl", "hdf5"]


@dataclass(frozen=True)
class FrameSource:
    """Where one frame's prediction is stored: a file (``npy``/``npz``/``pkl``) or an HDF5 dataset.

    ``listed_regular`` is True when the directory scan saw a plain file (not a symlink) at ``path``: it is
    then opened without a second ``stat`` and without following a symlink (one that appeared since the scan
    is refused). Any other source is ``stat``-ed first, so only a regular file is ever opened.
    """

    frame_id: str
    kind: SourceKind
    path: Path
    dataset: str | None = None  # HDF5 dataset path
    listed_regular: bool = False

    def describe(self) -> str:
        """The file (and HDF5 dataset) named in messages."""
        return f"{self.path}:/{self.dataset}" if self.dataset is not None else str(self.path)


@dataclass
class Submission:
    """A scanned submission: frame id -> source, the manifest, and structural problems found while scanning.

    Build it with :func:`open_submission` (which raises at once when the manifest is unusable: without it
    the dataset, split and protocol are unknown). ``problems`` holds what is wrong with the layout (duplicates,
    symlinks leaving the submission, directories where files belong, unexpected files, a bad manifest,
    refused HDF5 links and storage); per-array problems are found when frames are loaded. ``warnings``
    holds what was ignored but should be said (dotfiles); the CLI prints them as ``warning:`` lines.
    """

    root: Path
    sources: dict[str, FrameSource]
    manifest: dict[str, Any] | None
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    #: frames present but refused while scanning (a FIFO, a symlink loop, an HDF5 external link ...): their
    #: problem is listed already, so coverage does not call them missing as well
    refused: set[str] = field(default_factory=set)
    #: why each refused frame was refused (its problem line), for commands that ask for one frame
    refusal_reasons: dict[str, str] = field(default_factory=dict)
    #: where the manifest was read (``<dir>/submission.json`` or ``<file.h5>:@submission.json``), for messages
    manifest_where: str | None = None

    def frame_ids(self) -> list[str]:
        """Frame ids present, sorted."""
        return sorted(self.sources)

    def load_raw(self, frame_id: str, grid_shape: tuple[int, ...] | None = None) -> np.ndarray:
        """The stored array of one frame, unvalidated (:class:`SubmissionError` if unreadable).

        With ``grid_shape`` the declared shape and dtype are checked against the grid before the body is
        read (:func:`load_array`).
        """
        return load_array(self.sources[frame_id], grid_shape)

    def load(self, frame_id: str, grid_shape: tuple[int, ...], n_classes: int = 12) -> np.ndarray:
        """The prediction of one frame as a C-contiguous uint8 array, validated.

        Raises:
            SubmissionError: unreadable file or any problem found by :func:`check_prediction`.
        """
        source = self.sources[frame_id]
        arr = load_array(source, grid_shape)
        problems = check_prediction(arr, grid_shape, source.describe(), n_classes=n_classes)
        if problems:
            raise SubmissionError(problems)
        return normalise_prediction(arr)


# ----------------------------------------------------------------------------------------------- reading
#
# Every reader checks what a file *declares* (the .npy header, each .npz member's header and declared
# size, an HDF5 dataset's shape, dtype, layout and filters, each array a pickle builds) before it reads or
# allocates the body, so no file can make the evaluator allocate more than a few grids' worth of memory.


def _voxels(grid: tuple[int, ...] | None) -> int:
    """Elements of a grid; without a grid, :data:`MAX_UNCHECKED_VOXELS`."""
    if grid is None:
        return MAX_UNCHECKED_VOXELS
    n = 1
    for s in grid:
        n *= int(s)
    return n


def _body_limit(grid: tuple[int, ...] | None) -> int:
    """The most array bytes a prediction file may hold: the grid's voxels at the widest element type."""
    return _voxels(grid) * MAX_ITEMSIZE


def load_array(source: FrameSource, grid_shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Read one frame's array without executing anything and without reading more than a grid's worth.

    ``.npy`` is parsed by hand (``allow_pickle=False`` semantics, one ``open`` and one read), ``.npz``
    through a size-bounded member stream, ``.pkl`` by the restricted unpickler with a budget sized to the
    grid, HDF5 datasets after their layout checks. When the declared element count differs from
    ``grid_shape``'s (default: :data:`MAX_UNCHECKED_VOXELS` at most), the declared shape / dtype problems
    are raised without reading the body; the caller checks the rest with :func:`check_prediction`.

    Raises:
        SubmissionError: empty, truncated or corrupt file; not a regular file; object array; declared shape
            or size that does not fit the grid; an npz with other than one array; a pickle without a
            ``y_pred`` array or refused by the restricted loader; a refused HDF5 dataset.
    """
    grid = tuple(int(s) for s in grid_shape) if grid_shape is not None else None
    if source.kind == "hdf5":
        return _load_hdf5_dataset(source, grid)
    where = source.describe()
    fd, st = open_regular(source.path, where, SubmissionError, stat_first=not source.listed_regular,
                          nofollow=source.listed_regular)
    try:
        if st.st_size == 0:
            raise SubmissionError(f"{where}: empty file")
        if source.kind == "npy":
            return _load_npy(fd, st.st_size, where, grid)
        if source.kind == "npz":
            return _load_npz(fd, st.st_size, where, grid)
        return _load_official_pkl(fd, st.st_size, where, grid)
    finally:
        os.close(fd)


#: parsed ``.npy`` headers (header bytes -> dtype, shape, Fortran order): a submission's files share one
_NPY_HEADERS: dict[bytes, tuple[np.dtype, tuple[int, ...], bool]] = {}
_NPY_MAGIC = b"\x93NUMPY"


def _parse_npy_header(header: bytes, where: str, what: str = ".npy file") -> tuple[np.dtype, tuple[int, ...], bool]:
    """dtype, shape and order from a ``.npy`` header dict (a Python literal; parsed with ``ast.literal_eval``,
    which evaluates nothing), every field type-checked."""
    cached = _NPY_HEADERS.get(header)
    if cached is not None:
        return cached
    import ast

    corrupt = f"{where}: not a readable {what}, corrupt header"
    try:
        meta = ast.literal_eval(header.decode("latin1"))
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        raise SubmissionError(f"{corrupt} (not a Python literal)") from None
    if not isinstance(meta, dict) or set(meta) != {"descr", "fortran_order", "shape"}:
        raise SubmissionError(f"{corrupt} (expected the keys descr, fortran_order, shape)")
    shape, fortran = meta["shape"], meta["fortran_order"]
    if not isinstance(fortran, bool):
        raise SubmissionError(f"{corrupt} (fortran_order is not True or False)")
    if not isinstance(shape, tuple) or not all(isinstance(n, int) and not isinstance(n, bool) for n in shape):
        raise SubmissionError(f"{corrupt} (shape is not a tuple of integers)")
    if len(shape) > MAX_NDIM:
        raise SubmissionError(f"{corrupt} ({len(shape)} dimensions; at most {MAX_NDIM})")
    if any(n < 0 for n in shape):
        raise SubmissionError(f"{corrupt} (negative dimension in shape {_brief(shape)})")
    try:
        dtype = np.lib.format.descr_to_dtype(meta["descr"])
    except Exception:  # noqa: BLE001 - numpy raises several types for a bad descr; all mean "corrupt"
        raise SubmissionError(f"{corrupt} (unknown dtype)") from None
    if len(_NPY_HEADERS) < 64:
        _NPY_HEADERS[header] = (dtype, shape, fortran)
    return dtype, shape, fortran


def _split_npy_header(data: bytes, where: str, what: str = ".npy file") -> tuple[bytes, int]:
    """The header dict bytes of a ``.npy`` image and the offset of its body."""
    if data[:6] != _NPY_MAGIC:  # np.load would take any other file for a pickle
        raise SubmissionError(f"{where}: not a readable {what}, corrupt (no NumPy header)")
    major = data[6] if len(data) > 6 else 0
    if major == 1:
        hlen, start = int.from_bytes(data[8:10], "little"), 10
    elif major in (2, 3):
        hlen, start = int.from_bytes(data[8:12], "little"), 12
    else:
        raise SubmissionError(f"{where}: not a readable {what}, truncated or corrupt (format version {major})")
    if hlen > MAX_NPY_HEADER:
        raise SubmissionError(f"{where}: not a readable {what}, corrupt (header of {hlen} bytes; at most "
                              f"{MAX_NPY_HEADER})")
    header = data[start:start + hlen]
    if len(header) != hlen:
        raise SubmissionError(f"{where}: not a readable {what}, truncated or corrupt (short header)")
    return header, start + hlen


def _element_type_problem(dtype: np.dtype) -> str | None:
    """Why ``dtype`` cannot hold a prediction at all (None when it is a plain number type)."""
    if dtype.hasobject:
        return "object array (pickled Python objects are refused); store an integer array"
    if dtype.kind not in "biufc" or dtype.shape != () or not 0 < dtype.itemsize <= MAX_ITEMSIZE:
        return f"dtype {str(dtype)[:60]} is not an integer type"
    return None


def _declared_problems(dtype: np.dtype, shape: tuple[int, ...], grid: tuple[int, ...] | None,
                       where: str) -> list[str]:
    """Problems visible from a declared dtype and shape alone, when the body will not be read (its element
    count does not fit the grid); the same lines :func:`check_prediction` gives for such an array."""
    want = grid
    if len(shape) == 0:
        return [f"{where}: 0-d array (a single value)" + (f", expected shape {want}" if want else "")]
    problems: list[str] = []
    kind = dtype.kind
    if kind == "b":
        problems.append(f"{where}: bool dtype; expected integer class ids 0..11")
    elif kind in "fc":
        problems.append(f"{where}: {dtype} dtype; expected integer class ids 0..11 (take the argmax over classes)")
    if want is not None and tuple(shape) != want:
        problems.append(f"{where}: {_shape_problem(tuple(shape), want)}")
    elif want is None:
        problems.append(f"{where}: shape {_brief(tuple(shape))} declares {_brief(_count(shape))} elements, more "
                        f"than any grid ({MAX_UNCHECKED_VOXELS})")
    return problems


def _count(shape: tuple[int, ...]) -> int:
    return math.prod(shape)  # Python ints: no overflow, however large the declared dimensions


#: longest number and longest shape shown in a message (a header may declare dimensions of thousands of digits)
MAX_SHOWN_NUMBER = 40
MAX_SHOWN_SHAPE = 100


def _brief(value: int | tuple[int, ...]) -> str:
    """A declared number or shape for a message: each number cut to :data:`MAX_SHOWN_NUMBER` characters and a
    shape to :data:`MAX_SHOWN_SHAPE`, then ``...`` (``str`` of an int of over 4300 digits even raises)."""
    if isinstance(value, tuple):
        text = "(" + ", ".join(_brief(n) for n in value) + ("," if len(value) == 1 else "") + ")"
        return text if len(text) <= MAX_SHOWN_SHAPE else text[:MAX_SHOWN_SHAPE] + "..."
    try:
        text = str(value)
    except ValueError:  # more digits than Python converts; only the leading ones are shown anyway
        digits = int(abs(value).bit_length() * math.log10(2))
        text = str(value // 10 ** (digits - MAX_SHOWN_NUMBER)) + "0" * 8  # still longer than the cut
    return text if len(text) <= MAX_SHOWN_NUMBER else text[:MAX_SHOWN_NUMBER] + "..."


def _checked_layout(dtype: np.dtype, shape: tuple[int, ...], grid: tuple[int, ...] | None,
                    where: str) -> int:
    """The body size in bytes of a declared array that may be read; raises its problems otherwise."""
    problem = _element_type_problem(dtype)
    if problem is not None:
        problems = [f"{where}: {problem}"]
        if not dtype.hasobject and grid is not None and tuple(shape) != grid and len(shape) > 0:
            problems.append(f"{where}: {_shape_problem(tuple(shape), grid)}")
        raise SubmissionError(problems)
    count = _count(shape)
    if count != _voxels(grid) and (grid is not None or count > MAX_UNCHECKED_VOXELS):
        raise SubmissionError(_declared_problems(dtype, shape, grid, where))
    return count * dtype.itemsize


def _array_from(data: bytes | bytearray | memoryview, offset: int, dtype: np.dtype, shape: tuple[int, ...],
                fortran: bool) -> np.ndarray:
    arr = np.frombuffer(data, dtype=dtype, count=_count(shape), offset=offset)
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)


def _load_npy(fd: int, size: int, where: str, grid: tuple[int, ...] | None) -> np.ndarray:
    """A ``.npy`` read as ``np.load(allow_pickle=False)`` reads it: one read of the whole file when it is no
    larger than a grid can need, else only its header (then refused by its declared shape and size)."""
    cap = MAX_NPY_HEADER + 16 + _body_limit(grid)
    data = read_fd(fd, size, where, SubmissionError, ".npy file") if size <= cap else \
        os.read(fd, MAX_NPY_HEADER + 16)
    header, offset = _split_npy_header(data, where)
    dtype, shape, fortran = _parse_npy_header(header, where)
    if _element_type_problem(dtype) is None:
        nbytes = _count(shape) * dtype.itemsize
        if size - offset < nbytes:
            raise SubmissionError(f"{where}: not a readable .npy file, truncated or corrupt ({size - offset} of "
                                  f"{_brief(nbytes)} data bytes)")
        if size - offset > nbytes:
            raise SubmissionError(f"{where}: not a readable .npy file, corrupt ({size - offset - nbytes} bytes "
                                  "after the array data its header declares)")
    nbytes = _checked_layout(dtype, shape, grid, where)
    if len(data) != offset + nbytes:  # cannot happen after the checks above; never build from a short read
        raise SubmissionError(f"{where}: not a readable .npy file, truncated while reading")
    return _array_from(data, offset, dtype, shape, fortran)


def _load_npz(fd: int, size: int, where: str, grid: tuple[int, ...] | None) -> np.ndarray:
    """The one array of an ``.npz``: the zip's entry list, the member's compression, declared size and
    ``.npy`` header are checked before its body is inflated, through a stream that never yields more than
    the declared size (and ``zipfile`` stops a deflate stream at that size; the CRC catches a lie)."""
    import io
    import zipfile
    import zlib

    cap = NPZ_OVERHEAD + _body_limit(grid)
    if size > cap:
        raise SubmissionError(f"{where}: {size} bytes, more than an .npz of one prediction can need ({cap})")
    data = read_fd(fd, cap, where, SubmissionError, ".npz file")
    if data[:4] != b"PK\x03\x04":  # np.load would take any other file for a .npy or a pickle
        raise SubmissionError(f"{where}: not a readable .npz file, corrupt (not a zip archive)")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            infos = zf.infolist()
            if len(infos) != 1:
                names = [i.filename.removesuffix(".npy") for i in infos[:8]]
                listed = ", ".join(names) + (f", ... ({len(infos)} in all)" if len(infos) > 8 else "") \
                    if names else "none"
                raise SubmissionError(f"{where}: an .npz must hold exactly one array, it holds {len(infos)} "
                                      f"({listed})")
            info = infos[0]
            member = f"{where}:{info.filename}"
            if not info.filename.endswith(".npy"):
                raise SubmissionError(f"{member}: an .npz member must be a .npy array")
            if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                raise SubmissionError(f"{member}: compression method {info.compress_type} is not supported "
                                      "(np.savez and np.savez_compressed write stored or deflate members)")
            if info.flag_bits & 0x1:
                raise SubmissionError(f"{member}: encrypted .npz member")
            # larger than a grid can need: read only the header, the declared shape will say what is wrong
            limited = info.file_size > MAX_NPY_HEADER + 16 + _body_limit(grid)
            with zf.open(info) as stream:
                prefix = stream.read(min(info.file_size, MAX_NPY_HEADER + 16))
                header, offset = _split_npy_header(prefix, where, ".npz file")
                dtype, shape, fortran = _parse_npy_header(header, where, ".npz file")
                nbytes = _checked_layout(dtype, shape, grid, where)
                if limited or info.file_size != offset + nbytes:
                    raise SubmissionError(f"{member}: not a readable .npz file, corrupt (the member declares "
                                          f"{info.file_size} bytes, its .npy header {offset + nbytes})")
                body = bytearray(prefix[offset:])
                while len(body) < nbytes:
                    chunk = stream.read(min(nbytes - len(body), 1 << 20))
                    if not chunk:
                        raise SubmissionError(f"{where}: not a readable .npz file, truncated or corrupt (short "
                                              "member)")
                    body += chunk
                if stream.read(1):  # also makes zipfile check the member's CRC-32
                    raise SubmissionError(f"{where}: not a readable .npz file, corrupt (member longer than "
                                          "declared)")
            return _array_from(bytes(body), 0, dtype, shape, fortran)
    except SubmissionError:
        raise
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError, ValueError, NotImplementedError,
            RuntimeError, OverflowError) as exc:
        reason = str(exc)[:120] or type(exc).__name__
        raise SubmissionError(f"{where}: not a readable .npz file, truncated or corrupt ({reason})") from None


def _load_official_pkl(fd: int, size: int, where: str, grid: tuple[int, ...] | None) -> np.ndarray:
    """``y_pred`` of an official MonoScene/ISO output pickle, through the restricted unpickler with a budget
    sized to the grid (no array larger than the grid is ever built)."""
    from occbench.io.safe_pickle import PickleBudget, safe_loads

    budget = PickleBudget.for_prediction(_voxels(grid), MAX_ITEMSIZE)
    if size > budget.max_bytes:
        raise SubmissionError(f"{where}: {size} bytes, more than an official output pickle can need "
                              f"({budget.max_bytes})")
    data = read_fd(fd, budget.max_bytes, where, SubmissionError, "pickle")
    try:
        obj = safe_loads(data, where, budget=budget)
    except UnsafePickleError as exc:
        raise SubmissionError(exc.problems) from None
    if not isinstance(obj, dict) or "y_pred" not in obj:
        if isinstance(obj, dict):
            keys = sorted(printable(k)[:40] for k in list(obj)[:20] if isinstance(k, str))
            what = f"a dict with keys {keys}"
        else:
            what = type(obj).__name__
        raise SubmissionError(f"{where}: expected the official output pickle (a dict with a 'y_pred' array), "
                              f"found {what}")
    arr = obj["y_pred"]
    if not isinstance(arr, np.ndarray):
        raise SubmissionError(f"{where}: 'y_pred' is a {type(arr).__name__}, expected a numpy array")
    return arr


#: open HDF5 submissions, one read-only handle per file (re-opening per frame costs ~1 ms), and its lock
_H5_HANDLES: dict[Path, Any] = {}
_H5_LOCK = threading.Lock()

#: HDF5 filters a submission may use: deflate (gzip), shuffle, fletcher32, nbit, scaleoffset. Their output
#: is bounded by the chunk, except deflate, whose chunks are inflated here with a bound first (HDF5's own
#: filter grows its buffer without limit: a 0.5 MB chunk inflates to 0.5 GB). lzf, szip and plugin filters
#: are refused (plugins would load a shared library found on HDF5_PLUGIN_PATH).
_H5_FILTERS: dict[int, str] = {1: "deflate", 2: "shuffle", 3: "fletcher32", 5: "nbit", 6: "scaleoffset"}


def _h5_dataset_problems(dset: Any, where: str) -> list[str]:
    """What makes an HDF5 dataset unreadable as a prediction without reading any of its data: storage in
    other files (external raw storage, a virtual dataset), an unsupported filter or filter order, a type that
    is not a plain number, a null dataspace, chunks larger than the dataset or too many of them."""
    import h5py

    try:
        dcpl = dset.id.get_create_plist()
        layout = dcpl.get_layout()
        if layout == h5py.h5d.VIRTUAL:
            return [f"{where}: virtual dataset (its data lives in other files); store the array itself"]
        if dcpl.get_external_count() > 0:
            return [f"{where}: external raw storage (its data lives in another file); store the array itself"]
        try:
            dtype = dset.dtype
        except (TypeError, ValueError):
            return [f"{where}: unsupported HDF5 datatype; store an integer array"]
        if dtype.kind == "O" or dtype.kind in "SUV" or dtype.shape != () or dtype.itemsize > MAX_ITEMSIZE:
            return [f"{where}: dataset of dtype {str(dtype)[:60]} (objects/strings); store an integer array"]
        if dset.shape is None:
            return [f"{where}: empty dataset (null dataspace); store an integer array"]
        filters = [dcpl.get_filter(i)[0] for i in range(dcpl.get_nfilters())]
        for code in filters:
            if code not in _H5_FILTERS:
                return [f"{where}: HDF5 filter {code} is not supported; use gzip (deflate), shuffle or none"]
        if 1 in filters and any(f != 3 for f in filters[filters.index(1) + 1:]):
            return [f"{where}: HDF5 filters in an unsupported order ({', '.join(_H5_FILTERS[f] for f in filters)})"]
        if layout == h5py.h5d.CHUNKED:
            chunks = dcpl.get_chunk()
            shape = dset.shape
            if len(chunks) != len(shape) or any(c > max(s, 1) for c, s in zip(chunks, shape, strict=True)):
                return [f"{where}: chunk shape {tuple(chunks)} larger than the dataset shape {tuple(shape)}"]
            n_chunks = 1
            for c, s in zip(chunks, shape, strict=True):
                n_chunks *= -(-max(s, 1) // c)
            if n_chunks > MAX_H5_CHUNKS:
                return [f"{where}: {n_chunks} chunks, more than the {MAX_H5_CHUNKS} a prediction may use"]
    except (OSError, ValueError, TypeError, KeyError) as exc:
        return [f"{where}: cannot read the HDF5 dataset, truncated or corrupt ({str(exc)[:120]})"]
    return []


def _inflate_h5_chunks(dset: Any, where: str, nbytes: int) -> np.ndarray | None:
    """Inflate every deflate-compressed chunk with a bound before HDF5 may read it (HDF5's deflate filter
    would grow its buffer as far as the compressed stream goes).

    For h5py's ``compression="gzip"`` pipelines (deflate, or shuffle then deflate) with every chunk stored,
    the array is assembled from the chunks inflated here (returned, so nothing is inflated twice); for any
    other pipeline, or chunks missing (fill value) or stored unfiltered, None: HDF5 then reads the dataset,
    its deflate chunks known to be bounded.

    Raises:
        SubmissionError: a stored chunk larger than a chunk can need, a chunk inflating past its size, a
            corrupt deflate stream.
    """
    import zlib

    import h5py

    dcpl = dset.id.get_create_plist()
    if dcpl.get_layout() != h5py.h5d.CHUNKED:
        return None
    filters = [dcpl.get_filter(i)[0] for i in range(dcpl.get_nfilters())]
    if 1 not in filters:
        return None
    deflate_bit = 1 << filters.index(1)
    trailer = 4 * sum(1 for f in filters[filters.index(1) + 1:] if f == 3)  # fletcher32 after deflate
    dtype, shape = dset.dtype, tuple(dset.shape)
    chunks = tuple(dcpl.get_chunk())
    chunk_bytes = dtype.itemsize
    n_expected = 1
    for c, size in zip(chunks, shape, strict=True):
        chunk_bytes *= c
        n_expected *= -(-size // c)
    limit = chunk_bytes + 1024  # an intermediate representation (scaleoffset, nbit) is never larger
    n_stored = dset.id.get_num_chunks()
    fast = filters in ([1], [2, 1]) and n_stored == n_expected
    out_array = np.empty(shape, dtype=dtype) if fast else None
    total = 0
    for i in range(n_stored):
        info = dset.id.get_chunk_info(i)
        total += info.size
        if info.size > 2 * chunk_bytes + 4096 or total > 2 * nbytes + 4096 * (i + 1):
            raise SubmissionError(f"{where}: a stored chunk of {info.size} bytes, more than a chunk of "
                                  f"{chunk_bytes} bytes can need")
        if info.filter_mask & deflate_bit:
            fast = False
            continue  # deflate was skipped for this chunk: it is stored as it is
        fast = fast and info.filter_mask == 0
        _, raw = dset.id.read_direct_chunk(info.chunk_offset)
        stream = raw[:len(raw) - trailer] if trailer else raw
        inflater = zlib.decompressobj()
        try:
            data = inflater.decompress(stream, limit + 1)
        except zlib.error as exc:
            raise SubmissionError(f"{where}: not a readable HDF5 chunk, corrupt ({exc})") from None
        if len(data) > limit or inflater.unconsumed_tail:
            raise SubmissionError(f"{where}: a compressed chunk inflates beyond the {chunk_bytes} bytes of a "
                                  "chunk (a decompression bomb)")
        if not fast or out_array is None:
            continue
        if len(data) != chunk_bytes or not inflater.eof:
            raise SubmissionError(f"{where}: not a readable HDF5 chunk, truncated or corrupt ({len(data)} of "
                                  f"{chunk_bytes} bytes)")
        if filters[0] == 2:  # shuffle stores byte j of element i at j * n + i
            data = np.frombuffer(data, np.uint8).reshape(dtype.itemsize, -1).T.tobytes()
        block = np.frombuffer(data, dtype=dtype).reshape(chunks)
        region = tuple(slice(o, min(o + c, size)) for o, c, size in zip(info.chunk_offset, chunks, shape,
                                                                         strict=True))
        out_array[region] = block[tuple(slice(0, r.stop - r.start) for r in region)]
    return out_array if fast else None


def _load_hdf5_dataset(source: FrameSource, grid: tuple[int, ...] | None) -> np.ndarray:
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
                require_regular(source.path, str(source.path), SubmissionError)
                fh = _H5_HANDLES[source.path] = h5py.File(source.path, "r")
            link = fh.get(source.dataset, getlink=True)
            if not isinstance(link, h5py.HardLink):
                raise SubmissionError(f"{where}: not a dataset stored in this file")
            dset = fh[source.dataset]
            problems = _h5_dataset_problems(dset, where)
            if problems:
                raise SubmissionError(problems)
            nbytes = _checked_layout(dset.dtype, tuple(dset.shape), grid, where)
            inflated = _inflate_h5_chunks(dset, where, nbytes)
            return inflated if inflated is not None else np.asarray(dset[()])
    except SubmissionError:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise SubmissionError(f"{where}: cannot read the HDF5 dataset, truncated or corrupt "
                              f"({str(exc)[:120]})") from None


def close_hdf5_handles() -> None:
    """Close the HDF5 submission files kept open by :func:`load_array` (the evaluator calls it at the end)."""
    with _H5_LOCK:
        for fh in _H5_HANDLES.values():
            fh.close()
        _H5_HANDLES.clear()


# ---------------------------------------------------------------------------------------------- scanning


def open_submission(path: str | Path) -> Submission:
    """Scan a submission directory or HDF5 file (nothing is loaded yet).

    The path is ``stat``-ed first: a FIFO, a device (``/dev/null``) or a symlink loop is refused by what it
    is, never opened.

    Raises:
        SubmissionError: the path does not exist, or is neither a directory nor an HDF5 file.
    """
    root = Path(path)
    try:
        st = os.stat(root)
    except FileNotFoundError:
        raise SubmissionError(f"{root}: submission not found") from None
    except OSError as exc:
        raise SubmissionError(f"{root}: cannot read the submission ({os_reason(exc)})") from None
    if stat.S_ISREG(st.st_mode):
        if root.suffix.lower() in HDF5_SUFFIXES:
            sub = Submission(root=root, sources={}, manifest=None)
            _scan_hdf5(root, sub)
            return sub
        raise SubmissionError(f"{root}: a submission is a directory of per-frame files or one .h5 file")
    if not stat.S_ISDIR(st.st_mode):
        raise SubmissionError(f"{root}: {file_kind(st.st_mode)}; a submission is a directory of per-frame "
                              "files or one .h5 file")
    sub = Submission(root=root, sources={}, manifest=None)
    data_files, manifest_entry = _scan_directory(root, sub)
    if manifest_entry is not None:
        before = len(sub.problems)
        sub.manifest = _read_manifest(manifest_entry, sub.problems) if isinstance(manifest_entry, Path) else None
        sub.manifest_where = str(manifest_entry) if isinstance(manifest_entry, Path) else None
        if manifest_entry is _UNREADABLE or len(sub.problems) > before:
            raise SubmissionError(sub.problems)
    h5_files = [(p, r) for p, r, _ in data_files if p.suffix.lower() in HDF5_SUFFIXES]
    if h5_files:
        others = [r for p, r, _ in data_files if p.suffix.lower() not in HDF5_SUFFIXES]
        if len(h5_files) > 1:
            sub.problems.append(f"{root}: more than one HDF5 file ({', '.join(r for _, r in h5_files[:8])}); "
                                "put all frames in one file")
        if others:
            sub.problems.append(f"{root}: an HDF5 file and per-frame files together ({others[0]}, ...); "
                                "use one format")
        _scan_hdf5(h5_files[0][0], sub)
        return sub
    unexpected = 0
    for full, rel, plain in data_files:
        stem, suffix = os.path.splitext(rel)
        suffix = suffix.lower()
        if suffix not in ARRAY_SUFFIXES:
            unexpected += 1
            if unexpected <= MAX_LISTED_FRAMES:
                sub.problems.append(f"{full}: unexpected file; a submission holds <frame_id>.npy / .npz / .pkl "
                                    f"files (or one .h5) and an optional {MANIFEST_FILE}")
            continue
        kind: SourceKind = suffix[1:]  # type: ignore[assignment]
        _add_source(sub, FrameSource(frame_id=_frame_id_of(rel), kind=kind, path=full, listed_regular=plain))
    if unexpected > MAX_LISTED_FRAMES:
        sub.problems.append(f"{root}: ... and {unexpected - MAX_LISTED_FRAMES} more unexpected files "
                            f"({unexpected} in all)")
    return sub


#: what :func:`_scan_directory` returns for a manifest that is there but cannot be read (a FIFO, a symlink
#: leaving the submission ...)
_UNREADABLE = object()


def _scan_directory(root: Path, sub: Submission) -> tuple[list[tuple[Path, str, bool]], Any]:
    """Every data file under ``root`` as ``(path, relative posix name, listed as a plain file)``, sorted, and
    the manifest's path (None when absent, :data:`_UNREADABLE` when it is not a readable regular file);
    layout problems and warnings go to ``sub``.

    ``os.scandir`` entries carry the file type, so a 20,000-file submission costs no per-file ``stat``
    (only symlinks are resolved, and checked to stay inside the submission and to end at a regular file).
    Dot-named entries are reported: a dot-named data file or manifest is an error (it would be ignored),
    any other dotfile a warning. At most :data:`MAX_SUBMISSION_ENTRIES` entries are looked at.
    """
    problems = sub.problems
    resolved_root = os.path.realpath(root)
    found: list[tuple[Path, str, bool]] = []
    manifest: Any = None
    dotfiles: list[str] = []
    suffixes = ARRAY_SUFFIXES + HDF5_SUFFIXES
    pending: list[tuple[str, str]] = [(str(root), "")]  # (directory path, relative prefix)
    seen = 0
    while pending:
        directory, prefix = pending.pop()
        try:
            with os.scandir(directory) as it:
                entries = []
                for entry in it:
                    seen += 1
                    if seen > MAX_SUBMISSION_ENTRIES:
                        problems.append(f"{root}: more than {MAX_SUBMISSION_ENTRIES} files and folders; a "
                                        "submission holds one file per frame")
                        return [], None
                    entries.append(entry)
        except OSError as exc:
            problems.append(f"{directory}: cannot list the folder ({os_reason(exc)})")
            continue
        entries.sort(key=lambda e: e.name)
        for entry in entries:
            name = entry.name
            rel = prefix + name
            if name.startswith("."):
                if os.path.splitext(name)[1].lower() in suffixes or name[1:] == MANIFEST_FILE:
                    problems.append(f"{entry.path}: dot-named file would be ignored; name it without the "
                                    "leading '.'")
                    _refuse(sub, prefix + name.lstrip("."))
                    if name[1:] == MANIFEST_FILE and not prefix:
                        manifest = _UNREADABLE
                else:
                    dotfiles.append(rel)
                continue
            try:
                is_link = entry.is_symlink()
                if is_link:
                    target = _symlink_target(entry.path, resolved_root, problems)
                    if target is None:
                        _refuse(sub, rel)
                        if rel == MANIFEST_FILE:
                            manifest = _UNREADABLE
                        continue
                    is_dir, is_file, kind = stat.S_ISDIR(target), stat.S_ISREG(target), file_kind(target)
                else:
                    is_dir = entry.is_dir(follow_symlinks=False)
                    is_file = not is_dir and entry.is_file(follow_symlinks=False)
                    kind = file_kind(entry.stat(follow_symlinks=False).st_mode) if not (is_dir or is_file) else ""
            except OSError as exc:
                problems.append(f"{entry.path}: cannot read ({os_reason(exc)})")
                _refuse(sub, rel)
                if rel == MANIFEST_FILE:
                    manifest = _UNREADABLE
                continue
            if rel == MANIFEST_FILE:
                if is_file:
                    manifest = Path(entry.path)
                else:
                    problems.append(f"{entry.path}: {'a directory' if is_dir else kind}, not a regular file")
                    manifest = _UNREADABLE
                continue
            if is_dir:
                if is_link:
                    problems.append(f"{entry.path}: symlinked directory; store the files themselves")
                elif os.path.splitext(name)[1].lower() in suffixes:
                    problems.append(f"{entry.path}: is a directory where a prediction file was expected")
                    _refuse(sub, rel)
                else:
                    pending.append((entry.path, rel + "/"))
            elif is_file:
                found.append((Path(entry.path), rel, not is_link))
            elif is_link:
                problems.append(f"{entry.path}: symlink to something that is not a file ({kind})")
                _refuse(sub, rel)
            else:
                problems.append(f"{entry.path}: {kind}, not a regular file")
                _refuse(sub, rel)
    if dotfiles:
        shown = ", ".join(dotfiles[:5]) + (f", ... ({len(dotfiles)} in all)" if len(dotfiles) > 5 else "")
        sub.warnings.append(f"{root}: ignored dotfile{'s' if len(dotfiles) > 1 else ''} {shown}")
    found.sort(key=lambda item: item[1])
    return found, manifest


def _symlink_target(link: str, resolved_root: str, problems: list[str]) -> int | None:
    """The ``st_mode`` of what a symlink inside the submission points to, or None (problem appended) when it
    leaves the submission, loops or dangles."""
    target = os.path.realpath(link)
    if not is_inside(target, resolved_root):
        problems.append(f"{link}: symlink pointing outside the submission (-> {target})")
        return None
    try:
        return os.stat(link).st_mode
    except OSError as exc:
        reason = "a symlink loop" if exc.errno == errno.ELOOP else f"a broken symlink ({os_reason(exc)})"
        problems.append(f"{link}: {reason}")
        return None


def _frame_id_of(rel: str) -> str:
    """The frame a data file's relative name gives (``scene/00000.npy`` -> ``scene/00000``)."""
    stem, suffix = os.path.splitext(rel)
    if suffix.lower() == ".pkl" and stem.startswith(OFFICIAL_PKL_FOLDER + "/"):
        return stem[len(OFFICIAL_PKL_FOLDER) + 1:]
    return stem


def _refuse(sub: Submission, rel: str) -> None:
    """Note the frame a refused entry would have been (its reason: the problem just appended)."""
    if os.path.splitext(rel)[1].lower() in ARRAY_SUFFIXES:
        _refuse_frame(sub, _frame_id_of(rel))


def _refuse_frame(sub: Submission, frame_id: str) -> None:
    """Mark ``frame_id`` refused; called right after its problem was appended, which is kept as the reason."""
    sub.refused.add(frame_id)
    if sub.problems:
        sub.refusal_reasons.setdefault(frame_id, sub.problems[-1])


def _add_source(sub: Submission, source: FrameSource) -> None:
    previous = sub.sources.get(source.frame_id)
    if previous is not None:
        sub.problems.append(f"frame {source.frame_id} given twice: {previous.describe()} and {source.describe()}")
        return
    sub.sources[source.frame_id] = source


def _scan_hdf5(path: Path, sub: Submission) -> None:
    """List the datasets of an HDF5 submission. Only datasets reached through hard links inside the file
    are frames; soft and external links are refused by name, and each dataset's storage, type, filters and
    chunking are checked here, before any data is read (:func:`_h5_dataset_problems`)."""
    import h5py

    try:
        fd, st = open_regular(path, str(path), SubmissionError)
    except SubmissionError as exc:
        sub.problems.extend(exc.problems)
        return
    names: list[str] = []  # datasets
    bad_manifest = False
    try:
        if st.st_size == 0:
            sub.problems.append(f"{path}: empty file")
            return
        # every object's metadata is bounded from the file's bytes before HDF5 loads it (names, attributes,
        # headers: occbench.submissions.hdf5_extent); the root group and superblock extension before the file is opened
        # (a file refused here is refused whole: nothing in it, the manifest included, can be read)
        try:
            layout = read_layout(fd)
        except (ExtentUnknown, OSError) as exc:
            raise SubmissionError([*sub.problems, f"{path}: not a readable HDF5 file ({exc})"]) from None
        before_open = object_problems(fd, layout, layout.root_addr, f"{path}:/", max_header_bytes=MAX_HEADER_BYTES)
        if layout.extension_addr is not None:
            before_open += object_problems(fd, layout, layout.extension_addr, f"{path}: superblock extension")
        if before_open:
            raise SubmissionError([*sub.problems, *before_open])
        with h5py.File(path, "r") as fh:
            if sub.manifest is None and MANIFEST_FILE in fh.attrs:
                before = len(sub.problems)
                sub.manifest_where = f"{path}:@{MANIFEST_FILE}"
                sub.manifest = _read_h5_manifest(fh, fd, layout, sub.manifest_where, sub.problems)
                bad_manifest = len(sub.problems) > before
            _walk_h5_group(fh, "", path, fd, layout, sub, names, {"objects": 0}, set())
    except (OSError, RuntimeError, ValueError, KeyError, TypeError) as exc:
        sub.problems.append(f"{path}: not a readable HDF5 file, truncated or corrupt ({str(exc)[:120]})")
        return
    finally:
        os.close(fd)
    for name in sorted(names):
        _add_source(sub, FrameSource(frame_id=name, kind="hdf5", path=path, dataset=name))
    if bad_manifest:
        raise SubmissionError(sub.problems)


def _walk_h5_group(group: Any, prefix: str, path: Path, fd: int, layout: FileLayout, sub: Submission,
                   names: list[str], state: dict[str, int], seen: set[int]) -> bool:
    """List ``group``'s frames into ``names``: only hard links are followed (soft and external links are
    refused by name), each object's header and name storage is bounded (:func:`object_problems`) before
    h5py opens it, and each dataset's storage, type, filters and chunking are checked before any data is
    read (:func:`_h5_dataset_problems`). Frames are ``/<frame>`` or ``/<scene>/<frame>``: a deeper group is
    a problem and is not entered. Returns False once more than :data:`MAX_SUBMISSION_ENTRIES` objects were
    seen (the walk stops)."""
    import h5py

    for name in group:  # names are bounded: this group's name storage was checked before it was opened
        full = f"{prefix}{name}"
        link = group.get(name, getlink=True)
        if not isinstance(link, h5py.HardLink):
            if isinstance(link, h5py.SoftLink):
                sub.problems.append(f"{path}:/{full}: soft link; store the dataset itself (links are not followed)")
            elif isinstance(link, h5py.ExternalLink):
                sub.problems.append(f"{path}:/{full}: external link to another file; a submission may not reach "
                                    "outside itself")
            else:
                sub.problems.append(f"{path}:/{full}: unsupported HDF5 link type")
            _refuse_frame(sub, full)
            continue
        state["objects"] += 1
        if state["objects"] > MAX_SUBMISSION_ENTRIES:
            sub.problems.append(f"{path}: more than {MAX_SUBMISSION_ENTRIES} HDF5 objects; a submission holds "
                                "one dataset per frame")
            return False
        addr = group.id.links.get_info(name.encode()).u
        metadata = object_problems(fd, layout, addr, f"{path}:/{full}")
        if metadata:
            sub.problems.extend(metadata)
            _refuse_frame(sub, full)
            continue
        obj = group[name]
        if isinstance(obj, h5py.Dataset):
            problems = _h5_dataset_problems(obj, f"{path}:/{full}")
            if problems:
                sub.problems.extend(problems)
                _refuse_frame(sub, full)
            else:
                names.append(full)
        elif prefix:
            sub.problems.append(f"{path}:/{full}: nested group; frames are /<frame> or /<scene>/<frame>")
        elif addr in seen:
            sub.problems.append(f"{path}:/{full}: a group linked twice; store each scene once")
        else:
            seen.add(addr)
            if not _walk_h5_group(obj, f"{full}/", path, fd, layout, sub, names, state, seen):
                return False
    return True


def _vlen_manifest_bounded(fd: int, layout: FileLayout, where: str, problems: list[str]) -> bool:
    """Whether a variable-length ``submission.json`` attribute may be read (see hdf5_extent)."""
    try:
        extent = vlen_attribute_extent(fd, layout, MANIFEST_FILE)
        reason = "it is not in the root group's object header (dense or shared attribute storage)"
    except (ExtentUnknown, OSError) as exc:
        extent, reason = None, str(exc)
    if extent is None:
        problems.append(f"{where}: cannot bound this variable-length string before reading it ({reason}); "
                        "store the manifest as a fixed-length string (h5py: "
                        "attrs['submission.json'] = np.bytes_(text))")
        return False
    if extent.length > MAX_MANIFEST_BYTES or extent.collection_size > MAX_MANIFEST_BYTES + MAX_NPY_HEADER:
        problems.append(f"{where}: a manifest is one JSON string of at most {MAX_MANIFEST_BYTES} bytes (this "
                        f"one declares {extent.length} bytes in a heap collection of {extent.collection_size})")
        return False
    return True


def _read_h5_manifest(fh: Any, fd: int, layout: FileLayout, where: str, problems: list[str]) -> dict[str, Any] | None:
    """The ``submission.json`` root attribute: a (fixed or variable length) string of at most
    :data:`MAX_MANIFEST_BYTES`, checked as a manifest file is."""
    import h5py

    try:
        aid = h5py.h5a.open(fh.id, MANIFEST_FILE.encode())
        atype = aid.get_type()
        if (aid.get_storage_size() > MAX_MANIFEST_BYTES or aid.shape not in ((), (1,))
                or atype.get_class() != h5py.h5t.STRING):
            problems.append(f"{where}: a manifest is one JSON string of at most {MAX_MANIFEST_BYTES} bytes")
            return None
        if atype.is_variable_str() and not _vlen_manifest_bounded(fd, layout, where, problems):
            return None
        raw = fh.attrs[MANIFEST_FILE]
    except (OSError, KeyError, TypeError, ValueError) as exc:
        problems.append(f"{where}: cannot read the attribute ({str(exc)[:120]})")
        return None
    if isinstance(raw, np.ndarray) and raw.shape == (1,):
        raw = raw[0]
    if isinstance(raw, bytes | np.bytes_):
        raw = bytes(raw)
    if not isinstance(raw, str | bytes):
        problems.append(f"{where}: a manifest is one JSON string")
        return None
    if len(raw) > MAX_MANIFEST_BYTES:
        problems.append(f"{where}: a manifest is one JSON string of at most {MAX_MANIFEST_BYTES} bytes")
        return None
    try:
        data = loads_json(raw, where, SubmissionError)
    except SubmissionError as exc:
        problems.extend(exc.problems)
        return None
    return _check_manifest(data, where, problems)


#: manifest fields with a fixed type; other fields are free-form
_MANIFEST_TYPES: dict[str, tuple[type, ...]] = {"dataset": (str,), "protocol": (str, list), "split": (str,),
                                                "method": (str,)}


def _read_manifest(path: Path, problems: list[str]) -> dict[str, Any] | None:
    try:
        data = load_json_file(path, SubmissionError, what="manifest", max_bytes=MAX_MANIFEST_BYTES)
    except SubmissionError as exc:
        problems.extend(exc.problems)
        return None
    return _check_manifest(data, str(path), problems)


def _check_manifest(data: Any, where: str, problems: list[str]) -> dict[str, Any] | None:
    """Type-check a manifest; its ``protocol`` may only name registered protocols (by name or id, a comma
    list, a list, or ``all``). It is a declaration, checked against the protocols the person running the
    command chose (:func:`occbench.evaluation.score.resolve_protocols`): the scoring rules never come from the
    submission. A protocol file path is refused here (it is accepted only as ``--protocol`` on the command
    line)."""
    if not isinstance(data, dict):
        problems.append(f"{where}: the manifest must be a JSON object")
        return None
    bad = False
    for key, types in _MANIFEST_TYPES.items():
        if key in data and not isinstance(data[key], types):
            problems.append(f"{where}: field {key!r} must be {' or '.join(t.__name__ for t in types)}")
            bad = True
    if "protocol" in data and not bad:
        problem = _manifest_protocol_problem(data["protocol"])
        if problem is not None:
            problems.append(f"{where}: field 'protocol' {problem}")
            bad = True
    return data if not bad else {k: v for k, v in data.items() if k not in ("protocol",)}


def _manifest_protocol_problem(value: Any) -> str | None:
    from occbench.errors import OccbenchError
    from occbench.protocol import list_protocols, load_protocol

    names = value if isinstance(value, list) else [p.strip() for p in value.split(",") if p.strip()]
    if not names:
        return "names no protocol"
    for name in names:
        if not isinstance(name, str):
            return "must be a protocol name or a list of protocol names"
        if name == "all":
            continue
        try:
            load_protocol(name)  # registered protocols only (no allow_path)
        except OccbenchError:
            shown = printable(name)[:80]
            return (f"names {shown!r}, which is not a registered protocol (known: {', '.join(list_protocols())}); "
                    "a protocol file is accepted only from the command line (--protocol)")
    return None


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
    shown = _brief(shape)
    base = f"shape {shown}, expected {grid}"
    if len(shape) == len(grid) and sorted(shape) == sorted(grid):
        swapped = [i for i in range(len(grid)) if shape[i] != grid[i]]
        if len(swapped) == 2:
            a, b = swapped
            return f"shape {shown} looks like the {name} grid {grid} with axes {a} and {b} swapped"
        return f"shape {shown} looks like the {name} grid {grid} with its axes permuted"
    if len(shape) == len(grid) + 1 and shape[0] == 1 and shape[1:] == grid:
        return f"{base}: drop the leading batch axis of length 1"
    if len(shape) == len(grid) + 1 and shape[1:] == grid:
        return f"{base}: one file per frame, not a batch of {_brief(shape[0])}"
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
    missing = [f for f in expected if f not in present and f not in sub.refused]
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


def frame_id_problem(frame_id: Any) -> str | None:
    """Why :class:`SubmissionWriter` cannot write ``frame_id`` so that :func:`open_submission` reads the same
    id back (None when it can): a string of one or two ``/``-separated parts (``NYU0003_0000``,
    ``scene0000_00/00000``), each of letters, digits, ``_ - .`` not starting with a dot (the reader skips
    dotfiles; ``..`` would leave the folder), no empty part, no absolute path; a scene folder must not end
    in a data suffix (``a.npy/00000`` would be read as a misplaced directory)."""
    if not isinstance(frame_id, str):
        return "must be a string"
    parts = frame_id.split("/")
    if not 1 <= len(parts) <= 2 or not all(_FRAME_PART.match(p) for p in parts):
        return "expected NYU0003_0000 or scene0000_00/00000 (letters, digits, '_', '-', '.'; no leading dot)"
    if len(parts) == 2 and os.path.splitext(parts[0])[1].lower() in ARRAY_SUFFIXES + HDF5_SUFFIXES:
        return f"the scene folder {parts[0]!r} would be read as a misplaced prediction file"
    return None


def _check_frame_id(frame_id: str) -> None:
    problem = frame_id_problem(frame_id)
    if problem is not None:
        raise SubmissionError(f"frame id {printable(repr(frame_id))}: {problem}")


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
