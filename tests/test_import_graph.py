"""The architecture as a test: the package's own ``import`` statements (read with ``ast``, function-local ones
included) form a graph without circles that only points down the layers of docs/DEVELOPING.md; torch is
imported only in ``occbench/integrations/`` and the baselines; the baselines import only occbench's public
surface."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: the layers of occbench, lowest first (docs/DEVELOPING.md draws the same picture): a module may import modules of
#: its own layer and of the layers below it, never above. The most specific prefix decides a module's layer.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("ground floor", ("occbench._version", "occbench._lazy", "occbench.errors", "occbench.labels",
                      "occbench.geometry", "occbench._kernels", "occbench.metrics", "occbench.registry",
                      "occbench.paths")),
    ("io", ("occbench.io",)),
    ("protocols and digests", ("occbench.protocols", "occbench.digests")),
    ("datasets", ("occbench.datasets",)),
    ("synthetic data", ("occbench.synth",)),
    ("submissions", ("occbench.submissions",)),
    ("results and statistics", ("occbench.result_schema", "occbench.results", "occbench.stats")),
    ("evaluation", ("occbench.evaluation",)),
    ("reporting", ("occbench.reporting",)),
    ("leaderboard", ("occbench.leaderboard",)),
    ("runs", ("occbench.runs",)),
    ("testing", ("occbench.testing",)),
    ("integrations", ("occbench.integrations",)),
    ("cli", ("occbench.cli",)),
    ("facade", ("occbench", "occbench.__main__")),
)

TORCH_TOP = ("torch", "torchmetrics", "torchvision", "timm", "transformers")

#: what the baselines may import of occbench (docs/DEVELOPING.md, "The baselines' contract"): the names of
#: ``occbench.__all__``, anything of these modules, and the torch integrations
BASELINE_MODULES: tuple[str, ...] = ("occbench.runs", "occbench.errors", "occbench.labels", "occbench.geometry",
                                     "occbench.integrations.torchmetrics", "occbench.integrations.torch_compat")


def module_name(path: Path) -> str:
    """``occbench/a/b.py`` -> ``occbench.a.b``; ``baselines/x.py`` -> ``occbench_baselines.x``."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[0] == "baselines":
        parts[0] = "occbench_baselines"
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(source: str, module: str, is_package: bool) -> Iterator[tuple[str, list[str], int]]:
    """Every import in ``source`` (top-level and function-local, relative ones resolved), as
    ``(module imported from, names, line)``; ``import a.b`` gives ``("a.b", [], line)``."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node.lineno
        elif isinstance(node, ast.ImportFrom):
            target = node.module or ""
            if node.level:
                base = module.split(".")
                base = base if is_package else base[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join([*base, *([node.module] if node.module else [])])
            yield target, [a.name for a in node.names], node.lineno


def source_files(folder: str) -> list[Path]:
    return sorted(p for p in (ROOT / folder).rglob("*.py") if "__pycache__" not in p.parts)


def occbench_graph() -> dict[str, dict[str, int]]:
    """``module -> {imported occbench module: line}`` for every module of ``occbench/`` (``from pkg import mod``
    counts as an import of ``pkg.mod`` when that is a module)."""
    files = {module_name(p): p for p in source_files("occbench")}
    graph: dict[str, dict[str, int]] = {}
    for module, path in files.items():
        edges: dict[str, int] = {}
        for target, names, line in imports_of(path.read_text(encoding="utf-8"), module, path.name == "__init__.py"):
            if target != "occbench" and not target.startswith("occbench."):
                continue
            hits = [f"{target}.{n}" for n in names if f"{target}.{n}" in files] or [target]
            for hit in hits:
                if hit in files and hit != module:
                    edges.setdefault(hit, line)
        graph[module] = edges
    return graph


def layer_of(module: str) -> int:
    best: tuple[int, int] | None = None
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > best[1]):
                best = (index, len(prefix))
    assert best is not None, f"{module} is in no layer of LAYERS"
    return best[0]


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


# --------------------------------------------------------------------------------------------- the checkers


def test_the_cycle_finder_finds_a_planted_circle() -> None:
    assert cycles({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}, "d": {"a": 1}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b": 1}, "b": {}}) == []


def test_the_import_reader_sees_local_relative_and_module_imports() -> None:
    source = ("import os\nfrom . import sibling\nfrom ..up import thing\n"
              "def f():\n    from occbench.metrics import confusion_matrix\n    import occbench.labels\n")
    found = {(t, tuple(n)) for t, n, _ in imports_of(source, "occbench.a.b", is_package=False)}
    assert found == {("os", ()), ("occbench.a", ("sibling",)), ("occbench.up", ("thing",)),
                     ("occbench.metrics", ("confusion_matrix",)), ("occbench.labels", ())}


def test_layers_cover_every_module_and_name_existing_packages() -> None:
    graph = occbench_graph()
    for module in graph:
        layer_of(module)  # raises for a module outside every layer
    for _, prefixes in LAYERS:
        for prefix in prefixes:
            assert any(m == prefix or m.startswith(prefix + ".") for m in graph), f"no module for layer {prefix}"


# --------------------------------------------------------------------------------------------- the rules


def test_no_import_circles() -> None:
    assert cycles(occbench_graph()) == []


def test_no_import_from_a_lower_layer_to_a_higher_one() -> None:
    upward = []
    for module, edges in occbench_graph().items():
        for target, line in edges.items():
            if layer_of(target) > layer_of(module):
                upward.append(f"{module}:{line} imports {target} ({LAYERS[layer_of(module)][0]} -> "
                              f"{LAYERS[layer_of(target)][0]})")
    assert upward == []


def test_nothing_inside_occbench_imports_its_facade() -> None:
    """``occbench/__init__.py`` re-exports the public API; a module importing it would import everything."""
    offenders = [f"{m}:{line}" for m, edges in occbench_graph().items() if m != "occbench.__main__"
                 for target, line in edges.items() if target == "occbench"]
    assert offenders == []


def test_only_the_integrations_import_torch() -> None:
    offenders = []
    seen = set()
    for path in source_files("occbench"):
        module = module_name(path)
        for target, _, line in imports_of(path.read_text(encoding="utf-8"), module, path.name == "__init__.py"):
            if target.split(".")[0] in TORCH_TOP or target.startswith("occbench_baselines"):
                if module.startswith("occbench.integrations."):
                    seen.add(module)
                else:
                    offenders.append(f"{module}:{line} imports {target}")
    assert offenders == []
    assert seen == {"occbench.integrations.torchmetrics", "occbench.integrations.torch_compat"}


def test_baselines_import_only_the_public_surface() -> None:
    import occbench

    public = set(occbench.__all__)
    offenders = []
    for path in source_files("baselines"):
        module = module_name(path)
        for target, names, line in imports_of(path.read_text(encoding="utf-8"), module, path.name == "__init__.py"):
            if target == "occbench":
                offenders += [f"{module}:{line} imports occbench.{n} (not in occbench.__all__)"
                              for n in names if n not in public]
            elif target.startswith("occbench.") and not target.startswith(BASELINE_MODULES):
                offenders.append(f"{module}:{line} imports {target}")
    assert offenders == []


@pytest.mark.parametrize("source, offends", [
    ("from occbench.evaluation.score import evaluate", True),
    ("from occbench import evaluate, Protocol", False),
    ("from occbench import _kernels", True),
    ("from occbench.runs import score_run", False),
    ("def f():\n    from occbench.datasets.cache import target_digests", True),
])
def test_the_baseline_rule_catches_a_planted_import(source: str, offends: bool) -> None:
    import occbench

    found = [t for t, names, _ in imports_of(source, "occbench_baselines.x", False)
             if (t == "occbench" and any(n not in occbench.__all__ for n in names))
             or (t.startswith("occbench.") and not t.startswith(BASELINE_MODULES))]
    assert bool(found) is offends
