"""Type and shape check of a result dict: every field a command reads, before any command reads it.

:func:`occbench.results.load_result` runs :func:`result_schema_problems` on every file it loads, and
:func:`occbench.results.verify_result` on every dict it is given, so ``compare``, ``report``, ``breakdown``,
``merge``, ``leaderboard render`` and ``submit`` never meet a field of the wrong type or size (a frame id
that is a number, an interval that is not ``[lower, upper]``, a shard count of ``10**10``): the file is refused
with one line per problem, naming the file and the field, before anything is computed or allocated.

Fields are checked where present (absent fields are each command's business: ``verify_result`` requires the
scores, ``merge`` the per-frame digests); unknown fields are allowed (a later schema version only adds
fields). Whether the numbers *follow* from the confusion matrices is not checked here but by
:func:`occbench.results.verify_result`. Messages show numbers and JSON types, never a string's text.

Limits (docs/evaluator.md): at most :data:`MAX_RESULT_FRAMES` frames, a shard count of at most
:data:`MAX_SHARD_COUNT`, at most :data:`MAX_BAND_EDGES` edges per breakdown band list. Confusion counts are
bounded so that no sum of them can wrap int64: a matrix's total is at most :data:`MAX_FRAME_VOXELS` times its
result's ``n_frames`` (breakdowns: ``breakdowns.n_frames``) and never above :data:`MAX_MATRIX_TOTAL`, so even a
merge of :data:`MAX_SHARD_COUNT` shards sums below 2**63; other counts are below 2**63.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypedDict

#: most frames one result may hold: four times the largest split (Occ-ScanNet train, 45,755 frames)
MAX_RESULT_FRAMES = 200_000
#: largest shard count (``--shard i/N``): one frame per shard of the largest result
MAX_SHARD_COUNT = MAX_RESULT_FRAMES
#: most band edges of one breakdown partition (the defaults have 2 to 4)
MAX_BAND_EDGES = 100
#: counts (voxels, frames) are int64 in the confusion matrices
_MAX_COUNT = 2**63 - 1
#: most voxels one frame may score: the registered grids hold 60*60*36 = 129,600; 2**24 leaves room for a 256**3 grid
MAX_FRAME_VOXELS = 2**24
#: most voxels one confusion matrix may hold (about 3.4e12): MAX_RESULT_FRAMES full frames. A merge sums at most
#: MAX_SHARD_COUNT such matrices, 6.7e17 < 2**63, so no sum in scores_from_confusion or merge can wrap
MAX_MATRIX_TOTAL = MAX_FRAME_VOXELS * MAX_RESULT_FRAMES
#: largest bootstrap seed: the one bound of ``--seed`` (eval, compare, breakdown), of a result's ``ci.seed`` and of
#: comparisons.json's ``seed``, so whatever one command writes the others read back
MAX_SEED = 2**63 - 1
#: the most bootstrap resamples one interval or comparison may ask for (``occbench.stats``): every resample's
#: scores are kept (17 floats), so 10**6 hold about 140 MB and take minutes; 10**9 asked for 130 GB
MAX_RESAMPLES = 1_000_000
#: classes of every result's confusion matrices (occbench.labels.CLASS_NAMES)
_N_CLASSES = 12

_SCALAR_SCORES = ("iou", "precision", "recall", "miou")


class ProtocolRecord(TypedDict, total=False):
    """``result["protocol"]``: what identifies the protocol a result was scored under."""

    name: str
    version: int
    id: str
    semantics_hash: str
    frames_hash: str
    fingerprint: str
    #: present (false) only for a protocol file given on the command line
    registered: bool


class ShardRecord(TypedDict):
    """``result["shard"]`` of ``eval --shard index/count``."""

    index: int
    count: int


class PerFrameRecord(TypedDict, total=False):
    """``result["per_frame"]``: the per-frame confusion matrices (base64 of zlib of int64) and ids."""

    frame_ids: list[str]
    scene_ids: list[str]
    confusion: str
    frame_digests: str
    gt_frame_digests: str


class IntervalRecord(TypedDict, total=False):
    """``result["ci"]``: percentile bootstrap intervals ``[lower, upper]`` over scenes."""

    iou: list[float]
    precision: list[float]
    recall: list[float]
    miou: list[float]
    per_class_iou: dict[str, list[float]]
    level: float
    n_resamples: int
    n_scenes: int
    n_frames: int
    seed: int
    unit: str
    method: str


class AxisCheckRecord(TypedDict, total=False):
    """``result["axis_check"]`` (:class:`occbench.evaluation.diagnostics.AxisOrderCheck`)."""

    n_frames: int
    miou_as_given: float | None
    miou_axes_swapped: float | None
    iou_as_given: float | None
    iou_axes_swapped: float | None
    warning: str | None


class Result(TypedDict, total=False):
    """A result as the functions that pass it between modules type it: the fields :func:`result_schema_problems`
    checks, with the types it accepts (``tests/test_result_schema.py`` holds the two to each other). A result
    file is the JSON of this dict (:func:`occbench.results.dumps_result`)."""

    schema_version: int
    occbench_version: str
    dataset: str
    split: str
    protocol: ProtocolRecord
    complete: bool
    n_frames: int
    n_frames_expected: int
    shard: ShardRecord | None
    iou: float
    precision: float
    recall: float
    miou: float
    per_class_iou: dict[str, float]
    per_class_precision: dict[str, float]
    per_class_recall: dict[str, float]
    confusion_matrix: list[list[int]]
    voxels_scored: int
    voxels_masked: int
    predictions_digest: str
    gt_digest: str
    per_frame: PerFrameRecord | None
    checkpoint_selected_on_eval_split: bool
    ci: IntervalRecord | None
    axis_check: AxisCheckRecord | None
    #: the breakdown tables (:meth:`occbench.evaluation.breakdowns.BreakdownAccumulator.to_dict`)
    breakdowns: dict[str, Any] | None
    #: free-form, not scored (a run's settings)
    extra: dict[str, Any] | None


def describe_value(value: Any) -> str:
    """A value for a message: a short number as it is, anything else by its JSON type only."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        text = repr(value)
        return text if len(text) <= 24 else f"a {len(text)}-digit integer"
    return {str: "a string", list: "a list", dict: "an object"}.get(type(value), type(value).__name__)


def is_integer(value: Any, low: int = 0, high: int = _MAX_COUNT) -> bool:
    """A JSON integer (not a boolean, not ``1.0``) in ``[low, high]``."""
    return isinstance(value, int) and not isinstance(value, bool) and low <= value <= high


def is_number(value: Any, low: float = -math.inf, high: float = math.inf) -> bool:
    """A finite JSON number (not a boolean; an integer too large for a float is not) in ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        as_float = float(value)
    except OverflowError:
        return False
    return math.isfinite(as_float) and low <= as_float <= high


def _is_fraction(value: Any) -> bool:
    return is_number(value, 0.0, 1.0)


def _is_text(value: Any) -> bool:
    """A string that can be written as UTF-8 (JSON's ``\\ud800`` escape gives one that cannot)."""
    if not isinstance(value, str):
        return False
    if value.isascii():
        return True
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


class _Checker:
    """Collects ``"<origin>: <field> must be <what>, got <value>"`` lines."""

    def __init__(self, origin: str) -> None:
        self.origin = origin
        self.problems: list[str] = []

    def fail(self, where: str, text: str) -> None:
        self.problems.append(f"{self.origin}: {where} {text}")

    def value(self, value: Any, where: str, ok: Callable[[Any], bool], what: str) -> bool:
        if ok(value):
            return True
        self.fail(where, f"must be {what}, got {describe_value(value)}")
        return False

    def field(self, obj: dict[str, Any], key: str, where: str, ok: Callable[[Any], bool], what: str, *,
              required: bool = False) -> bool:
        """Check ``obj[key]`` when present (``required``: a missing key is a problem too)."""
        if key not in obj:
            if required:
                self.fail(f"{where}{key}", f"is missing (must be {what})")
            return False
        return self.value(obj[key], f"{where}{key}", ok, what)

    def object(self, obj: dict[str, Any], key: str, where: str, *, required: bool = False,
               nullable: bool = False) -> dict[str, Any] | None:
        """``obj[key]`` when it is an object (else None, with a problem unless it is absent / allowed null)."""
        if key not in obj or (nullable and obj[key] is None):
            if required and key not in obj:
                self.fail(f"{where}{key}", "is missing (must be an object)")
            return None
        value = obj[key]
        if not isinstance(value, dict):
            allowed = "an object or null" if nullable else "an object"
            self.fail(f"{where}{key}", f"must be {allowed}, got {describe_value(value)}")
            return None
        return value

    def items(self, value: Any, where: str, ok: Callable[[Any], bool], what: str, *,
              max_items: int = MAX_RESULT_FRAMES) -> bool:
        """A list of at most ``max_items`` items, each ``ok`` (``what``: one item); only the first bad item is
        reported."""
        if not isinstance(value, list):
            self.fail(where, f"must be a list, got {describe_value(value)}")
            return False
        if len(value) > max_items:
            self.fail(where, f"holds {len(value)} items, at most {max_items}")
            return False
        for i, item in enumerate(value):
            if not ok(item):
                self.fail(f"{where}[{i}]", f"must be {what}, got {describe_value(item)}")
                return False
        return True

    def matrix(self, value: Any, where: str, n_frames: Any = None) -> bool:
        """A 12x12 list of lists of counts whose total is at most :data:`MAX_MATRIX_TOTAL` and, when
        ``n_frames`` is a frame count, at most ``MAX_FRAME_VOXELS * n_frames`` (no later sum can wrap int64)."""
        if (isinstance(value, list) and len(value) == _N_CLASSES
                and all(isinstance(row, list) and len(row) == _N_CLASSES for row in value)):
            for i, row in enumerate(value):
                for j, count in enumerate(row):
                    if not is_integer(count, 0, MAX_MATRIX_TOTAL):
                        self.fail(f"{where}[{i}][{j}]", f"must be a count (0..{MAX_MATRIX_TOTAL}), "
                                                        f"got {describe_value(count)}")
                        return False
            total = sum(sum(row) for row in value)  # Python ints: exact
            bound = MAX_MATRIX_TOTAL
            if is_integer(n_frames, 0, MAX_RESULT_FRAMES):
                bound = min(bound, MAX_FRAME_VOXELS * n_frames)
            if total > bound:
                self.fail(where, f"holds {describe_value(total)} voxels, more than {bound} "
                                 f"({MAX_FRAME_VOXELS} per frame, {describe_value(n_frames)} frames)")
                return False
            return True
        self.fail(where, f"must be a {_N_CLASSES}x{_N_CLASSES} list of lists of counts")
        return False

    def mapping(self, value: Any, where: str, ok: Callable[[Any], bool], what: str) -> bool:
        """An object whose values are all ``ok`` (``what``: one value); only the first bad value is reported."""
        if not isinstance(value, dict):
            self.fail(where, f"must be an object, got {describe_value(value)}")
            return False
        for key, item in value.items():
            if not ok(item):
                name = key if _is_text(key) and key.isprintable() and len(key) <= 40 else "..."
                self.fail(f"{where}[{name}]", f"must be {what}, got {describe_value(item)}")
                return False
        return True


def _is_interval(value: Any) -> bool:
    return isinstance(value, list) and len(value) == 2 and all(_is_fraction(v) for v in value)


def _is_edges(value: Any) -> bool:
    """Positive, strictly increasing numbers, at most :data:`MAX_BAND_EDGES` (as BreakdownAccumulator takes)."""
    return (isinstance(value, list) and len(value) <= MAX_BAND_EDGES and all(is_number(e, 0.0) and e > 0 for e in value)
            and all(a < b for a, b in zip(value, value[1:])))


def _check_scores(c: _Checker, obj: dict[str, Any], where: str, *, required: bool = False,
                  n_frames: Any = None) -> None:
    """The score fields of a result or a breakdown group: fractions, class-name objects of fractions, matrix."""
    for key in _SCALAR_SCORES:
        c.field(obj, key, where, _is_fraction, "a number in [0, 1]", required=required)
    for key in ("per_class_iou", "per_class_precision", "per_class_recall"):
        if key in obj:
            c.mapping(obj[key], f"{where}{key}", _is_fraction, "a number in [0, 1]")
    if "confusion_matrix" in obj or required:
        c.matrix(obj.get("confusion_matrix"), f"{where}confusion_matrix", n_frames)


def _check_protocol(c: _Checker, result: dict[str, Any]) -> None:
    proto = c.object(result, "protocol", "")
    if proto is None:
        return
    for key in ("name", "id", "semantics_hash", "frames_hash", "fingerprint"):
        c.field(proto, key, "protocol.", _is_text, "a string")
    c.field(proto, "version", "protocol.", lambda v: is_integer(v, 1), "a positive integer")
    c.field(proto, "registered", "protocol.", lambda v: isinstance(v, bool), "true or false")


def _check_shard(c: _Checker, result: dict[str, Any]) -> None:
    shard = c.object(result, "shard", "", nullable=True)
    if shard is None:
        return
    if c.field(shard, "count", "shard.", lambda v: is_integer(v, 1, MAX_SHARD_COUNT),
               f"an integer in 1..{MAX_SHARD_COUNT}", required=True):
        c.field(shard, "index", "shard.", lambda v: is_integer(v, 0, shard["count"] - 1),
                f"an integer in 0..{shard['count'] - 1} (below shard.count)", required=True)
    else:
        c.field(shard, "index", "shard.", is_integer, "a non-negative integer", required=True)


def _check_per_frame(c: _Checker, result: dict[str, Any]) -> None:
    per_frame = c.object(result, "per_frame", "", nullable=True)
    if per_frame is None:
        return
    where = "per_frame."
    text = "a string (UTF-8 text)"
    if "frame_ids" not in per_frame:
        c.fail(f"{where}frame_ids", "is missing (must be a list of strings)")
    elif c.items(per_frame["frame_ids"], f"{where}frame_ids", _is_text, text) and "scene_ids" in per_frame:
        if c.items(per_frame["scene_ids"], f"{where}scene_ids", _is_text, text) \
                and len(per_frame["scene_ids"]) != len(per_frame["frame_ids"]):
            c.fail(f"{where}scene_ids", f"holds {len(per_frame['scene_ids'])} scene ids for "
                                        f"{len(per_frame['frame_ids'])} frame ids")
    c.field(per_frame, "confusion", where, _is_text, "a string (base64)", required=True)
    for key in ("frame_digests", "gt_frame_digests"):
        c.field(per_frame, key, where, _is_text, "a string (base64)")


def _check_ci(c: _Checker, result: dict[str, Any]) -> None:
    ci = c.object(result, "ci", "", nullable=True)
    if ci is None:
        return
    for key in _SCALAR_SCORES:
        c.field(ci, key, "ci.", _is_interval, "[lower, upper] (numbers in [0, 1])")
    if "per_class_iou" in ci:
        c.mapping(ci["per_class_iou"], "ci.per_class_iou", _is_interval, "[lower, upper] (numbers in [0, 1])")
    c.field(ci, "level", "ci.", lambda v: is_number(v) and 0 < v < 1, "a number in (0, 1)")
    for key in ("n_resamples", "n_scenes", "n_frames"):
        c.field(ci, key, "ci.", is_integer, "a count")
    c.field(ci, "seed", "ci.", lambda v: is_integer(v, 0, MAX_SEED), "an integer in [0, 2**63 - 1]")
    for key in ("unit", "method"):
        c.field(ci, key, "ci.", _is_text, "a string")


def _check_axis_check(c: _Checker, result: dict[str, Any]) -> None:
    check = c.object(result, "axis_check", "", nullable=True)
    if check is None:
        return
    c.field(check, "n_frames", "axis_check.", is_integer, "a count", required=True)
    for key in ("miou_as_given", "miou_axes_swapped", "iou_as_given", "iou_axes_swapped"):
        c.field(check, key, "axis_check.", lambda v: v is None or _is_fraction(v), "a number in [0, 1] or null",
                required=True)
    c.field(check, "warning", "axis_check.", lambda v: v is None or _is_text(v), "a string or null")


def _check_groups(c: _Checker, groups: Any, where: str, n_frames: Any, *, room: bool = False) -> None:
    """A partition's groups: name -> scores, matrix and voxel counts (room-size groups add ``n_scenes``)."""
    if not isinstance(groups, dict):
        c.fail(where, f"must be an object of groups, got {describe_value(groups)}")
        return
    if len(groups) > MAX_BAND_EDGES + 1:
        c.fail(where, f"holds {len(groups)} groups, at most {MAX_BAND_EDGES + 1}")
        return
    for i, (name, group) in enumerate(groups.items()):
        at = f"{where}[{name if _is_text(name) and name.isprintable() and len(name) <= 40 else i}]"
        if not isinstance(group, dict):
            c.fail(at, f"must be an object, got {describe_value(group)}")
            continue
        _check_scores(c, group, f"{at}.", required=True, n_frames=n_frames)
        for key in ("voxels", "gt_occupied", "pred_occupied", *(("n_scenes",) if room else ())):
            c.field(group, key, f"{at}.", is_integer, "a count", required=True)


def _is_scene_entry(value: Any) -> bool:
    return (isinstance(value, dict) and _is_text(value.get("scene")) and is_integer(value.get("n_frames"))
            and is_integer(value.get("floor_columns")) and is_number(value.get("floor_area_m2"), 0.0)
            and _is_fraction(value.get("miou")) and _is_fraction(value.get("iou"))
            # the key is required (format_breakdowns reads it); null: no class 1..11 in the scene's GT
            and "miou_present" in value and (value["miou_present"] is None or _is_fraction(value["miou_present"])))


def _check_breakdowns(c: _Checker, result: dict[str, Any]) -> None:
    b = c.object(result, "breakdowns", "", nullable=True)
    if b is None:
        return
    c.field(b, "n_frames", "breakdowns.", is_integer, "a count", required=True)
    n_frames = b.get("n_frames")
    c.matrix(b.get("confusion_matrix"), "breakdowns.confusion_matrix", n_frames)
    vis = c.object(b, "visibility", "breakdowns.", required=True)
    if vis is not None:
        c.field(vis, "tolerance_m", "breakdowns.visibility.", lambda v: is_number(v, 0.0), "a non-negative number",
                required=True)
        c.field(vis, "n_frames_without_depth", "breakdowns.visibility.", is_integer, "a count", required=True)
        _check_groups(c, vis.get("groups"), "breakdowns.visibility.groups", n_frames)
    for partition, edges_key in (("distance", "edges_m"), ("height", "edges_m"), ("room_size", "edges_m2")):
        part = c.object(b, partition, "breakdowns.", required=True)
        if part is None:
            continue
        c.field(part, edges_key, f"breakdowns.{partition}.", _is_edges,
                f"a list of at most {MAX_BAND_EDGES} positive, increasing numbers", required=True)
        _check_groups(c, part.get("groups"), f"breakdowns.{partition}.groups", n_frames,
                      room=partition == "room_size")
    scenes = c.object(b, "scenes", "breakdowns.", required=True)
    if scenes is not None:
        c.field(scenes, "n_scenes", "breakdowns.scenes.", is_integer, "a count", required=True)
        c.field(scenes, "confusion", "breakdowns.scenes.", _is_text, "a string (base64)", required=True)
        what = "a scene entry ({scene, n_frames, miou, miou_present, iou, floor_columns, floor_area_m2})"
        for key in ("per_scene", "worst"):
            if key not in scenes:
                c.fail(f"breakdowns.scenes.{key}", "is missing (must be a list of scene entries)")
            else:
                c.items(scenes[key], f"breakdowns.scenes.{key}", _is_scene_entry, what)


def result_schema_problems(result: Any, origin: str = "<result>") -> list[str]:
    """Every field of ``result`` that has the wrong type or size (empty list = fine; fields: module docstring).

    One line per problem, each ``"<origin>: <field> must be ..., got <JSON type>"``; within a list only the
    first bad item is reported.
    """
    if not isinstance(result, dict):
        return [f"{origin}: a result is a JSON object, got {describe_value(result)}"]
    c = _Checker(origin)
    c.field(result, "schema_version", "", lambda v: is_integer(v, 1), "a positive integer")
    for key in ("occbench_version", "dataset", "split", "predictions_digest", "gt_digest"):
        c.field(result, key, "", _is_text, "a string")
    for key in ("complete", "checkpoint_selected_on_eval_split"):
        c.field(result, key, "", lambda v: isinstance(v, bool), "true or false")
    c.field(result, "n_frames", "", lambda v: is_integer(v, 0, MAX_RESULT_FRAMES),
            f"an integer in 0..{MAX_RESULT_FRAMES}")
    for key in ("n_frames_expected", "voxels_scored", "voxels_masked"):
        c.field(result, key, "", is_integer, "a count (integer 0..2**63-1)")
    _check_scores(c, result, "", n_frames=result.get("n_frames"))
    _check_protocol(c, result)
    _check_shard(c, result)
    _check_per_frame(c, result)
    _check_ci(c, result)
    _check_axis_check(c, result)
    _check_breakdowns(c, result)
    if "extra" in result and result["extra"] is not None and not isinstance(result["extra"], dict):
        c.fail("extra", f"must be an object or null, got {describe_value(result['extra'])}")
    return c.problems


__all__ = [
    "MAX_BAND_EDGES", "MAX_FRAME_VOXELS", "MAX_MATRIX_TOTAL", "MAX_RESAMPLES", "MAX_RESULT_FRAMES", "MAX_SEED",
    "MAX_SHARD_COUNT", "AxisCheckRecord", "IntervalRecord", "PerFrameRecord", "ProtocolRecord", "Result",
    "ShardRecord", "describe_value", "is_integer", "is_number", "result_schema_problems",
]
