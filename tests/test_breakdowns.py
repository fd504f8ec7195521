"""Tests of occbench.evaluation.breakdowns on a tiny mock reader with a hand-checkable camera.

Camera: identity pose (camera at the world origin, optical axis = world +Z), fx = fy = 50, cx = 320,
cy = 240; voxel origin (-2.4, -2.4, 0.5), so voxel (i, j, k) has centre
x = -2.36 + 0.08 i, y = -2.36 + 0.08 j, z = 0.54 + 0.08 k. Every voxel projects inside the 640x480 image
(|x/z| <= 2.36/0.54 -> |u - 320| <= 219). Depth map: 2.0 m on the left half (u < 320, i.e. x < 0, i < 30),
0 (no reading) on the right half. With tolerance 0.05 m: k = 18 (z = 1.98) is the surface, k <= 17 observed
free, k >= 19 occluded, and i >= 30 outside the frustum (no depth reading).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from occbench.evaluation.breakdowns import BreakdownAccumulator, band_names, miou_present
from occbench.reporting.text import format_breakdowns
from occbench.datasets.base import Frame
from occbench.errors import SubmissionError
from occbench.metrics import confusion_matrix
from occbench.protocols import load_protocol

ORIGIN = np.array([-2.4, -2.4, 0.5])
CAM_K = np.array([[50.0, 0, 320], [0, 50.0, 240], [0, 0, 1]])
TOL = 0.05
WORLD = (60, 60, 36)


def half_depth() -> np.ndarray:
    depth = np.zeros((480, 640), dtype=np.float32)
    depth[:, :320] = 2.0
    return depth


class MockReader:
    """Serves frames with the camera of the module docstring; scene id = part before '/'."""

    def __init__(self, stored_axis_order=("x", "y", "z"), depth: dict[str, np.ndarray | None] | None = None,
                 origin: np.ndarray = ORIGIN) -> None:
        self.stored_axis_order = stored_axis_order
        self.depth = depth or {}
        self.origin = origin
        self.loaded: list[tuple[str, bool]] = []

    def load_frame(self, frame_id: str, *, with_image: bool = True) -> Frame:
        self.loaded.append((frame_id, with_image))
        return Frame(frame_id=frame_id, scene_id=frame_id.split("/")[0], image=None,
                     depth=self.depth.get(frame_id, half_depth()), cam_k=CAM_K,
                     cam_pose=np.eye(4, dtype=np.float32), voxel_origin=self.origin,
                     target=np.zeros(WORLD, dtype=np.uint8), target_1_16=None)


def world_index_to_eval(index: tuple[int, int, int], protocol_name: str) -> tuple[int, int, int]:
    """Where world voxel (i, j, k) lands in each protocol's evaluation grid (by hand)."""
    i, j, k = index
    return {"nyuv2": (i, k, j), "occscannet": (i, j, k), "occscannet-embodiedocc": (j, i, k)}[protocol_name]


READER_ORDER = {"nyuv2": ("x", "z", "y"), "occscannet": ("x", "y", "z"), "occscannet-embodiedocc": ("x", "y", "z")}


def accumulator(protocol_name: str, **reader_kwargs) -> BreakdownAccumulator:
    reader = MockReader(READER_ORDER[protocol_name], **reader_kwargs)
    return BreakdownAccumulator(load_protocol(protocol_name), reader, visibility_tolerance_m=TOL)


def voxels(groups: dict) -> dict[str, int]:
    return {name: g["voxels"] for name, g in groups.items()}


def test_visibility_groups_hand_computed() -> None:
    acc = accumulator("occscannet")
    wall = np.full(WORLD, 3, dtype=np.uint8)
    acc.add("scene0000_00/00000", wall, wall)
    out = acc.to_dict()
    col = 30 * 60  # voxel columns on each half
    assert voxels(out["visibility"]["groups"]) == {
        "observed_surface": col * 1, "occluded": col * 17, "observed_free": col * 18,
        "outside_frustum": col * 36, "no_depth": 0}
    assert acc.reader.loaded == [("scene0000_00/00000", False)]
    assert out["visibility"]["groups"]["occluded"]["iou"] == 1.0


def test_distance_and_height_groups_hand_computed() -> None:
    acc = accumulator("occscannet")
    gt = np.full(WORLD, 3, dtype=np.uint8)
    acc.add("scene0000_00/00000", gt, gt)
    out = acc.to_dict()
    # heights 0.08 (k + 0.5): [0, .5) k 0-5, [.5, 1) k 6-11, [1, 1.5) k 12-18, [1.5, 2) k 19-24, >= 2 k 25-35
    plane = 60 * 60
    assert voxels(out["height"]["groups"]) == {"0-0.5 m": 6 * plane, "0.5-1 m": 6 * plane, "1-1.5 m": 7 * plane,
                                               "1.5-2 m": 6 * plane, ">=2 m": 11 * plane}
    ii, jj, kk = np.meshgrid(np.arange(60), np.arange(60), np.arange(36), indexing="ij")
    dist = np.sqrt((-2.36 + 0.08 * ii) ** 2 + (-2.36 + 0.08 * jj) ** 2 + (0.54 + 0.08 * kk) ** 2)
    edges = np.array([1.0, 2.0, 3.0, 4.0])
    assert np.abs(dist[..., None] - edges).min() > 1e-5  # no centre within float32 rounding of an edge
    expected = [int(((dist >= lo) & (dist < hi)).sum()) for lo, hi in zip([0, 1, 2, 3, 4], [1, 2, 3, 4, np.inf])]
    assert list(voxels(out["distance"]["groups"]).values()) == expected
    assert sum(expected) == 60 * 60 * 36 and min(expected) > 0  # every band is populated


@pytest.mark.parametrize("protocol_name", ["nyuv2", "occscannet", "occscannet-embodiedocc"])
def test_group_maps_follow_the_protocol_axis_order(protocol_name: str) -> None:
    """One GT-occupied voxel at world (10, 40, 18): surface (i < 30, k = 18), 2.66 m away, 1.48 m high."""
    acc = accumulator(protocol_name)
    shape = tuple(load_protocol(protocol_name).grid_shape)
    gt = np.zeros(shape, dtype=np.uint8)
    gt[world_index_to_eval((10, 40, 18), protocol_name)] = 5
    acc.add("scene0000_00/00000", np.zeros(shape, dtype=np.uint8), gt)
    out = acc.to_dict()

    def holder(partition: str) -> list[str]:
        return [name for name, g in out[partition]["groups"].items() if g["gt_occupied"]]

    assert holder("visibility") == ["observed_surface"]  # a swapped map would put it at i = 40: outside
    assert holder("distance") == ["2-3 m"]
    assert holder("height") == ["1-1.5 m"]


def test_voxels_behind_the_camera_are_outside_the_frustum() -> None:
    # origin z = -1.5: voxel k has z = -1.46 + 0.08 k, so k <= 18 lies behind the camera (z < 0)
    acc = accumulator("occscannet", origin=np.array([-2.4, -2.4, -1.5]))
    gt = np.zeros(WORLD, dtype=np.uint8)
    gt[10, 40, 3] = 2
    acc.add("scene0000_00/00000", gt, gt)
    groups = acc.to_dict()["visibility"]["groups"]
    assert groups["outside_frustum"]["gt_occupied"] == 1
    assert groups["outside_frustum"]["voxels"] >= 60 * 60 * 18


def random_frame(rng: np.random.Generator, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    gt = rng.integers(0, 12, size=shape).astype(np.uint8)
    gt[rng.random(shape) < 0.2] = 255
    pred = np.where(rng.random(shape) < 0.6, gt, rng.integers(0, 12, size=shape)).astype(np.uint8)
    pred[gt == 255] = rng.integers(0, 12, size=int((gt == 255).sum()))
    return pred, gt


@pytest.mark.parametrize("protocol_name", ["nyuv2", "occscannet-embodiedocc"])
def test_partitions_sum_to_the_total_confusion_matrix(protocol_name: str) -> None:
    rng = np.random.default_rng(0)
    shape = tuple(load_protocol(protocol_name).grid_shape)
    acc = accumulator(protocol_name, depth={"s2/00001": None})
    total = np.zeros((12, 12), dtype=np.int64)
    for frame_id in ("s1/00000", "s1/00001", "s2/00001"):
        pred, gt = random_frame(rng, shape)
        acc.add(frame_id, pred, gt)
        frame_cm = confusion_matrix(pred, gt)
        total += frame_cm
    out = json.loads(json.dumps(acc.to_dict(), allow_nan=False))  # JSON-safe
    assert np.array_equal(np.array(out["confusion_matrix"]), total)
    for partition in ("visibility", "distance", "height", "room_size"):
        summed = sum(np.array(g["confusion_matrix"]) for g in out[partition]["groups"].values())
        assert np.array_equal(summed, total), partition
    # the last frame has no depth map: exactly its scored voxels are in no_depth
    assert np.array_equal(np.array(out["visibility"]["groups"]["no_depth"]["confusion_matrix"]), frame_cm)
    assert out["visibility"]["n_frames_without_depth"] == 1 and out["n_frames"] == 3
    from occbench.results import decode_frame_confusions

    scenes = out["scenes"]
    assert [e["scene"] for e in scenes["per_scene"]] == ["s1", "s2"]
    assert [e["n_frames"] for e in scenes["per_scene"]] == [2, 1]
    assert np.array_equal(decode_frame_confusions(scenes["confusion"], 2).sum(axis=0), total)


def test_frame_without_depth_goes_to_no_depth() -> None:
    acc = accumulator("occscannet", depth={"s/0": None})
    gt = np.full(WORLD, 3, dtype=np.uint8)
    acc.add("s/0", gt, gt)
    groups = acc.to_dict()["visibility"]["groups"]
    assert groups["no_depth"]["voxels"] == 60 * 60 * 36
    assert sum(g["voxels"] for g in groups.values()) == 60 * 60 * 36


def test_room_size_and_worst_scenes() -> None:
    acc = accumulator("occscannet")
    big = np.zeros(WORLD, dtype=np.uint8)
    big[:, :, 0] = 2  # floor over the whole grid: 3600 columns x 0.0064 = 23.04 m^2
    big[5:20, 5:20, 1:10] = 5
    small = np.zeros(WORLD, dtype=np.uint8)
    small[:10, :10, 0] = 2  # 100 columns = 0.64 m^2
    small[20:30, 20:30, 1:5] = 8
    acc.add("big/0", big, big)  # perfect prediction
    acc.add("small/0", np.zeros_like(small), small)  # predicts nothing
    out = acc.to_dict()
    rooms = out["room_size"]["groups"]
    assert list(rooms) == ["0-6 m2", "6-12 m2", ">=12 m2"]
    assert [rooms[n]["n_scenes"] for n in rooms] == [1, 0, 1]
    assert rooms[">=12 m2"]["voxels"] == 60 * 60 * 36 and rooms[">=12 m2"]["iou"] == 1.0
    per_scene = {e["scene"]: e for e in out["scenes"]["per_scene"]}
    assert per_scene["big"]["floor_area_m2"] == pytest.approx(23.04)
    assert per_scene["small"]["floor_area_m2"] == pytest.approx(0.64)
    assert [e["scene"] for e in out["scenes"]["worst"]] == ["small", "big"]
    # big: classes 2 and 5 present, both IoU ~1; protocol mIoU counts the 9 absent classes as 0
    assert per_scene["big"]["miou_present"] == pytest.approx(1.0)
    assert per_scene["big"]["miou"] == pytest.approx(2 / 11)
    assert per_scene["small"]["miou_present"] == 0.0


def test_miou_present_ignores_classes_absent_from_gt() -> None:
    protocol = load_protocol("occscannet")
    cm = np.zeros((12, 12), dtype=np.int64)
    cm[2, 2] = 10  # floor perfect
    cm[3, 3], cm[3, 0] = 5, 5  # wall IoU 0.5
    cm[0, 7] = 4  # sofa predicted but absent from GT: not averaged
    assert miou_present(cm, protocol) == pytest.approx(0.75)
    assert miou_present(np.zeros((12, 12)), protocol) is None


def test_bad_input_is_refused_with_the_frame_named() -> None:
    acc = accumulator("occscannet")
    gt = np.zeros(WORLD, dtype=np.uint8)
    with pytest.raises(SubmissionError, match="frame s/1: prediction shape"):
        acc.add("s/1", np.zeros((60, 36, 60), dtype=np.uint8), gt)
    pred = gt.copy()
    pred[0, 0, 0] = 12
    with pytest.raises(SubmissionError, match="frame s/1: prediction values"):
        acc.add("s/1", pred, gt)
    with pytest.raises(ValueError, match="increasing"):
        BreakdownAccumulator(load_protocol("occscannet"), MockReader(), distance_edges_m=(2.0, 1.0))


def test_format_breakdowns_after_json_round_trip() -> None:
    rng = np.random.default_rng(1)
    acc = accumulator("occscannet")
    for frame_id in ("a/0", "b/0"):
        acc.add(frame_id, *random_frame(rng, WORLD))
    result = json.loads(json.dumps({"breakdowns": acc.to_dict()}, sort_keys=True))  # keys sorted as on disk
    text = format_breakdowns(result)
    assert format_breakdowns({}) == ""
    lines = [line for line in text.splitlines() if line.startswith("| ")]
    names = [line.strip("|").split("|")[0].strip() for line in lines]
    assert names[names.index("observed_surface"):names.index("observed_surface") + 5] == [
        "observed_surface", "occluded", "observed_free", "outside_frustum", "no_depth"]
    dist = band_names((1.0, 2.0, 3.0, 4.0), "m")
    assert names[names.index(dist[0]):names.index(dist[0]) + 5] == dist
    g = result["breakdowns"]["height"]["groups"]["1-1.5 m"]
    row = next(line for line in lines if line.startswith("| 1-1.5 m"))
    assert f"{100 * g['miou']:.2f}" in row and f"{100 * g['iou']:.2f}" in row
    assert "Worst scenes of 2" in text


def test_merging_shard_breakdowns_equals_the_unsharded_run() -> None:
    from occbench.evaluation.breakdowns import merge_breakdowns
    from occbench.errors import ResultError

    rng = np.random.default_rng(2)
    frames = [("a/0", *random_frame(rng, WORLD)), ("b/0", *random_frame(rng, WORLD)),
              ("a/1", *random_frame(rng, WORLD)), ("c/0", *random_frame(rng, WORLD))]
    for _, _, gt in frames:
        gt[gt == 2] = 3  # no floor anywhere (small rooms) ...
    frames[2][2][:, :, 0] = 2  # ... but scene a's second frame has a full floor (large room)
    frames[0][2][:4, :4, 0] = 2  # and its first a small one: the scene must keep the larger
    whole, shard0, shard1 = (accumulator("occscannet", depth={"c/0": None}) for _ in range(3))
    for i, (frame_id, pred, gt) in enumerate(frames):
        whole.add(frame_id, pred, gt)
        (shard0 if i in (0, 3) else shard1).add(frame_id, pred, gt)  # scene a spans both shards
    parts = [json.loads(json.dumps(s.to_dict(), sort_keys=True)) for s in (shard0, shard1)]
    merged = merge_breakdowns(parts, load_protocol("occscannet"))
    assert merged == whole.to_dict()
    assert merged["room_size"]["groups"][">=12 m2"]["n_scenes"] == 1
    assert merged["room_size"]["groups"]["0-6 m2"]["n_scenes"] == 2
    parts[1]["distance"]["edges_m"] = [1.0, 2.0]
    with pytest.raises(ResultError, match="settings"):
        merge_breakdowns(parts, load_protocol("occscannet"), origins=["s0.json", "s1.json"])
