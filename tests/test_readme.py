"""README.md: short, its Quick start the command CI runs, and its marked code blocks run as shown.

Markers (HTML comments, invisible on GitHub), on the line before a fenced block:

* ``<!-- runnable -->``: the block is run, in README order, in one temporary folder that holds a copy of the
  repository's ``submissions/`` and ``LEADERBOARD.md`` (so that ``occbench submit`` runs as a fork runs it):
  ``bash`` blocks with ``bash -euo pipefail`` (the ``occbench`` of this environment on ``PATH``), ``python`` blocks
  with ``exec`` (cwd the same folder). The blocks use the embedded synthetic benchmark (``synth-occscannet``,
  generated into ``$OCCBENCH_CACHE`` on first use). A python block may use ``outputs``, which the README introduces
  as a model's output: here a stand-in model's logits (:class:`StandInOutputs`), the ground truth with a seeded 30 %
  of its voxels relabelled at random.
* ``<!-- output -->``: a ``text`` block showing what the runnable block before it prints: every line of it
  other than ``...`` must be a line of that block's output (trailing spaces ignored).

Blocks needing real data, weights or a GPU are shown without a marker. The Quick start is not run here; CI
runs its second command (``.ci/run``), and a test checks that it is the same command.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"

#: the README may not grow past this
MAX_LINES = 150


@dataclass(frozen=True)
class Block:
    """A fenced code block of the README: its info string, text, first line number and marker."""

    lang: str
    text: str
    line: int
    marker: str | None


def blocks(text: str) -> list[Block]:
    """Every fenced block of ``text``, with the ``<!-- ... -->`` marker on the line before it (if any)."""
    lines = text.splitlines()
    found: list[Block] = []
    i = 0
    while i < len(lines):
        m = re.match(r"^(`{3,})(\S*)\s*$", lines[i])
        if not m:
            i += 1
            continue
        fence, lang, start = m.group(1), m.group(2), i
        j = i + 1
        while j < len(lines) and lines[j].rstrip() != fence:
            j += 1
        previous = lines[start - 1].strip() if start > 0 else ""
        marker = re.fullmatch(r"<!--\s*(\w+)\s*-->", previous)
        found.append(Block(lang, "\n".join(lines[start + 1:j]) + "\n", start + 1, marker.group(1) if marker else None))
        i = j + 1
    return found


def section(text: str, title: str) -> str:
    """The text of the ``## title`` section (up to the next ``## ``)."""
    m = re.search(rf"^## {re.escape(title)}\s*$(.*?)(?=^## |\Z)", text, flags=re.M | re.S)
    assert m, f"README.md has no '## {title}' section"
    return m.group(1)


def quick_start_commands(text: str) -> list[str]:
    return [b.text.strip() for b in blocks(section(text, "Quick start"))]


# ------------------------------------------------------------------------------------------ the text


def test_the_readme_is_short() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= MAX_LINES


def test_the_quick_start_is_two_commands_and_ci_runs_the_second_verbatim() -> None:
    text = README.read_text(encoding="utf-8")
    first, second = quick_start_commands(text)  # exactly two
    assert "\n" not in first and "\n" not in second
    assert first.endswith("&& occbench run-baseline iso")  # the embedded default, no options
    assert second.endswith("&& python -m pytest")
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    assert second in ci.splitlines(), ".ci/run must run the README's second Quick-start command verbatim"


def test_the_version_badge_is_the_package_version() -> None:
    import occbench

    text = README.read_text(encoding="utf-8")
    assert f"badge/version-{occbench.__version__}-" in text
    assert f'version = "{occbench.__version__}"' in (REPO / "pyproject.toml").read_text()


def test_every_local_link_of_the_readme_exists() -> None:
    text = README.read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    local = [t.split("#")[0] for t in targets if not re.match(r"^[a-z]+:", t) and not t.startswith("#")]
    assert local, "no local links found"
    missing = [t for t in local if t and not (REPO / t).exists()]
    assert not missing, missing


def test_the_protocol_table_says_what_the_protocol_files_say() -> None:
    """Each row of the datasets-and-protocols table names a shipped protocol and its frame counts."""
    from occbench.protocols import load_protocol

    rows = [r for r in section(README.read_text(encoding="utf-8"), "Datasets and protocols").splitlines()
            if r.startswith("| `")]
    assert len(rows) >= 4
    for row in rows:
        names = re.findall(r"`([a-z0-9-]+)`", row.split("|")[1])
        for name in names:
            proto = load_protocol(name)
            counts = [s.expected_frames for s in proto.splits.values()]
            assert " / ".join(f"{c:,}" for c in counts) in row, (name, counts, row)


def test_the_headline_numbers_are_the_leaderboards() -> None:
    """The published numbers the README quotes are the reported entries of submissions/, digit for digit."""
    table = [r for r in section(README.read_text(encoding="utf-8"), "Where you stand").splitlines()
             if r.startswith("| `")]
    assert table
    entries = {}
    for meta_path in (REPO / "submissions").glob("*/meta.json"):
        meta = json.loads(meta_path.read_text())
        if meta["source"] == "reported":
            reported = json.loads((meta_path.parent / "reported.json").read_text())
            entries[(meta["protocol"], meta["method"])] = reported
    for row in table:
        cells = [c.strip() for c in row.strip("|").split("|")]
        protocol, method, iou, miou = cells[0].strip("`"), cells[1], cells[2], cells[3]
        reported = entries[(protocol, method)]
        assert (reported.get("iou"), reported["miou"]) == (iou, miou), row


def test_the_synthetic_summary_agrees_with_the_generated_tables() -> None:
    """The README's one-line reading of the synthetic baselines is what docs/baseline-results.md's paired
    comparisons say (regenerating the entries may change it)."""
    text = README.read_text(encoding="utf-8")
    assert "ISO beats MonoScene at the same frames and step budget, at both training seeds" in text
    tables = (REPO / "docs" / "baseline-results.md").read_text(encoding="utf-8")
    claims = [r for r in tables.splitlines() if r.startswith("| ISO beats MonoScene")]
    assert len(claims) == 2 and all(r.rstrip().endswith("| supported |") for r in claims), claims


# ------------------------------------------------------------------------------------------ running it


class StandInOutputs(Mapping[str, np.ndarray]):
    """``outputs`` of the README's python blocks: frame id -> (12, *grid) float32 logits of a stand-in model,
    one frame at a time (all 90 frames at once would be 0.5 GB). The stand-in is the ground truth in the
    protocol's grid (255 read as empty, as the protocol scores it) with 30 % of the voxels relabelled at
    random, seeded per frame."""

    def __init__(self, dataset: str) -> None:
        from occbench.datasets import open_dataset, resolve_root
        from occbench.protocols import load_protocol

        self.protocol = load_protocol(dataset)
        self.reader = open_dataset(dataset, resolve_root(dataset, None))
        self.ids = self.reader.frame_ids(self.protocol.resolve_split(self.protocol.evaluation_split))

    def __getitem__(self, frame_id: str) -> np.ndarray:
        gt = self.protocol.prepare_gt(self.reader.load_target(frame_id))
        labels = np.where(gt == 255, 0, gt).astype(np.int64)
        rng = np.random.default_rng(self.ids.index(frame_id))
        flip = rng.random(labels.shape) < 0.3
        labels[flip] = rng.integers(0, 12, int(flip.sum()))
        logits = np.zeros((12, *labels.shape), np.float32)
        np.put_along_axis(logits, labels[None], 1.0, axis=0)
        return logits

    def __iter__(self) -> Iterator[str]:
        return iter(self.ids)

    def __len__(self) -> int:
        return len(self.ids)


def _run_bash(block: Block, cwd: Path) -> str:
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
           "MPLBACKEND": "Agg"}
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", block.text], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, f"README.md line {block.line}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def _run_python(block: Block, cwd: Path, namespace: dict) -> str:
    import contextlib
    import io

    out = io.StringIO()
    old = Path.cwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(block.text, f"README.md:{block.line}", "exec"), namespace)  # noqa: S102 - our README
    finally:
        os.chdir(old)
    return out.getvalue()


def test_the_runnable_blocks_run_as_shown(tmp_path: Path) -> None:
    text = README.read_text(encoding="utf-8")
    found = blocks(text)
    runnable = [b for b in found if b.marker == "runnable"]
    assert {b.lang for b in runnable} >= {"bash", "python"} and len(runnable) >= 4
    unknown = {b.marker for b in found} - {None, "runnable", "output"}
    assert not unknown, f"unknown markers {unknown}"
    work = tmp_path / "work"
    work.mkdir()
    shutil.copytree(REPO / "submissions", work / "submissions")
    shutil.copy(REPO / "LEADERBOARD.md", work / "LEADERBOARD.md")
    namespace: dict = {"outputs": StandInOutputs("synth-occscannet")}
    printed: dict[int, str] = {}
    for block in runnable:
        if block.lang == "python":
            if "torch" in block.text:
                pytest.importorskip("torch")
            printed[block.line] = _run_python(block, work, namespace)
        else:
            assert block.lang == "bash", f"README.md line {block.line}: runnable {block.lang!r} block"
            printed[block.line] = _run_bash(block, work)
    for i, block in enumerate(found):
        if block.marker != "output":
            continue
        before = found[i - 1]
        assert before.marker == "runnable", f"README.md line {block.line}: an output block follows no runnable block"
        lines = {ln.rstrip() for ln in printed[before.line].splitlines()}
        shown = [ln.rstrip() for ln in block.text.splitlines() if ln.strip() and ln.strip() != "..."]
        missing = [ln for ln in shown if ln not in lines]
        assert not missing, (f"README.md line {block.line}: not printed by the block at line {before.line}:\n"
                             + "\n".join(missing) + "\n--- printed:\n" + printed[before.line])


def test_the_block_reader() -> None:
    text = ("intro\n<!-- runnable -->\n```bash\necho hi\n```\n\n```text\nplain\n```\n"
            "<!-- output -->\n````text\nhi\n````\n")
    found = blocks(text)
    assert [(b.lang, b.text, b.marker) for b in found] == [("bash", "echo hi\n", "runnable"),
                                                            ("text", "plain\n", None), ("text", "hi\n", "output")]


def test_the_baseline_tables_are_checked_against_the_entries(tmp_path: Path) -> None:
    """docs/baseline-results.md holds the tables scripts/readme_tables.py writes from submissions/; --check
    passes on the shipped page and fails on one with a changed figure (CI runs it)."""
    script = [sys.executable, str(REPO / "scripts" / "readme_tables.py"), "--submissions", str(REPO / "submissions")]
    page = REPO / "docs" / "baseline-results.md"
    ok = subprocess.run([*script, "--doc", str(page), "--check"], capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    text = page.read_text(encoding="utf-8")
    assert "| `occbench run-baseline iso` | 100 % (210) | 300 |" in text
    edited = tmp_path / "baseline-results.md"
    edited.write_text(text.replace("| `occbench run-baseline iso` | 100 % (210) | 300 | ",
                                   "| `occbench run-baseline iso` | 100 % (210) | 301 | "), encoding="utf-8")
    stale = subprocess.run([*script, "--doc", str(edited), "--check"], capture_output=True, text=True, timeout=300)
    assert stale.returncode == 1 and "stale" in stale.stdout
    assert "readme_tables.py --check" in (REPO / ".ci" / "run").read_text()
