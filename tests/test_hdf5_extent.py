"""The size of a variable-length ``submission.json`` attribute is read from the file's bytes before HDF5
reads it (occbench.submissions.hdf5_extent), and the evaluator refuses what it cannot bound."""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from occbench.cli import cli
from occbench.submissions.hdf5_extent import (ExtentUnknown, FileLayout, VlenExtent, object_problems, read_layout,
                                  root_vlen_attribute_extent)
from occbench.testing.mocks import MockBenchmark, make_mock_benchmark, mock_dataset_registered, mock_predictions

NAME = "submission.json"


def extent(path: Path, name: str = NAME) -> VlenExtent | None:
    with h5py.File(path, "r") as fh:
        sizeof_addr, sizeof_size = fh.id.get_create_plist().get_sizes()
        return root_vlen_attribute_extent(path, name, userblock=fh.userblock_size,
                                          root_addr=h5py.h5o.get_info(fh.id).addr,
                                          sizeof_addr=sizeof_addr, sizeof_size=sizeof_size)


def write(path: Path, manifest: str, *, libver: str = "earliest", userblock: int = 0, before: int = 0,
          after: int = 0) -> Path:
    with h5py.File(path, "w", libver=libver, userblock_size=userblock) as fh:
        for i in range(before):
            fh.attrs[f"a{i}"] = "v" * 100
        fh.create_dataset("x", data=np.zeros((4, 4), np.uint8))
        fh.attrs[NAME] = manifest
        for i in range(after):
            fh.attrs[f"b{i}"] = np.arange(50)
    return path


# at most 8 attributes in a version-2 ("latest") header: more move to dense storage (tested below)
@pytest.mark.parametrize(("libver", "before", "after"), [("earliest", 0, 0), ("earliest", 3, 3),
                                                         ("earliest", 40, 40), ("latest", 0, 0), ("latest", 3, 3)])
@pytest.mark.parametrize("userblock", [0, 512])
def test_length_is_the_strings_byte_count(tmp_path: Path, libver: str, userblock: int, before: int,
                                         after: int) -> None:
    text = json.dumps({"dataset": "nyuv2", "method": "é" * 37})
    got = extent(write(tmp_path / "f.h5", text, libver=libver, userblock=userblock, before=before, after=after))
    assert got is not None and got.length == len(text.encode())
    assert got.length <= got.collection_size <= 4096 + 64  # one small heap collection


@pytest.mark.parametrize(("libver", "count", "size"), [("earliest", 80, 120), ("latest", 7, 3000)])
def test_continuation_blocks_are_followed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, libver: str, count: int,
                                          size: int) -> None:
    # attributes that do not fit the first header block, each followed by a dataset so that the block cannot
    # grow in place: HDF5 adds continuation blocks (v1: raw, v2: OCHK); the manifest, added last, is in one
    path = tmp_path / "f.h5"
    with h5py.File(path, "w", libver=libver) as fh:
        for i in range(count):
            fh.attrs[f"z{i}"] = np.bytes_(b"w" * size)
            fh.create_dataset(f"d{i}", data=np.arange(1000))
        fh.attrs[NAME] = '{"a": 1}'
    assert libver == "earliest" or path.read_bytes().count(b"OCHK") > 1
    assert extent(path) == VlenExtent(8, 4096)
    monkeypatch.setattr("occbench.submissions.hdf5_extent.MAX_CONTINUATIONS", 0)
    with pytest.raises(ExtentUnknown, match="too many continuation blocks"):
        extent(path)


def test_dense_attribute_storage_is_not_found_in_the_header(tmp_path: Path) -> None:
    # more than 8 attributes in a version-2 header move to a fractal heap, which this walk does not read
    assert extent(write(tmp_path / "f.h5", '{"a": 1}', libver="latest", before=6, after=6)) is None


def test_large_manifest_is_measured_not_read(tmp_path: Path) -> None:
    got = extent(write(tmp_path / "f.h5", "x" * (3 << 20)))
    assert got is not None and got.length == 3 << 20 and got.collection_size >= 3 << 20


def _patched(path: Path, old: bytes, new: bytes) -> None:
    data = path.read_bytes()
    assert data.count(old) == 1
    path.write_bytes(data.replace(old, new))


def test_crafted_length_and_collection_size_are_what_is_reported(tmp_path: Path) -> None:
    text = '{"method": "m"}'
    path = write(tmp_path / "f.h5", text)
    data = path.read_bytes()
    gcol = data.index(b"GCOL")
    # the datum: 4-byte length, 8-byte collection address, 4-byte object index
    _patched(path, struct.pack("<IQ", len(text), gcol), struct.pack("<IQ", 2**31, gcol))
    assert extent(path).length == 2**31  # type: ignore[union-attr]
    _patched(path, data[gcol:gcol + 16], b"GCOL\x01\0\0\0" + struct.pack("<Q", 2**40))
    assert extent(path).collection_size == 2**40  # type: ignore[union-attr]
    _patched(path, b"GCOL\x01", b"XCOL\x01")
    with pytest.raises(ExtentUnknown, match="global heap collection"):
        extent(path)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2047), st.integers(0, 255)), min_size=1, max_size=8))
def test_mutated_headers_end_in_a_bound_or_extent_unknown(tmp_path_factory: pytest.TempPathFactory,
                                                          edits: list[tuple[int, int]]) -> None:
    base = tmp_path_factory.mktemp("fuzz")
    path = write(base / "f.h5", '{"dataset": "nyuv2"}', after=5)
    clean = path.read_bytes()
    with h5py.File(path, "r") as fh:
        sizes = fh.id.get_create_plist().get_sizes()
        root = h5py.h5o.get_info(fh.id).addr
    data = bytearray(clean)
    for at, value in edits:
        data[at % len(data)] = value
    path.write_bytes(bytes(data))
    try:
        got = root_vlen_attribute_extent(path, NAME, userblock=0, root_addr=root, sizeof_addr=sizes[0],
                                         sizeof_size=sizes[1])
    except ExtentUnknown:
        return
    assert got is None or (got.length >= 0 and got.collection_size >= 0)


# ------------------------------------------------------------------------------------------ through the CLI


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[MockBenchmark]:
    with mock_dataset_registered(make_mock_benchmark(tmp_path_factory.mktemp("gt"), "nyuv2", n_frames=3,
                                                     seed=7)) as registered:
        yield registered


def _h5_submission(bench: MockBenchmark, path: Path, manifest: object, **write_options: object) -> Path:
    libver = str(write_options.get("libver", "earliest"))
    with h5py.File(path, "w", libver=libver) as fh:
        for i in range(int(str(write_options.get("attributes", 0)))):
            fh.attrs[f"note{i}"] = "x"
        for fid, arr in mock_predictions(bench).items():
            fh[fid] = arr
        fh.attrs[NAME] = manifest
    return path


def _eval(bench: MockBenchmark, pred: Path, out: Path) -> object:
    return CliRunner().invoke(cli, ["eval", "--pred", str(pred), "--dataset", bench.name, "--split", "test",
                                    "--data-root",
                                    str(bench.root), "--out", str(out)])


def test_a_manifest_over_the_bound_is_refused_with_its_declared_size(bench: MockBenchmark,
                                                                     tmp_path: Path) -> None:
    text = json.dumps({"dataset": bench.name, "pad": "x" * (2 << 20)})
    res = _eval(bench, _h5_submission(bench, tmp_path / "p.h5", text), tmp_path / "r.json")
    assert res.exit_code == 2, res.output  # type: ignore[attr-defined]
    assert f"p.h5:@submission.json: a manifest is one JSON string of at most 1048576 bytes (this one declares " \
           f"{len(text)} bytes" in res.stderr  # type: ignore[attr-defined]
    assert not (tmp_path / "r.json").exists()


def test_dense_storage_is_refused_unless_fixed_length(bench: MockBenchmark, tmp_path: Path) -> None:
    text = json.dumps({"dataset": bench.name})
    res = _eval(bench, _h5_submission(bench, tmp_path / "p.h5", text, libver="latest", attributes=12),
                tmp_path / "r.json")
    assert res.exit_code == 2  # type: ignore[attr-defined]
    assert "cannot bound this variable-length string before reading it" in res.stderr  # type: ignore[attr-defined]
    assert "np.bytes_(text)" in res.stderr  # type: ignore[attr-defined]
    # the fix the message names works, and a small variable-length manifest in a plain file is read
    fixed = _h5_submission(bench, tmp_path / "q.h5", np.bytes_(text.encode()), libver="latest", attributes=12)
    assert _eval(bench, fixed, tmp_path / "q.json").exit_code == 0  # type: ignore[attr-defined]
    plain = _h5_submission(bench, tmp_path / "s.h5", text)
    assert _eval(bench, plain, tmp_path / "s.json").exit_code == 0  # type: ignore[attr-defined]


# ------------------------------------------------------------------- every object's metadata, before HDF5 loads it


def _layout_and_problems(path: Path, addr: int | None = None) -> tuple[FileLayout, list[str]]:
    fd = os.open(path, os.O_RDONLY)
    try:
        layout = read_layout(fd)
        return layout, object_problems(fd, layout, layout.root_addr if addr is None else addr, "where")
    finally:
        os.close(fd)


@pytest.mark.parametrize("libver", ["earliest", "v108", "v110", "latest"])
@pytest.mark.parametrize("userblock", [0, 1024])
def test_superblock_gives_the_root_that_h5py_opens(tmp_path: Path, libver: str, userblock: int) -> None:
    path = tmp_path / "f.h5"
    with h5py.File(path, "w", libver=libver, userblock_size=userblock) as fh:
        for scene in range(12):  # more than 8 links: dense storage in the newer formats
            group = fh.create_group(f"scene{scene:04d}_00")
            for frame in range(3):
                group[f"{frame:05d}"] = np.zeros((6, 6, 4), np.uint8)
    layout, problems = _layout_and_problems(path)
    with h5py.File(path, "r") as fh:
        assert layout.root_addr == h5py.h5o.get_info(fh.id).addr
        assert (layout.sizeof_addr, layout.sizeof_size) == fh.id.get_create_plist().get_sizes()
        assert layout.base == userblock
        scene = fh.id.links.get_info(b"scene0003_00").u
    assert problems == []
    assert _layout_and_problems(path, scene)[1] == []


@pytest.mark.parametrize("libver", ["earliest", "latest"])
def test_an_oversized_group_name_is_found_in_either_name_storage(tmp_path: Path, libver: str) -> None:
    path = tmp_path / "f.h5"
    with h5py.File(path, "w", libver=libver) as fh:
        for i in range(10):
            fh[f"d{i}"] = np.zeros(3, np.uint8)
        fh.create_group("g" + "n" * (9 << 20))
    problems = _layout_and_problems(path)[1]
    storage = "local heap" if libver == "earliest" else "dense storage"
    assert len(problems) == 1 and f"bytes of link names ({storage}), more than the 8388608" in problems[0]


def test_oversized_dense_attributes_and_headers_are_problems(tmp_path: Path) -> None:
    dense = tmp_path / "dense.h5"
    with h5py.File(dense, "w", libver="latest") as fh:
        for i in range(9):
            fh.attrs[f"a{i}"] = np.zeros(1 << 20, np.uint8)  # 9.4 MB of attributes in a fractal heap
    assert "bytes of dense attribute storage" in _layout_and_problems(dense)[1][0]
    header = tmp_path / "header.h5"
    with h5py.File(header, "w") as fh:
        dset = fh.create_dataset("x", data=np.zeros(3, np.uint8))
        for i in range(80):  # 80 compact attributes of 60 kB: a 4.8 MB object header
            dset.attrs[f"a{i}"] = np.zeros(60_000, np.uint8)
        addr = fh.id.links.get_info(b"x").u
    assert "object header larger than 4194304 bytes" in _layout_and_problems(header, addr)[1][0]


def test_files_that_are_not_hdf5_or_are_cut_short_are_problems_not_crashes(tmp_path: Path) -> None:
    path = write(tmp_path / "f.h5", '{"a": 1}', after=3)
    data = path.read_bytes()
    (tmp_path / "none.h5").write_bytes(b"\0" * 4096)
    with pytest.raises(ExtentUnknown, match="no HDF5 superblock"):
        _layout_and_problems(tmp_path / "none.h5")
    layout = _layout_and_problems(path)[0]
    (tmp_path / "cut.h5").write_bytes(data[:layout.root_addr + 20])
    assert "cannot be bounded before it is read" in _layout_and_problems(tmp_path / "cut.h5")[1][0]


def test_the_cli_refuses_oversized_names_before_opening_and_linked_twice_groups(bench: MockBenchmark,
                                                                              tmp_path: Path) -> None:
    big = _h5_submission(bench, tmp_path / "p.h5", json.dumps({"dataset": bench.name}))
    with h5py.File(big, "a") as fh:
        fh.create_group("g" + "n" * (9 << 20))
    res = _eval(bench, big, tmp_path / "r.json")
    assert res.exit_code == 2  # type: ignore[attr-defined]
    assert "p.h5:/: " in res.stderr and "bytes of link names (local heap)" in res.stderr  # type: ignore[attr-defined]
    assert len(res.stderr) < 2000  # type: ignore[attr-defined]  # the name itself is never printed
    twice = tmp_path / "t.h5"
    with h5py.File(twice, "w") as fh:
        fh.create_group("a")["x"] = np.zeros(3, np.uint8)
        fh["b"] = fh["a"]  # a second hard link to the same group
        fh.attrs["submission.json"] = json.dumps({"dataset": bench.name})
    res = _eval(bench, twice, tmp_path / "t.json")
    assert res.exit_code == 2 and "t.h5:/b: a group linked twice" in res.stderr  # type: ignore[attr-defined]
