"""Fuzzing the submission reader: mutated ``.npy``, ``.npz``, HDF5, pickle and ``submission.json`` files.

Hypothesis flips, overwrites, inserts and truncates bytes of valid one-frame submissions (and edits the
``.npy`` header dict as text) and runs ``occbench validate`` on each through the real CLI. Every outcome
must be either a valid submission (exit 0) or exit 2 with one ``error:`` line per problem, never a
traceback; each example must finish quickly, and the peak RSS of the whole run must stay within 300 MB of
where it started. The examples are derandomized so CI is reproducible; ``OCCBENCH_FUZZ_EXAMPLES=2000
OCCBENCH_FUZZ_RANDOM=1`` explores further.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import resource
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from occbench.cli import cli
from occbench.testing.mocks import MockBenchmark, make_mock_benchmark, mock_dataset_registered
from occbench.submissions.hdf5 import close_hdf5_handles

NYU = (60, 36, 60)
FRAME = "NYU0001_0000"
EXAMPLES = int(os.environ.get("OCCBENCH_FUZZ_EXAMPLES", "120"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=not os.environ.get("OCCBENCH_FUZZ_RANDOM"),
                database=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _prediction() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 12, NYU).astype(np.uint8)


def _npy() -> bytes:
    buf = io.BytesIO()
    np.save(buf, _prediction())
    return buf.getvalue()


def _npz(compressed: bool) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, pred=_prediction())
    return buf.getvalue()


def _h5(tmp: Path, chunked: bool) -> bytes:
    path = tmp / "base.h5"
    with h5py.File(path, "w") as fh:
        if chunked:
            fh.create_dataset(FRAME, data=_prediction(), chunks=(30, 36, 30), compression="gzip", shuffle=True)
        else:
            fh[FRAME] = _prediction()
        fh.attrs["submission.json"] = json.dumps({"method": "fuzz"})
    return path.read_bytes()


def _pkl(protocol: int) -> bytes:
    return pickle.dumps({"y_pred": _prediction().astype(np.uint16), "cam_pose": np.eye(4, dtype=np.float32),
                         "vox_origin": np.zeros(3)}, protocol=protocol)


MANIFEST = json.dumps({"dataset": "mock-nyuv2", "method": "fuzz", "split": "test", "protocol": "mock-nyuv2",
                       "extra": {"a": [1, 2, {"b": None}]}}).encode()

# one valid file per format; (file name inside the submission, bytes); built once per module
FORMATS: dict[str, Callable[[Path], tuple[str, bytes]]] = {
    "npy": lambda tmp: (f"{FRAME}.npy", _npy()),
    "npz": lambda tmp: (f"{FRAME}.npz", _npz(False)),
    "npz-deflate": lambda tmp: (f"{FRAME}.npz", _npz(True)),
    "hdf5": lambda tmp: ("p.h5", _h5(tmp, chunked=False)),
    "hdf5-gzip": lambda tmp: ("p.h5", _h5(tmp, chunked=True)),
    "pkl-2": lambda tmp: (f"{FRAME}.pkl", _pkl(2)),
    "pkl-5": lambda tmp: (f"{FRAME}.pkl", _pkl(5)),
    "submission.json": lambda tmp: ("submission.json", MANIFEST),
}

_where = st.floats(min_value=0.0, max_value=1.0)
_mutation = st.one_of(
    st.tuples(st.just("flip"), _where, st.integers(1, 255)),
    st.tuples(st.just("set"), _where, st.integers(0, 255)),
    st.tuples(st.just("insert"), _where, st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("delete"), _where, st.integers(1, 64)),
    st.tuples(st.just("truncate"), _where, st.just(0)),
    # aimed at the first 256 bytes: .npy headers, zip local headers, the pickle's opening opcodes, HDF5's
    # superblock
    st.tuples(st.just("head"), st.floats(0.0, 1.0), st.integers(0, 255)),
)


def mutate(data: bytes, mutations: list[tuple[str, float, object]]) -> bytes:
    out = bytearray(data)
    for kind, where, value in mutations:
        if not out:
            break
        i = min(int(where * len(out)), len(out) - 1)
        if kind == "flip":
            out[i] ^= int(value)  # type: ignore[call-overload]
        elif kind == "set":
            out[i] = int(value)  # type: ignore[call-overload]
        elif kind == "insert":
            out[i:i] = value  # type: ignore[assignment]
        elif kind == "delete":
            del out[i:i + int(value)]  # type: ignore[call-overload]
        elif kind == "truncate":
            del out[i:]
        else:
            out[min(int(where * 256), len(out) - 1)] = int(value)  # type: ignore[call-overload]
    return bytes(out)


@pytest.fixture(scope="module")
def bases(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[str, bytes]]:
    tmp = tmp_path_factory.mktemp("bases")
    return {name: make(tmp) for name, make in FORMATS.items()}


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[MockBenchmark]:
    mock = make_mock_benchmark(tmp_path_factory.mktemp("gt"), "nyuv2", n_frames=1, seed=5)
    with mock_dataset_registered(mock):
        yield mock


class _Peak:
    """Peak RSS (``ru_maxrss``, KiB) when the module's fuzzing started."""

    start_kib = 0


def _check_outcome(tmp: Path, name: str, data: bytes, *, valid: bool = False) -> None:
    sub = tmp / "sub"
    if sub.exists():
        for path in sorted(sub.rglob("*"), reverse=True):
            path.unlink() if not path.is_dir() else path.rmdir()
    sub.mkdir(exist_ok=True)
    if name == "submission.json":
        (sub / f"{FRAME}.npy").write_bytes(_npy())
    (sub / name).write_bytes(data)
    target = sub / "p.h5" if name == "p.h5" else sub
    t0 = time.perf_counter()
    result = CliRunner().invoke(cli, ["validate", "--pred", str(target), "--dataset", "mock-nyuv2"])
    close_hdf5_handles()
    elapsed = time.perf_counter() - t0
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        f"{type(result.exception).__name__}: {result.exception}"
    assert result.exit_code in (0, 2), (result.exit_code, result.output)
    assert "Traceback" not in result.output
    assert result.exit_code == 0 or not valid, result.output
    if result.exit_code == 2:
        lines = result.stderr.splitlines()
        assert lines and all(line.startswith(("error: ", "warning: ", "note: ")) for line in lines), lines
        assert any(str(sub) in line or "submission.json" in line for line in lines), lines  # names the file
    else:
        assert result.stdout.startswith("ok: "), result.output
    assert elapsed < 10, f"one example took {elapsed:.1f} s"
    grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - _Peak.start_kib) / 1024
    assert grown_mib < 300, f"peak RSS grew by {grown_mib:.0f} MiB while fuzzing"


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_mutated_submissions_never_crash_the_reader(fmt: str, bases: dict[str, tuple[str, bytes]],
                                                    bench: MockBenchmark, tmp_path: Path) -> None:
    name, base = bases[fmt]
    if not _Peak.start_kib:  # before the first check: the growth is measured from the peak of earlier tests
        _Peak.start_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    _check_outcome(tmp_path, name, base, valid=True)

    @FUZZ
    @given(st.lists(_mutation, min_size=1, max_size=4))
    def fuzz(mutations: list[tuple[str, float, object]]) -> None:
        _check_outcome(tmp_path, name, mutate(base, mutations))

    fuzz()


_DESCR = st.sampled_from(["|u1", "<i2", ">i4", "<f4", "|b1", "|O", "|V0", "|V8", "<U3", "|S0", "<c16", "<f16",
                          "[('a', '<i4')]", "('<i4', (2,))", "'", "1", "None"])
_DIM = st.one_of(st.sampled_from([0, 1, 36, 60, -1, 2**31, 2**63, 2**70]), st.integers(-3, 10**12))


@FUZZ
@given(descr=_DESCR, shape=st.lists(_DIM, max_size=6), fortran=st.sampled_from(["False", "True", "1", "None"]),
       body=st.sampled_from([0, 1, 129_600, 129_600 * 2, 259_201]))
def test_npy_header_edits(descr: str, shape: list[int], fortran: str, body: int, bench: MockBenchmark,
                          tmp_path: Path) -> None:
    """Header dicts written as text: any dtype spelling, dimensions negative, huge or overflowing int64."""
    if not _Peak.start_kib:
        _Peak.start_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    dims = "".join(f"{d}, " for d in shape)
    quoted = descr if descr.startswith(("[", "(")) or descr in ("1", "None", "'") else repr(descr)
    text = f"{{'descr': {quoted}, 'fortran_order': {fortran}, 'shape': ({dims}), }}"
    header = text.encode("latin1")
    header += b" " * (-(len(header) + 11) % 64) + b"\n"
    data = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + bytes(body)
    _check_outcome(tmp_path, f"{FRAME}.npy", data)


def test_zip_member_names_and_counts(bench: MockBenchmark, tmp_path: Path) -> None:
    """A few hand-made archives the byte mutations rarely reach: directories, many members, odd names."""
    for members in ([], ["a.npy", "b.npy"], ["dir/", "a.npy"], ["a.txt"], ["\n.npy"], [f"m{i}.npy" for i in range(300)]):
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            for m in members:
                zf.writestr(m, _npy() if m.endswith(".npy") else b"x")
        _check_outcome(tmp_path, f"{FRAME}.npz", buf.getvalue())
