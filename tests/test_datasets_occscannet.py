"""Occ-ScanNet reader (ISO layout, EmbodiedOcc lists), empty frames, clear errors."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from datasets_fixtures import occscannet_record, random_occ_target, write_occscannet
from occbench.datasets import open_dataset
from occbench.datasets.occscannet import OccScanNetReader, parse_list_file
from occbench.errors import DataError, UnsafePickleError, UsageError
from occbench.protocols import SplitSpec
from occbench.protocols import load_protocol

IDS = ["scene0000_00/00000", "scene0000_00/00010", "scene0067_01/00051", "scene0301_02/00098"]


def _val(file: str = "val_subscenes.txt", head: int | None = None) -> SplitSpec:
    frames = {"kind": "list_file", "file": file} | ({"head": head} if head is not None else {})
    return SplitSpec("val", frames, None)


@pytest.fixture()
def root(tmp_path: Path) -> Path:
    frames = {fid: occscannet_record(random_occ_target(i, empty=(i == 2)), seed=i) for i, fid in enumerate(IDS)}
    write_occscannet(tmp_path, frames, {"val_subscenes.txt": IDS, "train_subscenes.txt": IDS[:2],
                                        "test_final.txt": IDS[:3]})
    return tmp_path


def test_lists_and_head(root: Path) -> None:
    reader = OccScanNetReader(root)
    assert reader.frame_ids(_val()) == IDS
    assert reader.frame_ids(_val(head=2)) == IDS[:2]
    assert reader.frame_ids(_val("test_final.txt")) == IDS[:3]
    # ISO-mini protocol: head on the list
    mini = load_protocol("occscannet-mini").resolve_split("val")
    assert mini.frames.get("head") == 2007
    assert open_dataset("occscannet", root).frame_ids(mini) == IDS  # fewer lines than head: all of them


def test_load_target_and_frame(root: Path) -> None:
    reader = OccScanNetReader(root)
    target = reader.load_target(IDS[1])
    assert target.shape == (60, 60, 36) and target.dtype == np.uint8
    assert np.array_equal(target, random_occ_target(1))
    frame = reader.load_frame(IDS[1])
    assert frame.scene_id == "scene0000_00" and frame.frame_id == IDS[1]
    assert frame.target_1_16 is not None and frame.target_1_16.shape == (15, 15, 9)
    # the stored jpg is 1296x968: resized to 640x480 and the intrinsics rescaled as ISO does
    assert frame.image is not None and frame.image.shape == (480, 640, 3)
    np.testing.assert_allclose(frame.cam_k, [[577.6 * 640 / 1296, 0, 318.9 * 640 / 1296],
                                             [0, 578.7 * 480 / 968, 242.7 * 480 / 968], [0, 0, 1]])
    assert frame.cam_k.dtype == np.float64
    # depth png in mm, not bit-rotated
    assert frame.depth is not None and frame.depth.dtype == np.float32
    assert frame.depth[0, 0] == 0.0 and frame.depth[100, 100] == pytest.approx(2.5)
    assert frame.cam_pose.shape == (4, 4) and frame.voxel_origin.tolist() == [0.5, 1.0, -0.1]
    # without image: the stored intrinsics
    assert OccScanNetReader(root).load_frame(IDS[1], with_image=False).cam_k[0, 0] == pytest.approx(577.6)


def test_stored_absolute_paths_are_never_opened(root: Path) -> None:
    reader = OccScanNetReader(root)
    assert reader.image_path(IDS[0]) == root / "posed_images" / "scene0000_00" / "00000.jpg"
    assert reader.depth_path(IDS[0]) == root / "posed_images" / "scene0000_00" / "00000.png"
    record = occscannet_record(random_occ_target(9))
    record["img"] = str(root / "should_not_be_opened.jpg")
    (root / "gathered_data" / "scene0000_00" / "00000.pkl").write_bytes(pickle.dumps(record))
    assert reader.load_frame(IDS[0]).image is not None


def test_empty_frames(root: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    reader = OccScanNetReader(root)
    cache = tmp_path_factory.mktemp("cache")
    assert reader.empty_frames(IDS, cache_dir=cache) == ["scene0067_01/00051"]
    # a frame with only 0 and 255 is empty under ISO's 255 -> 0; one class-11 voxel makes it occupied
    record = occscannet_record(random_occ_target(2, empty=True))
    record["target_1_4"][5, 5, 5] = 11
    (root / "gathered_data" / "scene0067_01" / "00051.pkl").write_bytes(pickle.dumps(record))
    assert reader.empty_frames(IDS, cache_dir=cache) == []


def test_missing_media_gives_none(tmp_path: Path) -> None:
    write_occscannet(tmp_path, {IDS[0]: occscannet_record(random_occ_target(0))}, {"val_subscenes.txt": IDS[:1]},
                     media=False)
    frame = OccScanNetReader(tmp_path).load_frame(IDS[0])
    assert frame.image is None and frame.depth is None


def test_errors(root: Path, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="does not exist"):
        OccScanNetReader(tmp_path / "nope").frame_ids(_val())
    with pytest.raises(DataError, match="train_final.txt: split list file not found"):
        OccScanNetReader(root).frame_ids(_val("train_final.txt"))
    with pytest.raises(UsageError):
        OccScanNetReader(root).frame_ids(SplitSpec("t", {"kind": "directory", "dir": "NYUtest"}, None))
    bad_list = root / "bad.txt"
    bad_list.write_text("gathered_data/scene0000_00/00000.pkl\nscene0000_00/00001.pkl\n\n"
                        "gathered_data/../x/00002.pkl\ngathered_data/scene0000_00/00003.npy\n")
    with pytest.raises(DataError) as info:
        parse_list_file(bad_list)
    assert len(info.value.problems) == 3
    assert info.value.problems[0].startswith(f"{bad_list}:2: malformed line")
    assert f"{bad_list}:4:" in info.value.problems[1] and f"{bad_list}:5:" in info.value.problems[2]
    reader = OccScanNetReader(root)
    with pytest.raises(DataError, match="00099.pkl: frame scene0000_00/00099 listed but its pickle is missing"):
        reader.load_target("scene0000_00/00099")
    with pytest.raises(DataError, match="not an Occ-ScanNet frame id"):
        reader.load_target("scene0000_00/../../etc")


@pytest.mark.parametrize("change, message", [
    (lambda r: r.pop("target_1_4"), "missing keys target_1_4"),
    (lambda r: r.pop("intrinsic"), "missing keys intrinsic"),
    (lambda r: r.update(target_1_4=np.zeros((60, 36, 60), np.uint8)), "target_1_4 has shape (60, 36, 60)"),
    (lambda r: r.update(target_1_4=np.zeros((60, 60, 36), np.float32)), "target_1_4 has dtype float32"),
    (lambda r: r.update(target_1_4=np.full((60, 60, 36), 300, np.int32)), "values outside 0..255"),
    (lambda r: r.update(target_1_16=np.zeros((15, 9, 15), np.uint8)), "target_1_16 has shape"),
    (lambda r: r.update(cam_pose=np.eye(3)), "cam_pose has shape (3, 3)"),
    (lambda r: r.update(intrinsic=np.eye(2)), "intrinsic has shape (2, 2)"),
    (lambda r: r.update(voxel_origin=np.array([np.nan, 0, 0])), "voxel_origin has non-finite"),
])
def test_malformed_pickles(tmp_path: Path, change, message: str) -> None:
    record = occscannet_record(random_occ_target(0))
    change(record)
    write_occscannet(tmp_path, {IDS[0]: record}, {"val_subscenes.txt": IDS[:1]}, media=False)
    with pytest.raises(DataError) as info:
        OccScanNetReader(tmp_path).load_target(IDS[0])
    assert message in str(info.value)
    assert "gathered_data/scene0000_00/00000.pkl" in str(info.value)


def test_int_labels_accepted_as_uint8(tmp_path: Path) -> None:
    record = occscannet_record(random_occ_target(0))
    record["target_1_4"] = record["target_1_4"].astype(np.int64)
    write_occscannet(tmp_path, {IDS[0]: record}, {"val_subscenes.txt": IDS[:1]}, media=False)
    target = OccScanNetReader(tmp_path).load_target(IDS[0])
    assert target.dtype == np.uint8 and np.array_equal(target, random_occ_target(0))


def test_non_dict_and_corrupt(tmp_path: Path) -> None:
    write_occscannet(tmp_path, {IDS[0]: occscannet_record(random_occ_target(0))}, {"v.txt": IDS[:1]}, media=False)
    pkl = tmp_path / "gathered_data" / "scene0000_00" / "00000.pkl"
    pkl.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(DataError, match="expected a dict"):
        OccScanNetReader(tmp_path).load_target(IDS[0])
    pkl.write_bytes(b"garbage")
    with pytest.raises(UnsafePickleError, match="00000.pkl"):
        OccScanNetReader(tmp_path).load_target(IDS[0])


def test_list_file_must_be_a_bounded_regular_file(root: Path) -> None:
    import os

    from occbench.datasets.occscannet import MAX_LIST_BYTES

    big = root / "big.txt"
    with open(big, "wb") as fh:  # sparse: refused by its size before anything is read
        fh.truncate(MAX_LIST_BYTES + 1)
    with pytest.raises(DataError, match=rf"big.txt: {MAX_LIST_BYTES + 1} bytes, more than the {MAX_LIST_BYTES}"):
        parse_list_file(big)
    (root / "zero.txt").symlink_to("/dev/zero")  # read whole, it never ends
    with pytest.raises(DataError, match="zero.txt: a character device, not a regular file"):
        OccScanNetReader(root).frame_ids(_val("zero.txt"))
    os.mkfifo(root / "fifo.txt")  # opened for reading, it waits for a writer
    with pytest.raises(DataError, match="fifo.txt: a FIFO"):
        parse_list_file(root / "fifo.txt")
    (root / "dir.txt").mkdir()
    with pytest.raises(DataError, match="dir.txt: a directory, not a regular file"):
        parse_list_file(root / "dir.txt")
    with pytest.raises(DataError, match="missing.txt: split list file not found"):
        parse_list_file(root / "missing.txt")


@pytest.mark.parametrize("key", ["cam_pose", "intrinsic", "voxel_origin"])
def test_nested_list_fields_are_bounded_before_conversion(tmp_path: Path, key: str) -> None:
    # rows shared through the pickle memo: a small file declaring a 100x100x100 (old: 10^9) float array
    row = [1.0] * 100
    plane = [row] * 100
    record = occscannet_record(random_occ_target(0))
    record[key] = [plane] * 100
    write_occscannet(tmp_path, {IDS[0]: record}, {"val_subscenes.txt": IDS[:1]}, media=False)
    with pytest.raises(DataError, match=f"00000.pkl: {key} is a list of more than 64 numbers"):
        OccScanNetReader(tmp_path).load_target(IDS[0])
    record[key] = [[1.0, 2.0], [3.0]]  # ragged: numpy refuses to build it
    write_occscannet(tmp_path, {IDS[0]: record}, {"val_subscenes.txt": IDS[:1]}, media=False)
    with pytest.raises(DataError, match=f"00000.pkl: {key} is not a numeric array"):
        OccScanNetReader(tmp_path).load_target(IDS[0])
    record[key] = np.eye(4).tolist() if key != "voxel_origin" else [0.5, 1.0, -0.1]  # small lists still load
    write_occscannet(tmp_path, {IDS[0]: record}, {"val_subscenes.txt": IDS[:1]}, media=False)
    OccScanNetReader(tmp_path).load_target(IDS[0])
