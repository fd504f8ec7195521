"""HDF5 prediction datasets: the layout checks before any data is read (no external or virtual storage,
supported filters and order, bounded chunks; :func:`hdf5_dataset_problems`), deflate chunks inflated with a bound
first (HDF5's own filter would grow its buffer without limit), and one read-only handle per file.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from occbench.errors import SubmissionError
from occbench.io.safe_io import require_regular
from occbench.submissions.declared import checked_layout
from occbench.submissions.sources import MAX_H5_CHUNKS, MAX_ITEMSIZE, FrameSource

#: open HDF5 submissions, one read-only handle per file (re-opening per frame costs ~1 ms), and its lock
_H5_HANDLES: dict[Path, Any] = {}
_H5_LOCK = threading.Lock()

#: HDF5 filters a submission may use: deflate (gzip), shuffle, fletcher32, nbit, scaleoffset. Their output
#: is bounded by the chunk, except deflate, whose chunks are inflated here with a bound first (HDF5's own
#: filter grows its buffer without limit: a 0.5 MB chunk inflates to 0.5 GB). lzf, szip and plugin filters
#: are refused (plugins would load a shared library found on HDF5_PLUGIN_PATH).
_H5_FILTERS: dict[int, str] = {1: "deflate", 2: "shuffle", 3: "fletcher32", 5: "nbit", 6: "scaleoffset"}


def hdf5_dataset_problems(dset: Any, where: str) -> list[str]:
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


def load_hdf5_dataset(source: FrameSource, grid: tuple[int, ...] | None) -> np.ndarray:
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
            problems = hdf5_dataset_problems(dset, where)
            if problems:
                raise SubmissionError(problems)
            nbytes = checked_layout(dset.dtype, tuple(dset.shape), grid, where)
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
