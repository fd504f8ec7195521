"""Checkpoint reading without executing anything (occbench_baselines.common.checkpoints): Lightning 1.4.9 and
2.x layouts written here without Lightning, bare state dicts, refused payloads, size checks, strict loading."""

from __future__ import annotations

import collections
import os
import pickle
import sys
import zipfile
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from occbench.errors import UsageError  # noqa: E402
from occbench_baselines.common.checkpoints import (is_opaque, layout_problem, read_checkpoint,  # noqa: E402
                                                   read_state_dict)
from occbench_baselines.common.checkpoint_io import load_weights  # noqa: E402
from lightning_layout import CALLS, fake_lightning, lightning_149_blob  # noqa: E402

def _tiny_model() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4), torch.nn.Conv2d(4, 2, 1))


def test_lightning_149_checkpoint_loads_its_state_dict_executing_nothing(tmp_path, monkeypatch):
    pl = fake_lightning(monkeypatch)
    model = _tiny_model()
    blob = lightning_149_blob(model.state_dict(), pl)
    path = tmp_path / "monoscene_nyu.ckpt"
    torch.save(blob, path)
    assert CALLS == []  # writing ran nothing (the reductions are only recorded in the file)
    # the file really is what torch's own restricted loader refuses
    with pytest.raises(pickle.UnpicklingError, match="ModelCheckpoint"):
        torch.load(path, weights_only=True)

    # any import of Lightning during the load would be seen here
    imports: list[str] = []

    class Spy:
        @staticmethod
        def find_spec(name, path=None, target=None):  # noqa: ANN001, ANN205, ARG004
            if name.split(".")[0] in ("pytorch_lightning", "lightning"):
                imports.append(name)
            return None

    monkeypatch.setattr(sys, "meta_path", [Spy(), *sys.meta_path])
    loaded = read_checkpoint(path)
    assert CALLS == [] and imports == []  # no stand-in path, no __reduce__ function, no import ran
    state, info = read_state_dict(path)
    assert CALLS == [] and imports == []
    assert info.layout == "lightning"
    assert info.metadata == {"epoch": 29, "global_step": 23850, "pytorch-lightning_version": "1.4.9"}
    ref = model.state_dict()
    assert list(state) == list(ref)
    for key, value in ref.items():
        assert torch.equal(state[key], value), key
    # the training state is there, opaque: class-keyed callbacks are inert stand-ins, not the classes
    (cb_key, _) = [(k, v) for k, v in loaded["callbacks"].items() if k.__qualname__ == "ModelCheckpoint"][0]
    assert is_opaque(cb_key) and cb_key is not pl.ModelCheckpoint
    assert cb_key.__module__ == "pytorch_lightning.callbacks.model_checkpoint"
    assert loaded["lr_schedulers"][0]["milestones"] == collections.Counter({20: 1})
    assert is_opaque(loaded["hyper_parameters"]) and is_opaque(loaded["trainer_stage"])
    # and it loads strictly into the model it came from
    fresh = _tiny_model()
    for p in fresh.parameters():
        torch.nn.init.zeros_(p)
    load_weights(fresh, path)
    assert CALLS == []
    for key, value in ref.items():
        assert torch.equal(fresh.state_dict()[key], value), key


def test_lightning_2_checkpoint_and_bare_and_legacy_state_dicts(tmp_path):
    model = _tiny_model()
    ref = model.state_dict()
    lightning2 = {"epoch": 59, "global_step": 100, "pytorch-lightning_version": "2.0.9", "state_dict": ref,
                  "loops": {"fit_loop": {"state_dict": {}, "epoch_progress": {"total": {"ready": 60}}}},
                  "callbacks": {"ModelCheckpoint{'monitor': 'val/mIoU', 'mode': 'max'}": {"best_model_score":
                                                                                        torch.tensor(0.3)}},
                  "optimizer_states": [], "lr_schedulers": [], "hparams_name": "kwargs",
                  "hyper_parameters": {"feature": 200}}
    files = {"l2.ckpt": (lightning2, {}), "bare.pth": (ref, {}),
             "legacy.pth": (ref, {"_use_new_zipfile_serialization": False})}
    for name, (obj, kw) in files.items():
        torch.save(obj, tmp_path / name, **kw)
        state, info = read_state_dict(tmp_path / name)
        assert list(state) == list(ref), name
        assert all(torch.equal(state[k], v) for k, v in ref.items()), name
        assert info.layout == {"l2.ckpt": "lightning", "bare.pth": "bare", "legacy.pth": "bare"}[name]
    # shared storages (views) come back as views with the right values
    base = torch.arange(12.0)
    torch.save({"state_dict": {"a": base[2:8].view(2, 3), "b": base.view(3, 4).t()}}, tmp_path / "views.pt")
    state, _ = read_state_dict(tmp_path / "views.pt")
    assert torch.equal(state["a"], base[2:8].view(2, 3)) and torch.equal(state["b"], base.view(3, 4).t())


class _Payload:
    def __init__(self, func, *args) -> None:  # noqa: ANN001, ANN002
        self.func, self.args = func, args

    def __reduce__(self):  # noqa: ANN204
        return (self.func, self.args)


def test_unsafe_payloads_are_refused_naming_the_whole_global(tmp_path):
    marker = tmp_path / "pwned"
    cases = {
        "system.ckpt": {"state_dict": {}, "x": _Payload(os.system, f"touch {marker}")},
        "eval.ckpt": {"state_dict": {"w": torch.ones(1)}, "hp": _Payload(eval, f"open({str(marker)!r}, 'w')")},
        "in_state.ckpt": {"state_dict": {"w": _Payload(os.system, f"touch {marker}")}},
    }
    expect = {"system.ckpt": os.system.__module__ + ".system", "eval.ckpt": "builtins.eval",
              "in_state.ckpt": os.system.__module__ + ".system"}
    for name, blob in cases.items():
        torch.save(blob, tmp_path / name)
        with pytest.raises(UsageError) as err:
            read_checkpoint(tmp_path / name)
        message = str(err.value)
        assert "\n" not in message and name in message
        assert f"global {expect[name]}," in message  # the whole dotted name
        assert not marker.exists()
    # a long module path is shown whole (the old message was cut at 200 characters)
    long_mod = "very_long_package_name_" * 8 + ".models.module"
    archive = tmp_path / "long.ckpt"
    pkl = b"\x80\x02c" + long_mod.encode() + b"\nThing\n)R."
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("long/data.pkl", pkl)
        zf.writestr("long/byteorder", "little")
    with pytest.raises(UsageError) as err:
        read_checkpoint(archive)
    assert f"{long_mod}.Thing" in str(err.value) and len(str(err.value)) > 200


def _rewrite(src: Path, dst: Path, record_suffix: str, new_bytes: bytes) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            zout.writestr(item.filename, new_bytes if item.filename.endswith(record_suffix) else data)


def test_declared_storage_sizes_are_checked_and_bad_files_are_one_line(tmp_path):
    torch.save({"state_dict": {"w": torch.ones(1000)}}, tmp_path / "ok.ckpt")
    _rewrite(tmp_path / "ok.ckpt", tmp_path / "short.ckpt", "/data/0", b"\x00" * 40)
    with pytest.raises(UsageError, match=r"short\.ckpt: .*declares 1000 x 4 bytes, the archive holds 40"):
        read_checkpoint(tmp_path / "short.ckpt")
    data = (tmp_path / "ok.ckpt").read_bytes()
    (tmp_path / "cut.ckpt").write_bytes(data[:len(data) // 2])  # a download cut short: no central directory
    with pytest.raises(UsageError, match=r"cut\.ckpt: .*zip archive without a readable central directory"):
        read_checkpoint(tmp_path / "cut.ckpt")
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(UsageError, match=r"junk\.ckpt: not a loadable checkpoint"):
        read_checkpoint(tmp_path / "junk.ckpt")
    with pytest.raises(UsageError, match="no such checkpoint file"):
        read_checkpoint(tmp_path / "missing.ckpt")
    os.mkfifo(tmp_path / "fifo.ckpt")
    (tmp_path / "dir.ckpt").mkdir()
    for odd in (tmp_path / "fifo.ckpt", tmp_path / "dir.ckpt", Path("/dev/zero")):
        with pytest.raises(UsageError, match=rf"^{odd}: not a regular file$"):  # it exists: not "no such file"
            read_checkpoint(odd)
    torch.save({"epoch": 1, "loops": {}}, tmp_path / "nostate.ckpt")
    with pytest.raises(UsageError, match="no 'state_dict' entry"):
        read_state_dict(tmp_path / "nostate.ckpt")


def test_layout_problem_names_first_missing_unexpected_and_misshaped_keys(tmp_path):
    expected = {"a.weight": (4, 3), "a.bias": (4,), "b.weight": (2, 4), "b.bias": (2,)}
    state = {"a.weight": torch.zeros(4, 3), "a.bias": torch.zeros(5), "extra.x": torch.zeros(1)}
    line = layout_problem(expected, state, "f.ckpt", "the toy model")
    assert line is not None and "\n" not in line
    assert line.startswith("f.ckpt: does not match the toy model (3 entries in the file, 4 expected)")
    assert "2 keys missing (first: b.weight, b.bias)" in line
    assert "1 unexpected keys (first: extra.x)" in line
    assert "1 shape mismatches (first: a.bias (5,) vs (4,))" in line
    assert layout_problem(expected, {k: torch.zeros(v) for k, v in expected.items()}, "f", "m") is None


def test_load_weights_refuses_a_partial_checkpoint_in_one_line(tmp_path):
    model = _tiny_model()
    state = model.state_dict()
    state.pop("2.bias")
    torch.save({"state_dict": state}, tmp_path / "partial.ckpt")
    with pytest.raises(UsageError) as err:
        load_weights(_tiny_model(), tmp_path / "partial.ckpt")
    assert len(err.value.problems) == 1
    assert "1 keys missing (first: 2.bias)" in err.value.problems[0]


def test_read_checkpoint_agrees_with_torch_load_on_plain_files(tmp_path):
    """On a file torch's own restricted loader reads, both give the same dtypes, shapes, strides-free values."""
    blob = {"state_dict": {"x": torch.randn(3, 4).t(), "n": torch.tensor(7), "h": torch.ones(2, dtype=torch.float16),
                           "b": torch.tensor([True, False]), "bf": torch.randn(5).to(torch.bfloat16)},
            "position": {"epoch": 1, "batch": 0, "step": 3}, "rng": torch.get_rng_state()}
    torch.save(blob, tmp_path / "plain.ckpt")
    ours = read_checkpoint(tmp_path / "plain.ckpt")
    ref = torch.load(tmp_path / "plain.ckpt", weights_only=True)
    for key, value in ref["state_dict"].items():
        got = ours["state_dict"][key]
        assert got.dtype == value.dtype and got.shape == value.shape and torch.equal(got, value), key
    assert ours["position"] == ref["position"] and torch.equal(ours["rng"], ref["rng"])


def _archive(path: Path, pkl: bytes, *records: tuple[str, bytes], compression: int = zipfile.ZIP_STORED) -> Path:
    with zipfile.ZipFile(path, "w", compression=compression) as zf:
        zf.writestr("a/data.pkl", pkl)
        zf.writestr("a/byteorder", "little")
        for name, data in records:
            zf.writestr(name, data)
    return path


def _set_declared_size(path: Path, record: str, size: int) -> None:
    """Patch the central directory's uncompressed size of ``record`` (what a crafted file may claim)."""
    data = bytearray(path.read_bytes())
    at = data.find(b"PK\x01\x02")
    while at >= 0:
        name_len = int.from_bytes(data[at + 28:at + 30], "little")
        if data[at + 46:at + 46 + name_len] == record.encode():
            data[at + 24:at + 28] = size.to_bytes(4, "little")
        at = data.find(b"PK\x01\x02", at + 4)
    path.write_bytes(bytes(data))


def _storage_pickle(numel: int) -> bytes:
    """``{"state_dict": {"w": <uint8 tensor over storage "0" declaring numel elements>}}``, protocol 2."""
    class Storage:
        pass

    class Tensor:
        def __reduce__(self):  # noqa: ANN204
            return (torch._utils._rebuild_tensor_v2, (storage, 0, (1,), (1,), False, collections.OrderedDict()))

    class Writer(pickle.Pickler):
        def persistent_id(self, obj):  # noqa: ANN001, ANN202
            return ("storage", torch.ByteStorage, "0", "cpu", numel) if obj is storage else None

    storage = Storage()
    buf = __import__("io").BytesIO()
    Writer(buf, protocol=2).dump({"state_dict": {"w": Tensor()}})
    return buf.getvalue()


def test_constructor_calls_cannot_build_more_than_the_file_spells_out(tmp_path):
    """A few bytes of pickle asked bytes(10**10) or list(range(10**9)) (a MemoryError, or GBs allocated)."""
    builtin = b"c__builtin__\n"
    cases = {
        "bytes.ckpt": b"\x80\x02" + builtin + b"bytes\n\x8a\x05\x00\xe4\x0bT\x02\x85R.",  # bytes(10**10)
        "range.ckpt": b"\x80\x02" + builtin + b"list\n" + builtin + b"range\nJ\x00\xca\x9a\x3b\x85R\x85R.",
        # one memoised 1000-element list copied by list() 2000 times: 2 M elements from ~10 kB
        "copies.ckpt": b"\x80\x02]q\x00(" + b"K\x01" * 1000 + b"e" + builtin + b"list\nq\x01(" +
                       b"h\x01h\x00\x85R" * 2000 + b"l.",
        # str() of a container is its repr: refused whatever its size
        "repr.ckpt": b"\x80\x02" + builtin + b"str\n]\x85R.",
    }
    for name, pkl in cases.items():
        with pytest.raises(UsageError) as err:
            read_checkpoint(_archive(tmp_path / name, pkl))
        assert "\n" not in str(err.value) and name in str(err.value)
    # what a legitimate protocol-2 file builds with these calls still loads
    blob = {"state_dict": {"w": torch.ones(2)}, "s": {1, 2}, "b": b"\x00\xff", "c": collections.Counter([3, 3])}
    torch.save(blob, tmp_path / "p2.ckpt", pickle_protocol=2)
    got = read_checkpoint(tmp_path / "p2.ckpt")
    assert got["s"] == {1, 2} and got["b"] == b"\x00\xff" and got["c"] == collections.Counter([3, 3])


@pytest.mark.filterwarnings("ignore:Duplicate name")
def test_declared_record_sizes_must_be_backed_by_the_file(tmp_path):
    """The central directory's sizes were trusted: a 500-byte file had 4 GB allocated for one storage, and a
    2 kB bzip2 data.pkl inflated to 3 GB in memory; a record listed twice was silently read from its last copy."""
    numel = 4_000_000_000
    for name, compression in (("stored.ckpt", zipfile.ZIP_STORED), ("deflated.ckpt", zipfile.ZIP_DEFLATED)):
        path = _archive(tmp_path / name, _storage_pickle(numel), ("a/data/0", b"\x00"), compression=compression)
        _set_declared_size(path, "a/data/0", numel)
        with pytest.raises(UsageError, match=rf"{name}: .*record a/data/0 declares {numel} bytes"):
            read_checkpoint(path)
    bomb = tmp_path / "bomb.ckpt"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_BZIP2) as zf:
        zf.writestr("a/data.pkl", b"\x00" * (64 << 20))
    assert bomb.stat().st_size < 10_000
    with pytest.raises(UsageError, match=r"bomb\.ckpt: .*record a/data\.pkl declares 67108864 bytes from"):
        read_checkpoint(bomb)
    torch.save({"state_dict": {"w": torch.ones(2)}}, tmp_path / "ok.ckpt")
    with zipfile.ZipFile(tmp_path / "ok.ckpt") as zin, zipfile.ZipFile(tmp_path / "dup.ckpt", "w") as zout:
        for item in zin.infolist():
            zout.writestr(item.filename, zin.read(item))
            if item.filename.endswith("/data/0"):
                zout.writestr(item.filename, torch.full((2,), 7.0).numpy().tobytes())
    with pytest.raises(UsageError, match=r"dup\.ckpt: .*lists the record .*/data/0 twice"):
        read_checkpoint(tmp_path / "dup.ckpt")


def test_legacy_file_declaring_huge_storages_is_refused_before_torch_allocates(tmp_path):
    """torch's legacy loader allocates each storage at its declared size: 380 bytes asked for 8 GB."""
    import io

    buf = io.BytesIO()
    torch.save({"state_dict": {"w": torch.ones(3, dtype=torch.uint8)}}, buf, _use_new_zipfile_serialization=False)
    data = buf.getvalue()
    at = data.index(b"cpu") + 5  # BINUNICODE 'cpu', BINPUT: then the storage's element count, BININT1 3
    assert data[at:at + 2] == b"K\x03"
    (tmp_path / "legacy.ckpt").write_bytes(data)
    assert read_state_dict(tmp_path / "legacy.ckpt")[0]["w"].tolist() == [1, 1, 1]
    (tmp_path / "huge.ckpt").write_bytes(data[:at] + b"\x8a\x08" + (8 * 10**9).to_bytes(8, "little") + data[at + 2:])
    with pytest.raises(UsageError, match=r"huge\.ckpt: .*storages declare 8000000000 bytes or more, the file has"):
        read_checkpoint(tmp_path / "huge.ckpt")


def test_load_weights_refuses_entries_of_another_dtype_kind(tmp_path):
    """Integer, bool or complex weights were cast silently into the float model (int truncated them to 0)."""
    ref = _tiny_model().state_dict()
    for name, dtype in (("int", torch.int64), ("bool", torch.bool), ("complex", torch.complex64)):
        state = dict(ref)
        state["0.weight"] = ref["0.weight"].to(dtype)
        torch.save({"state_dict": state}, tmp_path / f"{name}.ckpt")
        with pytest.raises(UsageError) as err:
            load_weights(_tiny_model(), tmp_path / f"{name}.ckpt")
        (line,) = err.value.problems
        assert f"{name}.ckpt: " in line and f"0.weight {dtype} vs torch.float32" in line and "\n" not in line
    # another precision of the same kind is the checkpoint's own business: float16 weights load (cast)
    half = {k: v.half() if v.is_floating_point() else v for k, v in ref.items()}
    torch.save({"state_dict": half}, tmp_path / "half.ckpt")
    model = _tiny_model()
    load_weights(model, tmp_path / "half.ckpt")
    assert torch.equal(model.state_dict()["0.weight"], ref["0.weight"].half().float())


def test_load_weights_refuses_nan_or_infinite_entries(tmp_path):
    """A diverged run's checkpoint (NaN weights) loaded and was scored as a model; now one line naming it."""
    ref = _tiny_model().state_dict()
    for name, value in (("nan", float("nan")), ("inf", float("-inf"))):
        state = dict(ref)
        bad = ref["0.weight"].clone()
        bad.view(-1)[:2] = value
        state["0.weight"] = bad
        torch.save({"state_dict": state}, tmp_path / f"{name}.ckpt")
        model = _tiny_model()
        before = model.state_dict()["0.weight"].clone()
        with pytest.raises(UsageError) as err:
            load_weights(model, tmp_path / f"{name}.ckpt")
        (line,) = err.value.problems
        assert f"{name}.ckpt: 1 entry holds NaN or infinite values (first: 0.weight (2 of " in line
        assert "\n" not in line and torch.equal(model.state_dict()["0.weight"], before), "nothing was loaded"


def test_metadata_copied_next_to_a_score_is_small_and_flat(tmp_path):
    """A shared (DAG) or self-containing dict under "position" went into results.json: 7 GB or a RecursionError."""
    dag: dict = {"leaf": 1}
    for _ in range(40):
        dag = {"x": dag, "y": dag}
    cycle: dict = {"a": 1}
    cycle["self"] = cycle
    state = _tiny_model().state_dict()
    torch.save({"state_dict": state, "position": dag, "epoch": 3, "global_step": cycle,
                "pytorch-lightning_version": "x" * 10_000}, tmp_path / "odd.ckpt")
    meta = read_state_dict(tmp_path / "odd.ckpt")[1].metadata
    assert sorted(meta) == ["epoch"] and meta["epoch"] == 3  # (no repr of the DAG if this fails)
    torch.save({"state_dict": state, "position": {"epoch": 1, "batch": 0, "step": 3}}, tmp_path / "ok.ckpt")
    assert read_state_dict(tmp_path / "ok.ckpt")[1].metadata == {"position": {"epoch": 1, "batch": 0, "step": 3}}
