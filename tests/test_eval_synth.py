"""End to end on the embedded synthetic benchmark: the CLI resolves the generated default root by itself."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from occbench.cli import cli


@pytest.mark.slow
@pytest.mark.parametrize("name", ["synth-occscannet", "synth-nyuv2"])
def test_ground_truth_copy_scores_perfectly_on_synthetic_data(name: str, tmp_path: Path) -> None:
    from occbench.datasets import open_dataset
    from occbench.protocols import load_protocol
    from occbench.submissions.writer import SubmissionWriter
    from occbench.synth import default_root

    root = default_root(name)  # generated on first use (about a minute), cached afterwards
    reader = open_dataset(name, root)
    proto = load_protocol(name)
    split = "val" if "val" in proto.splits else "test"
    with SubmissionWriter(tmp_path / "pred", {"dataset": name, "method": "GT copy"},
                          grid_shape=tuple(proto.grid_shape)) as writer:  # type: ignore[arg-type]
        for fid in reader.frame_ids(proto.resolve_split(split)):
            # 255 is not a valid prediction: where the GT is unknown, predict empty
            gt = proto.prepare_gt(reader.load_target(fid))
            gt[gt == proto.ignore_id] = proto.empty_id
            writer.add(fid, gt)
    out = tmp_path / "r.json"
    result = CliRunner().invoke(cli, ["eval", "--pred", str(tmp_path / "pred"), "--split", split, "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert data["complete"] is True and data["n_frames"] == data["n_frames_expected"]
    assert data["iou"] == 1.0 and data["precision"] == 1.0 and data["recall"] == 1.0
    present = [c for c, row in zip(proto.classes, data["confusion_matrix"], strict=True) if sum(row)]
    assert all(data["per_class_iou"][c] > 0.9999 for c in present)
