"""Layering at run time: the core and the CLI never import torch, not even while running an evaluation, and every
other module imports without it."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent(
    """
    import sys, tempfile
    from pathlib import Path

    import occbench, occbench.cli
    assert "torch" not in sys.modules, "import occbench / occbench.cli imported torch"

    from click.testing import CliRunner
    from occbench import write_submission
    from occbench.testing import make_mock_benchmark, mock_predictions, register_mock_dataset

    tmp = Path(sys.argv[1])
    bench = make_mock_benchmark(tmp / "gt", "occscannet", n_frames=3)
    register_mock_dataset(bench)
    write_submission(tmp / "pred", mock_predictions(bench), {"dataset": bench.name})
    result = CliRunner().invoke(occbench.cli.cli, ["eval", "--pred", str(tmp / "pred"), "--split", "val",
                                                   "--dataset", bench.name, "--data-root", str(bench.root),
                                                   "--protocol", "all",
                                                   "--out", str(tmp / "r.json"), "--ci", "--n-resamples", "50"])
    assert result.exit_code == 0, result.output
    assert "mIoU" in result.stdout
    leaked = sorted(m for m in sys.modules if m == "torch" or m.startswith(("torch.", "occbench_baselines")))
    print("LEAKED", leaked)
    """
)


def test_core_and_cli_do_not_import_torch(tmp_path: Path) -> None:
    env = {**os.environ, "OCCBENCH_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True, text=True,
                          timeout=300, check=False, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "LEAKED []" in proc.stdout, proc.stdout
    assert (tmp_path / "r.mock-occscannet.json").is_file()


# ------------------------------------------------------------------------------ importing every module
# (the static rules, torch only in occbench/integrations/ among them, are tests/test_import_graph.py)

IMPORT_ALL = textwrap.dedent(
    """
    import importlib, pkgutil, sys
    import occbench

    skipped = {"occbench.integrations.torchmetrics", "occbench.integrations.torch_compat", "occbench.__main__"}
    names = sorted(m.name for m in pkgutil.walk_packages(occbench.__path__, "occbench.") if m.name not in skipped)
    for name in names:
        importlib.import_module(name)
    leaked = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "torchmetrics", "occbench_baselines"))
    print("MODULES", len(names), "LEAKED", leaked)
    """
)


def test_importing_every_other_core_module_leaves_torch_out(tmp_path: Path) -> None:
    env = {**os.environ, "OCCBENCH_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run([sys.executable, "-c", IMPORT_ALL], capture_output=True, text=True, timeout=300,
                          check=False, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "LEAKED []" in proc.stdout, proc.stdout
    assert int(proc.stdout.split("MODULES ")[1].split()[0]) > 20  # the walk found the core's modules
