"""occbench: the benchmark and evaluator for monocular 3D semantic occupancy (semantic scene completion).

Public API (baselines and users import only these names):

* protocols: :func:`load_protocol`, :func:`list_protocols`, :class:`Protocol`
* metric: :func:`confusion_matrix`, :func:`scores_from_confusion`, :class:`SSCConfusion`, :class:`SSCScores`
* data: :func:`open_dataset`, :func:`list_datasets`, :class:`DatasetReader`, :class:`Frame`
* geometry: :func:`vox2pix`
* results: :func:`load_result`, :func:`write_result`
* errors: :class:`OccbenchError` and subclasses

``import occbench`` never imports torch.
"""

from __future__ import annotations

__version__ = "0.1.0"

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
from occbench.labels import CLASS_NAMES, N_CLASSES
from occbench.metrics import SSCConfusion, SSCScores, confusion_matrix, scores_from_confusion
from occbench.protocols import Protocol
from occbench.protocols import list_protocols, load_protocol
from occbench.results import load_result, write_result
from occbench.io.safe_pickle import safe_load

__all__ = [
    "CLASS_NAMES", "N_CLASSES", "DataError", "DatasetReader", "Frame", "OccbenchError", "Protocol",
    "ProtocolError", "ResultError", "SSCConfusion", "SSCScores", "SubmissionError", "UnsafePickleError",
    "UsageError", "__version__", "confusion_matrix", "list_datasets", "list_protocols", "load_protocol",
    "load_result", "open_dataset", "safe_load", "scores_from_confusion", "vox2pix", "write_result",
]
