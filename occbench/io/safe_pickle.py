"""A restricted pickle loader for the official pickled formats (NYUv2 preprocessing, Occ-ScanNet frames,
MonoScene/ISO output ``.pkl``).

Only numpy arrays, numpy dtypes and scalars and plain containers (dict, list, tuple, set, str, bytes,
numbers, None, OrderedDict) can be built. Any other global (``os.system``, ``builtins.eval``, a class) is
refused *before* it is called, so a hostile payload never runs. Plain ``pickle.load`` is never used.

The loader also keeps a **budget** (:class:`PickleBudget`), so that a small pickle cannot make it allocate
much more than its own size:

* the file size, the number of opcodes executed, the items of any one container and of all containers
  together are capped;
* nothing that allocates without data is built: ``range`` and ``bytearray(n)`` / ``bytes(n)`` are refused,
  ``numpy.ndarray(shape)`` cannot be called, ``_reconstruct`` only builds the empty placeholder numpy's own
  pickles use, a ``BYTEARRAY8`` opcode may not declare more bytes than the stream holds, and ``str`` /
  ``list`` / ``tuple`` / ... of an argument are charged its length;
* every array is checked **before it is built**: its declared shape and dtype (at most
  ``max_array_elements`` elements; no object, structured or sub-array dtypes) and that the raw bytes the
  pickle carries are exactly what that shape needs (numpy itself crashes on some mismatched states);
* opcodes that build arbitrary objects or reach outside the stream (``NEWOBJ``, ``INST``, ``OBJ``,
  extension codes, persistent ids, out-of-band buffers) are refused, and ``BUILD`` / ``SETITEMS`` /
  ``APPENDS`` only act on arrays, dtypes, dicts, lists and sets.

It runs on the pure-Python unpickler (:class:`pickle._Unpickler`) so that every opcode passes through these
checks; the official pickles hold a few hundred opcodes, most of their bytes in one or two data opcodes.
"""

from __future__ import annotations

import _compat_pickle
import io
import pickle
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from occbench.errors import UnsafePickleError, printable
from occbench.io.safe_io import read_regular


@dataclass(frozen=True)
class PickleBudget:
    """What one pickle may cost. The default fits every official ground-truth pickle with room to spare
    (a frame pickle is ~130 kB and ~200 opcodes); :meth:`for_prediction` sizes one to a prediction grid."""

    #: size of the pickle itself
    max_bytes: int = 512 << 20
    #: opcodes executed
    max_opcodes: int = 2_000_000
    #: items of one list / tuple / dict / set (dict: key + value = 2)
    max_container_items: int = 1_000_000
    #: items of all containers together
    max_items: int = 4_000_000
    #: elements of one array
    max_array_elements: int = 64 << 20
    #: bytes of one array element (complex128)
    max_itemsize: int = 16

    @classmethod
    def for_prediction(cls, voxels: int, itemsize: int = 16) -> PickleBudget:
        """A budget for an official output pickle of a ``voxels``-voxel grid (``y_pred``, ``target`` and a
        few small arrays): no array larger than the grid, at most eight grids of data in the file."""
        return cls(max_bytes=8 * voxels * itemsize + (1 << 20), max_opcodes=20_000, max_container_items=10_000,
                   max_items=100_000, max_array_elements=voxels, max_itemsize=itemsize)


DEFAULT_BUDGET = PickleBudget()

_CORES = ("numpy.core", "numpy._core")
_LATIN1 = frozenset({"latin1", "latin-1", "latin_1", "iso-8859-1", "iso8859-1", "l1"})

# opcodes that build arbitrary objects or reach outside the stream: never needed by numpy data
_REFUSED_OPCODES: dict[int, str] = {
    op[0]: name for name, op in (
        ("NEWOBJ", pickle.NEWOBJ), ("NEWOBJ_EX", pickle.NEWOBJ_EX), ("INST", pickle.INST), ("OBJ", pickle.OBJ),
        ("EXT1", pickle.EXT1), ("EXT2", pickle.EXT2), ("EXT4", pickle.EXT4), ("PERSID", pickle.PERSID),
        ("BINPERSID", pickle.BINPERSID), ("NEXT_BUFFER", pickle.NEXT_BUFFER),
        ("READONLY_BUFFER", pickle.READONLY_BUFFER),
    )
}
# opcodes that close a MARK and build a container of the items since it
_CONTAINER_OPCODES = frozenset(op[0] for op in (pickle.APPENDS, pickle.SETITEMS, pickle.ADDITEMS, pickle.TUPLE,
                                                 pickle.LIST, pickle.DICT, pickle.FROZENSET))


class _Refused(Exception):
    """A budget or type rule was broken; the message says which (no content of the pickle is quoted)."""


def _ndarray_placeholder(*_args: Any, **_kwargs: Any) -> Any:
    """What ``numpy.ndarray`` resolves to: calling it would allocate without data, so it only serves as the
    class argument of ``_reconstruct``."""
    raise _Refused("numpy.ndarray(...) allocates an array without data")


def _shape_of(value: Any) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        value = (value,)
    if not isinstance(value, tuple) or len(value) > 32 or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in value):
        raise _Refused("an array shape that is not a tuple of non-negative integers")
    return value


def _count(shape: tuple[int, ...]) -> int:
    n = 1
    for s in shape:
        n *= s
    return n


class _RestrictedUnpickler(pickle._Unpickler):  # noqa: SLF001 - the Python unpickler lets every opcode be checked
    def __init__(self, file: io.BytesIO, origin: str, budget: PickleBudget, size: int) -> None:
        super().__init__(file)
        self._origin = origin
        self._budget = budget
        self._size = size
        self._items = 0
        self._guards: dict[tuple[str, str], Any] | None = None  # built on the first global
        self.dispatch = _DISPATCH

    def load(self) -> Any:
        """:meth:`pickle._Unpickler.load` with the opcode budget counted in its loop."""
        self._unframer = pickle._Unframer(self._file_read, self._file_readline)  # noqa: SLF001
        self.read = self._unframer.read
        self.readinto = self._unframer.readinto
        self.readline = self._unframer.readline
        self.metastack = []
        self.stack: list[Any] = []
        self.append = self.stack.append
        self.proto = 0
        read, dispatch, limit = self.read, self.dispatch, self._budget.max_opcodes
        ops = 0
        try:
            while True:
                key = read(1)
                if not key:
                    raise EOFError
                ops += 1
                if ops > limit:
                    raise _Refused(f"more than {limit} opcodes")
                dispatch[key[0]](self)
        except pickle._Stop as stop:  # noqa: SLF001
            return stop.value

    # ------------------------------------------------------------------------------------ budget
    def _charge(self, n: int) -> None:
        if n > self._budget.max_container_items:
            raise _Refused(f"a container of {n} items (at most {self._budget.max_container_items})")
        self._items += n
        if self._items > self._budget.max_items:
            raise _Refused(f"more than {self._budget.max_items} container items in all")

    def _check_dtype(self, dtype: Any) -> np.dtype:
        if not isinstance(dtype, np.dtype):
            raise _Refused("an array dtype that is not a numpy dtype")
        if dtype.hasobject or dtype.names is not None or dtype.shape != () or \
                not 0 < dtype.itemsize <= max(self._budget.max_itemsize, 1 << 10 if dtype.kind in "SU" else 0):
            raise _Refused(f"an array of dtype {str(dtype)[:40]} (only plain numbers and short strings)")
        return dtype

    def _check_array(self, shape: tuple[int, ...], dtype: np.dtype, nbytes: int | None) -> None:
        count = _count(shape)
        if count > self._budget.max_array_elements:
            raise _Refused(f"an array of shape {shape} ({count} elements; at most "
                           f"{self._budget.max_array_elements})")
        if nbytes is not None and nbytes != count * dtype.itemsize:
            raise _Refused(f"an array of shape {shape} and dtype {dtype} with {nbytes} data bytes (needs "
                           f"{count * dtype.itemsize})")

    # ---------------------------------------------------------------------------------- dispatch
    @staticmethod
    def _container(fn: Callable[[Any], None]) -> Callable[[Any], None]:
        """An opcode closing a MARK: the items since the MARK are charged, the target type checked."""
        def run(unpickler: Any) -> None:
            unpickler._charge(len(unpickler.stack))
            target = unpickler.metastack[-1][-1] if unpickler.metastack and unpickler.metastack[-1] else None
            _check_target(fn, target)
            fn(unpickler)
        return run

    @staticmethod
    def _single(fn: Callable[[Any], None], depth: int) -> Callable[[Any], None]:
        """``APPEND`` / ``SETITEM``: one item charged, the target (``depth`` from the top) checked."""
        def run(unpickler: Any) -> None:
            unpickler._charge(1)
            _check_target(fn, unpickler.stack[-depth] if len(unpickler.stack) >= depth else None)
            fn(unpickler)
        return run

    @staticmethod
    def _refuse_opcode(name: str) -> Callable[[Any], None]:
        def run(_unpickler: Any) -> None:
            raise _Refused(f"opcode {name} (builds arbitrary objects or reaches outside the pickle)")
        return run

    def _load_bytearray8_checked(self) -> None:
        size = int.from_bytes(self.read(8), "little")
        if size > self._size:
            raise _Refused(f"a bytearray of {size} bytes in a pickle of {self._size}")
        data = self.read(size)
        if len(data) != size:
            raise pickle.UnpicklingError("pickle data was truncated")
        self.append(bytearray(data))

    def _load_build_checked(self) -> None:
        """``BUILD`` on an array or a dtype, with the state checked first; on nothing else."""
        state = self.stack[-1]
        inst = self.stack[-2] if len(self.stack) >= 2 else None
        if type(inst) is np.ndarray:
            self._check_array_state(state)
        elif isinstance(inst, np.dtype):
            self._check_dtype_state(inst, state)
        else:
            raise _Refused(f"BUILD on a {type(inst).__name__} (only numpy arrays and dtypes take a state)")
        self.stack.pop()
        inst.__setstate__(state)

    def _check_array_state(self, state: Any) -> None:
        """``(version, shape, dtype, is_fortran, rawdata)`` as ``ndarray.__reduce__`` writes it."""
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise _Refused("an array state that is not the tuple numpy writes")
        shape, dtype, fortran, raw = state[-4:]
        if not isinstance(fortran, bool):
            raise _Refused("an array state whose order flag is not a bool")
        dtype = self._check_dtype(dtype)
        shape = _shape_of(shape)
        if not isinstance(raw, bytes | bytearray):
            raise _Refused("an array state whose data is not bytes")
        self._check_array(shape, dtype, len(raw))

    def _check_dtype_state(self, dtype: np.dtype, state: Any) -> None:
        """``(version, byteorder, subarray, names, fields, elsize, alignment, flags)``: only the byte order may
        differ from the dtype as built (a state can otherwise turn ``V0`` into a gigabyte element)."""
        if not isinstance(state, tuple) or len(state) not in (6, 8, 9):
            raise _Refused("a dtype state that is not the tuple numpy writes")
        byteorder, subarray, names, fields = state[1:5]
        if subarray is not None or names is not None or fields is not None:
            raise _Refused("a structured or sub-array dtype")
        if dtype.hasobject:
            raise _Refused("an object dtype (pickled Python objects inside an array)")
        if byteorder not in ("<", ">", "|", "="):
            raise _Refused("a dtype state with an unknown byte order")
        if len(state) >= 8:
            elsize, alignment, flags = state[5:8]
            if elsize not in (-1, dtype.itemsize) or alignment not in (-1, dtype.alignment) or flags != dtype.flags:
                raise _Refused("a dtype state that changes the element size, alignment or flags")

    # -------------------------------------------------------------------------------- globals
    def find_class(self, module: str, name: str) -> Any:
        # protocol 0-2 pickles spell Python-3 names the Python-2 way (__builtin__.bytes for b""); map them
        # as pickle's fix_imports does, then check the allow-list on the real name
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        if self._guards is None:
            self._guards = self._make_guards()
        guard = self._guards.get((module, name))
        if guard is not None:
            return guard
        # numpy dtype classes (numpy.dtypes.Float32DType ...) appear in some numpy-2 pickles
        if module == "numpy.dtypes" and name.endswith("DType") and name.isidentifier():
            cls = getattr(np.dtypes, name, None)
            if isinstance(cls, type) and issubclass(cls, np.dtype):
                return self._dtype_class_guard(cls)
        raise UnsafePickleError(
            f"{self._origin}: pickle refused: it tries to build {printable(module)[:80]}.{printable(name)[:80]}; "
            "only numpy arrays, dtypes and plain containers are allowed"
        )

    def _dtype_class_guard(self, cls: type) -> Callable[..., Any]:
        def build(*args: Any) -> Any:
            if args:
                raise _Refused(f"numpy.dtypes.{cls.__name__} called with arguments")
            return self._check_dtype(cls())
        return build

    def _make_guards(self) -> dict[tuple[str, str], Any]:
        """The allowed globals, each replaced by a function that checks its arguments before anything is
        allocated (see the module docstring)."""
        try:
            from numpy._core import multiarray, numeric
        except ImportError:  # numpy 1.x
            from numpy.core import multiarray, numeric  # type: ignore[no-redef]

        def reconstruct(subtype: Any, shape: Any, dtype: Any) -> Any:
            # numpy's own pickles call it for an empty placeholder that BUILD then fills
            if subtype is not _ndarray_placeholder:
                raise _Refused("_reconstruct of something other than numpy.ndarray")
            if _count(_shape_of(shape)) != 0:
                raise _Refused("_reconstruct of a non-empty array (allocates without data)")
            return multiarray._reconstruct(np.ndarray, (0,), b"b")

        def scalar(dtype: Any, data: Any = None) -> Any:
            dtype = self._check_dtype(dtype)
            if not isinstance(data, bytes) or len(data) != dtype.itemsize:
                raise _Refused("a numpy scalar whose data does not match its dtype")
            return multiarray.scalar(dtype, data)

        def frombuffer(buf: Any, dtype: Any, shape: Any, order: Any, axis_order: Any = None) -> Any:
            if not isinstance(buf, bytes | bytearray):
                raise _Refused("array data that is not bytes")
            dtype = self._check_dtype(dtype)
            shape = _shape_of(shape)
            if order not in ("C", "F", "K"):
                raise _Refused("an array order other than C, F or K")
            if axis_order is not None and (not isinstance(axis_order, tuple)
                                           or sorted(axis_order) != list(range(len(shape)))):
                raise _Refused("an axis order that is not a permutation of the array's axes")
            if order == "K" and axis_order is None:
                raise _Refused("order K without an axis order")
            self._check_array(shape, dtype, len(buf))
            if axis_order is None:
                return numeric._frombuffer(buf, dtype, shape, order)
            return numeric._frombuffer(buf, dtype, shape, order, axis_order)

        def make_dtype(obj: Any, align: Any = False, copy: Any = False) -> Any:
            if not isinstance(obj, str) or len(obj) > 16 or not isinstance(align, bool) or not isinstance(copy, bool):
                raise _Refused("a dtype spelled other than by a short type code")
            try:
                dtype = np.dtype(obj, align=align, copy=copy)
            except (TypeError, ValueError):
                raise _Refused("an unknown dtype") from None
            if dtype.names is not None or dtype.shape != ():
                raise _Refused("a structured or sub-array dtype")
            if dtype.hasobject:
                raise _Refused("an object dtype (pickled Python objects inside an array)")
            return dtype

        def encode(text: Any, encoding: Any = "utf-8") -> bytes:
            if not isinstance(text, str) or not isinstance(encoding, str) or encoding.lower() not in _LATIN1:
                raise _Refused("_codecs.encode other than of text to latin-1 bytes")
            return text.encode("latin-1")

        def sized(kind: type, allow_text: bool = True) -> Callable[..., Any]:
            def build(*args: Any) -> Any:
                if len(args) > 1:
                    raise _Refused(f"{kind.__name__}() with more than one argument")
                if args:
                    value = args[0]
                    plain = (list, tuple, dict, set, frozenset, OrderedDict) + ((str, bytes) if allow_text else ())
                    if type(value) not in plain:
                        raise _Refused(f"{kind.__name__}() of a {type(value).__name__}")
                    self._charge(len(value))
                    return kind(value)
                return kind()
            return build

        def number(kind: type) -> Callable[..., Any]:
            def build(*args: Any) -> Any:
                if len(args) > 2 or not all(type(a) in (int, float, str, bytes, bool) for a in args):
                    raise _Refused(f"{kind.__name__}() of something other than a number or text")
                return kind(*args)
            return build

        def make_str(*args: Any) -> str:
            if len(args) == 1 and type(args[0]) in (str, int, float, bool):
                return str(args[0])
            if len(args) in (2, 3) and type(args[0]) is bytes and all(type(a) is str for a in args[1:]):
                return str(*args)
            raise _Refused("str() of something other than text, a number, or bytes and an encoding")

        def make_bytes(*args: Any) -> bytes:
            if not args:
                return b""
            if type(args[0]) is int:
                raise _Refused("bytes(n) allocates without data")
            if len(args) == 1 and type(args[0]) in (bytes, list, tuple):
                self._charge(len(args[0]))
                return bytes(args[0])
            if len(args) in (2, 3) and type(args[0]) is str and all(type(a) is str for a in args[1:]):
                return bytes(*args)
            raise _Refused("bytes() of something other than bytes, a list of ints or text and an encoding")

        def make_slice(*args: Any) -> slice:
            if not 1 <= len(args) <= 3 or not all(a is None or type(a) is int for a in args):
                raise _Refused("slice() of something other than integers")
            return slice(*args)

        def make_bool(value: Any = False) -> Any:
            if type(value) not in (bool, int):
                raise _Refused("numpy.bool_ of something other than a bool")
            return np.bool_(bool(value))

        guards: dict[tuple[str, str], Any] = {("numpy", "ndarray"): _ndarray_placeholder,
                                              ("numpy", "dtype"): make_dtype, ("numpy", "bool_"): make_bool,
                                              ("_codecs", "encode"): encode,
                                              ("collections", "OrderedDict"): sized(OrderedDict, False)}
        for core in _CORES:
            guards[(core + ".multiarray", "_reconstruct")] = reconstruct
            guards[(core + ".multiarray", "scalar")] = scalar
            guards[(core + ".numeric", "_frombuffer")] = frombuffer
        for kind, text in ((dict, False), (list, True), (tuple, True), (set, True), (frozenset, True)):
            guards[("builtins", kind.__name__)] = sized(kind, text)
        for kind in (int, float, complex, bool):
            guards[("builtins", kind.__name__)] = number(kind)
        guards[("builtins", "str")] = make_str
        guards[("builtins", "bytes")] = make_bytes
        guards[("builtins", "slice")] = make_slice
        # range and bytearray are deliberately absent: range(10**9) feeds list(), bytearray(n) allocates
        return guards


def _check_target(fn: Callable[[Any], None], target: Any) -> None:
    """``APPENDS`` / ``SETITEMS`` / ``ADDITEMS`` (and the single forms) act on plain containers only (on an
    array they would call its ``__setitem__`` with values from the stream)."""
    wants = _TARGETS.get(fn)
    if wants is not None and type(target) not in (wants, OrderedDict):
        raise _Refused(f"items added to a {type(target).__name__}")


_BASE = pickle._Unpickler  # noqa: SLF001
_TARGETS: dict[Callable[[Any], None], type] = {_BASE.load_appends: list, _BASE.load_append: list,
                                               _BASE.load_setitems: dict, _BASE.load_setitem: dict,
                                               _BASE.load_additems: set}


def _build_dispatch() -> dict[int, Callable[[Any], None]]:
    """The opcode table of :class:`_RestrictedUnpickler`: pickle's own handlers, except the refused opcodes,
    the container-closing ones (charged to the budget), ``BUILD`` and ``BYTEARRAY8`` (checked first)."""
    table: dict[int, Callable[[Any], None]] = dict(_BASE.dispatch)
    for code, name in _REFUSED_OPCODES.items():
        table[code] = _RestrictedUnpickler._refuse_opcode(name)
    for code in _CONTAINER_OPCODES:
        table[code] = _RestrictedUnpickler._container(_BASE.dispatch[code])
    table[pickle.APPEND[0]] = _RestrictedUnpickler._single(_BASE.dispatch[pickle.APPEND[0]], 2)
    table[pickle.SETITEM[0]] = _RestrictedUnpickler._single(_BASE.dispatch[pickle.SETITEM[0]], 3)
    table[pickle.BUILD[0]] = _RestrictedUnpickler._load_build_checked
    table[pickle.BYTEARRAY8[0]] = _RestrictedUnpickler._load_bytearray8_checked
    return table


_DISPATCH = _build_dispatch()


def safe_loads(data: bytes, origin: str = "<bytes>", *, budget: PickleBudget = DEFAULT_BUDGET) -> Any:
    """Unpickle ``data`` with the restricted loader. ``origin`` names the source in error messages.

    Raises:
        UnsafePickleError: the pickle references a global outside the allowed set, breaks the budget, or
            is corrupt (one line; the pickle's content is never quoted).
    """
    if len(data) > budget.max_bytes:
        raise UnsafePickleError(f"{origin}: pickle refused: {len(data)} bytes, more than {budget.max_bytes}")
    try:
        return _RestrictedUnpickler(io.BytesIO(data), origin, budget, len(data)).load()
    except UnsafePickleError:
        raise
    except _Refused as exc:
        raise UnsafePickleError(f"{origin}: pickle refused: {exc}") from None
    except RecursionError:
        raise UnsafePickleError(f"{origin}: not a readable pickle (nested too deeply)") from None
    except MemoryError:
        raise UnsafePickleError(f"{origin}: pickle refused: it needs more memory than is available") from None
    except Exception as exc:  # noqa: BLE001 - any decoding failure is reported as a corrupt file
        raise UnsafePickleError(f"{origin}: not a readable pickle ({_reason(exc)})") from None


def _reason(exc: Exception) -> str:
    """Why decoding failed, without quoting the pickle (``invalid load key, '\\x93'`` names a byte)."""
    if isinstance(exc, EOFError) or "truncated" in str(exc):
        return "truncated"
    if isinstance(exc, pickle.UnpicklingError) and "load key" in str(exc):
        return "invalid opcode; not a pickle, or corrupt"
    if isinstance(exc, KeyError):
        return "corrupt: a memo reference to nothing"
    if isinstance(exc, IndexError):
        return "corrupt: an opcode without its operands"
    return f"corrupt ({type(exc).__name__})"


def safe_load(path: str | Path, *, budget: PickleBudget = DEFAULT_BUDGET) -> Any:
    """Read and unpickle a file with the restricted loader (see :func:`safe_loads`); the file must be a
    regular file no larger than ``budget.max_bytes`` (checked before it is read)."""
    p = Path(path)
    data = read_regular(p, str(p), UnsafePickleError, max_bytes=budget.max_bytes, what="pickle")
    if not data:
        raise UnsafePickleError(f"{p}: empty file")
    return safe_loads(data, str(p), budget=budget)
