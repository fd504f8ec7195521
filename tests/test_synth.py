"""occbench.synth: official layouts, keys/dtypes/shapes, determinism, label/image alignment, readers, CLI."""

from __future__ import annotations

import hashlib
import re
import threading
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

import occbench.synth as synth
from occbench.reporting.preview import preview_frame_png
from occbench.cli import cli
from occbench.datasets import open_dataset
from occbench.datasets.formats import decode_depth_png_values, decode_sscnet_bin
from occbench.errors import DataError, UsageError
from occbench.geometry import VIS_SURFACE, vox2pix, voxel_centres, voxel_visibility
from occbench.protocols import load_protocol
from occbench.io.safe_pickle import safe_load
from occbench.synth.generator import (
    AUTHOR_PREFIX,
    NYU_CAM_K,
    OCCSCANNET_CAM_K,
    SynthConfig,
    generate_dataset,
    synth_scene_frames,
)
from occbench.synth.layout import SHELL_THICKNESS

SMALL_OCC = SynthConfig("occscannet", scenes=2, views_per_scene=10, seed=5)
SMALL_NYU = SynthConfig("nyuv2", scenes=4, views_per_scene=1, seed=5)


def _digest_tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def occ_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "occ"
    generate_dataset(SMALL_OCC, root)
    return root


@pytest.fixture(scope="module")
def nyu_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "nyu"
    generate_dataset(SMALL_NYU, root)
    return root


# ------------------------------------------------------------------------------------------- layouts
def test_occscannet_layout_lists_and_split(occ_root: Path) -> None:
    train = (occ_root / "train_subscenes.txt").read_text().splitlines()
    val = (occ_root / "val_subscenes.txt").read_text().splitlines()
    assert len(train) == 14 and len(val) == 6 and not set(train) & set(val)
    for line in train + val:
        assert re.fullmatch(r"gathered_data/scene\d{4}_00/\d{5}\.pkl", line) and len(line) == 36
    for scene in ("scene0000_00", "scene0001_00"):  # 7/3 within each room, as ISO's split
        assert sum(line.split("/")[1] == scene for line in train) == 7
        assert sum(line.split("/")[1] == scene for line in val) == 3
    for line in train + val:
        scene, frame = line[len("gathered_data/"):-len(".pkl")].split("/")
        assert (occ_root / "gathered_data" / scene / f"{frame}.pkl").is_file()
        assert (occ_root / "posed_images" / scene / f"{frame}.jpg").is_file()
        assert (occ_root / "posed_images" / scene / f"{frame}.png").is_file()


def test_occscannet_pickle_keys_dtypes_shapes(occ_root: Path) -> None:
    obj = safe_load(occ_root / "gathered_data" / "scene0001_00" / "00004.pkl")
    assert set(obj) == {"img", "depth_gt", "cam_pose", "intrinsic", "voxel_origin", "target_1_4", "target_1_16"}
    assert obj["img"] == f"{AUTHOR_PREFIX}/scene0001_00/00004.jpg" and obj["img"].startswith("/home/hongxiao.yu/")
    assert obj["depth_gt"] == f"{AUTHOR_PREFIX}/scene0001_00/00004.png"
    assert obj["cam_pose"].shape == (4, 4) and obj["cam_pose"].dtype.kind == "f"
    np.testing.assert_array_equal(obj["cam_pose"][3], [0, 0, 0, 1])
    np.testing.assert_allclose(obj["cam_pose"][:3, :3] @ obj["cam_pose"][:3, :3].T, np.eye(3), atol=1e-5)
    assert obj["intrinsic"].shape == (4, 4)
    np.testing.assert_array_equal(obj["intrinsic"][:3, :3], OCCSCANNET_CAM_K)
    assert obj["voxel_origin"].shape == (3,)
    assert obj["target_1_4"].shape == (60, 60, 36) and obj["target_1_4"].dtype == np.uint8
    assert obj["target_1_16"].shape == (15, 15, 9) and obj["target_1_16"].dtype == np.uint8
    assert set(np.unique(obj["target_1_4"])) <= set(range(12)) | {255}
    # camera at human height
    assert 1.2 <= obj["cam_pose"][2, 3] <= 1.7
    rgb = Image.open(occ_root / "posed_images" / "scene0001_00" / "00004.jpg")
    assert rgb.format == "JPEG" and rgb.mode == "RGB" and rgb.size == (640, 480)
    depth = Image.open(occ_root / "posed_images" / "scene0001_00" / "00004.png")
    assert depth.format == "PNG" and depth.mode in ("I;16", "I") and depth.size == (640, 480)
    mm = np.asarray(depth.convert("I"))
    assert 200 < mm.min() and mm.max() < 12000  # millimetres inside a room


def test_nyuv2_layout_bin_pickle_png(nyu_root: Path) -> None:
    bins = sorted((nyu_root / "NYUtrain").glob("*.bin")) + sorted((nyu_root / "NYUtest").glob("*.bin"))
    assert len(bins) == 4 and len(list((nyu_root / "NYUtest").glob("*.bin"))) >= 1
    for path in bins:
        name = path.stem
        assert re.fullmatch(r"NYU\d{4}_0000", name)
        origin, pose, raw = decode_sscnet_bin(path.read_bytes(), str(path))
        assert raw.shape == (240, 144, 240)
        assert set(np.unique(raw)) <= set(range(37)) | {255}
        pkl = safe_load(nyu_root / "base" / path.parent.name / f"{name}.pkl")
        assert set(pkl) == {"cam_pose", "voxel_origin", "name", "target_1_4", "target_1_16"}
        assert pkl["name"] == name
        assert pkl["cam_pose"].dtype == np.float32 and pkl["voxel_origin"].dtype == np.float32
        np.testing.assert_array_equal(pkl["cam_pose"], pose)
        np.testing.assert_array_equal(pkl["voxel_origin"], origin)
        assert pkl["target_1_4"].shape == (60, 36, 60) and pkl["target_1_4"].dtype == np.uint8
        assert pkl["target_1_16"].shape == (15, 9, 15)
        color = Image.open(path.with_name(f"{name}_color.jpg"))
        assert color.size == (640, 480) and color.mode == "RGB"
        values = np.asarray(Image.open(path.with_suffix(".png")).convert("I")).astype(np.uint16)
        depth = decode_depth_png_values(values)
        assert 0.2 < depth.min() and depth.max() < 12.0  # the bit rotation was applied (raw mm would not fit)


# --------------------------------------------------------------------------------------- determinism
def test_same_seed_gives_byte_identical_files(occ_root: Path, nyu_root: Path, tmp_path: Path) -> None:
    generate_dataset(SMALL_OCC, tmp_path / "again")
    assert _digest_tree(tmp_path / "again") == _digest_tree(occ_root)
    generate_dataset(SMALL_NYU, tmp_path / "again_nyu")
    assert _digest_tree(tmp_path / "again_nyu") == _digest_tree(nyu_root)


def test_different_seed_gives_different_data(occ_root: Path, tmp_path: Path) -> None:
    other = SynthConfig("occscannet", scenes=2, views_per_scene=10, seed=6)
    generate_dataset(other, tmp_path / "other")
    a, b = _digest_tree(occ_root), _digest_tree(tmp_path / "other")
    assert a.keys() == b.keys()
    changed = [k for k in a if k.endswith((".jpg", ".png", ".pkl")) and a[k] != b[k]]
    assert len(changed) == len([k for k in a if k.endswith((".jpg", ".png", ".pkl"))])


# ----------------------------------------------------------------------------------------- alignment
def _surface_agreement(frame, target_world: np.ndarray) -> tuple[int, int]:
    """(agreeing, total) occupied voxels on the observed surface whose centre's pixel shows their class."""
    proj = vox2pix(frame.camera.cam_pose, frame.camera.cam_k, frame.camera.voxel_origin)
    vis = voxel_visibility(proj, frame.depth)
    labels = target_world.ravel()
    seen = (labels > 0) & (labels < 255) & (vis == VIS_SURFACE)
    u, v = proj.projected_pix[seen].T
    return int(np.count_nonzero(frame.classes[v, u] == labels[seen])), int(seen.sum())


def test_labels_line_up_with_the_rendered_image() -> None:
    """Occupied voxels on the observed surface project (vox2pix) onto pixels of their own class.

    The misses are voxels at contact edges (a wall voxel beside a wardrobe's side face, a window's rim);
    reading the same targets with axes 0 and 1 swapped (the Occ-ScanNet axis question) must score far lower.
    """
    hits = total = swapped_hits = swapped_total = 0
    for scene_index in range(3):
        _, frames = synth_scene_frames(11, scene_index, 2, OCCSCANNET_CAM_K)
        for frame in frames:
            agree, seen = _surface_agreement(frame, frame.target_1_4)
            assert seen > 300 and agree / seen > 0.8
            hits, total = hits + agree, total + seen
            s_agree, s_seen = _surface_agreement(frame, np.ascontiguousarray(frame.target_1_4.transpose(1, 0, 2)))
            swapped_hits, swapped_total = swapped_hits + s_agree, swapped_total + s_seen
    assert hits / total > 0.9
    assert swapped_hits / max(swapped_total, 1) < hits / total - 0.1


def test_unknown_outside_the_room_and_empty_inside() -> None:
    scene, frames = synth_scene_frames(3, 0, 2, OCCSCANNET_CAM_K)
    lx, ly, h = scene.size
    t = SHELL_THICKNESS
    lo, hi, _, _ = scene.box_arrays()
    for frame in frames:
        c = voxel_centres(frame.camera.voxel_origin).astype(np.float64)
        labels = frame.target_1_4.ravel()
        half = 0.04 + 1e-6  # the whole voxel is beyond the shell
        outside = ((c[:, 0] < -t - half) | (c[:, 0] > lx + t + half) | (c[:, 1] < -t - half)
                   | (c[:, 1] > ly + t + half) | (c[:, 2] > h + t + half))
        assert outside.sum() > 0 and np.all(labels[outside] == 255)
        inside = ((c[:, 0] > half) & (c[:, 0] < lx - half) & (c[:, 1] > half) & (c[:, 1] < ly - half)
                  & (c[:, 2] > half) & (c[:, 2] < h - half))
        near_box = np.zeros(len(c), dtype=bool)
        for blo, bhi in zip(lo, hi):
            near_box |= np.all((c > blo - 0.08) & (c < bhi + 0.08), axis=1)
        free = inside & ~near_box
        assert free.sum() > 1000 and np.all(labels[free] == 0)
        assert not np.any(labels[inside] == 255)
        # the floor is the first voxel layer, every wall voxel is within the shell
        grid = frame.target_1_4
        assert np.all(np.isin(grid[:, :, 0], (2, 255)))


# ------------------------------------------------------------------------------------------- readers
def test_occscannet_reader_loads_synthetic_frames(occ_root: Path) -> None:
    reader = open_dataset("synth-occscannet", occ_root)
    proto = load_protocol("synth-occscannet")
    ids = reader.frame_ids(proto.resolve_split("val"))
    assert len(ids) == 6 and all(re.fullmatch(r"scene\d{4}_00/\d{5}", i) for i in ids)
    frame = reader.load_frame(ids[0])
    raw = safe_load(occ_root / "gathered_data" / f"{ids[0]}.pkl")
    assert frame.image is not None and frame.image.shape == (480, 640, 3)
    assert frame.depth is not None and frame.depth.shape == (480, 640)
    np.testing.assert_allclose(frame.cam_k, OCCSCANNET_CAM_K)
    np.testing.assert_array_equal(frame.target, raw["target_1_4"])
    # the depth PNG is the z-depth of the voxels on the observed surface (same geometry as the labels)
    proj = vox2pix(frame.cam_pose, frame.cam_k, frame.voxel_origin)
    vis = voxel_visibility(proj, frame.depth)
    assert np.count_nonzero((vis == VIS_SURFACE) & (frame.target.ravel() > 0) & (frame.target.ravel() < 255)) > 300


def test_nyuv2_reader_pickles_agree_with_bins(nyu_root: Path) -> None:
    from occbench.datasets.nyuv2 import targets_from_bin

    reader = open_dataset("synth-nyuv2", nyu_root)
    proto = load_protocol("synth-nyuv2")
    ids = reader.frame_ids(proto.resolve_split("train")) + reader.frame_ids(proto.resolve_split("test"))
    assert len(ids) == 4
    for fid in ids:
        frame = reader.load_frame(fid)
        sub = "NYUtrain" if (nyu_root / "NYUtrain" / f"{fid}.bin").is_file() else "NYUtest"
        from_bin = targets_from_bin(nyu_root / sub / f"{fid}.bin")  # MonoScene preprocessing of our .bin
        np.testing.assert_array_equal(frame.target, from_bin.target_1_4)
        np.testing.assert_array_equal(reader.load_target_1_16(fid), from_bin.target_1_16)
        np.testing.assert_allclose(frame.cam_k, NYU_CAM_K)
        assert frame.image is not None and frame.depth is not None and frame.depth.min() > 0.2


def test_preview_frame_png(occ_root: Path, nyu_root: Path, tmp_path: Path) -> None:
    for root, fid in ((occ_root, "scene0000_00/00000"), (nyu_root, "NYU0001_0000")):
        out = preview_frame_png(root, fid, tmp_path / "f.png")
        img = Image.open(out)
        assert img.width > 4 * 300 and img.height > 240
    with pytest.raises(DataError):
        preview_frame_png(tmp_path, "x", tmp_path / "g.png")


# ------------------------------------------------------------------------------------ default + CLI
def test_default_root_generates_once_and_survives_a_race(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setitem(synth.DEFAULT_CONFIGS, "synth-nyuv2", SynthConfig("nyuv2", 2, 1, 0))
    with pytest.raises(DataError, match="not generated"):
        synth.default_root("synth-nyuv2", generate=False)
    roots: list[Path] = []
    threads = [threading.Thread(target=lambda: roots.append(synth.default_root("synth-nyuv2"))) for _ in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(roots) == 2 and roots[0] == roots[1]
    root = roots[0]
    assert root == tmp_path / "cache" / "synth" / f"synth-nyuv2-v{synth.SYNTH_VERSION}-seed0"
    assert synth.read_info(root)["frames"] == {"train": 1, "test": 1}
    leftovers = [p.name for p in root.parent.iterdir() if ".tmp-" in p.name]
    assert leftovers == []
    stamp = (root / "synth.json").stat().st_mtime_ns
    assert synth.default_root("synth-nyuv2", generate=False) == root
    assert (root / "synth.json").stat().st_mtime_ns == stamp
    from occbench.datasets import resolve_root

    monkeypatch.delenv("OCCBENCH_SYNTH_NYUV2_ROOT", raising=False)
    assert resolve_root("synth-nyuv2", None) == root
    with pytest.raises(UsageError):
        synth.default_root("nyuv2")
    # a cached directory made from another configuration is refused, not silently used
    monkeypatch.setitem(synth.DEFAULT_CONFIGS, "synth-nyuv2", SynthConfig("nyuv2", 3, 1, 0))
    with pytest.raises(DataError, match="delete it to regenerate"):
        synth.default_root("synth-nyuv2")


def test_default_root_removes_what_a_killed_generation_left(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Old code: a first-use generation killed with SIGKILL left ``.<name>.tmp-<pid>`` (51 MB for the default
    synth-occscannet) beside the default root, and no later run ever removed it."""
    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setitem(synth.DEFAULT_CONFIGS, "synth-nyuv2", SynthConfig("nyuv2", 2, 1, 0))
    path = synth.default_root_path("synth-nyuv2")
    killed = path.parent / f".{path.name}.tmp-999999999"
    (killed / "NYUtrain").mkdir(parents=True)
    (killed / "NYUtrain" / "NYU0000_0000.bin").write_bytes(b"half")
    assert synth.default_root("synth-nyuv2") == path
    assert [p.name for p in path.parent.iterdir() if ".tmp-" in p.name] == []


def test_cli_synth_writes_and_reports_errors(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "cli"
    res = runner.invoke(cli, ["data", "synth", "--format", "nyuv2", "--out", str(out), "--scenes", "3"])
    assert res.exit_code == 0, res.output
    assert "wrote 3 frames" in res.output and (out / "base").is_dir()
    again = runner.invoke(cli, ["data", "synth", "--format", "nyuv2", "--out", str(out), "--scenes", "3"])
    assert again.exit_code == 2 and "not an empty directory" in again.output and "Traceback" not in again.output
    bad = runner.invoke(cli, ["data", "synth", "--format", "occscannet", "--out", str(tmp_path / "b"),
                              "--scenes", "0"])
    assert bad.exit_code == 2 and "--scenes must be >= 1" in bad.output
    assert not (tmp_path / "b").exists()
    missing = runner.invoke(cli, ["data", "synth", "--out", str(tmp_path / "c")])
    assert missing.exit_code == 2 and "--format" in missing.output


def test_class_fill_equals_mapped_raw_fill() -> None:
    """The fast 12-class fill used for the targets equals MonoScene's 36->11 map of the raw-id grid."""
    from occbench.labels import nyu36_to_11_table
    from occbench.synth.generator import scene_rng
    from occbench.synth.layout import generate_scene, sample_cameras
    from occbench.synth.voxelize import raw_fine_grid

    rng = scene_rng(9, 0)
    scene, footprints = generate_scene(rng)
    (cam,) = sample_cameras(rng, scene, footprints, 1, NYU_CAM_K)
    raw = raw_fine_grid(scene, cam.voxel_origin)
    assert len(np.unique(raw)) >= 5
    np.testing.assert_array_equal(raw_fine_grid(scene, cam.voxel_origin, classes=True), nyu36_to_11_table()[raw])
