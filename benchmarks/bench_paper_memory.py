"""GPU memory of a paper-preset training step, projected from one full-size step measured on CPU.

    python benchmarks/bench_paper_memory.py                    # MonoScene and ISO, 640x480, NYUv2 grid
    python benchmarks/bench_paper_memory.py --only monoscene
    python benchmarks/bench_paper_memory.py --tiny             # toy sizes: checks that the script runs

Nobody here has a GPU, and the paper presets' step does not fit a laptop's guess. What a step keeps on the
device is, to first order (fp32, as the official runs):

* **weights**: every parameter (ISO's frozen Depth-Anything prior included) and buffer, 4 bytes each;
* **gradients** and **AdamW state** (``exp_avg``, ``exp_avg_sq``): 4 + 8 bytes per *trainable* parameter;
* **DDP buckets** on 2+ GPUs: one more copy of the gradients (``gradient_as_bucket_view=False``, torch's and
  Lightning's default);
* **activations saved for backward**, per frame: every tensor autograd saves during the forward and the losses
  of one frame, counted with ``torch.autograd.graph.saved_tensors_hooks`` (each storage once; storages of the
  parameters left out, they are counted above), times the batch per GPU.

That is a lower bound of the peak: the backward's transient buffers, cuDNN workspaces, the CUDA context
(about 0.5-1 GB) and the caching allocator's fragmentation come on top (``torch.cuda.max_memory_reserved`` is
what a run needs, ``max_memory_allocated`` understates it). The table compares the projection with 24, 40, 48
and 80 GB cards, "fits" meaning projection + 1.5 GB (context and workspaces) <= the card. The batch-linearity
of the saved activations is checked on the cpu preset (batch 1 against batch 2, one line of the output).

Measured on one real frame of the synthetic NYUv2 data (its data pipeline, augmentation on), random weights
(memory does not depend on them), the trainer's own setup (``occbench_baselines.common.trainer.setup_training``).
"""

from __future__ import annotations

import argparse
import gc
import multiprocessing
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import torch

from occbench.runs import load_baseline

CARDS_GB = (24, 40, 48, 80)
BATCHES = (1, 2, 4)
#: what the projection leaves out and a card must still hold: CUDA context, cuDNN workspaces (GB)
OVERHEAD_GB = 1.5
GiB = 2**30


def frame_batch(spec, preset, root: Path, n: int = 1) -> dict:  # noqa: ANN001
    """``n`` training items of the synthetic NYUv2 root through the preset's data pipeline, collated."""
    from occbench.datasets import open_dataset
    from occbench.protocols import load_protocol
    from occbench_baselines.common.data import SSCDataset, collate

    reader = open_dataset("synth-nyuv2", root)
    ids = reader.frame_ids(load_protocol("synth-nyuv2").resolve_split("train"))[:n]
    ds = SSCDataset(reader, ids, preset.data, train=True)
    return collate([ds.item(i, 0) for i in range(len(ids))])


def saved_bytes(model: torch.nn.Module, batch: dict) -> tuple[int, int]:
    """(bytes of the distinct non-parameter storages autograd saves in forward + losses, seconds taken)."""
    params = {p.untyped_storage().data_ptr() for p in model.parameters()}
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        storage = t.untyped_storage()
        ptr = storage.data_ptr()
        if ptr not in params:
            seen[ptr] = max(seen.get(ptr, 0), storage.nbytes())
        return t

    model.train()
    t0 = time.perf_counter()
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        outputs = model(batch)
        terms = model.losses(outputs, batch, training=True)
    assert torch.isfinite(terms["total"]), terms
    return sum(seen.values()), round(time.perf_counter() - t0)


def build(which: str, tiny: bool):  # noqa: ANN201
    """(spec, paper preset) of ``which``, shrunk with ``tiny``."""
    spec = load_baseline(which)
    preset = spec.preset("paper", "synth-nyuv2")
    preset = replace(preset, model=replace(preset.model, encoder_weights="none"))
    if tiny:
        preset = replace(preset, model=replace(preset.model, encoder="tinynet_e", decoder_features=32, feature=8,
                                               **({"depth_source": "simulated", "depthnet_mid": 8}
                                                  if which == "iso" else {})),
                         data=replace(preset.data, image_size=(64, 48)))
    return spec, preset


def measure(which: str, root: Path, tiny: bool) -> dict:
    """Parameters, trainable parameters, buffers and saved activations of one frame."""
    from occbench_baselines.common import trainer as T
    from occbench_baselines.common.distributed import DistInfo

    spec, preset = build(which, tiny)
    torch.manual_seed(0)
    model = spec.build_model(preset, (60, 36, 60), {})
    # the trainer's own setup (what the optimiser sees: ISO's frozen prior is not in it)
    setup = T.setup_training(model, replace(preset.train, batch_size=1), device=torch.device("cpu"),
                             dist_info=DistInfo())
    in_optimizer = sum(p.numel() for g in setup.optimizer.param_groups for p in g["params"])
    out = {
        "params": sum(p.numel() for p in model.parameters()),
        "trainable": in_optimizer,
        "buffers_bytes": sum(b.numel() * b.element_size() for b in model.buffers()),
    }
    batch = frame_batch(spec, preset, root)
    out["saved_per_frame"], out["forward_s"] = saved_bytes(model, batch)
    del model, setup, batch
    gc.collect()
    out["peak_rss_gb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 1)
    return out


def projection(m: dict, batch: int, world: int) -> float:
    """GB on one GPU at ``batch`` frames per GPU (module docstring)."""
    weights = 4 * m["params"] + m["buffers_bytes"]
    state = (4 + 8) * m["trainable"]
    ddp = 4 * m["trainable"] if world > 1 else 0
    return (weights + state + ddp + batch * m["saved_per_frame"]) / GiB


def linearity(root: Path) -> float:
    """Saved activations of the cpu preset's MonoScene at batch 2 / batch 1 (2.0 when they scale with the batch)."""
    from occbench_baselines.monoscene import SPEC

    preset = SPEC.preset("cpu", "synth-nyuv2")
    torch.manual_seed(0)
    model = SPEC.build_model(preset, (60, 36, 60), {})
    one, _ = saved_bytes(model, frame_batch(SPEC, preset, root, 1))
    two, _ = saved_bytes(model, frame_batch(SPEC, preset, root, 2))
    return two / one


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", choices=("monoscene", "iso"), default=None)
    parser.add_argument("--tiny", action="store_true", help="toy sizes (a smoke run)")
    args = parser.parse_args(argv)
    from occbench.synth import SynthConfig, generate_dataset

    torch.set_num_threads(max(1, torch.get_num_threads()))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "nyu"
        generate_dataset(SynthConfig("nyuv2", scenes=1, views_per_scene=2, seed=0), root)
        print(f"saved activations, cpu preset MonoScene, batch 2 / batch 1: {linearity(root):.3f}")
        rows = {}
        for which in ("monoscene", "iso"):
            if args.only and which != args.only:
                continue
            # each model in a fresh process: the full-size ISO needs ~19 GB on its own, and a process does not
            # give all of a freed model's memory back
            with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
                m = pool.submit(measure, which, root, args.tiny).result()
            rows[which] = m
            print(f"{which}: {m['params']:,} parameters ({m['trainable']:,} trained), buffers "
                  f"{m['buffers_bytes'] / GiB:.2f} GB, saved for backward per frame {m['saved_per_frame'] / GiB:.2f} "
                  f"GB (forward + losses {m['forward_s']} s on CPU, peak RSS {m['peak_rss_gb']} GB)")
    size = "toy" if args.tiny else "640x480"
    print(f"\nprojected GB per GPU, paper presets ({size}, fp32, AdamW; +DDP buckets on 2+ GPUs); "
          f"'fits' = projection + {OVERHEAD_GB} GB <= card")
    head = "| model | batch per GPU | GPUs | projected GB | " + " | ".join(f"{c} GB" for c in CARDS_GB) + " |"
    print(head)
    print("|" + "---|" * (4 + len(CARDS_GB)))
    for which, m in rows.items():
        for batch in BATCHES:
            for world in (1, 2):
                gb = projection(m, batch, world)
                fits = " | ".join("fits" if gb + OVERHEAD_GB <= c else "no" for c in CARDS_GB)
                gpus = "1" if world == 1 else "2+"
                print(f"| {which} | {batch} | {gpus} | {gb:.1f} | {fits} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
