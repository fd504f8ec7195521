"""NYUv2 reader (raw SSCNet layout, MonoScene-preprocessed layout, both) and ``prepare_nyuv2``."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from datasets_fixtures import REAL_NYU_BIN, REAL_NYU_ROOT, call_within, random_raw_labels, write_nyu_raw_frame
from occbench.datasets import open_dataset
from occbench.datasets.formats import downsample_labels
from occbench.datasets.nyuv2 import NYU_CAM_K, PKL_KEYS, NYUv2Reader, prepare_nyuv2
from occbench.errors import DataError, UsageError
from occbench.labels import nyu36_to_11_table
from occbench.io.safe_pickle import safe_load
from occbench.protocols import SplitSpec, load_protocol
from reference_data import reference_file

TEST = SplitSpec("test", {"kind": "directory", "dir": "NYUtest"}, 654)
TRAIN = SplitSpec("train", {"kind": "directory", "dir": "NYUtrain"}, 795)


@pytest.fixture(scope="module")
def raw_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("nyu_raw")
    depth = np.linspace(0.5, 4.0, 480 * 640).reshape(480, 640)
    depth[:20] = 0.0
    pose = np.array([[1, 0, 0, 0.1], [0, 0, 1, 0.2], [0, -1, 0, 1.3], [0, 0, 0, 1]], np.float32)
    # written out of order: the reader must sort
    for i, name in enumerate(["NYU0007_0000", "NYU0002_0000", "NYU0004_0000"]):
        write_nyu_raw_frame(root, "NYUtest", name, random_raw_labels(10 + i), pose=pose, depth_m=depth)
    write_nyu_raw_frame(root, "NYUtrain", "NYU0001_0000", random_raw_labels(20), color=False)
    return root


def _expected(seed: int) -> tuple[np.ndarray, np.ndarray]:
    mapped = nyu36_to_11_table()[random_raw_labels(seed)]
    return downsample_labels(mapped, 4), downsample_labels(mapped, 16)


def test_raw_layout_lists_sorted_and_decodes(raw_root: Path) -> None:
    reader = NYUv2Reader(raw_root)
    assert reader.frame_ids(TEST) == ["NYU0002_0000", "NYU0004_0000", "NYU0007_0000"]
    assert reader.frame_ids(TRAIN) == ["NYU0001_0000"]
    t4, t16 = _expected(11)  # NYU0002_0000 was written with seed 11
    target = reader.load_target("NYU0002_0000")
    assert target.shape == (60, 36, 60) and target.dtype == np.uint8
    assert np.array_equal(target, t4)
    frame = reader.load_frame("NYU0002_0000")
    assert np.array_equal(frame.target_1_16, t16)
    assert frame.image is not None and frame.image.shape == (480, 640, 3) and frame.image.dtype == np.uint8
    assert abs(int(frame.image[..., 0].mean()) - 200) <= 2
    np.testing.assert_array_equal(frame.cam_k, NYU_CAM_K)
    assert frame.cam_k[0, 0] == 518.8579 and frame.cam_k[1, 2] == 240
    assert frame.depth is not None and frame.depth.dtype == np.float32 and frame.depth.shape == (480, 640)
    assert frame.depth[0, 0] == 0.0 and abs(float(frame.depth[-1, -1]) - 4.0) < 1e-3
    assert frame.cam_pose[2, 3] == pytest.approx(1.3) and frame.voxel_origin[2] == pytest.approx(-0.05)
    assert frame.scene_id == "NYU0002_0000"
    # a train frame without _color.jpg or depth: both None, the targets still load
    train = reader.load_frame("NYU0001_0000")
    assert train.image is None and train.depth is None


def test_registered_for_nyuv2(raw_root: Path) -> None:
    reader = open_dataset("nyuv2", raw_root)
    assert isinstance(reader, NYUv2Reader)
    assert reader.frame_ids(load_protocol("nyuv2").resolve_split("val")) == reader.frame_ids(TEST)


def test_prepare_writes_monoscene_pickles(raw_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "prep"
    summary = prepare_nyuv2(raw_root, out)
    assert summary.written == {"NYUtrain": 1, "NYUtest": 3} and summary.skipped == {"NYUtrain": 0, "NYUtest": 0}
    pkl = out / "base" / "NYUtest" / "NYU0002_0000.pkl"
    data = safe_load(pkl)
    assert sorted(data) == sorted(PKL_KEYS)
    t4, t16 = _expected(11)
    assert data["name"] == "NYU0002_0000"
    assert data["cam_pose"].dtype == np.float32 and data["cam_pose"].shape == (4, 4)
    assert data["voxel_origin"].dtype == np.float32 and data["voxel_origin"].shape == (3,)
    assert data["target_1_4"].dtype == np.uint8 and np.array_equal(data["target_1_4"], t4)
    assert data["target_1_16"].dtype == np.uint8 and np.array_equal(data["target_1_16"], t16)
    assert not list(out.rglob("*.tmp")), "no temporary files left"
    # the preprocessed layout alone reads the same targets
    reader = NYUv2Reader(out)
    assert reader.frame_ids(TEST) == ["NYU0002_0000", "NYU0004_0000", "NYU0007_0000"]
    assert np.array_equal(reader.load_target("NYU0002_0000"), t4)
    assert reader.source_files("NYU0002_0000") == [pkl]
    frame = reader.load_frame("NYU0002_0000")
    assert frame.image is None and frame.depth is None  # raw images are elsewhere
    # ... unless raw_root says where
    frame = NYUv2Reader(out, raw_root=raw_root).load_frame("NYU0002_0000")
    assert frame.image is not None and frame.depth is not None


def test_prepare_skips_existing_unless_overwrite(raw_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "prep"
    prepare_nyuv2(raw_root, out)
    pkl = out / "base" / "NYUtest" / "NYU0004_0000.pkl"
    pkl.write_bytes(pickle.dumps({"marker": 1}))
    summary = prepare_nyuv2(raw_root, out)
    assert summary.written == {"NYUtrain": 0, "NYUtest": 0} and summary.skipped["NYUtest"] == 3
    assert safe_load(pkl) == {"marker": 1}
    prepare_nyuv2(raw_root, out, overwrite=True)
    assert "target_1_4" in safe_load(pkl)


def test_both_layouts_in_one_root(raw_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "both"
    for f in (raw_root / "NYUtest").iterdir():
        (root / "NYUtest").mkdir(parents=True, exist_ok=True)
        (root / "NYUtest" / f.name).write_bytes(f.read_bytes())
    prepare_nyuv2(root, root)
    # a frame whose pickle is missing still comes from its .bin
    (root / "base" / "NYUtest" / "NYU0007_0000.pkl").unlink()
    reader = NYUv2Reader(root)
    assert reader.frame_ids(TEST) == ["NYU0002_0000", "NYU0004_0000", "NYU0007_0000"]
    assert reader.source_files("NYU0002_0000")[0].suffix == ".pkl"
    assert reader.source_files("NYU0007_0000")[0].suffix == ".bin"
    assert np.array_equal(reader.load_target("NYU0007_0000"), _expected(10)[0])
    frame = reader.load_frame("NYU0002_0000")
    assert frame.image is not None and frame.depth is not None


def test_errors_are_clear(raw_root: Path, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="does not exist"):
        NYUv2Reader(tmp_path / "missing").frame_ids(TEST)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="NYUtest"):
        NYUv2Reader(tmp_path / "empty").frame_ids(TEST)
    with pytest.raises(UsageError):
        NYUv2Reader(raw_root).frame_ids(SplitSpec("x", {"kind": "list_file", "file": "a.txt"}, None))
    with pytest.raises(DataError, match="NYU9999_0000"):
        NYUv2Reader(raw_root).load_target("NYU9999_0000")
    with pytest.raises(DataError, match="not a NYUv2 frame id"):
        NYUv2Reader(raw_root).load_target("../NYUtest/NYU0002_0000")


def test_an_id_in_two_split_folders_is_refused(raw_root: Path, tmp_path: Path) -> None:
    """A frame id is looked up in NYUtrain first: a test id that is also a train file was scored against the
    train file. Listing either split now names the clash."""
    write_nyu_raw_frame(tmp_path, "NYUtest", "NYU0005_0000", random_raw_labels(1))
    write_nyu_raw_frame(tmp_path, "NYUtest", "NYU0006_0000", random_raw_labels(2))
    write_nyu_raw_frame(tmp_path, "NYUtrain", "NYU0005_0000", random_raw_labels(3))
    reader = NYUv2Reader(tmp_path)
    for split, folder in ((TEST, "NYUtrain"), (TRAIN, "NYUtest")):
        with pytest.raises(DataError) as err:
            reader.frame_ids(split)
        (line,) = err.value.problems
        assert f"1 frames of split {split.name!r}" in line and f"also in {folder} (first: NYU0005_0000)" in line
    assert NYUv2Reader(raw_root).frame_ids(TEST) == ["NYU0002_0000", "NYU0004_0000", "NYU0007_0000"]


def test_malformed_files_are_named(tmp_path: Path) -> None:
    root = tmp_path / "bad"
    write_nyu_raw_frame(root, "NYUtest", "NYU0001_0000", random_raw_labels(1), color=False)
    (root / "NYUtest" / "NYU0002_0000.bin").write_bytes(b"\x00" * 100)
    (root / "NYUtest" / "NYU0003_0000.bin").write_bytes(b"\x00" * 10)
    with pytest.raises(DataError) as info:
        prepare_nyuv2(root, root)
    assert len(info.value.problems) == 2
    assert "NYU0002_0000.bin" in info.value.problems[0] and "NYU0003_0000.bin" in info.value.problems[1]
    assert (root / "base" / "NYUtest" / "NYU0001_0000.pkl").is_file()  # good frames still written
    assert not (root / "base" / "NYUtest" / "NYU0002_0000.pkl").exists()
    # a pickle with a wrong shape
    bad = {"cam_pose": np.eye(4, dtype=np.float32), "voxel_origin": np.zeros(3, np.float32), "name": "NYU0005_0000",
           "target_1_4": np.zeros((60, 60, 36), np.uint8), "target_1_16": np.zeros((15, 9, 15), np.float32)}
    (root / "base" / "NYUtest" / "NYU0005_0000.pkl").write_bytes(pickle.dumps(bad))
    with pytest.raises(DataError) as info:
        NYUv2Reader(root).load_target("NYU0005_0000")
    text = str(info.value)
    assert "NYU0005_0000.pkl: target_1_4 has shape (60, 60, 36)" in text and "target_1_16 has dtype float32" in text


@pytest.mark.golden
def test_real_frame_through_reader(tmp_path: Path) -> None:
    reference_file(REAL_NYU_BIN)
    reference_file(REAL_NYU_ROOT / "NYUtest" / "NYU0001_0000.png")  # its depth is checked below (no longer optional)
    reader = NYUv2Reader(REAL_NYU_ROOT)
    assert reader.frame_ids(TEST) == ["NYU0001_0000"]
    frame = reader.load_frame("NYU0001_0000")
    np.testing.assert_allclose(frame.voxel_origin, [-1.545918, 0.8907361, -0.05], atol=1e-6)
    assert frame.cam_pose[2, 3] == pytest.approx(1.1794727)
    counts = dict(zip(*[c.tolist() for c in np.unique(frame.target, return_counts=True)]))
    assert counts == {0: 21113, 1: 478, 2: 403, 3: 1308, 5: 555, 8: 57, 10: 2329, 11: 1210, 255: 102147}
    assert frame.image is None  # no _color.jpg shipped with the sample
    depth = frame.depth
    assert depth is not None and depth.shape == (480, 640)
    valid = depth[depth > 0]
    assert round(float(valid.min()), 3) == 1.215 and round(float(valid.max()), 3) == 3.703
    assert round(float(np.median(valid)), 3) == 3.004
    assert round(float((depth == 0).mean()) * 100, 1) == 13.7
    # prepare on the real frame writes the same target into a MonoScene pickle
    prepare_nyuv2(REAL_NYU_ROOT, tmp_path)
    data = safe_load(tmp_path / "base" / "NYUtest" / "NYU0001_0000.pkl")
    assert np.array_equal(data["target_1_4"], frame.target)
    assert np.array_equal(data["cam_pose"], frame.cam_pose)


def test_empty_frames_nyu(tmp_path: Path) -> None:
    root = tmp_path / "nyu"
    only_empty = np.where(random_raw_labels(5) == 0, 0, 255).astype(np.uint8)
    write_nyu_raw_frame(root, "NYUtest", "NYU0001_0000", random_raw_labels(5), color=False)
    write_nyu_raw_frame(root, "NYUtest", "NYU0002_0000", only_empty, color=False)
    reader = NYUv2Reader(root)
    assert reader.empty_frames(reader.frame_ids(TEST), cache_dir=tmp_path / "cache") == ["NYU0002_0000"]



def test_bin_that_is_not_a_small_regular_file_is_refused_before_reading(tmp_path: Path) -> None:
    import os

    from occbench.datasets.formats import SSCNET_BIN_MAX_BYTES

    root = tmp_path / "raw"
    write_nyu_raw_frame(root, "NYUtest", "NYU0001_0000", random_raw_labels(1), color=False)
    # a sparse file one run larger than any valid .bin: refused by its size, never read
    with open(root / "NYUtest" / "NYU0002_0000.bin", "wb") as fh:
        fh.truncate(SSCNET_BIN_MAX_BYTES + 8)
    with pytest.raises(DataError, match=r"NYU0002_0000.bin: \d+ bytes, more than the \d+ a SSCNet .bin may have"):
        NYUv2Reader(root).load_target("NYU0002_0000")
    fifo = root / "NYUtest" / "NYU0003_0000.bin"
    os.mkfifo(fifo)

    def prepare() -> DataError:
        with pytest.raises(DataError) as info:
            prepare_nyuv2(root, tmp_path / "out")
        return info.value

    problems = call_within(prepare, fifo).problems
    text = "\n".join(problems)
    assert "NYU0003_0000.bin: a FIFO (named pipe), not a regular file" in text and "NYU0002_0000.bin" in text
    assert sorted(p.name for p in (tmp_path / "out" / "base" / "NYUtest").iterdir()) == ["NYU0001_0000.pkl"]


def test_non_finite_pose_or_origin_is_refused(tmp_path: Path) -> None:
    root = tmp_path / "nyu"
    pose = np.eye(4, dtype=np.float32)
    pose[0, 3] = np.inf
    write_nyu_raw_frame(root, "NYUtest", "NYU0001_0000", random_raw_labels(1), pose=pose, color=False)
    write_nyu_raw_frame(root, "NYUtest", "NYU0002_0000", random_raw_labels(2), origin=(np.nan, 0, 0), color=False)
    reader = NYUv2Reader(root)
    with pytest.raises(DataError, match="NYU0001_0000.bin: cam_pose has non-finite values"):
        reader.load_target("NYU0001_0000")
    with pytest.raises(DataError, match="NYU0002_0000.bin: voxel_origin has non-finite values"):
        reader.load_target("NYU0002_0000")
    good = {"cam_pose": np.eye(4, dtype=np.float32), "voxel_origin": np.zeros(3, np.float32), "name": "NYU0003_0000",
            "target_1_4": np.zeros((60, 36, 60), np.uint8), "target_1_16": np.zeros((15, 9, 15), np.uint8)}
    (root / "base" / "NYUtest").mkdir(parents=True)
    for name, key in (("NYU0003_0000", "cam_pose"), ("NYU0004_0000", "voxel_origin")):
        bad = dict(good, name=name)
        bad[key] = good[key].copy()
        bad[key][0] = np.nan
        (root / "base" / "NYUtest" / f"{name}.pkl").write_bytes(pickle.dumps(bad))
        with pytest.raises(DataError, match=f"{name}.pkl: {key} has non-finite values"):
            reader.load_target(name)


def test_non_utf8_file_name_is_a_data_error_naming_it(tmp_path: Path) -> None:
    import os

    root = tmp_path / "nyu"
    write_nyu_raw_frame(root, "NYUtest", "NYU0001_0000", random_raw_labels(1), color=False)
    (root / "NYUtest" / os.fsdecode(b"NYU\xff.bin")).write_bytes(b"")
    with pytest.raises(DataError) as info:
        NYUv2Reader(root).frame_ids(TEST)
    assert info.value.problems == [f"{root / 'NYUtest'}/NYU\\udcff.bin: file name is not valid UTF-8 "
                                   "(cannot be a frame id)"]
    with pytest.raises(DataError, match="not a NYUv2 frame id"):
        NYUv2Reader(root).load_target(os.fsdecode(b"NYU\xff"))


def test_prepare_never_skips_or_crashes_on_a_non_file_where_a_pickle_belongs(raw_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    (out / "base" / "NYUtest" / "NYU0002_0000.pkl").mkdir(parents=True)  # a folder, not a pickle
    for overwrite in (False, True):
        with pytest.raises(DataError) as info:
            prepare_nyuv2(raw_root, out, overwrite=overwrite)
        assert info.value.problems == [f"{out / 'base' / 'NYUtest' / 'NYU0002_0000.pkl'}: exists and is not a "
                                       "regular file; remove it to write the pickle"]
        assert (out / "base" / "NYUtest" / "NYU0002_0000.pkl").is_dir()
        assert (out / "base" / "NYUtest" / "NYU0004_0000.pkl").is_file()  # the others are still written
    out2 = tmp_path / "out2"
    (out2 / "base").mkdir(parents=True)
    (out2 / "base" / "NYUtest").write_bytes(b"")
    with pytest.raises(DataError) as info:
        prepare_nyuv2(raw_root, out2)
    assert info.value.problems == [f"{out2 / 'base' / 'NYUtest'}: exists and is not a directory; no pickle of "
                                   "NYUtest written"]
    assert (out2 / "base" / "NYUtrain" / "NYU0001_0000.pkl").is_file()


def test_a_non_file_target_is_never_passed_over(tmp_path: Path) -> None:
    import os

    root = tmp_path / "nyu"
    write_nyu_raw_frame(root, "NYUtest", "NYU0001_0000", random_raw_labels(1), color=False)
    pkl = root / "base" / "NYUtest" / "NYU0001_0000.pkl"
    pkl.mkdir(parents=True)  # the frame's pickle wins over its .bin: a folder there is an error, not a fallback
    with pytest.raises(DataError, match="NYU0001_0000.pkl: a directory, not a regular file"):
        NYUv2Reader(root).load_target("NYU0001_0000")
    pkl.rmdir()
    os.mkfifo(pkl)
    with pytest.raises(DataError, match="NYU0001_0000.pkl: a FIFO"):
        NYUv2Reader(root).source_files("NYU0001_0000")
    pkl.unlink()
    binf = root / "NYUtest" / "NYU0001_0000.bin"
    binf.unlink()
    os.mkfifo(binf)
    assert NYUv2Reader(root).frame_ids(TEST) == ["NYU0001_0000"]
    with pytest.raises(DataError, match="NYU0001_0000.bin: a FIFO"):
        NYUv2Reader(root).load_target("NYU0001_0000")
