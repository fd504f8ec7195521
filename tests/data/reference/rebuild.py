"""Rebuild this folder (the reference data the tests and benchmarks read) from the original reference folder.

Usage::

    python tests/data/reference/rebuild.py SOURCE           # write the files here
    python tests/data/reference/rebuild.py SOURCE --check   # write nothing; exit 1 unless the files here
                                                            # hold exactly what would be written

``SOURCE`` is the original reference folder (the one whose top level holds ``iso-paper.tex``, ``golden/``,
``checkpoints/`` and ``real-samples/``; see README.md here). Only what a test or a benchmark reads is kept:

* ``COPIES``: copied byte for byte (every array key or JSON field in them is read by some test);
* ``NPZ_DROP``: re-saved with ``np.savez_compressed`` without the keys no test reads; every kept array is
  unchanged (same dtype, shape and bytes);
* ``JSON_KEEP``: only the top-level fields a test reads, values unchanged, written like the original
  (``indent=1``);
* ``paper/iso_paper_tables.json``: the four tables of the ISO paper that ``tests/test_leaderboard_reported.py``
  checks, extracted from ``iso-paper.tex`` by :func:`extract_tables`.

``--check`` compares copies by bytes, arrays by dtype, shape and value, JSON by value.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

COPIES = [
    "golden/golden_nyu_synthetic.npz",
    "golden/iso/prior_depth_anything_vitl_zoedepth.npz",
    "golden/iso/zoedepth_metric_head.npz",
    "golden/iso/depthnet.npz",
    "golden/iso/weights_rules.json",
    "checkpoints/iso_nyu_state_dict.json",
    "checkpoints/monoscene_nyu_state_dict.json",
    "real-samples/nyuv2/NYUtest/NYU0001_0000.bin",
    "real-samples/nyuv2/NYUtest/NYU0001_0000.png",
]

#: npz file -> the keys no test reads (the camera inputs of D-FLoSP: the tests read the projection made from them)
NPZ_DROP = {
    "golden/iso/dflosp_official.npz": ("cam_k", "cam_pose", "vox_origin"),
}

#: JSON file -> the top-level fields the tests read
JSON_KEEP = {
    "golden/golden_nyu_synthetic.json": (
        "CE_ssc_loss", "sem_scal_loss", "geo_scal_loss", "relation_loss(compute_super_CP_multilabel_loss)",
        "frustum_loss", "SSCMetrics_after_one_add_batch", "SSCMetrics_raw",
    ),
    "golden/timings_data.json": ("SSCMetrics.get_stats_after_4_add_batch",),
}

PAPER_SOURCE = "iso-paper.tex"
PAPER_OUT = "paper/iso_paper_tables.json"

CLASSES = ["ceiling", "floor", "wall", "window", "chair", "bed", "sofa", "table", "tvs", "furniture", "objects"]
#: label -> column names, transcribed from the table's header rows (the tests do not read them)
TABLE_COLUMNS = {
    "tab:perf_scannet": ["Method", "Input", "IoU", *CLASSES, "mIoU"],
    "tab:perf_nyu": ["Method", "Input", "IoU", *CLASSES, "mIoU"],
    "tab:ablation_nyu_occ_scannet": ["Method", "Input", "NYUv2 IoU", "NYUv2 mIoU", "Occ-ScanNet-mini IoU",
                                     "Occ-ScanNet-mini mIoU"],
    "tab:data_scale": ["Data", "Depth Branch", "Ours IoU", "Ours mIoU"],
}


def _braced(text: str, start: int) -> str:
    """The contents of the ``{...}`` group opening at ``text[start]`` (nested braces allowed)."""
    assert text[start] == "{"
    depth = 0
    for i in range(start, len(text)):
        depth += {"{": 1, "}": -1}.get(text[i], 0)
        if depth == 0:
            return text[start + 1:i]
    raise ValueError("unbalanced braces")


def extract_tables(tex: str) -> list[dict]:
    """The tables of ``TABLE_COLUMNS`` from the paper source, in source order.

    ``number`` is the table's position among the source's ``table`` environments (LaTeX numbers them in
    that order); ``rows`` are the data rows between ``\\midrule`` and ``\\bottomrule``, split on ``\\\\``
    and ``&``, each cell as written in the source (surrounding whitespace trimmed, markup kept).
    """
    tables = []
    envs = re.findall(r"\\begin\{table\}.*?\\end\{table\}", tex, flags=re.S)
    for number, env in enumerate(envs, start=1):
        label = re.search(r"\\label\{([^}]*)\}", env).group(1)
        if label not in TABLE_COLUMNS:
            continue
        caption = _braced(env, env.index(r"\caption{") + len(r"\caption"))
        body = env[env.index(r"\midrule") + len(r"\midrule"):env.index(r"\bottomrule")]
        rows = [[cell.strip() for cell in row.split("&")] for row in body.split("\\\\") if row.strip()]
        width = len(TABLE_COLUMNS[label])
        assert all(len(row) == width for row in rows), (label, [len(r) for r in rows])
        tables.append({"number": number, "label": label, "caption": caption, "columns": TABLE_COLUMNS[label],
                       "rows": rows})
    assert sorted(t["label"] for t in tables) == sorted(TABLE_COLUMNS), "a table was not found"
    return tables


def paper_tables(source: Path) -> dict:
    raw = (source / PAPER_SOURCE).read_bytes()
    return {
        "source": {
            "paper": "H. Yu, Y. Wang, Y. Chen, Z. Zhang: Monocular Occupancy Prediction for Scalable Indoor Scenes "
                     "(ISO), ECCV 2024, arXiv:2407.11730",
            "file": PAPER_SOURCE,
            "sha256": hashlib.sha256(raw).hexdigest(),
            "extracted_by": "tests/data/reference/rebuild.py (extract_tables)",
        },
        "note": "rows: the data rows between \\midrule and \\bottomrule of each table, split on \\\\ and &; "
                "each cell as written in the source (whitespace trimmed, LaTeX markup such as \\textbf kept). "
                "number: the table's position among the source's table environments. columns: transcribed "
                "from the header rows.",
        "tables": extract_tables(raw.decode("utf-8")),
    }


_STRING = r'"(?:[^"\\]|\\.)*"'
_FLAT_LIST = re.compile(r"\[\s*(" + _STRING + r"(?:,\s*" + _STRING + r")*)\s*\]")


def json_text(data: object, *, flat_lists: bool = False) -> str:
    """``indent=1`` JSON; with ``flat_lists``, a list of strings on one line (table rows stay readable)."""
    text = json.dumps(data, indent=1, ensure_ascii=False)
    if flat_lists:
        text = _FLAT_LIST.sub(lambda m: "[" + re.sub(r",\s*\n\s*", ", ", m.group(1)) + "]", text)
    return text + "\n"


def reduced_json(source: Path, rel: str) -> dict:
    full = json.loads((source / rel).read_text())
    return {key: full[key] for key in JSON_KEEP[rel]}


def reduced_npz(source: Path, rel: str) -> dict[str, np.ndarray]:
    with np.load(source / rel) as z:
        missing = set(NPZ_DROP[rel]) - set(z.files)
        assert not missing, (rel, missing)
        return {k: z[k] for k in z.files if k not in NPZ_DROP[rel]}


def same_arrays(path: Path, expected: dict[str, np.ndarray]) -> bool:
    with np.load(path) as z:
        if sorted(z.files) != sorted(expected):
            return False
        return all(z[k].dtype == v.dtype and z[k].shape == v.shape and np.array_equal(z[k], v)
                   for k, v in expected.items())


def build(source: Path, check: bool) -> list[str]:
    """Write (or with ``check`` compare) every file; returns the problems found by ``check``."""
    problems = []

    def target(rel: str) -> Path:
        path = HERE / rel
        if not check:
            path.parent.mkdir(parents=True, exist_ok=True)
        return path

    for rel in COPIES:
        path = target(rel)
        if check:
            if not path.is_file() or path.read_bytes() != (source / rel).read_bytes():
                problems.append(f"{rel}: differs from {source / rel}")
        else:
            shutil.copyfile(source / rel, path)
    for rel in NPZ_DROP:
        arrays, path = reduced_npz(source, rel), target(rel)
        if check:
            if not path.is_file() or not same_arrays(path, arrays):
                problems.append(f"{rel}: arrays differ from {source / rel} less {', '.join(NPZ_DROP[rel])}")
        else:
            np.savez_compressed(path, **arrays)
    generated = {rel: reduced_json(source, rel) for rel in JSON_KEEP}
    generated[PAPER_OUT] = paper_tables(source)
    for rel, data in generated.items():
        path = target(rel)
        if check:
            if not path.is_file() or json.loads(path.read_text()) != data:
                problems.append(f"{rel}: differs from what {source} gives")
        else:
            path.write_text(json_text(data, flat_lists=rel == PAPER_OUT))
    return problems


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="the original reference folder")
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    args = parser.parse_args()
    problems = build(args.source, args.check)
    for line in problems:
        print(line, file=sys.stderr)
    if not args.check:
        print(f"wrote {len(COPIES) + len(NPZ_DROP) + len(JSON_KEEP) + 1} files under {HERE}")
    elif not problems:
        print("all files match the source")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
