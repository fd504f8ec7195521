"""The wheel holds every package and its data: built from the tracked files (as a clean clone has them),
installed into a fresh virtual environment, and run from outside the checkout (``occbench list protocols``, and
one ``occbench eval`` on synthetic data it generates itself). CI installs occbench editable, where a package
missing from the wheel would go unnoticed."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def tracked_copy(dest: Path) -> Path:
    """The tracked files of the checkout (``git ls-files``) copied to ``dest``: what a clean clone builds."""
    files = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    return dest


def source_packages() -> set[str]:
    """Every package folder of the checkout, as the installed package names."""
    out = set()
    for top, name in (("occbench", "occbench"), ("baselines", "occbench_baselines")):
        for init in (ROOT / top).rglob("__init__.py"):
            parts = init.parent.relative_to(ROOT / top).parts
            out.add(".".join((name, *parts)))
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("wheel")
    src = tracked_copy(base / "src")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(base / "dist"), str(src)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    [built] = (base / "dist").glob("occbench-*.whl")
    return built


def test_the_wheel_holds_every_package_and_its_data(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    packages = {str(Path(n).parent).replace("/", ".") for n in names if n.endswith("/__init__.py")}
    assert source_packages() <= packages, f"missing from the wheel: {sorted(source_packages() - packages)}"
    shipped = {p.name for p in (ROOT / "occbench" / "protocols").glob("*.json")}
    assert {Path(n).name for n in names if n.startswith("occbench/protocols/") and n.endswith(".json")} == shipped
    for data in ("occbench/leaderboard/reproduced_entries.txt", "occbench_baselines/iso/official_prior/keymap.json"):
        assert data in names
    assert not [n for n in names if n.startswith(("tests/", "benchmarks/", "scripts/"))]


def test_the_installed_wheel_runs_from_a_fresh_environment(wheel: Path, tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    install = subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                             capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stdout + install.stderr
    # the dependencies come from this environment's site-packages, added as plain paths: their .pth files (the
    # editable install of this checkout among them) are not processed, so occbench is the wheel's
    fresh_site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                capture_output=True, text=True, check=True).stdout.strip()
    here = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    Path(fresh_site, "deps-of-the-test.pth").write_text("\n".join(sorted(here)) + "\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["OCCBENCH_CACHE"] = str(tmp_path / "cache")
    occbench = venv / "bin" / "occbench"

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=tmp_path, env=env)

    where = run(str(python), "-c", "import occbench, occbench_baselines; print(occbench.__file__); "
                                   "print(occbench_baselines.__file__)")
    assert where.returncode == 0, where.stderr
    assert all(line.startswith(str(venv)) for line in where.stdout.split()), where.stdout
    listed = run(str(occbench), "list", "protocols")
    assert listed.returncode == 0, listed.stderr
    for name in ("nyuv2", "occscannet", "occscannet-embodiedocc", "synth-occscannet"):
        assert name in listed.stdout
    made = run(str(occbench), "data", "synth", "--format", "occscannet", "--scenes", "2", "--views-per-scene", "2",
               "--out", str(tmp_path / "gt"))
    assert made.returncode == 0, made.stderr
    predict = run(str(python), "-c", (
        "import sys, occbench\n"
        "proto = occbench.load_protocol('synth-occscannet')\n"
        "reader = occbench.open_dataset('synth-occscannet', sys.argv[1])\n"
        "ids = reader.frame_ids(proto.resolve_split('val'))\n"
        "preds = {f: proto.prepare_gt(reader.load_target(f)) for f in ids}\n"
        "occbench.write_submission(sys.argv[2], preds)\n"), str(tmp_path / "gt"), str(tmp_path / "pred"))
    assert predict.returncode == 0, predict.stderr
    scored = run(str(occbench), "eval", "--pred", str(tmp_path / "pred"), "--split", "val", "--dataset",
                 "synth-occscannet", "--data-root", str(tmp_path / "gt"), "--partial", "--out",
                 str(tmp_path / "r.json"))
    assert scored.returncode == 0, scored.stderr
    assert (tmp_path / "r.json").is_file()
    # the ground truth as its own prediction: every voxel right
    assert " 100.00" in scored.stdout and "mIoU" in scored.stdout
