"""occbench.io.safe_pickle: hostile pickles are refused before anything runs; numpy data loads under protocols 2-5.

Also through the dataset readers (NYUv2 preprocessed pickles, Occ-ScanNet frame pickles) and through
``occbench eval`` on an official-output-style ``.pkl``.
"""

from __future__ import annotations

import builtins
import os
import pickle
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from datasets_fixtures import occscannet_record, random_occ_target, random_raw_labels, write_nyu_raw_frame
from occbench.datasets.nyuv2 import NYUv2Reader
from occbench.datasets.occscannet import OccScanNetReader
from occbench.errors import DataError, UnsafePickleError
from occbench.protocols import SplitSpec
from occbench.io.safe_pickle import safe_load, safe_loads

PROTOCOLS = [2, 3, 4, 5]


class _SystemPayload:
    def __init__(self, sentinel: Path) -> None:
        self.sentinel = sentinel

    def __reduce__(self):  # noqa: ANN204 - the attack under test
        return (os.system, (f"touch {self.sentinel}",))


class _OpenPayload:
    def __init__(self, sentinel: Path) -> None:
        self.sentinel = sentinel

    def __reduce__(self):  # noqa: ANN204
        return (builtins.open, (str(self.sentinel), "w"))


class _CustomClass:
    """A plain user class: building it would run its module's code; refused."""

    def __init__(self) -> None:
        self.x = 1


def _hand_written(sentinel: Path) -> dict[str, bytes]:
    """Protocol-0 pickles spelling the globals by hand (module names exactly as an attacker would)."""
    cmd = f"touch {sentinel}".encode()
    return {
        "os.system": b"cos\nsystem\n(S'" + cmd + b"'\ntR.",
        "posix.system": b"cposix\nsystem\n(S'" + cmd + b"'\ntR.",
        "builtins.open": b"cbuiltins\nopen\n(S'" + str(sentinel).encode() + b"'\nS'w'\ntR.",
        "builtins.eval": b"cbuiltins\neval\n(S'open(" + repr(str(sentinel)).encode() + b", \"w\")'\ntR.",
        "builtins.exec": b"cbuiltins\nexec\n(S'import os'\ntR.",
        # Python-2 spelling: mapped to builtins.eval as pickle's fix_imports does, then refused
        "__builtin__.eval": b"c__builtin__\neval\n(S'open(" + repr(str(sentinel)).encode() + b", \"w\")'\ntR.",
        "builtins.getattr": b"cbuiltins\ngetattr\n(cbuiltins\nstr\nS'join'\ntR.",
        "subprocess.call": b"csubprocess\ncall\n((S'touch'\nS'" + str(sentinel).encode() + b"'\nltR.",
        "numpy.save": b"cnumpy\nsave\n(S'" + str(sentinel).encode() + b"'\nI1\ntR.",
    }


@pytest.mark.parametrize("name", list(_hand_written(Path("x"))))
def test_hand_written_payloads_refused(tmp_path: Path, name: str) -> None:
    sentinel = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(_hand_written(sentinel)[name])
    with pytest.raises(UnsafePickleError) as info:
        safe_load(path)
    message = str(info.value)
    assert str(path) in message and "refused" in message and "\n" not in message
    assert not sentinel.exists()


@pytest.mark.parametrize("protocol", PROTOCOLS)
@pytest.mark.parametrize("payload", [_SystemPayload, _OpenPayload])
def test_reduce_payloads_refused(tmp_path: Path, protocol: int, payload: type) -> None:
    sentinel = tmp_path / "pwned"
    data = pickle.dumps({"y_pred": np.zeros(3, np.uint16), "x": payload(sentinel)}, protocol=protocol)
    path = tmp_path / "evil.pkl"
    path.write_bytes(data)
    with pytest.raises(UnsafePickleError, match="evil.pkl"):
        safe_load(path)
    assert not sentinel.exists()
    # sanity: the payload is real (plain pickle would have created the file)
    if payload is _OpenPayload:
        pickle.loads(data)["x"].close()
        assert sentinel.exists()


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_custom_class_refused(tmp_path: Path, protocol: int) -> None:
    with pytest.raises(UnsafePickleError, match="_CustomClass"):
        safe_loads(pickle.dumps(_CustomClass(), protocol=protocol), "custom.pkl")


DTYPES = ["bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64",
          "float16", "float32", "float64", "complex64", "complex128", ">i4", "<f8"]


@pytest.mark.parametrize("protocol", PROTOCOLS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_numpy_arrays_load(protocol: int, dtype: str) -> None:
    rng = np.random.default_rng(0)
    arr = (rng.random((4, 5, 3)) * 100).astype(dtype)
    obj = {"c": arr, "f": np.asfortranarray(arr), "t": arr.transpose(2, 0, 1), "s": arr[::2, 1:, ::-1],
           "scalar": arr.reshape(-1)[0], "zero_d": np.array(arr.reshape(-1)[1]), "empty": arr[:0]}
    data = pickle.dumps(obj, protocol=protocol)
    back = safe_loads(data, "ok.pkl")
    plain = pickle.loads(data)  # our own trusted bytes: the reference result
    for key, value in obj.items():
        # numpy itself may store non-native byte order as native under old protocols: compare with plain pickle
        assert np.asarray(back[key]).dtype == np.asarray(plain[key]).dtype
        assert np.asarray(back[key]).dtype.newbyteorder("=") == np.asarray(value).dtype.newbyteorder("=")
        assert type(back[key]) is type(plain[key])
        np.testing.assert_array_equal(back[key], value)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_plain_containers_load(protocol: int) -> None:
    obj = {"name": "NYU0001_0000", "list": [1, 2.5, None, True], "tuple": (1, "a"), "set": {1, 2},
           "frozen": frozenset({3}), "bytes": b"\x00\xff", "od": OrderedDict(a=1), "complex": 1 + 2j,
           "nested": {"a": [np.arange(3, dtype=np.uint8)]}, "big": 2**70}
    back = safe_loads(pickle.dumps(obj, protocol=protocol), "ok.pkl")
    assert back["name"] == obj["name"] and back["set"] == obj["set"] and back["od"] == obj["od"]
    assert back["bytes"] == obj["bytes"] and back["big"] == obj["big"] and back["complex"] == obj["complex"]
    np.testing.assert_array_equal(back["nested"]["a"][0], np.arange(3))


def test_corrupt_and_empty(tmp_path: Path) -> None:
    empty = tmp_path / "empty.pkl"
    empty.write_bytes(b"")
    with pytest.raises(UnsafePickleError, match="empty.pkl: empty file"):
        safe_load(empty)
    trunc = tmp_path / "trunc.pkl"
    trunc.write_bytes(pickle.dumps({"a": np.zeros(100)}, protocol=4)[:50])
    with pytest.raises(UnsafePickleError, match="trunc.pkl: not a readable pickle"):
        safe_load(trunc)
    with pytest.raises(UnsafePickleError, match="missing.pkl: cannot read"):
        safe_load(tmp_path / "missing.pkl")
    assert issubclass(UnsafePickleError, DataError)


# ----------------------------------------------------------------------------------- through the readers
def test_nyuv2_reader_refuses_payload(tmp_path: Path) -> None:
    sentinel = tmp_path / "pwned"
    pkl = tmp_path / "base" / "NYUtest" / "NYU0001_0000.pkl"
    pkl.parent.mkdir(parents=True)
    pkl.write_bytes(pickle.dumps({"target_1_4": _SystemPayload(sentinel)}, protocol=4))
    reader = NYUv2Reader(tmp_path)
    assert reader.frame_ids(SplitSpec("test", {"kind": "directory", "dir": "NYUtest"}, None)) == ["NYU0001_0000"]
    with pytest.raises(UnsafePickleError, match="NYU0001_0000.pkl"):
        reader.load_target("NYU0001_0000")
    assert not sentinel.exists()


def test_occscannet_reader_refuses_payload(tmp_path: Path) -> None:
    sentinel = tmp_path / "pwned"
    record = occscannet_record(random_occ_target(0))
    record["img"] = _OpenPayload(sentinel)
    pkl = tmp_path / "gathered_data" / "scene0000_00" / "00000.pkl"
    pkl.parent.mkdir(parents=True)
    pkl.write_bytes(pickle.dumps(record, protocol=5))
    with pytest.raises(UnsafePickleError, match="gathered_data/scene0000_00/00000.pkl"):
        OccScanNetReader(tmp_path).load_frame("scene0000_00/00000")
    assert not sentinel.exists()


def test_eval_refuses_official_output_payload(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from occbench.cli import cli

    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "cache"))

    if "eval" not in cli.commands:
        pytest.skip("occbench eval not available")
    root = tmp_path / "nyu"
    write_nyu_raw_frame(root, "NYUtest", "NYU0002_0000", random_raw_labels(1), color=False)
    sentinel = tmp_path / "pwned"
    pred_dir = tmp_path / "pred" / "NYU"
    pred_dir.mkdir(parents=True)
    official = {"y_pred": np.zeros((60, 36, 60), np.uint16), "target": np.zeros((60, 36, 60), np.uint16),
                "cam_pose": np.eye(4, dtype=np.float32), "vox_origin": _SystemPayload(sentinel)}
    (pred_dir / "NYU0002_0000.pkl").write_bytes(pickle.dumps(official, protocol=4))
    result = CliRunner().invoke(cli, ["eval", "--pred", str(tmp_path / "pred"), "--split", "test",
                                      "--dataset", "nyuv2", "--data-root", str(root), "--partial"])
    assert result.exit_code == 2, result.output
    assert "NYU0002_0000.pkl" in result.output and "refused" in result.output
    assert "Traceback" not in result.output
    assert not sentinel.exists()
