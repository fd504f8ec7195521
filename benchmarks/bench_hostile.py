"""Hostile submissions against ``occbench eval``: exit code, time and peak memory next to a clean run.

Run: ``nice python benchmarks/bench_hostile.py [--dataset synth-occscannet] [--keep DIR]``

The clean submission holds one prediction per frame of the split (the ground truth with 20 % of the voxels
flipped, as ``.npy`` in scene folders) of the embedded synthetic benchmark (``synth-occscannet``: 90 val frames;
generated on first use). Each hostile case is a copy of it with one attack (the classes of
tests/test_hostile.py), evaluated by ``occbench eval`` in a fresh process. Reported per case: the exit code, the
first error line, the time of the command inside the process (imports excluded, ``time.perf_counter`` around the
CLI call) and its CPU time, and the process's peak RSS (VmHWM) with its difference to the clean run. The clean
run's figures come from the same fresh-process setup, measured first.

The memory attacks are sized to hurt: a 3 GB sparse ``.npy``, a 1.5 GB declared ``.npy`` and HDF5
dataset, an ``.npz`` member inflating to 1 GB (its zip entry declaring one grid), an HDF5 chunk inflating to
256 MB, a 200 MB variable-length manifest string in an HDF5 file (1.1 GB resident when HDF5 reads it) and
a 200 MB group name (a 50 MB one took 600-700 MB to list), a
60-byte pickle of ``list(range(10**8))`` (3.8 GB when built), a result file whose per-frame blob inflates to
1 GB.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

_CHILD = """
import json, os, sys, time
from pathlib import Path
t0, c0 = time.perf_counter(), time.process_time()
def report():
    hwm = next(int(l.split()[1]) for l in Path("/proc/self/status").read_text().splitlines() if l.startswith("VmHWM"))
    Path(os.environ["BENCH_OUT"]).write_text(json.dumps({"seconds": time.perf_counter() - t0,
                                                         "cpu": time.process_time() - c0, "vmhwm_kib": hwm}))
import atexit
from occbench.cli import main
t0, c0 = time.perf_counter(), time.process_time()
atexit.register(report)
main(sys.argv[1:])
"""


def npy_header(shape: tuple[int, ...], descr: str = "|u1") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def deflate(total: int, byte: bytes = b"\x01", raw: bool = False, prefix: bytes = b"", level: int = 1) -> bytes:
    """A deflate stream of ``prefix`` then ``total`` copies of ``byte`` (level 1 ~ 230:1, level 9 ~ 1000:1)."""
    comp = zlib.compressobj(level, zlib.DEFLATED, -15 if raw else 15)
    block = byte * (1 << 24)
    parts = [comp.compress(prefix)]
    for _ in range(total // len(block)):
        parts.append(comp.compress(block))
    return b"".join(parts) + comp.flush()


class Case:
    """A named attack: ``make(pred_dir, work)`` corrupts a copy of the clean submission and returns the
    ``occbench`` arguments to run (``None``: the default ``eval --pred <dir>``)."""

    def __init__(self, klass: str, name: str, make: Callable[[Path, Path], list[str] | None]) -> None:
        self.klass, self.name, self.make = klass, name, make


def first_frame(pred: Path) -> Path:
    return sorted(pred.rglob("*.npy"))[0]


def case_list(args_eval: Callable[[Path], list[str]], grid: tuple[int, int, int]) -> list[Case]:
    def manifest_protocol(pred: Path, work: Path) -> None:
        (pred / "submission.json").write_text(json.dumps({"protocol": str(work / "evil.json")}))

    def passwd_protocol(pred: Path, work: Path) -> list[str]:
        from occbench.protocols import load_protocol

        raw = json.loads(json.dumps(load_protocol("synth-occscannet").raw))
        raw["splits"]["val"]["frames"]["file"] = "/etc/passwd"
        (work / "passwd.json").write_text(json.dumps(raw))
        return [*args_eval(pred), "--protocol", str(work / "passwd.json")]

    def to_h5(pred: Path, work: Path, attack: Callable[[object, str], None]) -> list[str]:
        import h5py

        h5 = work / "preds.h5"
        frames = sorted(pred.rglob("*.npy"))
        with h5py.File(h5, "w") as fh:
            for i, path in enumerate(frames):
                fid = str(path.relative_to(pred).with_suffix(""))
                if i == 0:
                    attack(fh, fid)
                else:
                    fh[fid] = np.load(path)
        return [*args_eval(h5)]

    def ext_storage(fh: object, fid: str) -> None:
        import h5py
        fh.create_dataset(fid, shape=grid, dtype="u1", external=[("/etc/passwd", 0, h5py.h5f.UNLIMITED)])  # type: ignore[attr-defined]

    def virtual(work: Path) -> Callable[[object, str], None]:
        import h5py

        with h5py.File(work / "other.h5", "w") as fh:
            fh["x"] = np.zeros(grid, np.uint8)

        def make(fh: object, fid: str) -> None:
            layout = h5py.VirtualLayout(shape=grid, dtype="u1")
            layout[:] = h5py.VirtualSource(str(work / "other.h5"), "x", shape=grid)
            fh.create_virtual_dataset(fid, layout)  # type: ignore[attr-defined]
        return make

    def ext_link(work: Path) -> Callable[[object, str], None]:
        import h5py

        def make(fh: object, fid: str) -> None:
            fh[fid] = h5py.ExternalLink(str(work / "other.h5"), "x")  # type: ignore[index]
        return make

    def big_h5(fh: object, fid: str) -> None:
        fh.create_dataset(fid, shape=(1000, 1000, 1500), dtype="u1", chunks=(100, 100, 100))  # type: ignore[attr-defined]

    def bomb_h5(fh: object, fid: str) -> None:
        dset = fh.create_dataset(fid, shape=grid, dtype="u1", chunks=grid, compression="gzip")  # type: ignore[attr-defined]
        dset[...] = 0
        # 256 kB: small enough to pass the stored-chunk bound, so the bounded inflate is what refuses it
        dset.id.write_direct_chunk((0, 0, 0), deflate(1 << 28, b"\x00", level=9), filter_mask=0)

    def huge_manifest_h5(fh: object, fid: str) -> None:
        fh[fid] = np.zeros(grid, np.uint8)  # type: ignore[index]
        # a 200 MB variable-length string: HDF5 loads its whole heap collection to read it
        fh.attrs["submission.json"] = '{"method": "' + "m" * (200 << 20) + '"}'  # type: ignore[attr-defined]

    def huge_name_h5(fh: object, fid: str) -> None:
        fh[fid] = np.zeros(grid, np.uint8)  # type: ignore[index]
        fh.create_group("g" + "n" * (200 << 20))  # type: ignore[attr-defined]  # names live in one heap

    def symlink_out(pred: Path, work: Path) -> None:
        target = first_frame(pred)
        shutil.copy(target, work / "outside.npy")
        target.unlink()
        target.symlink_to(work / "outside.npy")

    def symlink_loop(pred: Path, work: Path) -> None:
        target = first_frame(pred)
        target.unlink()
        target.symlink_to(target.name)

    def fifo(pred: Path, work: Path) -> None:
        target = first_frame(pred)
        target.unlink()
        os.mkfifo(target)

    def manifest_passwd(pred: Path, work: Path) -> None:
        (pred / "submission.json").unlink(missing_ok=True)
        (pred / "submission.json").symlink_to("/etc/passwd")

    def sparse_npy(pred: Path, work: Path) -> None:
        target = first_frame(pred)
        target.write_bytes(npy_header(grid))
        os.truncate(target, 3 << 30)

    def declared_npy(pred: Path, work: Path) -> None:
        target = first_frame(pred)
        header = npy_header((1500, 1000, 1000))
        target.write_bytes(header)
        os.truncate(target, len(header) + 1_500_000_000)

    def npz_bomb(pred: Path, work: Path) -> None:
        target = first_frame(pred)
        header = npy_header(grid)
        body = deflate(1 << 30, prefix=header, raw=True, level=9)  # 1 MB: under the .npz size bound
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("a.npy", header + bytes(int(np.prod(grid))))
        data = bytearray(buf.getvalue())
        local_end = 30 + len("a.npy")
        old = struct.unpack_from("<I", data, 18)[0]
        new = bytearray(data[:local_end]) + body + data[local_end + old:]
        struct.pack_into("<I", new, 18, len(body))
        struct.pack_into("<I", new, local_end + len(body) + 20, len(body))
        struct.pack_into("<I", new, new.rfind(b"PK\x05\x06") + 16, local_end + len(body))
        target.unlink()
        target.with_suffix(".npz").write_bytes(bytes(new))

    def range_pickle(pred: Path, work: Path) -> None:
        target = first_frame(pred)
        target.unlink()
        target.with_suffix(".pkl").write_bytes(
            b"\x80\x04}\x8c\x06y_pred\x8c\x08builtins\x8c\x04list\x93\x8c\x08builtins\x8c\x05range\x93"
            b"J\x00\xe1\xf5\x05\x85R\x85Rs.")

    def bytearray_pickle(pred: Path, work: Path) -> None:
        target = first_frame(pred)
        target.unlink()
        target.with_suffix(".pkl").write_bytes(b"\x80\x05\x96" + struct.pack("<Q", 1 << 40) + b"ab.")

    def deep_manifest(pred: Path, work: Path) -> None:
        (pred / "submission.json").write_text("[" * 100_000 + "]" * 100_000)

    def overflow_npy(pred: Path, work: Path) -> None:
        first_frame(pred).write_bytes(npy_header((2**40, 2**40, 2**40)) + bytes(100))

    def negative_npy(pred: Path, work: Path) -> None:
        first_frame(pred).write_bytes(npy_header((-1,) + grid[1:]) + bytes(int(np.prod(grid))))

    def result_bomb(pred: Path, work: Path) -> list[str]:
        clean = json.loads((work.parent / "clean.json").read_text())
        clean["per_frame"]["confusion"] = __import__("base64").b64encode(deflate(1 << 30, b"\x00")).decode()
        (work / "bomb.json").write_text(json.dumps(clean))
        return ["compare", str(work / "bomb.json"), str(work.parent / "clean.json")]

    def deep_result(pred: Path, work: Path) -> list[str]:
        (work / "deep.json").write_text('{"a":' * 100_000 + "1" + "}" * 100_000)
        return ["report", str(work / "deep.json")]

    return [
        Case("rules", "manifest names a protocol file", manifest_protocol),
        Case("rules", "--protocol file whose list is /etc/passwd", passwd_protocol),
        Case("outside", "HDF5 external raw storage (/etc/passwd)", lambda p, w: to_h5(p, w, ext_storage)),
        Case("outside", "HDF5 virtual dataset", lambda p, w: to_h5(p, w, virtual(w))),
        Case("outside", "HDF5 external link", lambda p, w: (virtual(w), to_h5(p, w, ext_link(w)))[1]),
        Case("outside", "symlink leaving the submission", symlink_out),
        Case("outside", "symlink loop", symlink_loop),
        Case("outside", "FIFO as a frame", fifo),
        Case("outside", "--pred /dev/null", lambda p, w: args_eval(Path("/dev/null"))),
        Case("outside", "submission.json -> /etc/passwd", manifest_passwd),
        Case("memory", "3 GB sparse .npy", sparse_npy),
        Case("memory", ".npy declaring 1.5 GB", declared_npy),
        Case("memory", ".npz member inflating to 1 GB", npz_bomb),
        Case("memory", "HDF5 dataset declaring 1.5 GB", lambda p, w: to_h5(p, w, big_h5)),
        Case("memory", "HDF5 chunk inflating to 256 MB", lambda p, w: to_h5(p, w, bomb_h5)),
        Case("memory", "HDF5 manifest string of 200 MB", lambda p, w: to_h5(p, w, huge_manifest_h5)),
        Case("memory", "HDF5 group name of 200 MB", lambda p, w: to_h5(p, w, huge_name_h5)),
        Case("memory", "pickle of list(range(10**8))", range_pickle),
        Case("memory", "pickle BYTEARRAY8 declaring 1 TB", bytearray_pickle),
        Case("memory", "result blob inflating to 1 GB (compare)", result_bomb),
        Case("traceback", "submission.json nested 100,000 deep", deep_manifest),
        Case("traceback", "result nested 100,000 deep (report)", deep_result),
        Case("traceback", ".npy shape product overflowing int64", overflow_npy),
        Case("traceback", ".npy with a negative dimension", negative_npy),
    ]


def run(args: list[str], work: Path) -> dict[str, object]:
    out = work / "measure.json"
    env = {**os.environ, "BENCH_OUT": str(out), "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, *args], capture_output=True, text=True, env=env,
                          timeout=600, check=False)
    measured = json.loads(out.read_text()) if out.exists() else {"seconds": float("nan"), "cpu": float("nan"),
                                                                  "vmhwm_kib": -1}
    first = next((line for line in proc.stderr.splitlines() if line.startswith("error: ")), "")
    return {"rc": proc.returncode, "error": first, "traceback": "Traceback" in proc.stderr,
            "lines": len(proc.stderr.splitlines()), "process_seconds": time.perf_counter() - t0, **measured}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="synth-occscannet")
    parser.add_argument("--keep", type=Path, default=None, help="work folder to keep (default: a temporary one)")
    opts = parser.parse_args()

    from occbench.datasets import dataset_info, open_dataset, resolve_root
    from occbench.protocols import load_protocol
    from occbench.submissions.writer import write_submission

    info = dataset_info(opts.dataset)
    proto = load_protocol(info.default_protocol)
    root = resolve_root(opts.dataset, None)
    assert root is not None
    reader = open_dataset(opts.dataset, root)
    split = proto.resolve_split("val")
    ids = reader.frame_ids(split)
    rng = np.random.default_rng(0)
    preds = {}
    for fid in ids:
        pred = proto.prepare_gt(reader.load_target(fid)).copy()
        pred[pred == 255] = 0
        flip = rng.random(pred.shape) < 0.2
        pred[flip] = rng.integers(0, 12, int(flip.sum()), dtype=np.uint8)
        preds[fid] = pred
    work = opts.keep or Path(tempfile.mkdtemp(prefix="occbench-bench-hostile-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        clean_dir = write_submission(work / "clean", preds, {"dataset": opts.dataset, "method": "clean"})

        def args_eval(pred: Path) -> list[str]:
            return ["eval", "--pred", str(pred), "--split", "val", "--dataset", opts.dataset,
                    "--data-root", str(root), "--out", str(work / "case" / "r.json")]

        run(["eval", "--pred", str(clean_dir), "--split", "val", "--dataset", opts.dataset, "--data-root",
             str(root), "--out", str(work / "clean.json")], work)  # warms the page and ground-truth caches
        clean = run(["eval", "--pred", str(clean_dir), "--split", "val", "--dataset", opts.dataset, "--data-root",
                     str(root), "--out", str(work / "clean.json")], work)
        print(f"dataset {opts.dataset}, split {split.name}: {len(ids)} frames of {proto.grid_shape}; load average "
              f"{os.getloadavg()[0]:.2f}")
        print(f"clean run: exit {clean['rc']}, command {clean['seconds']:.2f} s ({clean['cpu']:.2f} s CPU), "
              f"peak RSS {int(clean['vmhwm_kib']) / 1024:.0f} MiB\n")
        print("| class | case | exit | command s | CPU s | peak RSS MiB | vs clean | first error line |")
        print("|---|---|---|---|---|---|---|---|")
        for case in case_list(args_eval, tuple(proto.grid_shape)):  # type: ignore[arg-type]
            case_dir = work / "case"
            shutil.rmtree(case_dir, ignore_errors=True)
            shutil.copytree(clean_dir, case_dir / "pred", symlinks=True)
            (case_dir / "evil.json").write_text(json.dumps(dict(proto.raw, miou_classes=[3])))
            args = case.make(case_dir / "pred", case_dir) or args_eval(case_dir / "pred")
            got = run(args, case_dir)
            grown = (int(got["vmhwm_kib"]) - int(clean["vmhwm_kib"])) / 1024  # type: ignore[call-overload]
            error = str(got["error"]).replace(str(work), "…").replace("|", "\\|")[:110]
            wrote = (case_dir / "r.json").exists()
            flag = "" if got["rc"] == 2 and not got["traceback"] and not wrote else " **(!)**"
            print(f"| {case.klass} | {case.name}{flag} | {got['rc']} | {got['seconds']:.3f} | {got['cpu']:.3f} | "
                  f"{int(got['vmhwm_kib']) / 1024:.0f} | {grown:+.0f} | {error} |", flush=True)
        print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")
    finally:
        if opts.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
