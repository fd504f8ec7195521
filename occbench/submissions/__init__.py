"""Prediction submissions: reading, validating and writing them (the security-critical readers).

A submission is one of:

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
person running the evaluation chose (:mod:`occbench.evaluation.choose`); they never choose anything.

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

Modules, from what a file may declare up to the writer: :mod:`.sources` (names, suffixes, bounds),
:mod:`.declared` (declared dtype and shape), :mod:`.checks` (a loaded array), :mod:`.hdf5_extent` and
:mod:`.hdf5` (HDF5 metadata and datasets), :mod:`.arrays` (one frame's array), :mod:`.manifest`,
:mod:`.submission` (:class:`Submission`, coverage), :mod:`.scan` (:func:`open_submission`), :mod:`.writer`.
"""

from __future__ import annotations

from occbench.submissions.arrays import load_array
from occbench.submissions.checks import check_prediction, normalise_prediction
from occbench.submissions.hdf5 import close_hdf5_handles
from occbench.submissions.scan import open_submission
from occbench.submissions.sources import ARRAY_SUFFIXES, HDF5_SUFFIXES, MANIFEST_FILE, FrameSource, frame_id_problem
from occbench.submissions.submission import Submission, check_coverage
from occbench.submissions.writer import SubmissionWriter, write_submission

__all__ = [
    "ARRAY_SUFFIXES", "HDF5_SUFFIXES", "MANIFEST_FILE", "FrameSource", "Submission", "SubmissionWriter",
    "check_coverage", "check_prediction", "close_hdf5_handles", "frame_id_problem", "load_array",
    "normalise_prediction", "open_submission", "write_submission",
]
