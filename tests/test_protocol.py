"""Protocol files: every shipped protocol loads, carries the published semantics, and fingerprints honestly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from occbench.errors import ProtocolError, UsageError
from occbench.labels import CLASS_NAMES
from occbench.protocols import SEMANTIC_FIELDS, parse_protocol
from occbench.protocols import list_protocols, load_protocol


def test_required_protocols_are_shipped() -> None:
    names = set(list_protocols())
    assert {"nyuv2", "occscannet", "occscannet-mini", "occscannet-embodiedocc"} <= names


@pytest.mark.parametrize("name", list_protocols())
def test_every_protocol_is_well_formed(name: str) -> None:
    proto = load_protocol(name)
    assert proto.classes == CLASS_NAMES
    assert proto.empty_id == 0 and proto.ignore_id == 255
    assert proto.miou_classes == tuple(range(1, 12))
    assert proto.class_iou_epsilon == 1e-5
    assert proto.absent_class_policy == "zero"
    assert int(np.prod(proto.grid_shape)) == 129_600
    for split in proto.splits.values():
        assert split.frames["kind"] in ("directory", "list_file")
    assert load_protocol(proto.id) is proto


def test_published_frame_counts() -> None:
    nyu = load_protocol("nyuv2")
    assert nyu.resolve_split("train").expected_frames == 795
    assert nyu.resolve_split("val") is nyu.resolve_split("test")
    assert nyu.resolve_split("test").expected_frames == 654
    iso = load_protocol("occscannet")
    assert iso.resolve_split("train").expected_frames == 45_755
    assert iso.resolve_split("val").expected_frames == 19_764
    mini = load_protocol("occscannet-mini")
    assert mini.resolve_split("train").frames["head"] == 4_639
    assert mini.resolve_split("val").frames["head"] == 2_007
    eo = load_protocol("occscannet-embodiedocc")
    assert eo.resolve_split("val").expected_frames == 19_705
    assert eo.resolve_split("train").expected_frames == 45_610


def test_unknown_split_and_protocol_are_usage_errors() -> None:
    with pytest.raises(UsageError, match="unknown split 'dev'"):
        load_protocol("nyuv2").resolve_split("dev")
    with pytest.raises(UsageError, match="unknown protocol"):
        load_protocol("nyu")


def test_prepare_gt_iso_remaps_unknown_to_empty() -> None:
    stored = np.full((60, 60, 36), 255, dtype=np.uint8)
    stored[0, 1, 2] = 3
    gt = load_protocol("occscannet").prepare_gt(stored)
    assert gt[0, 1, 2] == 3 and (gt == 0).sum() == stored.size - 1


def test_prepare_gt_embodiedocc_swaps_axes_and_keeps_unknown() -> None:
    stored = np.full((60, 60, 36), 255, dtype=np.uint8)
    stored[0, 1, 2] = 3
    gt = load_protocol("occscannet-embodiedocc").prepare_gt(stored)
    assert gt[1, 0, 2] == 3 and gt[0, 1, 2] == 255
    assert gt.flags.c_contiguous


def test_prepare_gt_nyuv2_is_identity() -> None:
    rng = np.random.default_rng(0)
    stored = rng.choice(np.array([0, 1, 5, 255], dtype=np.uint8), size=(60, 36, 60))
    np.testing.assert_array_equal(load_protocol("nyuv2").prepare_gt(stored), stored)


def test_fingerprint_changes_with_semantics_and_frames() -> None:
    iso = load_protocol("occscannet")
    eo = load_protocol("occscannet-embodiedocc")
    frames = ["scene0000_00/00000", "scene0000_00/00001"]
    assert iso.fingerprint(frames) == iso.fingerprint(list(frames))
    assert iso.fingerprint(frames) != iso.fingerprint(frames[:1])
    assert iso.fingerprint(frames) != eo.fingerprint(frames)
    # mini shares ISO's semantics: only the frame list tells them apart
    assert load_protocol("occscannet-mini").semantics_hash() == iso.semantics_hash()


def test_every_semantic_field_enters_the_hash() -> None:
    base = dict(load_protocol("nyuv2").raw)
    h0 = parse_protocol(base, "x").semantics_hash()
    changes = {"classes": ["void"] + list(CLASS_NAMES[1:]), "empty_id": 1, "ignore_id": 254,
               "unknown_policy": "as_empty", "grid_shape": [60, 60, 36], "axis_order": ["x", "y", "z"],
               "gt_axes_transform": [1, 0, 2], "miou_classes": list(range(0, 12)),
               "absent_class_policy": "nan", "class_iou_epsilon": 1e-15}
    assert set(changes) == set(SEMANTIC_FIELDS)
    for field in SEMANTIC_FIELDS:
        changed = json.loads(json.dumps(base))
        changed[field] = changes[field]
        assert parse_protocol(changed, "x").semantics_hash() != h0, field


def test_malformed_protocol_is_refused() -> None:
    data = dict(load_protocol("nyuv2").raw)
    del data["grid_shape"]
    with pytest.raises(ProtocolError, match="missing fields grid_shape"):
        parse_protocol(data, "bad.json")
    data = dict(load_protocol("nyuv2").raw, unknown_policy="drop")
    with pytest.raises(ProtocolError, match="unknown_policy"):
        parse_protocol(data, "bad.json")
