"""One bounded JSON loader for every JSON file occbench reads from someone else.

``submission.json`` (a file or an HDF5 attribute), result files (``compare``, ``report``, ``merge``,
``leaderboard``), ``meta.json`` / ``reported.json`` and protocol files given with ``--protocol`` all go
through :func:`load_json_file` / :func:`loads_json`, which refuse, with one line naming the file:

* a file that is not a regular file (FIFO, device, directory: never opened, :mod:`occbench.io.safe_io`) or
  larger than ``max_bytes`` (checked before reading);
* text that is not UTF-8 (the message gives the byte offset, never the byte);
* invalid JSON (message: the parser's reason with line and column, never the text);
* nesting deeper than ``max_depth`` levels (checked without recursion; a structure so deep that the parser
  itself gives up is reported the same way instead of a ``RecursionError`` traceback);
* ``NaN`` / ``Infinity`` (not JSON; a NaN score would pass every ``abs(a - b) > tol`` consistency check),
  and numbers too large for a float (``1e999``, which Python's parser would silently turn into infinity);
* strings holding a lone UTF-16 surrogate (``"\\ud800"``: valid JSON, but not text that can be written as
  UTF-8, so printing or hashing it would fail later);
* integers longer than Python's conversion limit (4300 digits);
* duplicate keys in one object (the second would silently win: ``{"protocol": "a", "protocol": "b"}``).

Messages never quote the file's text (no key, no value, no line).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from occbench.errors import OccbenchError
from occbench.io.safe_io import read_regular

#: default size bound of a JSON input (a full Occ-ScanNet train result is about 15 MB)
MAX_JSON_BYTES = 64 * 1024 * 1024
#: default nesting bound (results nest 5 levels, breakdowns 7)
MAX_JSON_DEPTH = 64


class _Refused(ValueError):
    """Raised inside the parser's hooks; turned into one line by :func:`loads_json`."""


def _no_constant(name: str) -> Any:
    raise _Refused(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    """``float(text)``, refusing what overflows to infinity (the parser never calls ``parse_constant`` there)."""
    value = float(text)
    if not math.isfinite(value):
        raise _Refused("a number too large for a float")
    return value


#: a ``\\uD800``-``\\uDFFF`` escape in JSON text: only then can a parsed string hold a lone surrogate
_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F]")


def _has_lone_surrogate(value: Any) -> bool:
    """Whether any string (key or value) in ``value`` cannot be encoded as UTF-8 (iterative)."""
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, str):
            try:
                item.encode("utf-8")
            except UnicodeEncodeError:
                return True
        elif isinstance(item, dict):
            stack.extend(item)
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return False


def _pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):  # the key itself is not quoted: messages never echo a file's content
        raise _Refused("an object names the same key twice")
    return out


def _depth_exceeds(value: Any, max_depth: int) -> bool:
    """Whether ``value`` nests deeper than ``max_depth`` containers (iterative: no recursion limit)."""
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if depth > max_depth:
            return True
        children = item.values() if isinstance(item, dict) else item
        for child in children:
            if isinstance(child, (dict, list)):
                stack.append((child, depth + 1))
    return False


def loads_json(data: bytes | str, where: str, error: type[OccbenchError], *, problem: str = "not valid JSON",
               max_depth: int = MAX_JSON_DEPTH) -> Any:
    """Parse JSON text from an untrusted source; ``error(f"{where}: {problem} ({reason})")`` when refused."""
    if isinstance(data, bytes):
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise error(f"{where}: {problem} (not UTF-8 text: invalid byte at offset {exc.start})") from None
    else:
        text = data
    if text.startswith("\ufeff"):
        text = text[1:]  # a byte-order mark, as some editors write one
    try:
        value = json.loads(text, parse_constant=_no_constant, parse_float=_finite_float, object_pairs_hook=_pairs)
    except _Refused as exc:
        raise error(f"{where}: {problem} ({exc})") from None
    except json.JSONDecodeError as exc:
        raise error(f"{where}: {problem} ({exc.msg}: line {exc.lineno} column {exc.colno})") from None
    except RecursionError:
        raise error(f"{where}: {problem} (nested deeper than {max_depth} levels)") from None
    except ValueError as exc:  # e.g. an integer longer than the int-conversion limit
        reason = "an integer with too many digits" if "digits" in str(exc) else type(exc).__name__
        raise error(f"{where}: {problem} ({reason})") from None
    if isinstance(value, (dict, list)) and _depth_exceeds(value, max_depth):
        raise error(f"{where}: {problem} (nested deeper than {max_depth} levels)")
    # UTF-8 input holds no surrogates, so only an escape (or text handed in as str) can give one
    if (_SURROGATE_ESCAPE.search(text) or not isinstance(data, bytes)) and _has_lone_surrogate(value):
        raise error(f"{where}: {problem} (a string holds a lone UTF-16 surrogate escape, which is not text)")
    return value


def load_json_file(path: str | Path, error: type[OccbenchError], *, problem: str = "not valid JSON",
                   what: str = "JSON file", max_bytes: int = MAX_JSON_BYTES,
                   max_depth: int = MAX_JSON_DEPTH, where: str | None = None) -> Any:
    """Read and parse a JSON file from an untrusted source (see the module docstring for what is refused).

    Args:
        error: the error class raised (one line naming ``where``, default the path).
        problem: the phrase before the reason (``not a readable result file``).
        what: the kind of file in size messages (``a result file may have``).
    """
    where = str(path) if where is None else where
    try:
        data = read_regular(path, where, error, max_bytes=max_bytes, what=what)
    except OccbenchError as exc:
        if problem == "not valid JSON":
            raise
        raise error([f"{where}: {problem} ({line.removeprefix(where + ': ')})" for line in exc.problems]) from None
    return loads_json(data, where, error, problem=problem, max_depth=max_depth)
