"""No tracked file depends on one machine's layout: its absolute paths, or the reference folder that sat
beside the development checkout (tests and benchmarks read ``tests/data/reference/`` instead).

The rule, applied to every git-tracked text file (``git ls-files``), line by line (:data:`MACHINE_PATHS`):

* an absolute path whose first component is ``work`` or ``root`` (the development machine's checkout,
  cache and home). ``tmp`` and ``home`` are not flagged: docs use temporary paths in examples, and the
  dataset tests write the ISO authors' ``/home/...`` paths into their fixtures on purpose;
* any path to the old reference folder (``shared`` then ``reference``, as one string or as joined
  ``Path`` parts).

One exemption, explicit: :data:`DOCS_PENDING_REWRITE` (docs that still cite the old folder, to be emptied by the
docs rewrite). An exemption that no longer matches anything fails too, so the list only shrinks. Results
record what identifies their data (``extra.data``), never its path, so no result is exempt.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: what a machine-bound path looks like (kept free of the literal strings it looks for)
MACHINE_PATHS = (
    re.compile(r"(?<![\w.~-])/(?:work|root)/"),
    re.compile(r"shared[/\\]+reference"),
    re.compile(r"""["']shared["']\s*/\s*["']reference["']"""),
)

#: docs that still cite the old reference folder; the docs rewrite points them at tests/data/reference/
#: (or drops the citation) and removes them from this list, until it is empty
DOCS_PENDING_REWRITE = (
    "docs/benchmarks.md",
    "docs/datasets.md",
    "docs/iso.md",
)


def machine_path_lines(text: str) -> list[tuple[int, str]]:
    """``(line number, line)`` of every line of ``text`` with a machine-bound path."""
    return [(n, line) for n, line in enumerate(text.splitlines(), start=1)
            if any(p.search(line) for p in MACHINE_PATHS)]


def violations(rel: str, text: str) -> list[str]:
    """The machine-bound paths of one tracked file."""
    return [f"{rel}:{n}: {line.strip()[:160]}" for n, line in machine_path_lines(text)]


def tracked_text_files() -> dict[str, str]:
    """Every git-tracked file that decodes as UTF-8 text and has no NUL byte: path -> text."""
    out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    texts = {}
    for rel in out.decode().split("\0"):
        path = REPO / rel
        if not rel or not path.is_file():  # a file deleted in the work tree but still in the index
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            texts[rel] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    return texts


@pytest.fixture(scope="module")
def tracked() -> dict[str, str]:
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    texts = tracked_text_files()
    assert "tests/test_repository_paths.py" in texts and "pyproject.toml" in texts  # the listing works
    return texts


def test_no_tracked_file_has_a_machine_path(tracked: dict[str, str]) -> None:
    found = [v for rel, text in sorted(tracked.items()) if rel not in DOCS_PENDING_REWRITE
             for v in violations(rel, text)]
    assert not found, "machine-bound paths (use tests/data/reference/ or a relative path):\n" + "\n".join(found)


def test_exemptions_are_still_needed(tracked: dict[str, str]) -> None:
    """A pending doc that is clean now leaves the list."""
    clean = [rel for rel in DOCS_PENDING_REWRITE if not machine_path_lines(tracked.get(rel, ""))]
    assert not clean, f"no machine paths left in {clean}: remove them from DOCS_PENDING_REWRITE"


@pytest.mark.parametrize("line", [
    'GOLDEN = Path("/' + 'work/' + 'shared/' + 'reference/golden")',
    'REF = Path(__file__).parents[2] / "shared" / ' + '"reference"',
    "see `../shared" + "/reference/README.md`",
    'cache = "/' + 'root/' + '.cache/occbench"',
    'out = "/' + 'work/' + 'cache/synth"',
])
def test_the_scan_finds_a_planted_machine_path(line: str) -> None:
    text = f"first line\n{line}\nlast line\n"
    assert violations("tests/test_planted.py", text) == [f"tests/test_planted.py:2: {line}"]
    # the docs exemption is by file, not by kind of line: the same line in code is found
    assert violations("docs/planted.md", text)


@pytest.mark.parametrize("line", [
    "python benchmarks/bench_prepare.py --out /tmp/bench",       # /tmp in examples
    '"img": "/home/hongxiao.yu/projects/x/00000.jpg"',           # author paths written into fixtures
    "https://example.org/work/page and ./work/local",            # not absolute paths
    "tests/data/reference/golden/README.md",                     # the in-repo reference data
    "the shared cache; see the reference",
])
def test_the_scan_leaves_other_paths_alone(line: str) -> None:
    assert violations("tests/x.py", line) == []


def test_a_recorded_data_root_of_a_result_is_found() -> None:
    root = '    "data_root": "/' + 'work/' + 'cache/synth/synth-occscannet-v3-seed0",'
    assert violations("submissions/synth-iso/results.json", root)
