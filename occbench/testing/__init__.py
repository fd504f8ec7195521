"""A public testing API: tiny mock ground-truth datasets and submissions that build in seconds, for the tests of
occbench and of code built on it (third-party baselines, readers, evaluators)::

    from occbench.testing import make_mock_benchmark, mock_dataset_registered, mock_predictions
    from occbench import evaluate, write_submission

    bench = make_mock_benchmark(tmp / "gt", "occscannet", n_frames=8)
    with mock_dataset_registered(bench):          # the mock dataset and its protocols, for this block only
        write_submission(tmp / "pred", mock_predictions(bench))
        [result] = evaluate(tmp / "pred", split="val", dataset=bench.name, data_root=bench.root)

See :mod:`occbench.testing.mocks` for the layout of a mock root.
"""

from __future__ import annotations

from occbench.testing.mocks import (
    IMITATED_PROTOCOLS,
    STORED_GRID,
    MockBenchmark,
    MockReader,
    make_mock_benchmark,
    mock_dataset_registered,
    mock_frame_ids,
    mock_predictions,
    mock_target,
    register_mock_dataset,
)

__all__ = [
    "IMITATED_PROTOCOLS", "STORED_GRID", "MockBenchmark", "MockReader", "make_mock_benchmark",
    "mock_dataset_registered", "mock_frame_ids", "mock_predictions", "mock_target", "register_mock_dataset",
]
