"""Reading checkpoint files without executing anything: occbench's own, bare state dicts, and the released
PyTorch Lightning 1.x / 2.x ``.ckpt`` files of MonoScene and ISO.

Why not plain ``torch.load(weights_only=True)``: a Lightning 1.4.9 checkpoint (MonoScene's release) keys its
callback state by the callback *class* (``{ModelCheckpoint: {...}}``) and may hold ``AttributeDict``
hyper-parameters; torch's restricted unpickler refuses the first ("Unsupported global") and cannot fill
the second (it sets items only on exact dicts). Loading with ``weights_only=False`` would import Lightning
and run whatever the file names. Instead :func:`read_checkpoint` reads the torch zip archive itself
(``<prefix>/data.pkl`` + ``<prefix>/data/<key>`` storages) with a restricted unpickler whose globals are:

* torch's tensor-rebuild functions and storage types, replaced by this module's own implementations (a
  tensor is ``as_strided`` over the bytes of its storage record, whose declared size is checked against
  the archive before anything is allocated);
* a few inert containers and scalars: ``collections.OrderedDict`` / ``Counter`` (MultiStepLR's milestones),
  ``defaultdict`` (read as a dict), ``torch.Size``, ``torch.device``, torch dtypes, ``builtins`` containers,
  ``_codecs.encode`` (protocol-2 bytes);
* names under the training frameworks' modules (:data:`OPAQUE_MODULES`: ``pytorch_lightning``, ``lightning``,
  ``lightning_fabric``, ``omegaconf``, ``numpy``, ...) become **inert stand-ins** made for this one load:
  classes with the original ``__module__`` / ``__qualname__`` that store whatever the pickle hands them and
  run nothing. Nothing is imported (Lightning need not be installed; if it is, it is not touched);
* anything else (``os.system``, ``builtins.eval``, ...) is refused, naming the whole global.

Files in torch's legacy (pre-1.6, non-zip) format go through ``torch.load(weights_only=True)``.

A state dict is the file's ``state_dict`` entry (Lightning, occbench) or the file itself when it is a
mapping of names to tensors (a bare ``torch.save(model.state_dict())``); every value must be a tensor.
"""

from __future__ import annotations

import collections
import io
import pickle
import re
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from occbench.errors import UsageError

#: modules whose globals are read as inert stand-ins (training state of the frameworks that wrote the file)
OPAQUE_MODULES = ("pytorch_lightning", "lightning", "lightning_fabric", "lightning_utilities", "omegaconf",
                  "numpy", "typing", "pathlib", "argparse", "enum", "datetime")

#: torch storage type name -> dtype (``torch.save`` writes typed storages by class name)
STORAGE_DTYPES: dict[str, torch.dtype] = {
    "DoubleStorage": torch.float64, "FloatStorage": torch.float32, "HalfStorage": torch.float16,
    "BFloat16Storage": torch.bfloat16, "LongStorage": torch.int64, "IntStorage": torch.int32,
    "ShortStorage": torch.int16, "CharStorage": torch.int8, "ByteStorage": torch.uint8,
    "BoolStorage": torch.bool, "ComplexFloatStorage": torch.complex64, "ComplexDoubleStorage": torch.complex128,
    "UntypedStorage": torch.uint8,
}

#: plain builtins a pickle may construct (calling them with data arguments runs no user code)
SAFE_BUILTINS = {name: getattr(__import__("builtins"), name) for name in
                 ("dict", "list", "tuple", "set", "frozenset", "int", "float", "complex", "bool", "str", "bytes",
                  "bytearray", "slice", "range")}


#: Python 2 module names that protocol-2 pickles use for the globals above
PY2_MODULES = {"__builtin__": "builtins", "copy_reg": "copyreg"}


class _Opaque:
    """Base of the inert stand-ins: stores what the unpickler hands it, defines no behaviour."""

    def __new__(cls, *args: Any, **kwargs: Any) -> _Opaque:  # noqa: ARG003 - NEWOBJ passes the pickled args
        obj = super().__new__(cls)
        obj.__dict__["_opaque_args"] = args
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # REDUCE calls the class: keep the arguments only
        self.__dict__["_opaque_args"] = args

    def __setstate__(self, state: Any) -> None:
        self.__dict__["_opaque_state"] = state

    def __setitem__(self, key: Any, value: Any) -> None:
        self.__dict__.setdefault("_opaque_items", {})[key] = value

    def append(self, value: Any) -> None:
        self.__dict__.setdefault("_opaque_list", []).append(value)

    def extend(self, values: Any) -> None:
        self.__dict__.setdefault("_opaque_list", []).extend(values)

    def __repr__(self) -> str:
        return f"<opaque {type(self).__module__}.{type(self).__qualname__}>"


def is_opaque(obj: Any) -> bool:
    """True for an inert stand-in class or instance made by :func:`read_checkpoint`."""
    return isinstance(obj, _Opaque) or (isinstance(obj, type) and issubclass(obj, _Opaque))


@dataclass(frozen=True)
class _StorageType:
    """What a pickled ``torch.FloatStorage`` (etc.) global stands for: its element dtype."""

    name: str
    dtype: torch.dtype


def _rebuild_tensor(storage: torch.Tensor, offset: int, size: Any, stride: Any, *_: Any) -> torch.Tensor:
    """``torch._utils._rebuild_tensor(_v2)``: a strided view of the storage's elements (bounds checked)."""
    size, stride = tuple(int(s) for s in size), tuple(int(s) for s in stride)
    if not isinstance(storage, torch.Tensor) or len(size) != len(stride) or offset < 0 or min(stride, default=0) < 0:
        raise pickle.UnpicklingError("malformed tensor record")
    if all(s > 0 for s in size):
        extent = offset + sum((n - 1) * st for n, st in zip(size, stride, strict=True)) + 1
        if extent > storage.numel():
            raise pickle.UnpicklingError(f"tensor of size {size} reaches element {extent} of a storage of "
                                         f"{storage.numel()}")
    return torch.as_strided(storage, size, stride, offset)


def _rebuild_tensor_v3(storage: torch.Tensor, offset: int, size: Any, stride: Any, requires_grad: Any,
                       hooks: Any, dtype: torch.dtype, *_: Any) -> torch.Tensor:
    """``torch._utils._rebuild_tensor_v3``: an untyped (byte) storage viewed as ``dtype``."""
    if not isinstance(dtype, torch.dtype):
        raise pickle.UnpicklingError("malformed tensor record (dtype)")
    typed = storage if storage.dtype == dtype else storage.view(dtype)
    return _rebuild_tensor(typed, offset, size, stride)


def _rebuild_parameter(data: Any, *_: Any) -> Any:
    """``torch._utils._rebuild_parameter(_with_state)``: the tensor itself (a state dict needs no Parameter)."""
    if not isinstance(data, torch.Tensor):
        raise pickle.UnpicklingError("malformed parameter record")
    return data


def _rebuild_from_type_v2(func: Any, new_type: Any, args: Any, state: Any) -> Any:  # noqa: ARG001
    """``torch._tensor._rebuild_from_type_v2``: only with one of this module's rebuild functions."""
    if func not in (_rebuild_tensor, _rebuild_tensor_v3, _rebuild_parameter):
        raise pickle.UnpicklingError("malformed tensor record (rebuild function)")
    return func(*args)


def _codecs_encode(text: Any, encoding: Any = "utf-8") -> bytes:
    """``_codecs.encode``, which protocol 2 uses for ``bytes``; strings only."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1", "utf-8"):
        raise pickle.UnpicklingError("_codecs.encode with unexpected arguments")
    return text.encode(encoding)


def _defaultdict(*_: Any) -> dict:
    """``collections.defaultdict(factory)`` read as a plain dict (the factory is never called)."""
    return {}


def _reconstructor(cls: Any, base: Any, state: Any) -> Any:  # noqa: ARG001
    """``copyreg._reconstructor`` (protocol 0/1 objects): only for stand-ins."""
    if not (isinstance(cls, type) and issubclass(cls, _Opaque)):
        raise pickle.UnpicklingError("copyreg._reconstructor of a non-framework class")
    return cls()


_FUNCTIONS: dict[str, Any] = {
    "torch._utils._rebuild_tensor": _rebuild_tensor,
    "torch._utils._rebuild_tensor_v2": _rebuild_tensor,
    "torch._utils._rebuild_tensor_v3": _rebuild_tensor_v3,
    "torch._utils._rebuild_parameter": _rebuild_parameter,
    "torch._utils._rebuild_parameter_with_state": _rebuild_parameter,
    "torch._tensor._rebuild_from_type_v2": _rebuild_from_type_v2,
    "torch.Size": torch.Size,
    "torch.device": torch.device,
    "collections.OrderedDict": collections.OrderedDict,
    "collections.Counter": collections.Counter,
    "collections.defaultdict": _defaultdict,
    "_codecs.encode": _codecs_encode,
    "codecs.encode": _codecs_encode,
    "copyreg._reconstructor": _reconstructor,
    **{f"builtins.{k}": v for k, v in SAFE_BUILTINS.items()},
}


#: constructors whose result may be larger than what the pickle spells out (a memoised list copied again and
#: again, ``bytes(10**10)``): their calls are charged against the load's element budget
_CONSTRUCTORS = frozenset({*SAFE_BUILTINS.values(), collections.OrderedDict, collections.Counter, torch.Size,
                           _codecs_encode})

#: elements the constructors of one load may build beyond the size of its ``data.pkl`` (a legitimate file only
#: rebuilds what it spells out, so its calls stay far below ``data.pkl`` bytes + this)
CONSTRUCTOR_SLACK = 1 << 20

#: largest declared size / stored size of a compressed archive record (deflate cannot exceed ~1032; torch never
#: compresses): a few kB of bzip2 must not declare or inflate to GBs
MAX_COMPRESSION_RATIO = 1100


def _cost(value: Any) -> int:
    """Elements a constructor argument stands for (its length; an int is as many bytes for ``bytes(n)``)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return max(int(value), 1) if abs(value) < 1 << 62 else 1 << 62
    try:
        return max(len(value), 1)
    except TypeError:
        return 1


class RefusedGlobal(pickle.UnpicklingError):
    """A global outside what a checkpoint may name; ``name`` is the whole dotted name."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name


class _CheckpointUnpickler(pickle.Unpickler):
    """The restricted unpickler of one archive (see the module docstring)."""

    def __init__(self, data: Any, archive: zipfile.ZipFile | None, prefix: str, archive_size: int) -> None:
        super().__init__(data, encoding="utf-8")
        self.archive = archive
        self.prefix = prefix
        self.archive_size = archive_size
        self.storages: dict[str, torch.Tensor] = {}
        self.standins: dict[str, type] = {}  # made for this load only
        spelled = len(data.getbuffer()) if isinstance(data, io.BytesIO) else archive_size
        self.budget = spelled + CONSTRUCTOR_SLACK  # elements constructors may still build

    def _charged(self, constructor: Any) -> Any:
        """``constructor`` charging its calls against :attr:`budget`, checked before it runs (a pickle of a few
        bytes can otherwise ask ``bytes(10**10)`` or copy one memoised list a million times)."""
        if constructor is str:  # str() of a container is its repr, unbounded in the container's length
            def call(*args: Any) -> Any:
                if not all(isinstance(a, (str, bytes, bytearray, int, float)) for a in args):
                    raise pickle.UnpicklingError("builtins.str of a container")
                return self._charge(constructor, args)
            return call
        return lambda *args, **kwargs: self._charge(constructor, args, kwargs)

    def _charge(self, constructor: Any, args: tuple, kwargs: dict | None = None) -> Any:
        values = (*args, *(kwargs or {}).values())
        if constructor is range:
            cost = _cost(range(*args))  # lazy, but what it would give a list or a set
        else:
            sized = constructor in (bytes, bytearray)  # bytes(n): n zero bytes
            cost = sum(_cost(v) if sized or not isinstance(v, int) else 1 for v in values)
        if cost > self.budget:
            raise pickle.UnpicklingError(f"{constructor.__name__}() would build {cost} elements, more than the "
                                         f"file spells out ({self.budget} left)")
        self.budget -= cost
        return constructor(*args, **(kwargs or {}))

    def find_class(self, module: str, name: str) -> Any:
        # protocol 2 writes Python 2 module names; map them back as pickle's own loader does (fix_imports)
        module = PY2_MODULES.get(module, module)
        full = f"{module}.{name}"
        if full in _FUNCTIONS:
            func = _FUNCTIONS[full]
            return self._charged(func) if func in _CONSTRUCTORS else func
        if module == "torch":
            if name in STORAGE_DTYPES:
                return _StorageType(name, STORAGE_DTYPES[name])
            if isinstance(getattr(torch, name, None), torch.dtype):
                return getattr(torch, name)
        if module.split(".")[0] in OPAQUE_MODULES:
            if full not in self.standins:
                standin = type(name.rsplit(".", 1)[-1], (_Opaque,), {"__module__": module, "__qualname__": name})
                self.standins[full] = standin
            return self.standins[full]
        raise RefusedGlobal(full)

    def persistent_load(self, pid: Any) -> torch.Tensor:
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType)):
            raise pickle.UnpicklingError(f"unsupported persistent id {pid!r:.80}")
        _, stype, key, _location, numel = pid
        key = str(key)
        if key in self.storages:
            return self.storages[key]
        record = f"{self.prefix}data/{key}"
        try:
            info = self.archive.getinfo(record)
        except KeyError:
            raise pickle.UnpicklingError(f"storage record {record} is missing from the archive") from None
        itemsize = torch.empty((), dtype=stype.dtype).element_size()
        if not isinstance(numel, int) or numel < 0 or info.file_size != numel * itemsize:
            raise pickle.UnpicklingError(f"storage {key} declares {numel} x {itemsize} bytes, the archive holds "
                                         f"{info.file_size}")
        _check_record_size(info, self.archive_size)
        raw = torch.empty(info.file_size, dtype=torch.uint8)  # allocated only after the size check
        if info.file_size and _read_record_into(self.archive, info, raw.numpy()) != info.file_size:
            raise pickle.UnpicklingError(f"storage {key} is truncated")
        tensor = raw.view(stype.dtype) if stype.dtype != torch.uint8 else raw
        self.storages[key] = tensor
        return tensor


class _LegacyScan(_CheckpointUnpickler):
    """The restricted unpickler over a legacy (pre-1.6) file's object pickle, storages on the meta device.

    torch's legacy loader allocates every storage at the size its pickle declares before reading its bytes (a
    380-byte file asked for 8 GB); the storages follow the pickle in the same file, so together they cannot
    declare more bytes than the file has.
    """

    declared = 0

    def find_class(self, module: str, name: str) -> Any:
        # which globals load is torch's own loader's call (this pass only sizes storages): others are inert
        try:
            return super().find_class(module, name)
        except RefusedGlobal:
            full = f"{module}.{name}"
            if full not in self.standins:
                self.standins[full] = type(name.rsplit(".", 1)[-1], (_Opaque,), {"__module__": module,
                                                                                 "__qualname__": name})
            return self.standins[full]

    def persistent_load(self, pid: Any) -> torch.Tensor:
        if not (isinstance(pid, tuple) and len(pid) == 6 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType)):
            raise pickle.UnpicklingError(f"unsupported persistent id {pid!r:.80}")
        _, stype, key, _location, numel, _view = pid
        key = str(key)
        if key not in self.storages:
            if not isinstance(numel, int) or numel < 0:
                raise pickle.UnpicklingError(f"storage {key} declares {numel!r:.40} elements")
            self.declared += numel * torch.empty((), dtype=stype.dtype).element_size()
            if self.declared > self.archive_size:
                raise pickle.UnpicklingError(f"storages declare {self.declared} bytes or more, the file has "
                                             f"{self.archive_size}")
            self.storages[key] = torch.empty(numel, dtype=stype.dtype, device="meta")
        return self.storages[key]


#: first object of a legacy torch file
LEGACY_MAGIC = 0x1950A86A20F9469CFC6C


def _scan_legacy(path: Path) -> None:
    """Check a legacy file before torch reads it: the storage sizes its pickle declares against the file's size
    (:class:`_LegacyScan`, which runs nothing); raises UnpicklingError."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        if fh.read(4) == b"PK\x03\x04":  # torch would read it as a zip archive (its own test), not legacy
            raise pickle.UnpicklingError("a zip archive without a readable central directory (truncated?)")
        fh.seek(0)
        header = [_CheckpointUnpickler(fh, None, "", size).load() for _ in range(3)]  # magic, protocol, sys info
        if header[0] != LEGACY_MAGIC:
            raise pickle.UnpicklingError("invalid magic number: not a torch file")
        _LegacyScan(fh, None, "", size).load()


def check_torch_file(path: str | Path) -> None:
    """Refuse, before ``torch.load`` allocates anything, a torch file whose declared sizes it cannot back.

    Zip archives: no record listed twice, every record's declared size backed by the file
    (:func:`_check_record_size`); legacy files: :func:`_scan_legacy`. For callers of
    ``torch.load(weights_only=True)`` on downloaded files.

    Raises:
        pickle.UnpicklingError: the problem, without the file name.
    """
    path = Path(path)
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            _check_archive(archive, path.stat().st_size)
    else:
        _scan_legacy(path)


def _read_record_into(archive: zipfile.ZipFile, info: zipfile.ZipInfo, out: Any) -> int:
    """Read one archive record into the buffer ``out``; returns the bytes read.

    torch writes records uncompressed, so they are read straight from the file at their data offset (one
    copy, as fast as ``torch.load``); compressed records go through :mod:`zipfile`.
    """
    fp = archive.fp
    if info.compress_type != zipfile.ZIP_STORED or fp is None:
        with archive.open(info) as fh:
            return fh.readinto(out)
    fp.seek(info.header_offset)
    header = fp.read(30)  # local file header: signature ... file name length (26), extra field length (28)
    if len(header) != 30 or header[:4] != b"PK\x03\x04":
        raise pickle.UnpicklingError(f"bad local header for {info.filename}")
    fp.seek(info.header_offset + 30 + int.from_bytes(header[26:28], "little") + int.from_bytes(header[28:30], "little"))
    view = memoryview(out).cast("B")
    done = 0
    while done < len(view):
        got = fp.readinto(view[done:])
        if not got:
            break
        done += got
    return done


def _check_record_size(info: zipfile.ZipInfo, archive_size: int) -> None:
    """Refuse a record whose declared (uncompressed) size the file cannot back, before it is read or allocated.

    The central directory's sizes are the file's word: a stored record must hold its declared bytes inside
    the file, a compressed one may not declare more than :data:`MAX_COMPRESSION_RATIO` times what it stores
    (a zip bomb of a few kB inflating to GBs).
    """
    stored_ok = info.compress_type != zipfile.ZIP_STORED or info.compress_size == info.file_size
    if not stored_ok or info.header_offset + info.compress_size > archive_size:
        raise pickle.UnpicklingError(f"record {info.filename} declares {info.file_size} bytes, the file holds "
                                     f"{max(0, min(info.compress_size, archive_size - info.header_offset))}")
    if info.file_size > MAX_COMPRESSION_RATIO * max(info.compress_size, 1):
        raise pickle.UnpicklingError(f"record {info.filename} declares {info.file_size} bytes from "
                                     f"{info.compress_size} compressed (a zip bomb?)")


def _check_archive(archive: zipfile.ZipFile, archive_size: int) -> None:
    """Refuse an archive listing a record twice (:mod:`zipfile` would silently read the last one) or any record
    whose declared size the file cannot back (:func:`_check_record_size`)."""
    seen: set[str] = set()
    for info in archive.infolist():
        if info.filename in seen:
            raise pickle.UnpicklingError(f"the archive lists the record {info.filename} twice")
        seen.add(info.filename)
        _check_record_size(info, archive_size)


def _archive_prefix(archive: zipfile.ZipFile) -> str:
    """The record folder of a torch zip archive (``archive/`` or the file stem), from its ``data.pkl``."""
    names = [n for n in archive.namelist() if n.endswith("data.pkl") and n.count("/") == 1]
    if len(names) != 1:
        raise pickle.UnpicklingError("no (or several) <prefix>/data.pkl records: not a torch checkpoint archive")
    return names[0][: -len("data.pkl")]


def _legacy_load(path: Path) -> Any:
    """Pre-1.6 (non-zip) torch files through torch's own restricted loader, after :func:`_scan_legacy`; the
    refused global named whole."""
    _scan_legacy(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        match = re.search(r"GLOBAL ([\w.]+)", str(exc))
        if match:
            raise RefusedGlobal(match.group(1)) from None
        raise


def read_checkpoint(path: str | Path) -> Any:
    """The unpickled content of a torch checkpoint file, executing nothing (module docstring).

    Raises:
        UsageError: one line naming the file and the problem (a refused global by its whole dotted name).
    """
    path = Path(path)
    if not path.is_file():  # a FIFO would block the read, /dev/zero never end
        raise UsageError(f"{path}: " + ("not a regular file" if path.exists() else "no such checkpoint file"))
    try:
        if not zipfile.is_zipfile(path):
            return _legacy_load(path)
        with zipfile.ZipFile(path) as archive:
            size = path.stat().st_size
            _check_archive(archive, size)
            prefix = _archive_prefix(archive)
            # every record's size was checked by _check_archive above: plain reads from here
            order = archive.read(f"{prefix}byteorder").decode().strip() if f"{prefix}byteorder" \
                in archive.namelist() else "little"
            if order != "little":
                raise pickle.UnpicklingError(f"byte order {order!r} (only little-endian files are read)")
            data = io.BytesIO(archive.read(f"{prefix}data.pkl"))
            return _CheckpointUnpickler(data, archive, prefix, size).load()
    except RefusedGlobal as exc:
        raise UsageError(f"{path}: refused to load: the file names the global {exc.name}, which is neither a "
                         "tensor, a plain container nor training state of PyTorch Lightning (nothing was "
                         "executed)") from None
    except UsageError:
        raise
    except Exception as exc:  # noqa: BLE001 - any other failure means a bad file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise UsageError(f"{path}: not a loadable checkpoint ({type(exc).__name__}: {first})") from None


@dataclass
class CheckpointInfo:
    """Where a state dict came from: ``layout`` "lightning", "occbench" or "bare", plus plain metadata."""

    layout: str
    metadata: dict[str, Any] = field(default_factory=dict)


#: plain entries of a Lightning / occbench checkpoint worth recording next to a score
METADATA_KEYS = ("epoch", "global_step", "pytorch-lightning_version", "position")


def state_dict_from(blob: Any, path: str | Path) -> tuple[dict[str, torch.Tensor], CheckpointInfo]:
    """The state dict inside a loaded checkpoint (``state_dict`` entry, or the mapping itself).

    Raises:
        UsageError: no state dict, or entries that are not ``str -> tensor`` (first few named).
    """
    if not isinstance(blob, Mapping):
        raise UsageError(f"{path}: not a checkpoint (a {type(blob).__name__}, not a mapping)")
    if "state_dict" in blob:
        state = blob["state_dict"]
        layout = "lightning" if any(k.startswith("pytorch-lightning") or k in ("callbacks", "loops")
                                    for k in blob if isinstance(k, str)) else "occbench"
    elif blob and all(isinstance(v, torch.Tensor) for v in blob.values()):
        state, layout = blob, "bare"
    else:
        raise UsageError(f"{path}: no 'state_dict' entry and not a bare state dict (top-level keys: "
                         f"{', '.join(map(str, list(blob)[:6]))})")
    if not isinstance(state, Mapping):
        raise UsageError(f"{path}: 'state_dict' is a {type(state).__name__}, not a mapping")
    bad = [str(k) for k, v in state.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        raise UsageError(f"{path}: {len(bad)} state-dict entries are not tensors, e.g. {bad[:3]}")
    meta = {k: blob[k] for k in METADATA_KEYS if k in blob and _plain_metadata(blob[k])}
    return dict(state), CheckpointInfo(layout, meta)


#: longest metadata string, most entries of a metadata dict (``position`` has 3) kept next to a score
METADATA_MAX_CHARS = 200
METADATA_MAX_ENTRIES = 16


def _plain_scalar(value: Any) -> bool:
    return (isinstance(value, int) and abs(value) < 1 << 63) or \
        (isinstance(value, str) and len(value) <= METADATA_MAX_CHARS)


def _plain_metadata(value: Any) -> bool:
    """A scalar or a small flat dict of scalars: what is copied into results.json. A file's dict may share or
    contain itself (a 4 MB file's 2**40-node DAG took 7 GB, a cycle a RecursionError, writing the result)."""
    if isinstance(value, dict):
        return len(value) <= METADATA_MAX_ENTRIES and all(isinstance(k, str) and len(k) <= METADATA_MAX_CHARS
                                                          and _plain_scalar(v) for k, v in value.items())
    return _plain_scalar(value)


def read_state_dict(path: str | Path) -> tuple[dict[str, torch.Tensor], CheckpointInfo]:
    """:func:`read_checkpoint` + :func:`state_dict_from`."""
    return state_dict_from(read_checkpoint(path), path)


def shape_of(value: Any) -> tuple[int, ...] | str:
    """A tensor's shape; anything else as ``<type, not a tensor>`` (never equal to a shape)."""
    return tuple(value.shape) if isinstance(value, torch.Tensor) else f"<{type(value).__name__}, not a tensor>"


def layout_diff(expected: Mapping[str, tuple[int, ...]], state: Mapping[str, Any],
                ) -> tuple[list[str], list[str], list[tuple[str, tuple[int, ...] | str, tuple[int, ...]]]]:
    """(keys of ``expected`` missing from ``state``, keys of ``state`` not expected, ``(key, shape in state,
    expected shape)`` where they differ), each in order (``expected``: key -> shape, in the model's order)."""
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    mis_shaped = [(k, shape_of(state[k]), tuple(expected[k])) for k in expected
                  if k in state and shape_of(state[k]) != tuple(expected[k])]
    return missing, unexpected, mis_shaped


def layout_problem(expected: Mapping[str, tuple[int, ...]], state: Mapping[str, torch.Tensor], path: str | Path,
                   what: str = "the model") -> str | None:
    """One line naming the first missing, unexpected and mis-shaped keys of ``state`` against ``expected``
    (key -> shape, in the model's order), or None when they match exactly."""
    missing, unexpected, mis_shaped = layout_diff(expected, state)
    shapes = [f"{k} {got} vs {want}" for k, got, want in mis_shaped]
    parts = []
    if missing:
        parts.append(f"{len(missing)} keys missing (first: {', '.join(missing[:3])})")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected keys (first: {', '.join(unexpected[:3])})")
    if shapes:
        parts.append(f"{len(shapes)} shape mismatches (first: {'; '.join(shapes[:2])})")
    if not parts:
        return None
    return f"{path}: does not match {what} ({len(state)} entries in the file, {len(expected)} expected): " + \
        "; ".join(parts)


def dtype_kind(tensor: torch.Tensor) -> str:
    """"floating", "complex", "bool" or "integer": what loading may convert within (float16 -> float32 is a
    checkpoint's precision; int -> float would truncate the weights and complex -> float drop a part)."""
    if tensor.is_complex():
        return "complex"
    if tensor.is_floating_point():
        return "floating"
    return "bool" if tensor.dtype == torch.bool else "integer"


def dtype_problem(own: Mapping[str, torch.Tensor], state: Mapping[str, torch.Tensor], path: str | Path,
                  what: str = "the model") -> str | None:
    """One line naming the first entries of ``state`` whose dtype is of another kind (:func:`dtype_kind`) than
    ``own``'s entry of the same key (``load_state_dict`` would cast them silently), or None."""
    bad = [f"{k} {v.dtype} vs {own[k].dtype}" for k, v in state.items()
           if k in own and dtype_kind(v) != dtype_kind(own[k])]
    if not bad:
        return None
    return f"{path}: does not match {what}: {len(bad)} entries of another dtype (first: {'; '.join(bad[:3])})"


def nonfinite_problem(state: Mapping[str, torch.Tensor], path: str | Path) -> str | None:
    """One line naming the first floating-point entries of ``state`` that hold NaN or infinity, or None.

    A diverged run's last checkpoint is such a file: loaded, its NaN logits still argmax to some class in
    every voxel, and the run would be scored as a real, very bad model.
    """
    bad = []
    for key, value in state.items():
        if value.is_floating_point() or value.is_complex():
            n_bad = value.numel() - int(torch.isfinite(value).sum())
            if n_bad:
                bad.append(f"{key} ({n_bad} of {value.numel()})")
    if not bad:
        return None
    counted = f"{len(bad)} entry holds" if len(bad) == 1 else f"{len(bad)} entries hold"
    return f"{path}: {counted} NaN or infinite values (first: {'; '.join(bad[:3])}); a diverged run's checkpoint?"


__all__ = ["CheckpointInfo", "OPAQUE_MODULES", "RefusedGlobal", "check_torch_file", "dtype_kind", "dtype_problem",
           "is_opaque", "layout_diff", "layout_problem", "nonfinite_problem", "read_checkpoint", "read_state_dict",
           "shape_of", "state_dict_from"]
