"""One rank's failure ends the whole run within seconds, its message printed once
(occbench_baselines.common.failures)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from occbench.errors import DataError  # noqa: E402
from occbench.runs import RankStopped  # noqa: E402
from occbench_baselines.common.distributed import DistInfo  # noqa: E402
from occbench_baselines.common.failures import FAILURE_KEY, FailureWatch  # noqa: E402


def _store():  # noqa: ANN202
    import torch.distributed as dist

    return dist.HashStore()


def test_the_first_failure_is_published_and_goes_on_to_the_cli() -> None:
    store = _store()
    with pytest.raises(DataError, match="broken"):
        with FailureWatch(DistInfo(rank=1, world=2), store=store, poll_s=0.05):
            raise DataError("frame x: broken")
    assert store.get(FAILURE_KEY) == b"1 2"


def test_a_rank_whose_sibling_failed_stops_quietly_with_its_status() -> None:
    """What reaches the other rank (a collective that lost its peer) is a consequence: it stops without a word
    and with the failing rank's exit status; so does a second rank that fails later."""
    store = _store()
    store.set(FAILURE_KEY, "1 2")
    for error in (RuntimeError("Connection closed by peer"), DataError("another frame")):
        with pytest.raises(RankStopped) as info:
            with FailureWatch(DistInfo(rank=0, world=2), store=store, poll_s=0.05, grace_s=30):
                raise error
        assert (info.value.exit_status, info.value.rank) == (2, 1)


def test_a_rank_blocked_in_a_collective_is_ended_by_the_watch() -> None:
    """NCCL: the other rank's all-reduce never returns. The watch ends the process after its grace time with the
    failing rank's status (``end_process`` stands in for ``os._exit`` here)."""
    store = _store()
    ended: list[tuple[int, float]] = []
    released = threading.Event()

    def end_process(status: int) -> None:
        ended.append((status, time.monotonic()))
        released.set()  # the real os._exit never returns; here the blocked "collective" is let go

    t0 = time.monotonic()
    with FailureWatch(DistInfo(rank=0, world=2), store=store, poll_s=0.05, grace_s=0.3, end_process=end_process):
        store.set(FAILURE_KEY, "1 1")  # rank 1 failed (exit status 1: a run that failed, e.g. diverged)
        assert released.wait(10)  # blocked "in a collective"
    (status, at), = ended
    assert status == 1 and 0.3 <= at - t0 < 5


def test_no_watch_without_a_process_group() -> None:
    with pytest.raises(DataError):
        with FailureWatch(DistInfo(), store=None):
            raise DataError("x")


# --------------------------------------------------------------------------------- end to end: 2 gloo ranks

INJECT = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from occbench.errors import DataError
    from occbench_baselines.common import data as D

    original = D.SSCDataset.item
    seen = {"n": 0}
    failed_at = Path(sys.argv[1])

    def item(self, index, epoch):
        # rank 1 reads a broken frame at its third training item: mid-epoch, after two steps
        if self.train and os.environ.get("RANK") == "1":
            seen["n"] += 1
            if seen["n"] == 3:
                failed_at.write_text(str(time.time()))
                raise DataError(f"frame {self.frame_ids[index]}: injected failure on rank 1")
        return original(self, index, epoch)

    D.SSCDataset.item = item
    from occbench.cli import main
    sys.argv = ["occbench", *sys.argv[2:]]
    main()
""")


@pytest.mark.slow
@pytest.mark.parametrize("workers", [0, 2])
def test_a_failing_rank_ends_a_two_rank_run_within_seconds(tmp_path: Path, workers: int) -> None:
    from occbench.synth import SynthConfig, generate_dataset

    root = tmp_path / "tiny"
    generate_dataset(SynthConfig("occscannet", scenes=2, views_per_scene=4, seed=0), root)
    script = tmp_path / "inject.py"
    script.write_text(INJECT)
    failed_at = tmp_path / "failed_at"
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).with_name("torchrun"))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OCCBENCH_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run(
        [torchrun, "--standalone", "--nproc_per_node", "2", str(script), str(failed_at), "run-baseline", "monoscene",
         "--data-root", str(root), "--epochs", "2", "--out", str(tmp_path / "run"), "--set", "data.image_size=64x48",
         "--set", "model.feature=8", "--set", "model.decoder_features=64", "--set", "train.batch_size=2",
         "--set", f"train.num_workers={workers}"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    ended = time.time()
    assert failed_at.is_file(), proc.stderr[-3000:]
    assert ended - float(failed_at.read_text()) < 30
    assert proc.returncode != 0
    # the failing rank's line, once; nothing from the other rank (no gloo "connection closed" traceback)
    lines = [line for line in proc.stderr.splitlines() if "injected failure" in line]
    assert len(lines) == 1 and re.fullmatch(r".*error: frame scene\d+_\d+/\d+: injected failure on rank 1", lines[0])
    assert "[rank0]" not in proc.stderr and "Connection closed" not in proc.stderr
    # both ranks ended with a non-zero status (torchrun lists each failed rank with its exit code)
    codes = re.findall(r"rank\s*:\s*(\d) \(local_rank: \d\)\n\s*exitcode\s*:\s*(-?\d+)", proc.stderr)
    assert sorted(rank for rank, _ in codes) == ["0", "1"] and all(int(code) != 0 for _, code in codes)
    assert not (tmp_path / "run" / "results.json").exists()
