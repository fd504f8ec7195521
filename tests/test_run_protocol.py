"""``run-baseline --protocol``: train and score under any protocol of the dataset (Occ-ScanNet-mini, ISO's
Table 5 setting), refused for another dataset's."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from occbench.cli import cli
from occbench.runs import RunOptions

pytestmark = pytest.mark.usefixtures("private_cache")


def _run(*args: object):  # noqa: ANN202
    return CliRunner().invoke(cli, ["run-baseline", *[str(a) for a in args]], catch_exceptions=False)


def test_the_prior_trains_and_scores_under_occscannet_mini(tiny_occscannet_root: Path, tmp_path: Path) -> None:
    res = _run("prior", "--dataset", "occscannet", "--data-root", tiny_occscannet_root, "--protocol", "occscannet-mini",
               "--out", tmp_path / "mini")
    assert res.exit_code == 0, res.output
    result = json.loads((tmp_path / "mini" / "results.json").read_text())
    assert result["protocol"]["name"] == "occscannet-mini" and result["protocol"]["id"] == "occscannet_mini_iso_v1"
    assert result["n_frames_expected"] == 2007  # the mini val split (the first 2,007 lines of ISO's list)
    default = _run("prior", "--dataset", "occscannet", "--data-root", tiny_occscannet_root, "--out", tmp_path / "full")
    assert default.exit_code == 0, default.output
    full = json.loads((tmp_path / "full" / "results.json").read_text())
    assert full["protocol"]["name"] == "occscannet" and full["n_frames_expected"] == 19764


def test_a_torch_baseline_under_another_protocol(tiny_occscannet_root: Path, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    res = _run("iso", "--dataset", "occscannet", "--data-root", tiny_occscannet_root, "--protocol", "occscannet-mini",
               "--out", tmp_path / "iso", "--set", "data.image_size=64x48", "--set", "model.feature=4",
               "--set", "model.decoder_features=32", "--set", "model.depthnet_mid=8", "--set", "train.max_steps=1",
               "--epochs", "1", "--threads", "1")
    assert res.exit_code == 0, res.output
    result = json.loads((tmp_path / "iso" / "results.json").read_text())
    assert result["protocol"]["name"] == "occscannet-mini"
    assert result["extra"]["run"]["protocol"] == "occscannet-mini"
    assert json.loads((tmp_path / "iso" / "predictions" / "submission.json").read_text())["protocol"] == \
        "occscannet-mini"


@pytest.mark.parametrize(("protocol", "line"), [
    ("nyuv2", "error: protocol 'nyuv2' scores dataset 'nyuv2', not 'occscannet'"),
    ("nope", "error: unknown protocol 'nope'; known:"),
    ("occscannet,occscannet-mini", "error: --protocol occscannet,occscannet-mini: a run trains and scores under "
                                   "one protocol; give one name"),
])
def test_a_protocol_that_does_not_fit_is_one_line(tiny_occscannet_root: Path, tmp_path: Path, protocol: str,
                                                  line: str) -> None:
    res = _run("prior", "--dataset", "occscannet", "--data-root", tiny_occscannet_root, "--protocol", protocol,
               "--out", tmp_path / "x")
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert [ln for ln in res.output.splitlines() if ln.startswith("error:")][0].startswith(line)
    assert not (tmp_path / "x").exists()


def test_the_default_folder_names_the_protocol() -> None:
    assert RunOptions(dataset="occscannet", protocol="occscannet-mini").output_dir("iso") == \
        Path("runs/iso-occscannet-occscannet-mini-cpu-seed0")
    assert RunOptions(dataset="occscannet").output_dir("iso") == Path("runs/iso-occscannet-cpu-seed0")
