"""Two processes (gloo, CPU), uneven shards: SSCMetric, the SSCMetrics drop-in and the baselines' validation
(occbench_baselines.common.inference.validation_miou, a MonoScene-style loop) reproduce `occbench eval` exactly;
averaging per-process ratios (ISO's ``self.log(..., sync_dist=True)``) does not."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("occbench.integrations.torchmetrics")  # needs torchmetrics (extra "torch")

from click.testing import CliRunner  # noqa: E402

from occbench.cli import cli  # noqa: E402
from occbench.testing.mocks import make_mock_benchmark, mock_dataset_registered, mock_predictions  # noqa: E402
from occbench.protocols import load_protocol  # noqa: E402
from occbench.results import load_result  # noqa: E402
from occbench.submissions.writer import write_submission  # noqa: E402

WORKER = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import torch
    import torch.distributed as dist
    from torch import nn

    from occbench.testing.mocks import MockReader
    from occbench.protocols import load_protocol
    from occbench.integrations.torchmetrics import SSCMetric, SSCMetrics
    from occbench_baselines.common.distributed import DistInfo
    from occbench_baselines.common.inference import validation_miou

    rank, world = int(sys.argv[1]), 2
    init_file, root, preds_file, out = sys.argv[2:6]
    protocol_paths = sys.argv[6:]
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    reader = MockReader(root)
    preds = dict(np.load(preds_file))  # frame id -> prediction in the protocol grid (same for both protocols)
    ids = sorted(preds)
    # uneven shards: rank 0 three frames (batches of 2 and 1), rank 1 two frames (one batch); and a second
    # split in which rank 1 gets nothing at all
    shards = {0: [ids[0:2], ids[2:3]], 1: [ids[3:5]]}
    lopsided = {0: [ids[0:5]], 1: []}

    def stack(frames):
        return (torch.from_numpy(np.stack([preds[f] for f in frames])),
                torch.from_numpy(np.stack([reader.load_target(f) for f in frames])))

    class FakeDataset:
        \"\"\"What validation_miou reads: len, items with a frame id, and the reader.\"\"\"
        def __init__(self):
            self.reader = reader
        def __len__(self):
            return len(ids)
        def __getitem__(self, i):
            return {"frame_id": ids[i], "index": torch.tensor(i)}

    class FakeModel(nn.Module):
        \"\"\"Predicts in the stored grid, as the baselines' models do: logits whose argmax is the prediction.\"\"\"
        def __init__(self, inverse):
            super().__init__()
            self.w = nn.Parameter(torch.zeros(()))
            self.inverse = inverse
        def forward(self, batch):
            lab = torch.from_numpy(np.stack([np.transpose(preds[f], self.inverse) for f in batch["frame_id"]]))
            logits = torch.zeros((lab.shape[0], 12, *lab.shape[1:]))
            logits.scatter_(1, lab.long().unsqueeze(1), 1.0)
            return {"ssc_logit": logits + self.w}
        @staticmethod
        def predict(outputs):
            return outputs["ssc_logit"].argmax(dim=1).to(torch.uint8)

    report = {}
    for path in protocol_paths:
        proto = load_protocol(path, allow_path=True)
        entry = {}
        for name, split in (("uneven", shards), ("lopsided", lopsided)):
            m = SSCMetric(proto)
            for frames in split[rank]:
                m.update(*stack(frames))
            entry[name] = m.compute()
        # the drop-in, fed as the official repositories feed it: loader-prepared targets (protocol grid, remap)
        pooled, local = SSCMetrics(12), SSCMetrics(12, sync_dist=False)
        for frames in shards[rank]:
            p, t = stack(frames)
            t = torch.from_numpy(np.stack([proto.prepare_gt(x) for x in t.numpy()]))
            pooled.add_batch(p.numpy(), t.numpy())
            local.add_batch(p, t)
        stats = pooled.get_stats()
        entry["drop_in"] = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in stats.items()}
        mine = torch.tensor([local.get_stats()["iou_ssc_mean"], local.get_stats()["iou"]], dtype=torch.float64)
        dist.all_reduce(mine)  # what ISO's self.log(..., sync_dist=True) does: the mean of per-rank ratios
        entry["iso_average"] = (mine / world).tolist()
        inverse = tuple(int(a) for a in np.argsort(proto.gt_axes_transform)) if proto.gt_axes_transform else (0, 1, 2)
        entry["validation_miou"] = validation_miou(FakeModel(inverse), FakeDataset(), proto,
                                                   device=torch.device("cpu"), batch_size=2,
                                                   dist_info=DistInfo(rank=rank, world=world))
        report[proto.name] = entry
    with open(f"{out}/rank{rank}.json", "w") as fh:
        json.dump(report, fh)
    dist.destroy_process_group()
    """
)


def test_two_process_ddp_equals_occbench_eval(tmp_path: Path) -> None:
    bench = make_mock_benchmark(tmp_path / "gt", "occscannet", n_frames=5, seed=7)
    preds = mock_predictions(bench, seed=2, flip=0.3)
    write_submission(tmp_path / "pred", preds, {"dataset": bench.name})
    np.savez(tmp_path / "preds.npz", **preds)
    with mock_dataset_registered(bench):
        res = CliRunner().invoke(cli, ["eval", "--pred", str(tmp_path / "pred"), "--dataset", bench.name,
                                       "--split", "val", "--data-root", str(bench.root), "--protocol", "all",
                                       "--out", str(tmp_path / "r.json")])
    assert res.exit_code == 0, res.output
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    init = tmp_path / "init"
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, str(rank), str(init), str(bench.root),
                               str(tmp_path / "preds.npz"), str(tmp_path), *bench.protocol_paths],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for rank in range(2)]
    outputs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err[-3000:]
    reports = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(2)]
    assert reports[0] == reports[1]  # every rank sees the pooled numbers
    fields = ("iou", "precision", "recall", "miou", "per_class_iou", "per_class_precision", "per_class_recall",
              "confusion_matrix")
    for path in bench.protocol_paths:
        proto = load_protocol(path, allow_path=True)
        result = load_result(tmp_path / f"r.{proto.name}.json")
        entry = reports[0][proto.name]
        for split in ("uneven", "lopsided"):
            for field in fields:
                assert entry[split][field] == result[field], (proto.name, split, field)
        stats = entry["drop_in"]
        assert (stats["iou"], stats["precision"], stats["recall"], stats["iou_ssc_mean"]) == \
            (result["iou"], result["precision"], result["recall"], result["miou"])
        assert stats["iou_ssc"] == [result["per_class_iou"][c] for c in proto.classes]
        assert entry["validation_miou"] == result["miou"]
        # the per-rank average is not the split-level number (here it differs in the 4th decimal or earlier)
        iso_miou, iso_iou = entry["iso_average"]
        assert abs(iso_miou - result["miou"]) > 1e-6 or abs(iso_iou - result["iou"]) > 1e-6
