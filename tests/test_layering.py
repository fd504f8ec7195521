"""Layering: the core and the CLI never import torch, not even while running an evaluation."""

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
    from occbench.testing.mocks import make_mock_benchmark, mock_predictions, register_mock_dataset
    from occbench.submissions.scan import write_submission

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


# --------------------------------------------------------------------- the one torch module of the core

#: the only modules of occbench/ allowed to import torch (and torchmetrics): the optional training-loop metric
#: and its import helper, which the baselines share
TORCH_MODULES = {"occbench/torchmetrics.py", "occbench/torch_compat.py"}
TORCH_MODULE_NAMES = {"occbench.integrations.torchmetrics", "occbench.integrations.torch_compat"}
FORBIDDEN_TOP = {"torch", "torchmetrics", "torchvision", "occbench_baselines"}


def forbidden_imports(source: str, origin: str) -> list[str]:
    """Static imports (and ``importlib.import_module`` / ``__import__`` with a literal name) in ``source`` of
    torch, torchmetrics, torchvision, the baselines, or of ``occbench.integrations.torchmetrics`` (which pulls torch in)."""
    import ast

    found: list[str] = []

    def check(name: str, line: int) -> None:
        if name.split(".")[0] in FORBIDDEN_TOP or name in TORCH_MODULE_NAMES or \
                name.startswith(tuple(f"{m}." for m in TORCH_MODULE_NAMES)):
            found.append(f"{origin}:{line}: imports {name}")

    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                check(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: inside occbench/ (or occbench/<sub>/), ".torchmetrics" is the module
                base = (node.module or "")
                names = [f"{base}.{a.name}" if base else a.name for a in node.names]
                if base.split(".")[0] in ("torchmetrics", "torch_compat") or {"torchmetrics", "torch_compat"} & set(names):
                    found.append(f"{origin}:{node.lineno}: imports occbench.integrations.torchmetrics (relative)")
            else:
                module = node.module or ""
                check(module, node.lineno)
                if module == "occbench":
                    for alias in node.names:
                        check(f"occbench.{alias.name}", node.lineno)
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) and \
                isinstance(node.args[0].value, str):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in ("import_module", "__import__"):
                check(node.args[0].value, node.lineno)
    return found


def test_the_checker_catches_each_kind_of_torch_import() -> None:
    planted = {
        "import torch": 1, "import torch.nn as nn": 1, "from torch import nn": 1, "import torchmetrics": 1,
        "from torchvision import ops": 1, "import occbench_baselines.common": 1,
        "from occbench import torchmetrics": 1, "import occbench.integrations.torchmetrics": 1,
        "from occbench.integrations.torchmetrics import SSCMetric": 1, "from . import torchmetrics": 1,
        "from .torchmetrics import SSCMetric": 1, "import importlib\nimportlib.import_module('torch')": 1,
        "from occbench.integrations.torch_compat import import_beside_cpu_torch": 1, "from . import torch_compat": 1,
        "__import__('torchmetrics')": 1,
        "def f():\n    import torch\n    return torch": 1,
        "import numpy\nfrom occbench import metrics\nfrom .metrics import confusion_matrix\n"
        "import torchy_not_torch": 0,
    }
    for source, expected in planted.items():
        assert len(forbidden_imports(source, "x.py")) == expected, source


def test_only_the_torch_modules_import_torch() -> None:
    root = Path(__file__).resolve().parents[1]
    problems: list[str] = []
    seen: set[str] = set()
    for path in sorted((root / "occbench").rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel in TORCH_MODULES:
            seen.add(rel)
            assert forbidden_imports(path.read_text(encoding="utf-8"), rel)  # the scan sees its torch import
            continue
        problems += forbidden_imports(path.read_text(encoding="utf-8"), rel)
    assert problems == []
    assert seen == TORCH_MODULES, f"missing: {TORCH_MODULES - seen}"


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
