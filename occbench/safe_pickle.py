"""A restricted pickle loader for the official pickled formats (NYUv2 preprocessing, Occ-ScanNet frames,
MonoScene/ISO output ``.pkl``).

Only numpy arrays, numpy dtypes and scalars and plain containers (dict, list, tuple, set, str, bytes,
numbers, None, OrderedDict) can be built. Any other global (``os.system``, ``builtins.eval``, a class) is
refused *before* it is called, so a hostile payload never runs. Plain ``pickle.load`` is never used.
"""

from __future__ import annotations

import _compat_pickle
import io
import pickle
from pathlib import Path
from typing import Any

from occbench.errors import UnsafePickleError

#: (module, name) pairs a pickle may reference. numpy 1.x spells its core ``numpy.core``, 2.x ``numpy._core``.
_ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset(
    [(core + ".multiarray", "_reconstruct") for core in ("numpy.core", "numpy._core")]
    + [(core + ".multiarray", "scalar") for core in ("numpy.core", "numpy._core")]
    + [(core + ".numeric", "_frombuffer") for core in ("numpy.core", "numpy._core")]
    + [("numpy", "ndarray"), ("numpy", "dtype"), ("numpy", "bool_")]
    + [("_codecs", "encode")]  # protocol-2 pickles spell bytes as _codecs.encode(text, "latin1")
    + [("collections", "OrderedDict")]
    + [("builtins", n) for n in ("dict", "list", "tuple", "set", "frozenset", "bytearray", "complex",
                                 "int", "float", "str", "bytes", "bool", "slice", "range")]
)


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, origin: str) -> None:
        super().__init__(file)
        self._origin = origin

    def find_class(self, module: str, name: str) -> Any:
        # protocol 0-2 pickles spell Python-3 names the Python-2 way (__builtin__.bytes for b""); map them
        # as pickle's fix_imports does, then check the allow-list on the real name
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        # numpy dtype classes (numpy.dtypes.Float32DType ...) appear in some numpy-2 pickles
        if module == "numpy.dtypes" and name.endswith("DType"):
            return super().find_class(module, name)
        raise UnsafePickleError(
            f"{self._origin}: pickle refused: it tries to build {module}.{name}; "
            "only numpy arrays, dtypes and plain containers are allowed"
        )


def safe_loads(data: bytes, origin: str = "<bytes>") -> Any:
    """Unpickle ``data`` with the restricted loader. ``origin`` names the source in error messages.

    Raises:
        UnsafePickleError: the pickle references a global outside the allowed set, or is corrupt.
    """
    try:
        return _RestrictedUnpickler(io.BytesIO(data), origin).load()
    except UnsafePickleError:
        raise
    except Exception as exc:  # noqa: BLE001 - any decoding failure is reported as a corrupt file
        raise UnsafePickleError(f"{origin}: not a readable pickle ({type(exc).__name__}: {exc})") from None


def safe_load(path: str | Path) -> Any:
    """Read and unpickle a file with the restricted loader (see :func:`safe_loads`)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise UnsafePickleError(f"{p}: cannot read ({exc.strerror})") from None
    if not data:
        raise UnsafePickleError(f"{p}: empty file")
    return safe_loads(data, str(p))
