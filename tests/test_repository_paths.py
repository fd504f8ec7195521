"""No tracked file depends on one machine's layout: its absolute paths, or the reference folder that sat
beside the development checkout (tests and benchmarks read ``tests/data/reference/`` instead), nor cites that
folder's documents, which are not in the repository.

The rule, applied to every git-tracked text file (``git ls-files``), line by line (:data:`MACHINE_PATHS`):

* an absolute path whose first component is ``work`` or ``root`` (the development machine's checkout,
  cache and home). ``tmp`` and ``home`` are not flagged: docs use temporary paths in examples, and the
  dataset tests write the ISO authors' ``/home/...`` paths into their fixtures on purpose;
* any path to the old reference folder (``shared`` then ``reference``, as one string or as joined
  ``Path`` parts).

No file is exempt: results record what identifies their data (``extra.data``), never its path, and docs cite
public sources (papers, upstream repositories with commit and file) and the repository's own files.

Citations (:data:`OUTSIDE_DOCUMENTS`): a reference to one of the old folder's documents by its file name (its
protocols, formats and models notes, ...) that names no tracked file. No file is exempt from this either: the
baselines cite the upstream file they rest on (``iso/models/depthnet.py`` at hongxiaoy/ISO 12d30d2, ...) or the
paper's section.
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

#: a citation of the old reference folder's documents (by file name; the repository has none of them)
OUTSIDE_DOCUMENTS = re.compile(r"(?<![\w/.-])((?:protocols|formats|models|published-results|design-notes)\.md)\b")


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
    found = [v for rel, text in sorted(tracked.items()) for v in violations(rel, text)]
    assert not found, "machine-bound paths (use tests/data/reference/ or a relative path):\n" + "\n".join(found)


def outside_citations(rel: str, text: str, names: set[str]) -> list[str]:
    """``rel:line: text`` of every line citing an old-folder document that is not a tracked file (``names``:
    the base names of the tracked files)."""
    return [f"{rel}:{n}: {line.strip()[:160]}" for n, line in enumerate(text.splitlines(), start=1)
            if any(m not in names for m in OUTSIDE_DOCUMENTS.findall(line))]


def test_no_tracked_file_cites_a_document_outside_the_repository(tracked: dict[str, str]) -> None:
    names = {Path(rel).name for rel in tracked}
    found = [v for rel, text in sorted(tracked.items()) for v in outside_citations(rel, text, names)]
    assert not found, ("citations of documents that are not in the repository (cite the paper's section or the "
                       "upstream repository, commit and file instead):\n" + "\n".join(found))


@pytest.mark.parametrize("line, found", [
    ("(protocols" + ".md §2, formats" + ".md §4.1)", True),
    ("as models" + ".md §1.2 says", True),
    ("see docs/evaluator.md and README.md", False),
    ("CONTRIBUTING.md, docs/baseline-results.md", False),
])
def test_the_citation_scan(line: str, found: bool) -> None:
    names = {"README.md", "evaluator.md", "CONTRIBUTING.md", "baseline-results.md"}
    assert bool(outside_citations("docs/x.md", line, names)) is found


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
