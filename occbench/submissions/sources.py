"""What a submission may hold: file names and suffixes, the bounds on what a file may declare, and
:class:`FrameSource` (where one frame's prediction is stored). Frame ids are read back exactly as written
(:func:`frame_id_problem`), so a writer can check an id before it writes it.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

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


def frame_id_of(rel: str) -> str:
    """The frame a data file's relative name gives (``scene/00000.npy`` -> ``scene/00000``)."""
    stem, suffix = os.path.splitext(rel)
    if suffix.lower() == ".pkl" and stem.startswith(OFFICIAL_PKL_FOLDER + "/"):
        return stem[len(OFFICIAL_PKL_FOLDER) + 1:]
    return stem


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
