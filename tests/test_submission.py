"""Reading, validating and writing submissions (occbench.submissions.scan), at the library level."""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path

import h5py
import numpy as np
import pytest

from occbench.errors import SubmissionError
from occbench.submissions.sources import MANIFEST_FILE
from occbench.submissions.writer import SubmissionWriter, write_submission
from occbench.digests import frame_digest
from occbench.submissions.scan import open_submission
from occbench.submissions.submission import check_coverage
from occbench.submissions.checks import check_prediction

NYU = (60, 36, 60)
SCANNET = (60, 60, 36)


def pred(shape: tuple[int, ...] = NYU, seed: int = 0, dtype: type = np.uint8) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 12, shape).astype(dtype)


def problems_of(sub_path: Path, grid: tuple[int, int, int] = NYU) -> list[str]:
    """Structural problems plus every frame's array problems (as the evaluator collects them)."""
    sub = open_submission(sub_path)
    out = list(sub.problems)
    for fid in sub.frame_ids():
        try:
            out.extend(check_prediction(sub.load_raw(fid), grid, sub.sources[fid].describe()))
        except SubmissionError as exc:
            out.extend(exc.problems)
    return out


# --------------------------------------------------------------------------------------- good formats


def test_npy_npz_h5_and_official_pkl_read_the_same_array(tmp_path: Path) -> None:
    a = pred()
    (tmp_path / "npy").mkdir()
    np.save(tmp_path / "npy" / "NYU0001_0000.npy", a)
    (tmp_path / "npz").mkdir()
    np.savez_compressed(tmp_path / "npz" / "NYU0001_0000.npz", pred=a.astype(np.int64))
    with h5py.File(tmp_path / "p.h5", "w") as fh:
        fh["NYU0001_0000"] = a.astype(np.int32)
    (tmp_path / "pkl" / "NYU").mkdir(parents=True)
    with open(tmp_path / "pkl" / "NYU" / "NYU0001_0000.pkl", "wb") as fh:  # as generate_output.py writes
        pickle.dump({"y_pred": a.astype(np.uint16), "target": a.astype(np.uint16),
                     "cam_pose": np.eye(4, dtype=np.float32), "vox_origin": np.zeros(3)}, fh)
    for path in [tmp_path / "npy", tmp_path / "npz", tmp_path / "p.h5", tmp_path / "pkl"]:
        sub = open_submission(path)
        assert sub.problems == []
        assert sub.frame_ids() == ["NYU0001_0000"]
        got = sub.load("NYU0001_0000", NYU)
        assert got.dtype == np.uint8 and np.array_equal(got, a)


def test_scene_subfolders_and_hdf5_groups_give_scene_frame_ids(tmp_path: Path) -> None:
    a = pred(SCANNET)
    write_submission(tmp_path / "dir", {"scene0000_00/00000": a, "scene0001_00/00007": a})
    assert open_submission(tmp_path / "dir").frame_ids() == ["scene0000_00/00000", "scene0001_00/00007"]
    with h5py.File(tmp_path / "p.h5", "w") as fh:
        fh.create_group("scene0000_00")["00000"] = a
        fh["scene0001_00/00007"] = a
    sub = open_submission(tmp_path / "p.h5")
    assert sub.problems == [] and sub.frame_ids() == ["scene0000_00/00000", "scene0001_00/00007"]
    # an h5 inside a directory is found too
    (tmp_path / "h5dir").mkdir()
    os.replace(tmp_path / "p.h5", tmp_path / "h5dir" / "preds.h5")
    assert open_submission(tmp_path / "h5dir").frame_ids() == ["scene0000_00/00000", "scene0001_00/00007"]


@pytest.mark.parametrize("dtype", [np.uint8, np.int8, np.uint16, np.int16, np.int32, np.int64, np.uint64])
def test_any_integer_dtype_with_valid_labels_is_accepted(dtype: type) -> None:
    assert check_prediction(pred(dtype=dtype), NYU, "x") == []


def test_manifest_is_read(tmp_path: Path) -> None:
    write_submission(tmp_path, {"NYU0001_0000": pred()}, {"dataset": "nyuv2", "method": "m", "split": "test"})
    sub = open_submission(tmp_path)
    assert sub.manifest == {"dataset": "nyuv2", "method": "m", "split": "test"}
    assert MANIFEST_FILE not in [s.path.name for s in sub.sources.values()]


def test_bad_manifest_is_refused_at_once(tmp_path: Path) -> None:
    """Without a usable manifest the dataset, split and protocol are unknown: open_submission raises."""
    write_submission(tmp_path, {"NYU0001_0000": pred()})
    (tmp_path / MANIFEST_FILE).write_text("{not json")
    with pytest.raises(SubmissionError, match="submission.json: not valid JSON"):
        open_submission(tmp_path)
    (tmp_path / MANIFEST_FILE).write_text('{"dataset": 3}')
    with pytest.raises(SubmissionError, match="field 'dataset' must be str"):
        open_submission(tmp_path)


# ---------------------------------------------------------------------------------------- bad arrays


@pytest.mark.parametrize(("array", "expected"), [
    (np.zeros((60, 60, 36), np.uint8),
     "shape (60, 60, 36) looks like the NYUv2 grid (60, 36, 60) with axes 1 and 2 swapped"),
    (np.zeros((36, 60, 60), np.uint8), "looks like the NYUv2 grid (60, 36, 60) with axes 0 and 1 swapped"),
    (np.zeros((60, 36, 59), np.uint8), "shape (60, 36, 59), expected (60, 36, 60)"),
    (np.zeros((1, 60, 36, 60), np.uint8), "drop the leading batch axis"),
    (np.zeros(NYU, np.float32), "float32 dtype; expected integer class ids"),
    (np.full(NYU, np.nan, np.float64), "float64 dtype with NaN values"),
    (np.zeros(NYU, bool), "bool dtype"),
    (np.array(3, np.uint8), "0-d array"),
    (np.full(NYU, 12, np.uint8), "labels out of range 0..11: 12 (129600 voxels)"),
    (np.full(NYU, 254, np.uint8), "labels out of range 0..11: 254"),
    (np.full(NYU, -1, np.int8), "labels out of range 0..11: -1"),
    (np.full(NYU, 255, np.uint8), "255 (unknown) in 129600 voxels"),
])
def test_bad_arrays_are_named(array: np.ndarray, expected: str) -> None:
    problems = check_prediction(array, NYU, "sub/NYU0001_0000.npy")
    assert any(expected in p for p in problems), problems
    assert all(p.startswith("sub/NYU0001_0000.npy: ") for p in problems)


def test_every_problem_of_an_array_is_listed() -> None:
    a = np.zeros((60, 60, 36), np.int16)
    a[0, 0, 0] = 255
    a[0, 0, 1] = 40
    problems = check_prediction(a, NYU, "f")
    assert len(problems) == 3  # shape, 255, out of range


def test_object_array_is_refused_without_unpickling(tmp_path: Path) -> None:
    np.save(tmp_path / "NYU0001_0000.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    assert any("object array" in p for p in problems_of(tmp_path))


@pytest.mark.parametrize("suffix", [".npy", ".npz", ".pkl"])
def test_empty_file(tmp_path: Path, suffix: str) -> None:
    (tmp_path / f"NYU0001_0000{suffix}").write_bytes(b"")
    assert any("empty file" in p for p in problems_of(tmp_path))


def test_truncated_and_corrupt_files(tmp_path: Path) -> None:
    buf = io.BytesIO()
    np.save(buf, pred())
    (tmp_path / "NYU0001_0000.npy").write_bytes(buf.getvalue()[:5000])
    np.savez(tmp_path / "NYU0002_0000.npz", a=pred())
    data = (tmp_path / "NYU0002_0000.npz").read_bytes()
    (tmp_path / "NYU0002_0000.npz").write_bytes(data[: len(data) // 2])
    (tmp_path / "NYU0003_0000.npy").write_bytes(b"this is not numpy")
    problems = problems_of(tmp_path)
    assert any("NYU0001_0000.npy: not a readable .npy file, truncated or corrupt" in p for p in problems)
    assert any("NYU0002_0000.npz: not a readable .npz file, truncated or corrupt" in p for p in problems)
    assert any("NYU0003_0000.npy: not a readable .npy file" in p for p in problems)


def test_truncated_hdf5(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "p.h5", "w") as fh:
        for i in range(3):
            fh[f"NYU000{i}_0000"] = pred(seed=i)
    data = (tmp_path / "p.h5").read_bytes()
    (tmp_path / "p.h5").write_bytes(data[: len(data) // 3])
    problems = problems_of(tmp_path / "p.h5")
    assert problems and all("p.h5" in p for p in problems)
    assert any("truncated or corrupt" in p for p in problems)


def test_npz_with_two_arrays(tmp_path: Path) -> None:
    np.savez(tmp_path / "NYU0001_0000.npz", a=pred(), b=pred())
    assert any("must hold exactly one array, it holds 2 (a, b)" in p for p in problems_of(tmp_path))


class _Payload:
    """Unpickling this would create a file: the test checks it never appears."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (open, (self.marker, "w"))


def test_hostile_pickle_is_refused_and_never_runs(tmp_path: Path) -> None:
    marker = tmp_path / "PWNED"
    with open(tmp_path / "NYU0001_0000.pkl", "wb") as fh:
        pickle.dump({"y_pred": _Payload(str(marker))}, fh)
    problems = problems_of(tmp_path)
    assert any("pickle refused: it tries to build io.open" in p for p in problems), problems
    assert not marker.exists()


def test_pickle_without_y_pred(tmp_path: Path) -> None:
    with open(tmp_path / "NYU0001_0000.pkl", "wb") as fh:
        pickle.dump({"pred": pred()}, fh)
    with open(tmp_path / "NYU0002_0000.pkl", "wb") as fh:
        pickle.dump([1, 2, 3], fh)
    with open(tmp_path / "NYU0003_0000.pkl", "wb") as fh:
        pickle.dump({"y_pred": [1, 2]}, fh)
    problems = problems_of(tmp_path)
    assert any("NYU0001_0000.pkl: expected the official output pickle" in p for p in problems)
    assert any("NYU0002_0000.pkl: expected the official output pickle" in p and "found list" in p
               for p in problems)
    assert any("'y_pred' is a list" in p for p in problems)


# ------------------------------------------------------------------------------------------- layout


def test_same_frame_twice_in_two_formats(tmp_path: Path) -> None:
    np.save(tmp_path / "NYU0001_0000.npy", pred())
    np.savez(tmp_path / "NYU0001_0000.npz", a=pred())
    problems = open_submission(tmp_path).problems
    assert len(problems) == 1 and "frame NYU0001_0000 given twice" in problems[0]


def test_symlink_outside_the_submission(tmp_path: Path) -> None:
    outside = tmp_path / "outside.npy"
    np.save(outside, pred())
    sub_dir = tmp_path / "sub"
    sub_dir.mkdir()
    (sub_dir / "NYU0001_0000.npy").symlink_to(outside)
    (sub_dir / "scene").symlink_to(tmp_path, target_is_directory=True)
    np.save(sub_dir / "real.npy", pred())
    (sub_dir / "NYU0002_0000.npy").symlink_to(sub_dir / "real.npy")  # inside: fine
    problems = open_submission(sub_dir).problems
    assert any("NYU0001_0000.npy: symlink pointing outside the submission" in p for p in problems)
    assert any("scene: symlink pointing outside the submission" in p for p in problems)
    assert not any("NYU0002_0000" in p for p in problems)


def test_directory_where_a_file_should_be(tmp_path: Path) -> None:
    (tmp_path / "NYU0001_0000.npy").mkdir()
    problems = open_submission(tmp_path).problems
    assert any("NYU0001_0000.npy: is a directory where a prediction file was expected" in p for p in problems)


def test_unexpected_files_and_missing_path(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("hi")
    (tmp_path / ".hidden").write_text("ignored")
    assert [p for p in open_submission(tmp_path).problems if "unexpected file" in p] != []
    assert len(open_submission(tmp_path).problems) == 1
    with pytest.raises(SubmissionError, match="submission not found"):
        open_submission(tmp_path / "nope")


def test_coverage_missing_and_extra_frames_are_listed(tmp_path: Path) -> None:
    write_submission(tmp_path, {f"NYU{i:04d}_0000": pred() for i in range(3)})
    sub = open_submission(tmp_path)
    problems = check_coverage(sub, ["NYU0000_0000", "NYU0001_0000", "NYU0009_0000"])
    assert any("missing frame NYU0009_0000" in p for p in problems)
    assert any("unknown extra frame NYU0002_0000" in p for p in problems)
    assert check_coverage(sub, ["NYU0000_0000"], allowed_extra={"NYU0001_0000", "NYU0002_0000"}) == []
    assert check_coverage(sub, ["NYU0000_0000"], ignore_extra=True) == []


def test_many_missing_frames_are_summarised(tmp_path: Path) -> None:
    write_submission(tmp_path, {"NYU0000_0000": pred()})
    problems = check_coverage(open_submission(tmp_path), [f"NYU{i:04d}_0000" for i in range(100)])
    assert len(problems) == 21 and "99 in all" in problems[-1]


# ----------------------------------------------------------------------------------------- writing


def test_writer_is_atomic_uint8_and_validates(tmp_path: Path) -> None:
    with SubmissionWriter(tmp_path / "s", {"method": "x"}, grid_shape=SCANNET) as writer:
        path = writer.add("scene0000_00/00001", pred(SCANNET, dtype=np.int64))
        with pytest.raises(SubmissionError, match="labels out of range"):
            writer.add("scene0000_00/00002", np.full(SCANNET, 20))
        with pytest.raises(SubmissionError, match="axes 0 and 2 swapped"):
            writer.add("scene0000_00/00003", np.zeros((36, 60, 60), np.uint8))
        with pytest.raises(SubmissionError, match="frame id"):
            writer.add("../evil", pred(SCANNET))
    arr = np.load(path, allow_pickle=False)
    assert arr.dtype == np.uint8
    assert sorted(p.name for p in (tmp_path / "s").rglob("*")) == ["00001.npy", "scene0000_00", MANIFEST_FILE]
    assert [f for f in os.listdir(tmp_path / "s" / "scene0000_00") if f.endswith(".tmp")] == []


def test_frame_digest_is_dtype_normalised() -> None:
    a = pred()
    assert frame_digest("f", a) == frame_digest("f", a.astype(np.int64).astype(np.uint8))
    b = a.copy()
    b[0, 0, 0] = (b[0, 0, 0] + 1) % 12
    assert frame_digest("f", a) != frame_digest("f", b)
    assert frame_digest("f", a) != frame_digest("g", a)


def test_files_with_the_wrong_content_for_their_suffix(tmp_path: Path) -> None:
    np.save(tmp_path / "NYU0001_0000.npz", pred())  # an .npy named .npz
    (tmp_path / "NYU0001_0000.npz").write_bytes((tmp_path / "NYU0001_0000.npz.npy").read_bytes())
    (tmp_path / "NYU0001_0000.npz.npy").unlink()
    (tmp_path / "NYU0002_0000.npy").write_bytes(pickle.dumps(pred()))  # a pickle named .npy
    problems = problems_of(tmp_path)
    assert any("NYU0001_0000.npz: not a readable .npz file, corrupt (not a zip archive)" in p for p in problems)
    assert any("NYU0002_0000.npy: not a readable .npy file, corrupt (no NumPy header)" in p for p in problems)


def test_object_array_inside_npz_is_refused(tmp_path: Path) -> None:
    np.savez(tmp_path / "NYU0001_0000.npz", a=np.array([None, 1], dtype=object))
    assert any("object array" in p for p in problems_of(tmp_path))


def test_npy_reader_agrees_with_numpy_on_layouts(tmp_path: Path) -> None:
    """Fortran order, big-endian dtypes, format 2.0 headers read exactly as np.load reads them."""
    base = pred(NYU, dtype=np.int16)
    cases = {"NYU0001_0000": np.asfortranarray(base), "NYU0002_0000": base.astype(">i2"),
             "NYU0003_0000": base.astype(np.uint8)}
    for fid, arr in cases.items():
        np.save(tmp_path / f"{fid}.npy", arr)
    with open(tmp_path / "NYU0004_0000.npy", "wb") as fh:
        np.lib.format.write_array(fh, base, version=(2, 0))
    sub = open_submission(tmp_path)
    for fid in sub.frame_ids():
        got = sub.load_raw(fid)
        want = np.load(tmp_path / f"{fid}.npy", allow_pickle=False)
        assert got.dtype == want.dtype and got.shape == want.shape and np.array_equal(got, want)
        assert np.array_equal(sub.load(fid, NYU), base.astype(np.uint8))


def test_hdf5_manifest_attribute_and_nested_groups(tmp_path: Path) -> None:
    import json

    with h5py.File(tmp_path / "p.h5", "w") as fh:
        fh.attrs[MANIFEST_FILE] = json.dumps({"dataset": "occscannet", "method": "m"})
        fh["scene0000_00/00000"] = pred(SCANNET)
        fh.create_group("scene0001_00/deeper")
    sub = open_submission(tmp_path / "p.h5")
    assert sub.manifest == {"dataset": "occscannet", "method": "m"}
    assert sub.frame_ids() == ["scene0000_00/00000"]
    assert any("nested group" in p for p in sub.problems)


@pytest.mark.parametrize("dtype", [np.uint8, ">i2", np.int64])
@pytest.mark.parametrize(("chunks", "shuffle", "fletcher32"), [
    ((60, 36, 60), False, False), ((60, 36, 60), True, False), ((7, 11, 13), True, False),
    ((16, 36, 60), False, True), ((60, 36, 1), True, True),
])
def test_hdf5_chunks_inflated_by_the_reader_equal_what_hdf5_reads(tmp_path: Path, dtype: object,
                                                                  chunks: tuple[int, ...], shuffle: bool,
                                                                  fletcher32: bool) -> None:
    """The bounded inflate assembles gzip(+shuffle) datasets itself: the array must be HDF5's, edge chunks,
    byte order and partially written datasets (fill value) included."""
    a = pred(NYU, seed=3).astype(dtype)
    with h5py.File(tmp_path / "p.h5", "w") as fh:
        fh.create_dataset("NYU0001_0000", data=a, chunks=chunks, compression="gzip", shuffle=shuffle,
                          fletcher32=fletcher32)
        partial = fh.create_dataset("NYU0002_0000", shape=NYU, dtype=dtype, chunks=chunks, compression="gzip",
                                    fillvalue=3)
        partial[:30] = a[:30]
    sub = open_submission(tmp_path / "p.h5")
    assert sub.problems == []
    with h5py.File(tmp_path / "p.h5", "r") as fh:
        for fid in ("NYU0001_0000", "NYU0002_0000"):
            want = fh[fid][()]
            got = sub.load_raw(fid, NYU)
            assert got.dtype == want.dtype and np.array_equal(got, want), fid
    assert np.array_equal(sub.load("NYU0001_0000", NYU), a.astype(np.uint8))
