"""End to end: ``occbench eval --breakdowns --ci`` on a small generated synthetic Occ-ScanNet, then
``occbench breakdown`` and ``occbench compare``. Checks that the visibility groups line up with the data
(rendered depth vs GT labels) and that a transposed submission triggers the axis-order warning.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    from occbench.cli import cli

    root = tmp_path_factory.mktemp("synth") / "occscannet"
    res = CliRunner().invoke(cli, ["data", "synth", "--format", "occscannet", "--out", str(root), "--scenes", "4",
                                   "--views-per-scene", "6", "--seed", "3"])
    assert res.exit_code == 0, res.output
    return root


def write_predictions(root, out, *, noise: float, transpose: bool, seed: int = 0) -> None:
    from occbench.datasets import open_dataset
    from occbench.protocols import load_protocol

    reader = open_dataset("occscannet", root)
    proto = load_protocol("occscannet")
    rng = np.random.default_rng(seed)
    for frame_id in reader.frame_ids(proto.resolve_split("val")):
        pred = proto.prepare_gt(reader.load_target(frame_id)).copy()
        flip = rng.random(pred.shape) < noise
        pred[flip] = rng.integers(0, 12, size=int(flip.sum()))
        if transpose:
            pred = np.ascontiguousarray(np.swapaxes(pred, 0, 1))
        path = out / f"{frame_id}.npy"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, pred.astype(np.uint8))


def evaluate(root, pred, out) -> dict:
    from occbench.cli import cli

    res = CliRunner().invoke(cli, ["eval", "--pred", str(pred), "--split", "val", "--dataset", "occscannet",
                                   "--data-root", str(root), "--protocol", "occscannet", "--partial", "--ci",
                                   "--n-resamples", "500", "--breakdowns", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return json.loads(out.read_text())


def test_eval_breakdowns_ci_compare_on_synthetic_data(synth_root, tmp_path) -> None:
    from occbench.cli import cli

    write_predictions(synth_root, tmp_path / "good", noise=0.05, transpose=False)
    write_predictions(synth_root, tmp_path / "noisy", noise=0.3, transpose=False, seed=1)
    write_predictions(synth_root, tmp_path / "swapped", noise=0.05, transpose=True)
    good = evaluate(synth_root, tmp_path / "good", tmp_path / "good.json")
    noisy = evaluate(synth_root, tmp_path / "noisy", tmp_path / "noisy.json")
    swapped = evaluate(synth_root, tmp_path / "swapped", tmp_path / "swapped.json")

    vis = good["breakdowns"]["visibility"]["groups"]
    share = {name: g["gt_occupied"] / g["voxels"] for name, g in vis.items() if g["voxels"]}
    # the rendered depth sees the labelled surfaces: surface voxels are mostly occupied, seen-free ones empty
    assert share["observed_surface"] > 0.5
    assert share["observed_free"] < 0.05
    assert good["breakdowns"]["n_frames"] == good["n_frames"]
    total = np.array(good["confusion_matrix"])
    for partition in ("visibility", "distance", "height", "room_size"):
        groups = good["breakdowns"][partition]["groups"].values()
        assert np.array_equal(sum(np.array(g["confusion_matrix"]) for g in groups), total)
    lo, hi = good["ci"]["miou"]
    assert lo <= good["miou"] <= hi and good["ci"]["n_scenes"] == 4

    assert good["axis_check"]["warning"] is None
    assert "swapped" in swapped["axis_check"]["warning"]

    runner = CliRunner()
    res = runner.invoke(cli, ["breakdown", str(tmp_path / "good.json")])
    assert res.exit_code == 0 and "observed_surface" in res.output and "Worst scenes of 4" in res.output
    res = runner.invoke(cli, ["compare", str(tmp_path / "good.json"), str(tmp_path / "noisy.json"),
                              "--n-resamples", "500", "--out", str(tmp_path / "cmp.json")])
    assert res.exit_code == 0, res.output
    cmp = json.loads((tmp_path / "cmp.json").read_text())
    assert cmp["miou"]["delta"] == pytest.approx(good["miou"] - noisy["miou"])
    assert cmp["miou"]["delta"] > 0 and cmp["miou"]["ci"][0] > 0


def test_sharded_eval_with_breakdowns_merges_to_the_unsharded_result(synth_root, tmp_path) -> None:
    from occbench.cli import cli

    write_predictions(synth_root, tmp_path / "pred", noise=0.1, transpose=False)
    common = ["eval", "--pred", str(tmp_path / "pred"), "--split", "val", "--dataset", "occscannet",
              "--data-root", str(synth_root), "--protocol", "occscannet", "--partial", "--breakdowns"]
    runner = CliRunner()
    assert runner.invoke(cli, [*common, "--out", str(tmp_path / "whole.json")]).exit_code == 0
    for i in range(2):
        res = runner.invoke(cli, [*common, "--shard", f"{i}/2", "--out", str(tmp_path / f"s{i}.json")])
        assert res.exit_code == 0, res.output
    res = runner.invoke(cli, ["merge", str(tmp_path / "s0.json"), str(tmp_path / "s1.json"),
                              "--out", str(tmp_path / "merged.json")])
    assert res.exit_code == 0, res.output
    whole = json.loads((tmp_path / "whole.json").read_text())
    merged = json.loads((tmp_path / "merged.json").read_text())
    assert merged["breakdowns"] == whole["breakdowns"]
    assert merged["confusion_matrix"] == whole["confusion_matrix"]
