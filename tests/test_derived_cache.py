"""The derived-tensor cache under the user's control (occbench.runs.cache, FrameCache): in occbench's cache folder
(never the data root) or --cache-dir, --no-cache, a size bound with least-recently-used eviction, the expected
size announced before a large run."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from occbench.cli import cli
from occbench.errors import UsageError
from occbench.runs import cache as C

pytestmark = pytest.mark.usefixtures("private_cache")


def test_sizes() -> None:
    assert [C.parse_size(t) for t in ("20G", "512M", "1.5k", "1000", "2 GiB", "1TB")] == \
        [20 * 2**30, 512 * 2**20, 1536, 1000, 2 * 2**30, 2**40]
    for bad in ("", "lots", "-1G", "0"):
        with pytest.raises(UsageError, match="--cache-max"):
            C.parse_size(bad)
    assert [C.format_size(n) for n in (512, 1536, 5 * 2**30)] == ["512 B", "1.5 KB", "5.0 GB"]


def _entry(root: Path, name: str, size: int, used: int) -> Path:
    path = root / f"{name}__{'0' * 20}.npz"
    path.write_bytes(b"x" * size)
    os.utime(path, ns=(used * 10**9, used * 10**9))
    return path


def test_prune_removes_the_least_recently_used_first(tmp_path: Path) -> None:
    a, b, c = (_entry(tmp_path, n, 100, t) for n, t in (("a", 3), ("b", 1), ("c", 2)))
    (tmp_path / "notes.txt").write_text("not an entry")  # only entries are touched
    report = C.prune(tmp_path, 150)
    assert (report.removed, report.freed, report.kept, report.kept_bytes) == (2, 200, 1, 100)
    assert a.exists() and not b.exists() and not c.exists() and (tmp_path / "notes.txt").exists()
    # the frames of a run about to start are kept, older or not
    d, e = _entry(tmp_path, "scene0001_00__00000", 100, 0), _entry(tmp_path, "e", 100, 1)
    assert C.prune(tmp_path, 100, keep={"scene0001_00__00000"}).removed == 2
    assert d.exists() and not a.exists() and not e.exists()
    assert C.prune(tmp_path / "missing", 0).removed == 0


def _tensors():  # noqa: ANN202
    from occbench_baselines.common import pipeline as P

    rng = np.random.default_rng(0)
    target = rng.choice([0, 0, 2, 255], size=(60, 60, 36)).astype(np.uint8)
    k = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])
    return P.compute_frame_tensors(np.eye(4), k, np.zeros(3), target, None, ("x", "y", "z"), (160, 120),
                                   with_cp=False)


def test_frame_cache_stops_writing_at_its_bound_and_marks_reads(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from occbench_baselines.common.pipeline import FrameCache

    tensors = _tensors()
    size = len(FrameCache.encode(tensors))
    cache = FrameCache(tmp_path, max_bytes=int(2.5 * size))
    assert [cache.save(f"f{i}", "d" * 20, tensors) for i in range(4)] == [True, True, False, False]
    assert len(C.entries(tmp_path)) == 2
    first = cache.path("f0", "d" * 20)
    os.utime(first, ns=(10**9, 10**9))
    assert cache.load("f0", "d" * 20) is not None
    assert first.stat().st_mtime_ns > 10**9  # used now: last in line for eviction
    assert C.entries(tmp_path)[-1].path == first


def test_plan_notice() -> None:
    small = C.CachePlan(Path("/c/derived"), 100, 900_000, 0, C.DEFAULT_MAX_BYTES)
    assert small.notice() is None  # 86 MB: nothing to announce
    big = C.CachePlan(Path("/c/derived"), 65_000, 900_000, 0, C.DEFAULT_MAX_BYTES)
    line = big.notice()
    assert line is not None and line.startswith("derived-tensor cache: about 54.5 GB for 65,000 frames (878.9 KB each) "
                                                "will be written to /c/derived, bounded by --cache-max 20.0 GB")
    assert "the frames beyond it are computed each time they are read" in line and "--no-cache" in line


# --------------------------------------------------------------------------------- through the CLI

TINY = ["--set", "data.image_size=64x48", "--set", "model.feature=4", "--set", "model.decoder_features=32",
        "--set", "model.depthnet_mid=8", "--set", "train.max_steps=1", "--epochs", "1", "--threads", "1"]


def _run(*args: object):  # noqa: ANN202
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_the_cache_goes_to_the_cache_folder_or_cache_dir_never_the_data_root(tiny_occscannet_root: Path, tmp_path: Path,
                                                                              private_cache: Path) -> None:
    pytest.importorskip("torch")
    res = _run("run-baseline", "iso", "--data-root", tiny_occscannet_root, "--out", tmp_path / "a", *TINY)
    assert res.exit_code == 0, res.output
    assert not (tiny_occscannet_root / ".occbench-cache").exists()  # the old place
    default = C.entries(private_cache / "derived")
    assert len(default) == 4  # 2 training + 2 evaluation frames
    res = _run("run-baseline", "iso", "--data-root", tiny_occscannet_root, "--out", tmp_path / "b", "--cache-dir",
               tmp_path / "mine", *TINY)
    assert res.exit_code == 0, res.output
    assert len(C.entries(tmp_path / "mine" / "derived")) == 4 and (tmp_path / "mine" / "gt").is_dir()
    res = _run("run-baseline", "iso", "--data-root", tiny_occscannet_root, "--out", tmp_path / "c", "--cache-dir",
               tmp_path / "none", "--no-cache", *TINY)
    assert res.exit_code == 0, res.output
    assert C.entries(tmp_path / "none" / "derived") == []
    # the same run with and without the cache: the same numbers
    results = [(tmp_path / r / "results.json").read_text() for r in ("a", "c")]
    import json

    digests = {json.loads(r)["predictions_digest"] for r in results}
    assert len(digests) == 1


def test_a_large_run_is_announced_and_data_cache_prunes(tiny_occscannet_root: Path, tmp_path: Path, private_cache: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("torch")
    monkeypatch.setattr(C, "NOTICE_BYTES", 1000)  # these 4 frames stand in for a data set of 50 GB
    res = _run("run-baseline", "iso", "--data-root", tiny_occscannet_root, "--out", tmp_path / "a", "--cache-max", "1G",
               *TINY)
    assert res.exit_code == 0, res.output
    notices = [ln for ln in res.output.splitlines() if ln.startswith("derived-tensor cache: about")]
    assert len(notices) == 1 and "for 4 frames" in notices[0] and "--cache-max 1.0 GB" in notices[0]
    res = _run("run-baseline", "iso", "--data-root", tiny_occscannet_root, "--out", tmp_path / "b", *TINY)
    assert not [ln for ln in res.output.splitlines() if ln.startswith("derived-tensor cache")]  # all cached now
    res = _run("data", "cache")
    assert res.exit_code == 0 and res.output.startswith(f"{private_cache / 'derived'}: 4 entries")
    res = _run("data", "cache", "--prune", "--max-size", "1")
    assert res.exit_code == 0 and "removed 4 entries" in res.output
    assert C.entries(private_cache / "derived") == []
    res = _run("data", "cache", "--max-size", "1G")
    assert res.exit_code == 2 and "give --prune too" in res.output
