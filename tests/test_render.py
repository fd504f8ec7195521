"""Tests of the isometric voxel renderer and `occbench render`."""

from __future__ import annotations

import io
import os

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from occbench.cli import cli
from occbench.labels import CLASS_COLORS
from occbench.reporting.render import (
    BACKGROUND,
    camera_basis,
    camera_facing_azimuth,
    render_grids_png,
    render_voxels,
    to_world_order,
    visible_voxels,
)


def _colours(img: np.ndarray) -> set[tuple[int, int, int]]:
    return {tuple(int(v) for v in c) for c in np.unique(img.reshape(-1, 3), axis=0)}


def test_empty_grid_is_background() -> None:
    img = render_voxels(np.zeros((10, 10, 6), np.uint8))
    assert _colours(img) == {BACKGROUND}


def test_single_voxel_top_face_has_the_class_colour() -> None:
    grid = np.zeros((10, 10, 6), np.uint8)
    grid[5, 5, 2] = 2
    img = render_voxels(grid)
    assert tuple(CLASS_COLORS[2]) in _colours(img)  # the top face is drawn unshaded
    assert (img != BACKGROUND).any(axis=2).sum() > 20


def test_unknown_and_empty_and_hidden_classes_are_not_drawn() -> None:
    grid = np.full((8, 8, 4), 255, np.uint8)
    grid[0, 0, 0] = 0
    assert _colours(render_voxels(grid)) == {BACKGROUND}
    grid[:] = 1
    assert _colours(render_voxels(grid, hidden_classes=(1,))) == {BACKGROUND}


def test_nearer_voxel_occludes_farther_one() -> None:
    forward, _, _ = camera_basis(0.0, 0.0)  # looking along +x, horizontally
    grid = np.zeros((10, 3, 3), np.uint8)
    grid[2, 1, 1] = 5  # near
    grid[7, 1, 1] = 8  # far, exactly behind it
    img = render_voxels(grid, azimuth_deg=0.0, elevation_deg=0.0)
    colours = _colours(img)
    assert tuple(CLASS_COLORS[8]) not in colours and not any(
        np.allclose(c, np.asarray(CLASS_COLORS[8]) * s, atol=1) for c in colours for s in (0.78, 0.62, 0.55))
    assert forward[0] == pytest.approx(1.0)


def test_hidden_interior_voxels_are_culled() -> None:
    occupied = np.ones((5, 5, 5), bool)
    forward, _, _ = camera_basis(45.0, 30.0)
    idx = visible_voxels(occupied, forward)
    # only the three faces toward the viewer: 5^3 - 4^3 voxels
    assert len(idx) == 5 ** 3 - 4 ** 3


def test_to_world_order_for_nyuv2() -> None:
    stored = np.zeros((60, 36, 60), np.uint8)  # (X, Z, Y)
    stored[1, 2, 3] = 7
    world = to_world_order(stored, ("x", "z", "y"))
    assert world.shape == (60, 60, 36) and world[1, 3, 2] == 7


def test_camera_facing_azimuth_follows_the_camera() -> None:
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=float)  # camera z axis = world +y
    assert camera_facing_azimuth(pose) == pytest.approx(90.0)
    assert camera_facing_azimuth(None, default=12.0) == 12.0


def test_side_by_side_png() -> None:
    gt = np.zeros((60, 60, 36), np.uint8)
    gt[:, :, 0] = 2
    gt[10:20, 10:20, 1:8] = 8
    png = render_grids_png(np.zeros((48, 64, 3), np.uint8), gt, gt, ("x", "y", "z"), title="t")
    image = Image.open(io.BytesIO(png))
    assert image.format == "PNG" and image.size[0] > 2 * image.size[1]


def test_cli_render_without_a_root_is_a_clear_error(tmp_path: pytest.TempPathFactory, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.delenv("OCCBENCH_NYUV2_ROOT", raising=False)
    res = CliRunner().invoke(cli, ["render", "--dataset", "nyuv2", "--frame", "NYU0001_0000", "--out",
                                   "x.png"])
    assert res.exit_code == 2
    assert "no ground-truth root" in res.output and "Traceback" not in res.output


def test_cli_render_end_to_end_on_a_tiny_synthetic_dataset(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from occbench.datasets import open_dataset
    from occbench.protocols import load_protocol

    root = tmp_path / "synth"
    res = CliRunner().invoke(cli, ["data", "synth", "--format", "occscannet", "--out", str(root), "--scenes", "1",
                                   "--views-per-scene", "2"])
    if res.exit_code != 0:
        pytest.skip(f"synthetic writer not usable here: {res.output.strip()[:200]}")
    protocol = load_protocol("synth-occscannet")
    reader = open_dataset("synth-occscannet", root)
    frame_id = reader.frame_ids(protocol.resolve_split("val"))[0]
    gt = protocol.prepare_gt(reader.load_target(frame_id))
    pred_file = tmp_path / "pred" / f"{frame_id}.npy"
    pred_file.parent.mkdir(parents=True)
    np.save(pred_file, gt)
    out = tmp_path / "frame.png"
    res = CliRunner().invoke(cli, ["render", "--pred", str(tmp_path / "pred"), "--frame", frame_id, "--out", str(out),
                                   "--dataset", "synth-occscannet", "--data-root", str(root)])
    assert res.exit_code == 0, res.output
    image = Image.open(out)
    assert image.format == "PNG" and image.size[0] > 2 * image.size[1]
    # a prediction for a frame that is not there is a one-line error naming the folder
    res = CliRunner().invoke(cli, ["render", "--pred", str(tmp_path / "pred"), "--frame", "scene9999_00/00000",
                                   "--out", str(tmp_path / "x.png"), "--dataset", "synth-occscannet",
                                   "--data-root", str(root)])
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert not (tmp_path / "x.png").exists()
    # it says the frame is not listed (it used to say "listed but its pickle is missing")
    assert res.stderr.strip() == (f"error: {root}: frame 'scene9999_00/00000' is in none of the split lists of "
                                  "protocol synth-occscannet (train, val)")
    # a frame the scan refused says why (it used to say only "no prediction for frame ...")
    outside = tmp_path / "outside.npy"
    np.save(outside, gt)
    pred_file.unlink()
    pred_file.symlink_to(outside)
    for reason in (f"{pred_file}: symlink pointing outside the submission (-> {outside})",
                   f"{pred_file}: a FIFO (named pipe), not a regular file"):
        if "FIFO" in reason:
            pred_file.unlink()
            os.mkfifo(pred_file)
        res = CliRunner().invoke(cli, ["render", "--pred", str(tmp_path / "pred"), "--frame", frame_id, "--out",
                                       str(tmp_path / "x.png"), "--dataset", "synth-occscannet", "--data-root",
                                       str(root)])
        assert res.exit_code == 2 and "Traceback" not in res.output
        assert res.stderr.strip() == (f"error: {tmp_path / 'pred'}: no usable prediction for frame {frame_id!r}: "
                                      f"{reason}")
    assert not (tmp_path / "x.png").exists()
