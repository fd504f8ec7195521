"""A hostile corpus: everything a submission or an input file can do to the evaluator, through the real CLI.

Every case is built at test time in a tmp folder (nothing large is written: huge arrays are sparse files or
lying headers) and must end in exit status 2 with one ``error:`` line per problem naming the file, no
traceback, no ``--out`` written and nothing of a file outside the submission quoted. The classes:

* the rules never come from the submission (manifest ``protocol``; protocol files only from the command line,
  marked unregistered; split lists only inside the data root);
* nothing outside the submission is read (HDF5 external storage, virtual datasets, external and soft links;
  symlinks, loops, FIFOs, devices);
* memory is bounded and checked before allocation (``.npy`` headers, ``.npz`` members, HDF5 datasets and
  chunks, pickles, JSON files, result blobs): a subprocess measures the peak RSS against a clean run;
* no traceback for any of them, and the smaller items (``--partial``, control characters, dotfiles, ids the
  writer must refuse).
"""

from __future__ import annotations

import base64
import io
import json
import os
import pickle
import struct
import subprocess
import sys
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner, Result

from occbench.cli import cli
from occbench.errors import SubmissionError, UnsafePickleError
from occbench.testing.mocks import MockBenchmark, make_mock_benchmark, mock_dataset_registered, mock_predictions
from occbench.results import load_result
from occbench.io.safe_pickle import PickleBudget, safe_loads
from occbench.submissions.writer import SubmissionWriter, write_submission
from occbench.submissions.scan import open_submission
from conftest import MockSubmission

NYU = (60, 36, 60)
FRAME = "NYU0001_0000"
PASSWD = "/etc/passwd"


pytestmark = pytest.mark.usefixtures("private_cache")


@pytest.fixture()
def nyu(mock_submission: MockSubmission) -> tuple[MockBenchmark, Path]:
    return mock_submission("nyuv2", n_frames=3, seed=5, method="noisy")


def run(*args: str | Path) -> Result:
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_refused(result: Result, expected: str, *, lines: int | None = None, secret: str | None = None) -> None:
    """Exit 2, ``expected`` in stderr, every stderr line an ``error:``/``warning:`` line, no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert expected in result.stderr, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert errors and all(line.startswith(("error: ", "warning: ", "note: ")) for line in result.stderr.splitlines())
    assert "Traceback" not in result.output and result.stdout == ""
    if lines is not None:
        assert len(errors) == lines, errors
    if secret is not None:
        assert secret not in result.output


def eval_args(bench: MockBenchmark, pred: Path, out: Path, *extra: str | Path) -> list[str | Path]:
    return ["eval", "--pred", pred, "--dataset", bench.name, "--split", "test", "--data-root", bench.root,
            "--out", out, *extra]


def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def npy_header(shape: tuple[int, ...], descr: str = "|u1", version: tuple[int, int] = (1, 0)) -> bytes:
    buf = io.BytesIO()
    header = {"descr": descr, "fortran_order": False, "shape": shape}
    if version == (1, 0):
        np.lib.format.write_array_header_1_0(buf, header)
    else:
        np.lib.format.write_array_header_2_0(buf, header)
    return buf.getvalue()


def passwd_protocol(bench: MockBenchmark, tmp_path: Path, **changes: object) -> Path:
    raw = json.loads(Path(bench.protocol_paths[0]).read_text())
    raw.update(changes)
    path = tmp_path / "copy.json"
    path.write_text(json.dumps(raw))
    return path


# ------------------------------------------------------------------------ 1. rules never come from a submission


@pytest.mark.parametrize("value", ["{evil}", "nope-protocol", 3, ["nyuv2", 7], {"a": 1}, "nyuv2,{evil}"])
def test_manifest_names_only_registered_protocols(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                                  value: object) -> None:
    bench, pred = nyu
    evil = passwd_protocol(bench, tmp_path, miou_classes=[3])
    value = json.loads(json.dumps(value).replace("{evil}", str(evil)))
    (pred / "submission.json").write_text(json.dumps({"dataset": bench.name, "protocol": value}))
    out = tmp_path / "r.json"
    assert_refused(run(*eval_args(bench, pred, out)), "submission.json: field 'protocol'", lines=1)
    assert not out.exists()


def test_hdf5_manifest_attribute_cannot_name_a_protocol_file(nyu: tuple[MockBenchmark, Path],
                                                             tmp_path: Path) -> None:
    bench, _ = nyu
    evil = passwd_protocol(bench, tmp_path, miou_classes=[3])
    h5 = tmp_path / "p.h5"
    with h5py.File(h5, "w") as fh:
        for fid, arr in mock_predictions(bench).items():
            fh[fid] = arr
        fh.attrs["submission.json"] = json.dumps({"dataset": bench.name, "protocol": str(evil)})
    assert_refused(run(*eval_args(bench, h5, tmp_path / "r.json")), "p.h5:@submission.json: field 'protocol'")


def test_dot_named_manifest_is_an_error_not_a_silent_carrier(nyu: tuple[MockBenchmark, Path],
                                                             tmp_path: Path) -> None:
    bench, pred = nyu
    (pred / "submission.json").rename(pred / ".submission.json")
    assert_refused(run(*eval_args(bench, pred, tmp_path / "r.json")), ".submission.json: dot-named file")


def test_protocol_file_naming_etc_passwd_is_refused_without_reading_it(nyu: tuple[MockBenchmark, Path],
                                                                      tmp_path: Path) -> None:
    bench, pred = nyu
    for bad in (PASSWD, "../../../../etc/passwd", "a//b", "x\nroot"):
        raw = json.loads(Path(bench.protocol_paths[0]).read_text())
        raw["splits"]["test"]["frames"]["file"] = bad
        proto = passwd_protocol(bench, tmp_path, splits=raw["splits"])
        result = run(*eval_args(bench, pred, tmp_path / "r.json", "--protocol", proto))
        assert_refused(result, "splits.test.frames.file must be a relative path", lines=1, secret="root:")


@pytest.mark.parametrize("change", [{"splits": []}, {"grid_shape": [60, -36, 60]}, {"classes": "abc"},
                                    {"miou_classes": [99]}, {"name": "a\nb"}, {"splits": {"test": {"frames": 3}}}])
def test_malformed_protocol_file_is_one_line_per_problem(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                                         change: dict[str, object]) -> None:
    bench, pred = nyu
    proto = passwd_protocol(bench, tmp_path, **change)
    assert_refused(run(*eval_args(bench, pred, tmp_path / "r.json", "--protocol", proto)), "copy.json: ")


def test_command_line_protocol_file_is_marked_unregistered_and_kept_off_the_leaderboard(
        nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    from occbench.leaderboard.rows import check_result
    from occbench.leaderboard.entries import parse_meta

    bench, pred = nyu
    proto = passwd_protocol(bench, tmp_path, miou_classes=[3])  # same name and id as the registered one
    out = tmp_path / "r.json"
    result = run(*eval_args(bench, pred, out, "--protocol", proto))
    assert result.exit_code == 0, result.output
    assert "from an UNREGISTERED protocol file" in result.stdout.splitlines()[0]
    saved = load_result(out)
    assert saved["protocol"]["registered"] is False
    plain = tmp_path / "plain.json"
    assert run(*eval_args(bench, pred, plain)).exit_code == 0
    assert "registered" not in load_result(plain)["protocol"]  # registered results stay byte-identical
    meta = parse_meta({"method": "m", "paper": None, "venue": None, "year": None, "code_url": None,
                       "input_modality": "rgb", "pretrained_depth_prior": None, "extra_data": [],
                       "training_data_fraction": 1.0, "protocol": saved["protocol"]["name"],
                       "protocol_verified": True, "dataset": bench.name, "split": "test", "source": "reproduced"},
                      tmp_path / "entry" / "meta.json")
    problems = check_result(saved, meta, "r.json")
    assert any("unregistered protocol file" in p for p in problems), problems
    assert not any("unregistered" in p for p in check_result(load_result(plain), meta, "plain.json"))


def test_merge_refuses_shards_of_an_unregistered_protocol(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    """merge would re-derive the scores under MonoScene's constants, not the file's: it must refuse."""
    bench, pred = nyu
    proto = passwd_protocol(bench, tmp_path, miou_classes=[3])
    shards = []
    for i in range(2):
        out = tmp_path / f"s{i}.json"
        result = run(*eval_args(bench, pred, out, "--protocol", proto, "--shard", f"{i}/2"))
        assert result.exit_code == 0, result.output
        shards.append(str(out))
    merged = tmp_path / "merged.json"
    refused = run("merge", *shards, "--out", str(merged))
    assert refused.exit_code == 2 and "unregistered protocol file" in refused.output, refused.output
    assert not merged.exists()


# --------------------------------------------------------------------- 2. nothing outside the submission is read


def _h5_with(path: Path, make: Callable[[h5py.File, str], None]) -> Path:
    with h5py.File(path, "w") as fh:
        for i in range(1, 4):
            make(fh, f"NYU{i:04d}_0000")
    return path


def _external_storage(fh: h5py.File, name: str) -> None:
    fh.create_dataset(name, shape=NYU, dtype="u1", external=[(PASSWD, 0, h5py.h5f.UNLIMITED)])


def _virtual(tmp: Path) -> Callable[[h5py.File, str], None]:
    source = tmp / "source.h5"
    with h5py.File(source, "w") as fh:
        fh["x"] = np.zeros(NYU, np.uint8)

    def make(fh: h5py.File, name: str) -> None:
        layout = h5py.VirtualLayout(shape=NYU, dtype="u1")
        layout[:] = h5py.VirtualSource(str(source), "x", shape=NYU)
        fh.create_virtual_dataset(name, layout)
    return make


def _external_link(tmp: Path) -> Callable[[h5py.File, str], None]:
    source = tmp / "source2.h5"
    with h5py.File(source, "w") as fh:
        for i in range(1, 4):
            fh[f"NYU{i:04d}_0000"] = np.zeros(NYU, np.uint8)
    return lambda fh, name: fh.__setitem__(name, h5py.ExternalLink(str(source), name))


def _soft_link(fh: h5py.File, name: str) -> None:
    fh[f"real_{name}"] = np.zeros(NYU, np.uint8)
    fh[name] = h5py.SoftLink(f"/real_{name}")


@pytest.mark.parametrize(("case", "expected"), [
    ("external storage", "external raw storage"), ("virtual", "virtual dataset"),
    ("external link", "external link to another file"), ("soft link", "soft link"),
])
def test_hdf5_that_reaches_outside_itself_is_refused_by_dataset(nyu: tuple[MockBenchmark, Path], tmp_path: Path,
                                                                case: str, expected: str) -> None:
    bench, _ = nyu
    make = {"external storage": _external_storage, "virtual": _virtual(tmp_path),
            "external link": _external_link(tmp_path), "soft link": _soft_link}[case]
    h5 = _h5_with(tmp_path / "p.h5", make)
    out = tmp_path / "r.json"
    result = run(*eval_args(bench, h5, out, "--dataset", bench.name))
    assert_refused(result, f"p.h5:/NYU0001_0000: {expected}", secret="root:")
    assert not out.exists()
    # one line per refused frame: no extra "missing frame" lines for them
    assert not any("missing frame" in line for line in result.stderr.splitlines())


def _fifo(d: Path) -> None:
    (d / f"{FRAME}.npy").unlink()
    os.mkfifo(d / f"{FRAME}.npy")


def _loop(d: Path) -> None:
    (d / f"{FRAME}.npy").unlink()
    (d / f"{FRAME}.npy").symlink_to(f"{FRAME}.npy")


def _dir_loop(d: Path) -> None:
    (d / "scene").symlink_to("scene")


def _manifest_out(d: Path) -> None:
    (d / "submission.json").unlink()
    (d / "submission.json").symlink_to(PASSWD)


def _manifest_fifo(d: Path) -> None:
    (d / "submission.json").unlink()
    os.mkfifo(d / "submission.json")


def _device_link(d: Path) -> None:
    (d / f"{FRAME}.npy").unlink()
    (d / f"{FRAME}.npy").symlink_to("/dev/zero")


DIRECTORY_CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "FIFO as a frame": (_fifo, f"{FRAME}.npy: a FIFO (named pipe), not a regular file"),
    "symlink loop": (_loop, f"{FRAME}.npy: a symlink loop"),
    "directory symlink loop": (_dir_loop, "scene: a symlink loop"),
    "manifest symlinked outside": (_manifest_out, "submission.json: symlink pointing outside the submission"),
    "manifest is a FIFO": (_manifest_fifo, "submission.json: a FIFO (named pipe), not a regular file"),
    "frame symlinked to a device": (_device_link, f"{FRAME}.npy: symlink pointing outside the submission"),
}


def _sparse_npy(d: Path) -> None:
    path = d / f"{FRAME}.npy"
    path.write_bytes(npy_header(NYU))
    os.truncate(path, 3 << 30)  # 3 GB of holes after a header that declares the grid


def _huge_declared_npy(d: Path) -> None:
    path = d / f"{FRAME}.npy"
    path.write_bytes(npy_header((1500, 1000, 1000)))
    os.truncate(path, len(npy_header((1500, 1000, 1000))) + 1_500_000_000)  # size matches the header


def _npz_bomb(d: Path) -> None:
    """A member declaring the grid (129,728 bytes and the CRC of a zero grid) whose deflate stream inflates
    to 256 MB of ones: the stream is inflated only up to the declared size and the CRC then fails."""
    (d / f"{FRAME}.npy").unlink()
    header = npy_header(NYU)
    deflate = zlib.compressobj(9, zlib.DEFLATED, -15)
    ones = b"\x01" * (1 << 24)
    body = deflate.compress(header) + b"".join(deflate.compress(ones) for _ in range(16)) + deflate.flush()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("a.npy", header + bytes(np.prod(NYU)))
    data = bytearray(buf.getvalue())
    local_end = 30 + len("a.npy")
    old_csize = struct.unpack_from("<I", data, 18)[0]
    central = data[local_end + old_csize:]
    new = bytearray(data[:local_end]) + body + central
    struct.pack_into("<I", new, 18, len(body))  # local header: compressed size
    cd = local_end + len(body)
    struct.pack_into("<I", new, cd + 20, len(body))  # central directory: compressed size
    end = new.rfind(b"PK\x05\x06")
    struct.pack_into("<I", new, end + 16, cd)  # end record: central directory offset
    (d / f"{FRAME}.npz").write_bytes(bytes(new))


def _clear_for_h5(d: Path) -> None:
    """Empty the submission folder of its .npy frames and manifest, for a case that writes p.h5 there."""
    for f in d.glob("*.npy"):
        f.unlink()
    (d / "submission.json").unlink()


def _h5_big_declared(d: Path) -> None:
    _clear_for_h5(d)
    with h5py.File(d / "p.h5", "w") as fh:
        fh.create_dataset(FRAME, shape=(1000, 1000, 1500), dtype="u1", chunks=(100, 100, 100))


def _h5_deflate_bomb(d: Path) -> None:
    _clear_for_h5(d)
    zeros = bytes(1 << 24)
    deflate = zlib.compressobj(9)
    bomb = b"".join(deflate.compress(zeros) for _ in range(16)) + deflate.flush()  # 256 MB in ~250 kB
    with h5py.File(d / "p.h5", "w") as fh:
        dset = fh.create_dataset(FRAME, shape=NYU, dtype="u1", chunks=NYU, compression="gzip")
        dset[...] = 0
        dset.id.write_direct_chunk((0, 0, 0), bomb, filter_mask=0)


def _h5_huge_manifest(d: Path) -> None:
    """A 10 MB variable-length manifest string: HDF5 would load its whole heap collection (~5x its size in
    resident memory) to read it; its declared length is read from the file's bytes first (bench_hostile.py
    tries 200 MB)."""
    _clear_for_h5(d)
    with h5py.File(d / "p.h5", "w") as fh:
        fh[FRAME] = np.zeros(NYU, np.uint8)
        fh.attrs["submission.json"] = '{"method": "' + "m" * (10 << 20) + '"}'


def _h5_huge_name(d: Path) -> None:
    """A 10 MB group name: HDF5 loads a group's whole name heap to list it (~14x its size resident; bench_hostile.py
    tries 200 MB)."""
    _clear_for_h5(d)
    with h5py.File(d / "p.h5", "w") as fh:
        fh[FRAME] = np.zeros(NYU, np.uint8)
        fh.attrs["submission.json"] = json.dumps({"dataset": "mock-nyuv2"})
        fh.create_group("g" + "n" * (10 << 20))


def _range_pickle(d: Path) -> None:
    (d / f"{FRAME}.npy").unlink()
    # {"y_pred": list(range(10**8))} in 60 bytes
    (d / f"{FRAME}.pkl").write_bytes(b"\x80\x04}\x8c\x06y_pred\x8c\x08builtins\x8c\x04list\x93\x8c\x08builtins"
                                     b"\x8c\x05range\x93J\x00\xe1\xf5\x05\x85R\x85Rs.")


MEMORY_CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "3 GB sparse .npy": (_sparse_npy, "bytes after the array data its header declares"),
    "1.5 GB declared .npy": (_huge_declared_npy, "shape (1500, 1000, 1000), expected (60, 36, 60)"),
    ".npz member inflating to 256 MB": (_npz_bomb, f"{FRAME}.npz: not a readable .npz file"),
    "HDF5 declaring 1.5 GB": (_h5_big_declared, "shape (1000, 1000, 1500), expected (60, 36, 60)"),
    "HDF5 chunk inflating to 256 MB": (_h5_deflate_bomb, "decompression bomb"),
    "HDF5 manifest string of 10 MB": (_h5_huge_manifest, "p.h5:@submission.json: a manifest is one JSON string of "
                                      "at most 1048576 bytes (this one declares 10485774 bytes"),
    "HDF5 group name of 10 MB": (_h5_huge_name, "bytes of link names (local heap), more than the 8388608"),
    "pickle of list(range(10**8))": (_range_pickle, "it tries to build builtins.range"),
}


_RUNNER = """
import contextlib, io, json, os, signal, sys
from pathlib import Path
from occbench.testing.mocks import MockBenchmark, register_mock_dataset
from occbench.cli import main

def status(field):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])

def timeout(*_):
    raise TimeoutError("hang")

signal.signal(signal.SIGALRM, timeout)
outcomes = {}
for name, root, args in json.loads(Path(sys.argv[1]).read_text()):
    meta = json.loads((Path(root) / "mock.json").read_text())
    paths = tuple(sorted(str(p) for p in (Path(root) / "protocols").glob("*.json")))
    register_mock_dataset(MockBenchmark(root=Path(root), name=meta["name"], like=meta["like"],
                                        protocol_paths=paths, frame_ids=meta["frame_ids"]))
    Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current RSS
    before = status("VmRSS")
    err, out = io.StringIO(), io.StringIO()
    signal.alarm(30)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            main(args)
        rc = 0
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    except BaseException as exc:
        rc, err = -1, io.StringIO(f"Traceback: {type(exc).__name__}: {exc}")
    signal.alarm(0)
    outcomes[name] = {"rc": rc, "stderr": err.getvalue(), "stdout": out.getvalue(),
                      "grown_kib": status("VmHWM") - before}
Path(sys.argv[2]).write_text(json.dumps(outcomes))
"""


def _fifo_pred(tmp: Path) -> Path:
    os.mkfifo(tmp / "preds.h5")
    return tmp / "preds.h5"


def _loop_pred(tmp: Path) -> Path:
    (tmp / "loop").symlink_to(tmp / "loop")
    return tmp / "loop"


def _in_pred(make: Callable[[Path], None]) -> Callable[[Path], Path]:
    """A case that corrupts the submission folder ``<case>/pred``; --pred is the folder (or its p.h5)."""
    def build(folder: Path) -> Path:
        make(folder / "pred")
        h5 = folder / "pred" / "p.h5"
        return h5 if h5.exists() else folder / "pred"
    return build


#: case -> (make the submission in the case folder and return the --pred path, expected text); all run in one
#: fresh process with a timeout per case (opening a FIFO for reading would hang), peak RSS measured per case
PROCESS_CASES: dict[str, tuple[Callable[[Path], Path], str]] = {
    **{name: (_in_pred(make), text) for name, (make, text) in DIRECTORY_CASES.items()},
    "--pred /dev/null": (lambda folder: Path("/dev/null"), "/dev/null: a character device"),
    "--pred a FIFO": (_fifo_pred, "preds.h5: a FIFO (named pipe)"),
    "--pred a symlink loop": (_loop_pred, "loop: cannot read the submission (symlink loop"),
    **{name: (_in_pred(make), text) for name, (make, text) in MEMORY_CASES.items()},
}


@pytest.fixture(scope="module")
def process_outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, object]]:
    """Every case of :data:`PROCESS_CASES` plus a clean run, each through ``occbench eval`` in one subprocess
    (``/proc/self/clear_refs`` resets the peak RSS between cases)."""
    base = tmp_path_factory.mktemp("process")
    bench = make_mock_benchmark(base / "gt", "nyuv2", n_frames=3, seed=5)
    preds = mock_predictions(bench)
    plan = []
    names = ["warm-up", "clean", *PROCESS_CASES]  # the warm-up pays for imports and compilation
    for i, name in enumerate(names):
        folder = base / f"case{i}"
        write_submission(folder / "pred", preds, {"dataset": bench.name})
        target = folder / "pred" if name in ("warm-up", "clean") else PROCESS_CASES[name][0](folder)
        plan.append([name, str(bench.root), [str(a) for a in eval_args(bench, target, folder / "r.json")]
                     + ["--dataset", bench.name]])
    (base / "plan.json").write_text(json.dumps(plan))
    (base / "runner.py").write_text(_RUNNER)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1", "OCCBENCH_CACHE": str(base / "cache")}
    proc = subprocess.run([sys.executable, str(base / "runner.py"), str(base / "plan.json"),
                           str(base / "outcomes.json")], capture_output=True, text=True, timeout=600, env=env,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    outcomes: dict[str, dict[str, object]] = json.loads((base / "outcomes.json").read_text())
    for i, name in enumerate(names):
        outcomes[name]["wrote"] = (base / f"case{i}" / "r.json").exists()
    return outcomes


@pytest.mark.parametrize("case", list(PROCESS_CASES))
def test_hostile_inputs_in_a_fresh_process(case: str, process_outcomes: dict[str, dict[str, object]]) -> None:
    """One ``error:`` line per problem naming the file, exit 2, no traceback or hang, nothing of a file outside
    the submission quoted, no output written, and the peak RSS within 100 MB of a clean run (goal: 300 MB)."""
    clean, got = process_outcomes["clean"], process_outcomes[case]
    assert clean["rc"] == 0 and clean["wrote"], clean
    stderr = str(got["stderr"])
    assert got["rc"] == 2, got
    assert PROCESS_CASES[case][1] in stderr, stderr
    assert "Traceback" not in stderr and "root:" not in stderr and got["stdout"] == ""
    assert all(line.startswith("error: ") for line in stderr.splitlines()), stderr
    assert not got["wrote"]
    grown_mib = (int(str(got["grown_kib"])) - int(str(clean["grown_kib"]))) / 1024
    assert grown_mib < 100, f"{case}: peak RSS {grown_mib:.0f} MiB above a clean run"


@pytest.mark.parametrize(("header", "expected"), [
    (npy_header((2**40, 2**40, 2**40)) + bytes(100), "of 1329227995784915872903807060280344576 data bytes"),
    (npy_header((-1, 36, 60)) + bytes(129_600), "negative dimension"),
    (npy_header((1,) * 40), "40 dimensions"),
    (b"\x93NUMPY\x02\x00" + struct.pack("<I", 2**31) + b"{}", "header of 2147483648 bytes"),
    (b"\x93NUMPY\x01\x00\x10\x00{'descr': 1}    \n", "corrupt header"),
    (b"\x93NUMPY\x01\x00\x10\x00" + b"(" * 16, "corrupt header"),
    (npy_header(NYU, descr="|V0") + bytes(16), "is not an integer type"),
    (npy_header((60, 36, 61)) + bytes(60 * 36 * 61), "shape (60, 36, 61), expected (60, 36, 60)"),
    (npy_header((4,) + NYU) + bytes(4 * 129_600), "one file per frame, not a batch of 4"),
])
def test_npy_headers_are_checked_before_the_body(nyu: tuple[MockBenchmark, Path], tmp_path: Path, header: bytes,
                                                  expected: str) -> None:
    bench, pred = nyu
    (pred / f"{FRAME}.npy").write_bytes(header)
    out = tmp_path / "r.json"
    assert_refused(run(*eval_args(bench, pred, out)), expected, lines=1)
    assert not out.exists()


def _raw_npy_header(shape_text: str) -> bytes:
    """A version-2 ``.npy`` header declaring ``shape_text`` as it is (numpy would not write such a shape)."""
    text = "{'descr': '|u1', 'fortran_order': False, 'shape': %s, }" % shape_text
    text += " " * ((64 - (len(text) + 13) % 64) % 64) + "\n"
    return b"\x93NUMPY\x02\x00" + struct.pack("<I", len(text)) + text.encode("latin1")


@pytest.mark.parametrize(("shape", "expected"), [
    (f"({'9' * 4000}, 36, 60)", "truncated or corrupt (100 of " + "2159" + "9" * 36 + "... data bytes)"),
    (f"(-{'9' * 4000}, 36, 60)", "negative dimension in shape (-999999999999999999999999999999999999999..., 36, 60)"),
    # the product has more digits than Python converts to text: this used to end in a traceback
    (f"({'9' * 4000}, {'9' * 4000}, 60)", "(100 of 5999999999999999999999999999999999999999... data bytes)"),
])
def test_huge_declared_dimensions_give_a_short_line(nyu: tuple[MockBenchmark, Path], tmp_path: Path, shape: str,
                                                    expected: str) -> None:
    """A header declaring a 4000-digit dimension gave a 4 KB error line (and two of them a traceback): declared
    numbers are shown cut to 40 characters."""
    bench, pred = nyu
    (pred / f"{FRAME}.npy").write_bytes(_raw_npy_header(shape) + bytes(100))
    res = run(*eval_args(bench, pred, tmp_path / "r.json"))
    assert_refused(res, expected, lines=1)
    assert len(res.stderr) < 300


def test_npz_layout_is_checked(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred = nyu
    (pred / f"{FRAME}.npy").unlink()
    path = pred / f"{FRAME}.npz"
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_BZIP2) as zf:
        zf.writestr("a.npy", npy_bytes(np.zeros(NYU, np.uint8)))
    path.write_bytes(buf.getvalue())
    assert_refused(run(*eval_args(bench, pred, tmp_path / "r.json")), "compression method 12 is not supported")
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("a.npy", npy_header((1500, 1000, 1000)))
    assert_refused(run(*eval_args(bench, pred, tmp_path / "r.json")), "shape (1500, 1000, 1000)")
    with zipfile.ZipFile(path, "w") as zf:
        for i in range(50):
            zf.writestr(f"m{i}.npy", b"")
    assert_refused(run(*eval_args(bench, pred, tmp_path / "r.json")), "it holds 50 (m0, m1")
    os.truncate(path, 64 << 20)  # a sparse 64 MB .npz: refused by its size before anything is read
    assert_refused(run(*eval_args(bench, pred, tmp_path / "r.json")), "more than an .npz of one prediction")


def _s(text: str) -> bytes:
    """SHORT_BINUNICODE ``text``."""
    return b"\x8c" + bytes([len(text)]) + text.encode()


def _global(module: str, name: str) -> bytes:
    return _s(module) + _s(name) + b"\x93"  # STACK_GLOBAL


def _int(n: int) -> bytes:
    return b"J" + struct.pack("<i", n)  # BININT


PREDICTION = PickleBudget.for_prediction(129_600)
PICKLES: dict[str, tuple[bytes, str, PickleBudget]] = {
    "bytearray(n)": (b"\x80\x04" + _global("builtins", "bytearray") + _int(10**9) + b"\x85R.",
                     "builtins.bytearray", PREDICTION),
    "bytes(n)": (b"\x80\x04" + _global("builtins", "bytes") + _int(10**9) + b"\x85R.", "bytes(n) allocates",
                 PREDICTION),
    "ndarray(shape)": (b"\x80\x04" + _global("numpy", "ndarray") + _int(10**5) + _int(10**5) + b"\x86\x85R.",
                       "numpy.ndarray(...) allocates", PREDICTION),
    "_reconstruct(big)": (b"\x80\x04" + _global("numpy.core.multiarray", "_reconstruct") + _global("numpy", "ndarray")
                          + _int(10**5) + _int(10**5) + b"\x86C\x01b\x87R.", "_reconstruct of a non-empty array",
                          PREDICTION),
    "BYTEARRAY8 lying": (b"\x80\x05\x96" + struct.pack("<Q", 1 << 40) + b"ab.", "a bytearray of 1099511627776",
                         PREDICTION),
    "NEWOBJ": (b"\x80\x04" + _global("numpy", "ndarray") + b"K\x01\x85\x81.", "opcode NEWOBJ", PREDICTION),
    "list(str) many times": (b"\x80\x04" + _global("builtins", "list") + b"\x94X" + struct.pack("<I", 1000)
                             + b"a" * 1000 + b"\x94(" + b"h\x00h\x01\x85R" * 5000 + b"l.", "container items in all",
                             PickleBudget()),
    "opcode flood": (b"\x80\x04(" + b"K\x01" * 30_000 + b"l.", "more than 20000 opcodes", PREDICTION),
    "object array": (pickle.dumps(np.array([None, 1], dtype=object), protocol=2), "an object dtype", PREDICTION),
    "dtype V0 widened": (b"\x80\x04" + _global("numpy", "dtype") + _s("V") + b"\x89\x88\x87R(K\x03" + _s("|")
                         + b"NNN" + _int(10**9) + b"K\x01K\x00tb.", "changes the element size", PREDICTION),
}


@pytest.mark.parametrize("case", list(PICKLES))
def test_pickle_budget_refuses_allocation_without_data(case: str) -> None:
    data, expected, budget = PICKLES[case]
    with pytest.raises(UnsafePickleError, match="x.pkl: ") as info:
        safe_loads(data, "x.pkl", budget=budget)
    assert expected in str(info.value) and "\n" not in str(info.value)


def test_prediction_pickle_arrays_larger_than_the_grid_are_refused_before_they_are_built() -> None:
    big = {"y_pred": np.zeros((61, 36, 60), np.uint8)}
    with pytest.raises(UnsafePickleError, match="at most 129600"):
        safe_loads(pickle.dumps(big, protocol=4), "x.pkl", budget=PickleBudget.for_prediction(129_600))
    ok = {"y_pred": np.zeros(NYU, np.uint16), "cam_pose": np.eye(4)}
    for protocol in (2, 3, 4, 5):
        back = safe_loads(pickle.dumps(ok, protocol=protocol), "x.pkl", budget=PickleBudget.for_prediction(129_600))
        assert back["y_pred"].shape == NYU


def _result_file(path: Path, **change: object) -> Path:
    data = json.loads(path.read_text())
    data.update(change)
    out = path.with_name(f"bad-{len(list(path.parent.glob('bad-*')))}.json")
    out.write_text(json.dumps(data))
    return out


@pytest.mark.parametrize("command", ["compare", "report", "merge", "breakdown"])
def test_hostile_result_files_are_one_line(nyu: tuple[MockBenchmark, Path], tmp_path: Path, command: str) -> None:
    bench, pred = nyu
    good = tmp_path / "good.json"
    assert run(*eval_args(bench, pred, good)).exit_code == 0
    bomb = base64.b64encode(zlib.compress(bytes(64 << 20), 9)).decode()
    deep = tmp_path / "deep.json"
    deep.write_text('{"a":' * 100_000 + "1" + "}" * 100_000)
    big = tmp_path / "big.json"
    big.write_bytes(b" ")
    os.truncate(big, 100 << 20)
    nan = tmp_path / "nan.json"
    nan.write_text(good.read_text().replace('"miou": 0.', '"miou": NaN, "x": 0.', 1))
    cases = {
        deep: "nested deeper than 64 levels", big: "more than the 67108864 a result file may have", nan: "NaN",
        _result_file(good, per_frame={"frame_ids": ["a"], "scene_ids": ["a"], "confusion": bomb}): "inflate",
    }
    for path, expected in cases.items():
        args: list[str | Path] = {"compare": ["compare", path, good], "report": ["report", path, good],
                                  "merge": ["merge", path, good, "--out", tmp_path / "m.json"],
                                  "breakdown": ["breakdown", path]}[command]
        result = run(*args)
        if command == "merge" and expected == "inflate":
            expected = ""  # merge refuses the unsharded file first; the point is one line, exit 2
        assert_refused(result, expected)
    assert not (tmp_path / "m.json").exists()


def test_hostile_meta_json_is_one_line(tmp_path: Path) -> None:
    entry = tmp_path / "subs" / "e"
    entry.mkdir(parents=True)
    (entry / "meta.json").write_text("[" * 100_000 + "]" * 100_000)
    assert_refused(run("leaderboard", "render", "--submissions", tmp_path / "subs", "--out", tmp_path / "L.md"),
                   "meta.json: not readable JSON (nested deeper than 64 levels)")
    assert not (tmp_path / "L.md").exists()


# ------------------------------------------------------------------------------------- 4. the smaller items


def test_partial_says_which_predictions_were_not_scored(tmp_path: Path) -> None:
    bench = make_mock_benchmark(tmp_path / "gt", "nyuv2", n_frames=3, expected_frames=5)
    with mock_dataset_registered(bench):
        preds = mock_predictions(bench)
        preds["NYU0999_0000"] = np.zeros(NYU, np.uint8)
        pred = write_submission(tmp_path / "pred", preds, {"dataset": bench.name})
        result = run(*eval_args(bench, pred, tmp_path / "r.json", "--partial"))
    assert result.exit_code == 0, result.output
    assert "1 predicted frame in no test frame list" in result.stderr and "NYU0999_0000" in result.stderr


@pytest.mark.parametrize("layout", ["folders", "hdf5"])
def test_a_submission_over_the_entry_bound_gets_that_one_line_from_every_command(
        nyu: tuple[MockBenchmark, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, layout: str) -> None:
    """The scan stops at the bound: eval said "no prediction files found" (its dataset guess saw no frames),
    or listed every frame as missing; validate named the bound. All of them say the bound, and only that."""
    import occbench.submissions.scan as scan

    bench, pred = nyu
    monkeypatch.setattr(scan, "MAX_SUBMISSION_ENTRIES", 4)
    if layout == "folders":
        for i in range(5):
            (pred / f"extra{i}").mkdir()
        where, what = pred, "more than 4 files and folders"
    else:
        where, what = tmp_path / "sub.h5", "more than 4 HDF5 objects"
        with h5py.File(where, "w") as fh:
            for i in range(5):
                fh[f"NYU{i:04d}_0000"] = np.zeros(NYU, np.uint8)
    with mock_dataset_registered(bench):
        for args in (["eval", "--pred", where, "--split", "test", "--data-root", bench.root],
                     eval_args(bench, where, tmp_path / "r.json"),
                     ["validate", "--pred", where],
                     ["validate", "--pred", where, "--dataset", bench.name, "--split", "test",
                      "--data-root", bench.root]):
            result = run(*args)
            assert_refused(result, f"error: {where}: {what}", lines=1)
    assert not (tmp_path / "r.json").exists()


def test_control_characters_never_start_a_line(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred = nyu
    (pred / "submission.json").write_text(json.dumps({"dataset": bench.name, "method": "x\nerror: injected\x1b[2J"}))
    np.save(pred / "NYU0002_0000\nerror: fake.npy", np.zeros(NYU, np.uint8))
    result = run(*eval_args(bench, pred, tmp_path / "r.json"))
    assert_refused(result, "NYU0002_0000\\x0aerror: fake", lines=1)
    (pred / "NYU0002_0000\nerror: fake.npy").unlink()
    result = run(*eval_args(bench, pred, tmp_path / "r.json"))
    assert result.exit_code == 0
    assert "x\\x0aerror: injected\\x1b[2J" in result.stdout
    assert not any(line.startswith("error: injected") for line in result.output.splitlines())


def test_dotfiles_are_never_skipped_silently(nyu: tuple[MockBenchmark, Path], tmp_path: Path) -> None:
    bench, pred = nyu
    (pred / ".DS_Store").write_bytes(b"x")
    result = run(*eval_args(bench, pred, tmp_path / "r.json"))
    assert result.exit_code == 0 and "warning: " in result.stderr and ".DS_Store" in result.stderr
    (pred / f"{FRAME}.npy").rename(pred / f".{FRAME}.npy")
    assert_refused(run(*eval_args(bench, pred, tmp_path / "r.json")), f".{FRAME}.npy: dot-named file", lines=1)


@pytest.mark.parametrize("frame_id", [".hidden", "scene/.x", "..", "../x", "/abs", "a//b", "", "a/b/c", "a\nb",
                                      "a.npy/00000", "x\x00", "sc ene/1", 7])
def test_writer_refuses_ids_the_reader_would_drop_or_misread(tmp_path: Path, frame_id: object) -> None:
    with pytest.raises(SubmissionError, match="frame id"), SubmissionWriter(tmp_path / "s") as writer:
        writer.add(frame_id, np.zeros(NYU, np.uint8))  # type: ignore[arg-type]
    assert not [p for p in (tmp_path / "s").rglob("*") if p.is_file()]


def test_written_ids_are_read_back_unchanged(tmp_path: Path) -> None:
    ids = ["NYU0003_0000", "scene0000_00/00000", "a.b-c_d", "x.npz", "scene.1/2.h5"]
    write_submission(tmp_path / "s", {f: np.zeros(NYU, np.uint8) for f in ids})
    sub = open_submission(tmp_path / "s")
    assert sub.problems == [] and sub.warnings == [] and sub.frame_ids() == sorted(ids)


@pytest.mark.parametrize(("text", "expected"), [
    (b'{"a": NaN}', "NaN is not a JSON number"), (b'{"a": -Infinity}', "-Infinity is not a JSON number"),
    (b'{"protocol": "a", "protocol": "b"}', "names the same key twice"), (b"1" * 5000, "too many digits"),
    (b'\xff{"a": 1}', "invalid byte at offset 0"), (b'{"a": [1, 2', "line 1 column"),
    (b"[" * 65 + b"]" * 65, "nested deeper than 64 levels"), (b"[" * 10**6, "nested deeper than 64 levels"),
    # Python's parser turns an overflowing literal into inf without calling parse_constant
    (b'{"a": 1e999}', "a number too large for a float"), (b"[-1.5e400]", "a number too large for a float"),
    (b'{"a": ["\\ud800"]}', "lone UTF-16 surrogate"), (b'{"\\udfff": 1}', "lone UTF-16 surrogate"),
])
def test_safe_json_refusals_quote_no_content(text: bytes, expected: str) -> None:
    from occbench.errors import ResultError
    from occbench.io.safe_json import loads_json

    with pytest.raises(ResultError) as info:
        loads_json(text, "f.json", ResultError)
    [line] = info.value.problems
    assert line.startswith("f.json: not valid JSON (") and expected in line
    assert loads_json(b'\xef\xbb\xbf{"a": [1, {"b": null}]}', "f.json", ResultError) == {"a": [1, {"b": None}]}
    assert loads_json(b"[" * 64 + b"]" * 64, "f.json", ResultError) is not None
    assert loads_json(b'["\\ud83d\\ude00", 1e308, 1e-999]', "f.json", ResultError) == ["\U0001f600", 1e308, 0.0]


def test_printable_escapes_only_what_cannot_be_shown() -> None:
    from occbench.errors import printable

    assert printable("scene0000_00/00000.npy: ok é ü 中") == "scene0000_00/00000.npy: ok é ü 中"
    assert printable("a\nb\r\x1b[2J\u2028\u202e\udcff\x00") == "a\\x0ab\\x0d\\x1b[2J\\u2028\\u202e\\udcff\\x00"
