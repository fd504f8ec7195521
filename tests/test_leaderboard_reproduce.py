"""scripts/reproduce_submissions.sh: runs each baseline, copies its results.json next to a generated meta.json
and re-renders the leaderboard. Driven here with a stand-in `occbench` whose run-baseline writes a small
valid result (the real baselines are too slow for a test); every other command is the real CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from occbench.leaderboard.collect import collect_entries
from occbench.leaderboard.reproduced import reproducible_slugs

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "reproduce_submissions.sh"

STUB = '''#!{python}
import importlib.util, sys
from pathlib import Path
args = sys.argv[1:]
if args and args[0] == "run-baseline":
    spec = importlib.util.spec_from_file_location("mh", "{repo}/tests/data/historic/make_historic.py")
    mh = importlib.util.module_from_spec(spec); spec.loader.exec_module(mh)
    from occbench.results import write_result
    out = Path(args[args.index("--out") + 1])
    frac = float(args[args.index("--train-fraction") + 1])
    frames = ["scene0000_00/00000", "scene0001_00/00000"]
    result = mh.build_result("synth-occscannet", "synth-occscannet", "val", frames,
                             mh.frame_confusions(2, int(frac * 10)),
                             extra={{"run": {{"baseline": args[1], "train_fraction": frac,
                                              "seed": int(args[args.index("--seed") + 1])}}}})
    write_result(result, out / "results.json")
else:
    from occbench.cli import main
    main(args)
'''


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_reproduce_script_writes_entries_and_a_fresh_leaderboard(tmp_path: Path) -> None:
    stub = tmp_path / "occbench"
    stub.write_text(STUB.format(python=sys.executable, repo=REPO))
    stub.chmod(0o755)
    subs, board = tmp_path / "submissions", tmp_path / "LEADERBOARD.md"
    env = {**os.environ, "OCCBENCH": str(stub), "RUNS": str(tmp_path / "runs"), "SUBMISSIONS": str(subs),
           "LEADERBOARD": str(board)}
    proc = subprocess.run(["bash", str(SCRIPT)], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in subs.iterdir()) == ["synth-iso", "synth-iso-10pct", "synth-iso-50pct",
                                                      "synth-iso-seed1", "synth-monoscene", "synth-monoscene-10pct",
                                                      "synth-monoscene-50pct", "synth-monoscene-seed1", "synth-prior"]
    # the script runs the table the leaderboard reads to label rows "reproduced here"
    assert {p.name for p in subs.iterdir()} == reproducible_slugs()
    collected = collect_entries(subs)
    assert collected.problems == []
    meta = json.loads((subs / "synth-iso-10pct" / "meta.json").read_text())
    assert meta["training_data_fraction"] == 0.1 and meta["source"] == "reproduced"
    assert meta["pretrained_depth_prior"] is None
    assert "simulated" in meta["extra_data"][0]
    text = board.read_text()
    assert "| floor | prior (non-learned) |" in text
    assert "### Data scaling: synthetic Occ-ScanNet (embedded), protocol `synth-occscannet`" in text
    assert "| ISO (re-implemented) | reproduced here (`submissions/synth-iso-10pct`, 2 frames) | 10 % |" in text
    # no stray temporary files
    assert not list(subs.rglob("*.tmp"))


def test_reproduce_script_filter_runs_only_matching_entries(tmp_path: Path) -> None:
    stub = tmp_path / "occbench"
    stub.write_text(STUB.format(python=sys.executable, repo=REPO))
    stub.chmod(0o755)
    subs = tmp_path / "submissions"
    env = {**os.environ, "OCCBENCH": str(stub), "RUNS": str(tmp_path / "runs"), "SUBMISSIONS": str(subs),
           "LEADERBOARD": str(tmp_path / "LB.md")}
    proc = subprocess.run(["bash", str(SCRIPT), "prior"], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert [p.name for p in subs.iterdir()] == ["synth-prior"]
