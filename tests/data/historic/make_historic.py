"""Builds the historic schema-v1 result files of this folder (and valid results for the leaderboard tests).

Every score field is derived from a confusion matrix with :func:`occbench.results.scores_dict`; nothing is
typed by hand. Run ``python tests/data/historic/make_historic.py`` to rewrite the files; the
historic files are kept as written (they pin the v1 format), so only re-run it to add a new one.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from occbench.protocols import frame_list_hash
from occbench.protocols import load_protocol
from occbench.results import encode_frame_confusions, scores_dict, write_result

HERE = Path(__file__).resolve().parent


def frame_confusions(n_frames: int, seed: int, *, absent: tuple[int, ...] = (), scale: int = 400) -> np.ndarray:
    """(n, 12, 12) per-frame confusion matrices: a strong diagonal plus random confusions.

    Classes in ``absent`` appear neither in the ground truth nor in the predictions.
    """
    rng = np.random.default_rng(seed)
    cms = rng.integers(0, scale // 20, size=(n_frames, 12, 12)).astype(np.int64)
    cms += np.eye(12, dtype=np.int64)[None] * rng.integers(scale // 2, scale, size=(n_frames, 1, 12))
    cms[:, 0, 0] += 20 * scale  # most voxels are empty, as in a real scene
    for c in absent:
        cms[:, c, :] = 0
        cms[:, :, c] = 0
    return cms


def build_result(protocol_name: str, dataset: str, split: str, frame_ids: list[str], cms: np.ndarray, *,
                 masked: int = 0, complete: bool = True, shard: dict[str, int] | None = None,
                 n_frames_expected: int | None = None, semantics_hash: str | None = None,
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """A schema-v1 result whose numbers follow from ``cms`` (per-frame confusion matrices)."""
    proto = load_protocol(protocol_name)
    cm = cms.sum(axis=0)
    digest = hashlib.sha256()
    for fid, frame_cm in zip(frame_ids, cms, strict=True):
        digest.update(fid.encode())
        digest.update(frame_cm.tobytes())
    sem = semantics_hash or proto.semantics_hash()
    frames_hash = frame_list_hash(frame_ids)
    result: dict[str, Any] = {
        "schema_version": 1,
        "occbench_version": "0.1.0",
        "dataset": dataset,
        "split": split,
        "protocol": {"name": proto.name, "version": proto.version, "id": proto.id, "semantics_hash": sem,
                     "frames_hash": frames_hash, "fingerprint": f"{sem}-{frames_hash}"},
        "complete": complete,
        "n_frames": len(frame_ids),
        "n_frames_expected": n_frames_expected if n_frames_expected is not None else len(frame_ids),
        "shard": shard,
        "voxels_scored": int(cm.sum()),
        "voxels_masked": masked,
        "predictions_digest": "sha256:" + digest.hexdigest(),
        "per_frame": {"frame_ids": list(frame_ids), "scene_ids": [f.split("/", 1)[0] for f in frame_ids],
                      "confusion": encode_frame_confusions(cms)},
        "checkpoint_selected_on_eval_split": proto.checkpoint_selected_on_eval_split,
        **scores_dict(cm),
    }
    if extra is not None:
        result["extra"] = extra
    return result


def historic_results() -> dict[str, dict[str, Any]]:
    """The historic files, by file name."""
    nyu_ids = ["NYU0001_0000", "NYU0003_0000", "NYU0007_0000"]
    scn_ids = ["scene0000_00/00000", "scene0000_00/00010", "scene0001_00/00020", "scene0002_01/00030"]
    return {
        "v1_nyuv2_three_frames.json": build_result("nyuv2", "nyuv2", "test", nyu_ids, frame_confusions(3, 1),
                                                   masked=5123, complete=False, n_frames_expected=654),
        # tvs (9) never occurs: its IoU is 0 by the absent-class rule and still counts in the mIoU
        "v1_occscannet_absent_class.json": build_result("occscannet", "occscannet", "val", scn_ids,
                                                        frame_confusions(4, 2, absent=(9,)), complete=False,
                                                        n_frames_expected=19764),
        "v1_occscannet_mini_shard.json": build_result("occscannet-mini", "occscannet", "val", scn_ids[:2],
                                                      frame_confusions(2, 3), complete=False,
                                                      shard={"index": 0, "count": 2}, n_frames_expected=2007,
                                                      extra={"method": "historic test", "epochs": 1}),
        "v1_embodiedocc_complete.json": build_result("occscannet-embodiedocc-mini", "occscannet", "val",
                                                     scn_ids, frame_confusions(4, 4), masked=777),
    }


if __name__ == "__main__":
    for name, result in historic_results().items():
        write_result(result, HERE / name)
        print(f"wrote {HERE / name}")
