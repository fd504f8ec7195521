"""Absolute local paths in leaderboard entries: found (``leaderboard render --check`` refuses them) and, in a
result's free-form ``extra``, stripped (``occbench submit``).

An entry is published: a path of the machine that made it (``/home/me/data/NYU``, ``C:\\Users\\me\\runs``)
would publish its author's directory layout, and it identifies nothing on another machine. What identifies
the data is the result's dataset, protocol and ``gt_digest`` (and, for the synthetic benchmark,
``extra.data``: the generator version and configuration, :func:`occbench.synth.data_identity`).

A string (value or key, at any depth) holds a local path when it starts with one (``/x``, ``~/``, ``C:\\`` or
``C:/``, ``\\\\server``, ``file:``) or contains one under a usual top-level folder (``... /home/...``,
``/Users/``, ``/mnt/``, ...) that is not part of a URL. The per-frame confusion blob of a result (base64) is
not text and is not scanned.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

from occbench.errors import printable

#: a string that is a local path from its first character
_STARTS = re.compile(r"^(?:/(?![/\s])|~[/\\]|[A-Za-z]:[\\/]|\\\\|file:)")
#: a local path inside a longer string: a usual top-level folder, not preceded by a URL's host or path
_INSIDE = re.compile(
    r"(?<![\w.~:/\\-])(?:/(?:home|Users|root|mnt|media|scratch|work|data|tmp|var|opt|srv|Volumes|private|"
    r"net|nfs|gpfs|lustre)/|~/|[A-Za-z]:\\)")

#: fields of a result that hold no text (the base64 per-frame matrices)
_NOT_TEXT = (("per_frame", "confusion"),)


def is_local_path(text: str) -> bool:
    """True when ``text`` is or holds an absolute local path (module docstring)."""
    return bool(_STARTS.match(text) or _INSIDE.search(text))


def _walk(value: Any, where: tuple[str, ...]) -> Iterator[tuple[tuple[str, ...], str]]:
    """``(field path, text)`` of every string of ``value`` (dict keys included) that holds a local path."""
    if where in _NOT_TEXT:
        return
    if isinstance(value, str):
        if is_local_path(value):
            yield where, value
    elif isinstance(value, dict):
        for key, item in value.items():
            if isinstance(key, str) and is_local_path(key):
                yield (*where, key), key
            yield from _walk(item, (*where, str(key)))
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _walk(item, (*where, str(i)))


def field_name(where: tuple[str, ...]) -> str:
    """``extra.run.weights``, ``notes.0``: a field path as the messages write it."""
    return ".".join(where) if where else "(the top level)"


def _shown(text: str) -> str:
    shown = printable(text)
    return shown if len(shown) <= 80 else shown[:77] + "..."


def local_path_problems(data: Any, origin: str) -> list[str]:
    """One line per string of ``data`` (a meta.json, reported.json or result) that holds a local path."""
    return [f"{origin}: field {field_name(where)} holds an absolute local path ({_shown(text)}); an entry "
            "records what identifies its data (dataset, protocol, gt_digest), never where it lay on a machine"
            for where, text in _walk(data, ())]


def _without(value: Any, where: tuple[str, ...], removed: list[tuple[tuple[str, ...], str]]) -> Any:
    """``value`` without the dict entries and list items whose string holds a local path (recorded in
    ``removed``); a key that is a local path goes with its value."""
    if isinstance(value, dict):
        out = {}
        for key, item in value.items():
            here = (*where, str(key))
            if isinstance(key, str) and is_local_path(key):
                removed.append((here, key))
            elif isinstance(item, str) and is_local_path(item):
                removed.append((here, item))
            else:
                out[key] = _without(item, here, removed)
        return out
    if isinstance(value, list):
        kept = []
        for i, item in enumerate(value):
            here = (*where, str(i))
            if isinstance(item, str) and is_local_path(item):
                removed.append((here, item))
            else:
                kept.append(_without(item, here, removed))
        return kept
    return value


def strip_local_paths(extra: Any) -> tuple[Any, list[str]]:
    """``(extra without its local paths, one line per removed field)`` for a result's ``extra`` (free-form run
    metadata: nothing in it is scored or checked, so a path there can go without changing the entry)."""
    removed: list[tuple[tuple[str, ...], str]] = []
    if isinstance(extra, str):
        return (None, [f"extra ({_shown(extra)})"]) if is_local_path(extra) else (extra, [])
    cleaned = _without(extra, ("extra",), removed)
    return cleaned, [f"{field_name(where)} ({_shown(text)})" for where, text in removed]


__all__ = ["field_name", "is_local_path", "local_path_problems", "strip_local_paths"]
