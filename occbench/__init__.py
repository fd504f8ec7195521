"""occbench: the benchmark and evaluator for monocular 3D semantic occupancy (semantic scene completion).

Public API (users and baselines import these names; the subpackages hold the rest, DEVELOPING.md):

* protocols: :func:`load_protocol`, :func:`list_protocols`, :class:`Protocol`, :class:`SplitSpec`
* metric: :func:`confusion_matrix`, :func:`scores_from_confusion`, :class:`SSCConfusion`, :class:`SSCScores`
* data: :func:`open_dataset`, :func:`list_datasets`, :class:`DatasetReader`, :class:`Frame`,
  :func:`data_identity` (what a result records of its data: never a path)
* submissions: :func:`write_submission`, :class:`SubmissionWriter`, :func:`open_submission`
* evaluation: :func:`evaluate`, :func:`validate`
* geometry: :func:`vox2pix`
* results: :func:`load_result`, :func:`write_result`
* pickles: :func:`safe_load` (the restricted unpickler)
* errors: :class:`OccbenchError` and subclasses

``import occbench`` never imports torch, and stays light: the evaluation and submission names are imported on
first use (``import occbench.cli`` for ``occbench --help`` reads no scorer). Nothing inside the package imports
this module (it is the facade).
"""

from __future__ import annotations

from occbench import _moved
from occbench._lazy import exports_on_first_use
from occbench._version import __version__
from occbench.datasets import DatasetReader, Frame, list_datasets, open_dataset
from occbench.errors import (
    DataError,
    OccbenchError,
    ProtocolError,
    ResultError,
    SubmissionError,
    UnsafePickleError,
    UsageError,
)
from occbench.geometry import vox2pix
from occbench.io.safe_pickle import safe_load
from occbench.labels import CLASS_NAMES, N_CLASSES
from occbench.metrics import SSCConfusion, SSCScores, confusion_matrix, scores_from_confusion
from occbench.protocols import Protocol, SplitSpec, list_protocols, load_protocol
from occbench.results import load_result, write_result

# the old module paths of occbench 0.1 (occbench.submission, occbench.evaluate, ...) forward to their new homes
_moved.install()

#: public names imported on first use: the scorer and the submission reader and writer
__getattr__ = exports_on_first_use(__name__, {
    "data_identity": "occbench.synth",
    "evaluate": "occbench.evaluation.score",
    "validate": "occbench.evaluation.validate",
    "open_submission": "occbench.submissions.scan",
    "SubmissionWriter": "occbench.submissions.writer",
    "write_submission": "occbench.submissions.writer",
})


__all__ = [
    "CLASS_NAMES", "N_CLASSES", "DataError", "DatasetReader", "Frame", "OccbenchError", "Protocol",
    "ProtocolError", "ResultError", "SSCConfusion", "SSCScores", "SplitSpec", "SubmissionError",
    "SubmissionWriter", "UnsafePickleError", "UsageError", "__version__", "confusion_matrix", "data_identity",
    "evaluate", "list_datasets", "list_protocols", "load_protocol", "load_result", "open_dataset",
    "open_submission", "safe_load", "scores_from_confusion", "validate", "vox2pix", "write_result", "write_submission",
]
