"""occbench.result_schema: a result file with a field of the wrong type or size is one ``error:`` line naming the
file and the field, exit status 2, for every command that reads results (never a traceback, never a
half-written output); valid files are untouched.

The malformed files are the auditor's reproducers: a real ``occbench eval`` result (breakdowns, interval,
axis check; a mock Occ-ScanNet) edited one field at a time.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner, Result

from occbench.cli import cli
from occbench.errors import ResultError
from occbench.evaluation.merge import merge_results
from occbench.testing.mocks import make_mock_benchmark, mock_dataset_registered, mock_predictions
from occbench.result_schema import MAX_FRAME_VOXELS, MAX_MATRIX_TOTAL, MAX_SHARD_COUNT, result_schema_problems
from occbench.results import load_result, verify_result
from occbench.submissions.writer import write_submission

REPO = Path(__file__).resolve().parents[1]


def run(*args: str | Path) -> Result:
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    """A full result with breakdowns, interval and axis check, and its two shards (also with breakdowns)."""
    tmp = tmp_path_factory.mktemp("schema")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("OCCBENCH_CACHE", str(tmp / "cache"))
        bench = make_mock_benchmark(tmp / "gt", "occscannet", n_frames=6, seed=6)
        with mock_dataset_registered(bench):
            pred = write_submission(tmp / "pred", mock_predictions(bench), {"dataset": bench.name})
            out = {"full": tmp / "full.json", "s0": tmp / "s0.json", "s1": tmp / "s1.json"}
            common = ["eval", "--pred", pred, "--dataset", bench.name, "--split", "val", "--data-root", bench.root,
                      "--breakdowns"]
            for name, extra in (("full", ["--ci", "--n-resamples", "20"]), ("s0", ["--shard", "0/2"]),
                                ("s1", ["--shard", "1/2"])):
                res = run(*common, *extra, "--out", out[name])
                assert res.exit_code == 0, res.output
            yield out


def _edited(source: Path, tmp_path: Path, edit: Callable[[dict[str, Any]], Any], name: str = "bad.json") -> Path:
    data = json.loads(source.read_text())
    edit(data)
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def assert_one_line(result: Result, path: Path, expected: str) -> None:
    """Exit 2, no traceback, nothing on stdout; one ``error:`` line per problem, each naming ``path``, one of
    them holding ``expected``."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output and result.stdout == ""
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert all(line.startswith(("error: ", "note: ")) for line in result.stderr.splitlines()), result.stderr
    assert errors and all(line.startswith(f"error: {path}: ") for line in errors), errors
    assert any(expected in line for line in errors), errors


def _set(*keys: Any, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        target = data
        for key in keys[:-1]:
            target = target[key]
        target[keys[-1]] = value
    return edit


def _all_scenes(value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda data: data["per_frame"].__setitem__("scene_ids", [value] * len(data["per_frame"]["frame_ids"]))


# (finding, edit, commands that read the file, expected text)
CASES: list[tuple[str, Callable[[dict[str, Any]], Any], tuple[str, ...], str]] = [
    ("F1 frame id a number", _set("per_frame", "frame_ids", 0, value=7), ("compare", "report", "breakdown"),
     "per_frame.frame_ids[0] must be a string (UTF-8 text), got 7"),
    ("F2 ci a list", _set("ci", value=[1, 2]), ("breakdown", "compare", "report"),
     "ci must be an object or null, got a list"),
    ("F2 ci bound a number", _set("ci", value={"miou": 5}), ("breakdown",), "ci.miou must be [lower, upper]"),
    ("F2 ci bound out of [0, 1]", _set("ci", "miou", value=[0.1, 5]), ("breakdown",),
     "ci.miou must be [lower, upper]"),
    ("F2 ci class bound", _set("ci", "per_class_iou", "floor", value="x"), ("breakdown",),
     "ci.per_class_iou[floor] must be [lower, upper]"),
    ("F2 axis check without scores", _set("axis_check", value={"n_frames": 3}), ("breakdown",),
     "axis_check.miou_as_given is missing"),
    ("F2 breakdowns without partitions", _set("breakdowns", value={"distance": 5}), ("breakdown",),
     "breakdowns.distance must be an object, got 5"),
    ("F2 breakdown group score", _set("breakdowns", "distance", "groups", "0-1 m", "iou", value="x"), ("breakdown",),
     "breakdowns.distance.groups[0-1 m].iou must be a number in [0, 1], got a string"),
    ("F2 breakdown edges", _set("breakdowns", "height", "edges_m", value=[1, "x"]), ("breakdown",),
     "breakdowns.height.edges_m must be a list of at most 100 positive, increasing numbers"),
    ("F2 too many breakdown edges", _set("breakdowns", "distance", "edges_m", value=list(range(1, 10**5))),
     ("breakdown",), "breakdowns.distance.edges_m must be a list of at most 100"),
    ("F2 worst scene entry", _set("breakdowns", "scenes", "worst", value=[{"scene": 1}]), ("breakdown",),
     "breakdowns.scenes.worst[0] must be a scene entry"),
    ("F7 worst scene without miou_present", lambda d: d["breakdowns"]["scenes"]["worst"][0].pop("miou_present"),
     ("breakdown",), "breakdowns.scenes.worst[0] must be a scene entry"),
    ("F2 scene ids objects", _all_scenes({}), ("breakdown --ci", "compare"),
     "per_frame.scene_ids[0] must be a string (UTF-8 text), got an object"),
    ("F2 scene ids a number", _set("per_frame", "scene_ids", value=5), ("compare", "breakdown --ci"),
     "per_frame.scene_ids must be a list, got 5"),
    ("F2 scene ids too few", lambda d: d["per_frame"]["scene_ids"].pop(), ("compare",),
     "per_frame.scene_ids holds 5 scene ids for 6 frame ids"),
    ("F3 extra a list", _set("extra", value=[1]), ("report", "compare"), "extra must be an object or null, got a list"),
    ("integer too large for a float", _set("miou", value=10**400), ("compare", "report"),
     "miou must be a number in [0, 1], got a 401-digit integer"),
    ("count a string", _set("voxels_scored", value="1"), ("report",), "voxels_scored must be a count"),
    ("protocol a list", _set("protocol", value=[1]), ("report", "compare"), "protocol must be an object, got a list"),
]


@pytest.mark.parametrize(("finding", "edit", "commands", "expected"), CASES, ids=[c[0] for c in CASES])
def test_malformed_field_is_one_line_for_every_command(files: dict[str, Path], tmp_path: Path, finding: str,
                                                       edit: Callable[[dict[str, Any]], Any],
                                                       commands: tuple[str, ...], expected: str) -> None:
    bad = _edited(files["full"], tmp_path, edit)
    out = tmp_path / "out.json"
    for command in commands:
        args: list[str | Path] = {
            "compare": ["compare", bad, files["full"], "--n-resamples", "5", "--out", out],
            "report": ["report", bad, files["full"]],
            "breakdown": ["breakdown", bad],
            "breakdown --ci": ["breakdown", "--ci", "--n-resamples", "5", bad],
        }[command]
        assert_one_line(run(*args), bad, expected)
    assert not out.exists()
    with pytest.raises(ResultError) as info:
        load_result(bad)
    # a dict handed to verify_result directly gets the same line instead of a TypeError
    assert verify_result(json.loads(bad.read_text()), str(bad)) == info.value.problems


def _drop_scene_ids(data: dict[str, Any]) -> None:
    del data["per_frame"]["scene_ids"]


MERGE_CASES: list[tuple[str, Callable[[dict[str, Any]], Any], str]] = [
    ("per_frame a number", _set("per_frame", value=5), "per_frame must be an object or null, got 5"),
    ("shard count a string", _set("shard", value={"index": 0, "count": "x"}),
     f"shard.count must be an integer in 1..{MAX_SHARD_COUNT}, got a string"),
    ("shard without count", _set("shard", value={"index": 0}), "shard.count is missing"),
    ("shard a list", _set("shard", value=[1]), "shard must be an object or null, got a list"),
    ("no scene ids", _drop_scene_ids, "per_frame.scene_ids missing"),
    ("voxels_masked a string", _set("voxels_masked", value="abc"), "voxels_masked must be a count"),
    ("frame id a list", _set("per_frame", "frame_ids", 0, value=[1]),
     "per_frame.frame_ids[0] must be a string (UTF-8 text), got a list"),
    ("huge shard count", _set("shard", value={"index": 0, "count": 10**10}),
     f"shard.count must be an integer in 1..{MAX_SHARD_COUNT}, got 10000000000"),
    ("fractional shard index", _set("shard", value={"index": 0.5, "count": 2}),
     "shard.index must be an integer in 0..1 (below shard.count), got 0.5"),
    ("boolean shard index", _set("shard", value={"index": False, "count": 2}),
     "shard.index must be an integer in 0..1 (below shard.count), got false"),
    ("shard index past the count", _set("shard", value={"index": 2, "count": 2}), "shard.index must be an integer"),
    ("breakdowns without scenes", lambda d: d["breakdowns"].pop("scenes"), "breakdowns.scenes is missing"),
]


@pytest.mark.parametrize(("case", "edit", "expected"), MERGE_CASES, ids=[c[0] for c in MERGE_CASES])
def test_merge_refuses_malformed_shards_in_one_line(files: dict[str, Path], tmp_path: Path, case: str,
                                                    edit: Callable[[dict[str, Any]], Any], expected: str) -> None:
    """F4: a malformed shard field is refused before anything is merged or allocated (``count = 10**10`` once
    built ``set(range(count))``)."""
    bad = _edited(files["s0"], tmp_path, edit)
    merged = tmp_path / "m.json"
    started = time.perf_counter()
    assert_one_line(run("merge", bad, files["s1"], "--out", merged), bad, expected)
    assert time.perf_counter() - started < 30
    assert not merged.exists()
    with pytest.raises(ResultError, match="shard|per_frame|voxels_masked|breakdowns"):
        merge_results([json.loads(bad.read_text()), load_result(files["s1"])], [str(bad), str(files["s1"])])


def test_merge_names_few_of_many_missing_shards_without_building_the_range(files: dict[str, Path],
                                                                           tmp_path: Path) -> None:
    """A shard count at the limit with two files given: the message names 10 missing shards and the rest as a
    number, and nothing of the count's size is built."""
    count = MAX_SHARD_COUNT
    shards = []
    for i, name in enumerate(("s0", "s1")):
        data = json.loads(files[name].read_text())
        data["shard"] = {"index": i, "count": count}
        shards.append(data)
    with pytest.raises(ResultError) as info:
        merge_results(shards, ["a.json", "b.json"])
    [line] = info.value.problems
    assert line == (f"shards {', '.join(f'{i}/{count}' for i in range(2, 12))} and {count - 12} more missing")


def test_eval_refuses_a_shard_count_it_could_not_read_back(files: dict[str, Path], tmp_path: Path) -> None:
    res = run("eval", "--pred", tmp_path, "--split", "val", "--shard", f"0/{MAX_SHARD_COUNT + 1}",
              "--out", tmp_path / "r.json")
    assert res.exit_code == 2 and f"N is at most {MAX_SHARD_COUNT}" in res.stderr, res.output
    assert "Traceback" not in res.output


def test_merge_of_valid_shards_is_unchanged(files: dict[str, Path], tmp_path: Path) -> None:
    merged = tmp_path / "m.json"
    res = run("merge", files["s0"], files["s1"], "--out", merged)
    assert res.exit_code == 0, res.output
    full = load_result(files["full"])
    for key in ("axis_check", "ci"):  # per run: merge does not carry them
        full.pop(key)
    assert load_result(merged) == full


@pytest.mark.parametrize("text", ["1e999", "-1e999", "123e4567"])
def test_numbers_too_large_for_a_float_are_refused(files: dict[str, Path], tmp_path: Path, text: str) -> None:
    """F5: Python's parser turns ``1e999`` into infinity without calling ``parse_constant``."""
    data = json.loads(files["full"].read_text())
    data["ci"]["miou"] = [0.1, "X"]
    bad = tmp_path / "ci.json"
    bad.write_text(json.dumps(data).replace('"X"', text))
    assert_one_line(run("breakdown", bad), bad, "not a readable result file (a number too large for a float)")


def test_lone_surrogate_escapes_are_refused(files: dict[str, Path], tmp_path: Path) -> None:
    """A ``\\ud800`` escape gives a string no UTF-8 output can hold: printing the row crashed ``report``."""
    data = json.loads(files["full"].read_text())
    data["extra"] = {"method": "X"}
    bad = tmp_path / "s.json"
    bad.write_text(json.dumps(data).replace('"X"', '"\\ud800"'))
    assert_one_line(run("report", bad), bad, "lone UTF-16 surrogate")
    pair = tmp_path / "pair.json"  # a surrogate pair is one character: fine
    pair.write_text(json.dumps(data).replace('"X"', '"\\ud83d\\ude00"'))
    assert load_result(pair)["extra"]["method"] == "\U0001f600"


# ------------------------------------------------------------------------------------ valid files unchanged


def test_every_result_eval_writes_and_every_shipped_result_passes(files: dict[str, Path]) -> None:
    shipped = sorted((REPO / "submissions").glob("*/results.json")) + sorted(
        p for p in (REPO / "tests/data").rglob("*.json")
        if not p.is_relative_to(REPO / "tests/data/reference"))  # golden data and manifests, not results
    assert shipped
    for path in [*files.values(), *shipped]:
        data = json.loads(path.read_text())
        assert result_schema_problems(data, str(path)) == [], path
        assert load_result(path) == data


def test_absent_optional_fields_are_fine() -> None:
    assert result_schema_problems({"schema_version": 2}) == []
    assert result_schema_problems({"shard": None, "ci": None, "axis_check": None, "breakdowns": None,
                                   "extra": None, "per_frame": None}) == []
    assert result_schema_problems([1], "r.json") == ["r.json: a result is a JSON object, got a list"]


def test_every_bad_field_is_listed() -> None:
    problems = result_schema_problems({"dataset": 1, "complete": "yes", "shard": {"index": -1, "count": 0},
                                       "per_frame": {"frame_ids": ["a"], "confusion": 5}}, "r.json")
    assert problems == [
        "r.json: dataset must be a string, got 1",
        "r.json: complete must be true or false, got a string",
        f"r.json: shard.count must be an integer in 1..{MAX_SHARD_COUNT}, got 0",
        "r.json: shard.index must be a non-negative integer, got -1",
        "r.json: per_frame.confusion must be a string (base64), got 5",
    ]


def _overflowing(data: dict[str, Any]) -> None:
    """F6: counts whose int64 sum wraps to 0 (iou then divided by zero)."""
    cm = [[0] * 12 for _ in range(12)]
    cm[1][1] = cm[0][3] = 1
    cm[0][1] = cm[0][2] = 2**63 - 1
    data["confusion_matrix"] = cm


def _too_many_voxels(data: dict[str, Any]) -> None:
    """Each count within the per-count bound, the total more than n_frames full grids."""
    data["confusion_matrix"][0][0] += MAX_FRAME_VOXELS * data["n_frames"]


@pytest.mark.parametrize(("edit", "expected"), [
    (_overflowing, f"confusion_matrix[0][1] must be a count (0..{MAX_MATRIX_TOTAL})"),
    (_too_many_voxels, "confusion_matrix holds"),
])
def test_counts_that_could_wrap_int64_are_one_line_for_every_command(tmp_path: Path, edit: Callable[[dict[str, Any]],
                                                                     Any], expected: str) -> None:
    """F6: ``breakdown``, ``compare``, ``report``, ``leaderboard render`` and ``submit`` refuse the file in one
    line (they crashed with ZeroDivisionError)."""
    subs = tmp_path / "submissions"
    shutil.copytree(REPO / "submissions", subs)
    bad = _edited(subs / "synth-prior" / "results.json", tmp_path, edit)
    for args in (["breakdown", bad], ["compare", bad, bad, "--n-resamples", "5"], ["report", bad]):
        assert_one_line(run(*args), bad, expected)
    board = tmp_path / "LEADERBOARD.md"
    shutil.copy(REPO / "LEADERBOARD.md", board)
    res = run("submit", "--result", bad, "--method", "M", "--paper", "none", "--input-modality", "rgb",
              "--depth-prior", "none", "--extra-data", "none", "--slug", "synth-m", "--submissions", subs,
              "--leaderboard", board)
    assert_one_line(res, bad, expected)
    entry = subs / "synth-prior" / "results.json"
    shutil.copy(bad, entry)
    assert_one_line(run("leaderboard", "render", "--submissions", subs, "--out", tmp_path / "LB.md"), entry, expected)


def test_per_frame_counts_that_could_wrap_are_refused() -> None:
    """The per-frame blob: a negative count or a frame over one grid is refused (their sum could wrap to the
    matrix)."""
    from occbench.results import decode_frame_confusions, encode_frame_confusions

    cms = np.zeros((2, 12, 12), dtype=np.int64)
    cms[0, 0, 0] = MAX_FRAME_VOXELS
    assert decode_frame_confusions(encode_frame_confusions(cms), 2).sum() == MAX_FRAME_VOXELS
    for value in (MAX_FRAME_VOXELS + 1, -1, 2**62):
        cms[1, 0, 1] = value
        with pytest.raises(ResultError, match="negative counts or more than"):
            decode_frame_confusions(encode_frame_confusions(cms), 2)


def test_the_largest_seed_eval_takes_is_read_back_and_one_more_is_refused(tmp_path: Path,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """``eval --ci --seed 2**64`` wrote a result that ``breakdown`` then refused ("ci.seed must be an integer"):
    the option, the schema and comparisons.json now share result_schema.MAX_SEED."""
    from occbench.result_schema import MAX_SEED

    monkeypatch.setenv("OCCBENCH_CACHE", str(tmp_path / "cache"))
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=4, seed=3)
    with mock_dataset_registered(bench):
        pred = write_submission(tmp_path / "pred", mock_predictions(bench), {"dataset": bench.name})
        common = ["eval", "--pred", pred, "--dataset", bench.name, "--split", "val", "--data-root", bench.root,
                  "--ci", "--n-resamples", "5"]
        too_big = run(*common, "--seed", MAX_SEED + 1, "--out", tmp_path / "big.json")
        assert too_big.exit_code == 2 and not (tmp_path / "big.json").exists()
        assert "Traceback" not in too_big.output and "'--seed'" in too_big.output
        assert f"{MAX_SEED + 1} is not in the range 0<=x<={MAX_SEED}" in too_big.output
        res = run(*common, "--seed", MAX_SEED, "--out", tmp_path / "r.json")
        assert res.exit_code == 0, res.output
    assert load_result(tmp_path / "r.json")["ci"]["seed"] == MAX_SEED
    res = run("breakdown", tmp_path / "r.json", "--ci", "--n-resamples", "5", "--seed", MAX_SEED)
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "r.json").read_text())
    assert result_schema_problems(data, "r.json") == []
    data["ci"]["seed"] = MAX_SEED + 1
    assert result_schema_problems(data, "r.json") == [
        "r.json: ci.seed must be an integer in [0, 2**63 - 1], got 9223372036854775808"]


# ------------------------------------------------------------------- the typed record and the checker agree


def _wrong_value(annotation: Any) -> Any:
    """A JSON value no field of this annotation accepts (a string for numbers and containers, a number for text)."""
    import typing

    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    base = typing.get_origin(annotation) or annotation
    if base in (typing.Union, __import__("types").UnionType):
        return _wrong_value(args[0])
    return 5 if base is str else "not this"


def _typed_fields(record: Any) -> dict[str, Any]:
    import typing

    return typing.get_type_hints(record)


def test_every_field_of_the_typed_result_is_checked_with_its_type(files: dict[str, Path]) -> None:
    """``Result`` (what modules pass around) and ``result_schema_problems`` (what files are checked against)
    describe the same fields: a value of the wrong JSON type in any declared field, top level or nested record,
    is one problem naming that field."""
    import typing

    from occbench.result_schema import Result

    full = json.loads(files["full"].read_text())
    shard = json.loads(files["s0"].read_text())
    assert result_schema_problems(full) == [] and result_schema_problems(shard) == []
    for key, annotation in _typed_fields(Result).items():
        bad = json.loads(json.dumps(shard if key == "shard" else full))
        bad[key] = _wrong_value(annotation)
        problems = result_schema_problems(bad, "r.json")
        assert any(p.startswith(f"r.json: {key} ") for p in problems), (key, problems)
        nested = [a for a in typing.get_args(annotation) or (annotation,) if typing.is_typeddict(a)]
        for record in nested:
            for sub, sub_annotation in _typed_fields(record).items():
                bad = json.loads(json.dumps(shard if key == "shard" else full))
                if bad.get(key) is None:
                    continue
                bad[key][sub] = _wrong_value(sub_annotation)
                problems = result_schema_problems(bad, "r.json")
                assert any(p.startswith(f"r.json: {key}.{sub}") for p in problems), (key, sub, problems)


def test_what_eval_writes_is_declared_in_the_typed_result(files: dict[str, Path]) -> None:
    import typing

    from occbench.result_schema import Result

    declared = _typed_fields(Result)
    for name in ("full", "s0"):
        data = json.loads(files[name].read_text())
        assert set(data) <= set(declared), set(data) - set(declared)
        for key, value in data.items():
            records = [a for a in typing.get_args(declared[key]) or (declared[key],) if typing.is_typeddict(a)]
            if records and isinstance(value, dict):
                assert set(value) <= set(_typed_fields(records[0])), (key, set(value) - set(_typed_fields(records[0])))
    # and every top-level field is written by a full or a shard result (none declared for nothing)
    written = set(json.loads(files["full"].read_text())) | set(json.loads(files["s0"].read_text()))
    assert set(declared) - written == {"extra"}  # extra: written by run-baseline, not by eval
