"""Readers of one frame's array: ``.npy`` (parsed by hand, ``allow_pickle=False`` semantics), ``.npz`` (one
member, through a size-bounded stream), the official ``.pkl`` (the restricted unpickler with a budget sized to
the grid) and HDF5 datasets (:mod:`occbench.submissions.hdf5`). Each checks what the file declares
(:mod:`occbench.submissions.declared`) before it reads the body, so no file makes the evaluator allocate more
than a grid's worth of memory.
"""

from __future__ import annotations

import os

import numpy as np

from occbench.errors import SubmissionError, UnsafePickleError, printable
from occbench.io.safe_io import open_regular, read_fd
from occbench.io.safe_pickle import PickleBudget, safe_loads
from occbench.submissions.declared import (
    body_limit,
    brief,
    checked_layout,
    element_count,
    element_type_problem,
    grid_voxels,
)
from occbench.submissions.hdf5 import load_hdf5_dataset
from occbench.submissions.sources import MAX_ITEMSIZE, MAX_NDIM, MAX_NPY_HEADER, NPZ_OVERHEAD, FrameSource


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
        return load_hdf5_dataset(source, grid)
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
        raise SubmissionError(f"{corrupt} (negative dimension in shape {brief(shape)})")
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


def _array_from(data: bytes | bytearray | memoryview, offset: int, dtype: np.dtype, shape: tuple[int, ...],
                fortran: bool) -> np.ndarray:
    arr = np.frombuffer(data, dtype=dtype, count=element_count(shape), offset=offset)
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)


def _load_npy(fd: int, size: int, where: str, grid: tuple[int, ...] | None) -> np.ndarray:
    """A ``.npy`` read as ``np.load(allow_pickle=False)`` reads it: one read of the whole file when it is no
    larger than a grid can need, else only its header (then refused by its declared shape and size)."""
    cap = MAX_NPY_HEADER + 16 + body_limit(grid)
    data = read_fd(fd, size, where, SubmissionError, ".npy file") if size <= cap else \
        os.read(fd, MAX_NPY_HEADER + 16)
    header, offset = _split_npy_header(data, where)
    dtype, shape, fortran = _parse_npy_header(header, where)
    if element_type_problem(dtype) is None:
        nbytes = element_count(shape) * dtype.itemsize
        if size - offset < nbytes:
            raise SubmissionError(f"{where}: not a readable .npy file, truncated or corrupt ({size - offset} of "
                                  f"{brief(nbytes)} data bytes)")
        if size - offset > nbytes:
            raise SubmissionError(f"{where}: not a readable .npy file, corrupt ({size - offset - nbytes} bytes "
                                  "after the array data its header declares)")
    nbytes = checked_layout(dtype, shape, grid, where)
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

    cap = NPZ_OVERHEAD + body_limit(grid)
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
            limited = info.file_size > MAX_NPY_HEADER + 16 + body_limit(grid)
            with zf.open(info) as stream:
                prefix = stream.read(min(info.file_size, MAX_NPY_HEADER + 16))
                header, offset = _split_npy_header(prefix, where, ".npz file")
                dtype, shape, fortran = _parse_npy_header(header, where, ".npz file")
                nbytes = checked_layout(dtype, shape, grid, where)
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
    budget = PickleBudget.for_prediction(grid_voxels(grid), MAX_ITEMSIZE)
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
