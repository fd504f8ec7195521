"""The registered protocols: the shipped files of ``occbench/protocols/`` and protocol files registered in code.

:data:`PROTOCOLS` is a :class:`occbench.registry.Registry` whose entries are discovered on first use from the
shipped JSON files (adding a protocol = adding one file there). Code may register further protocol files
(:func:`register_protocol_file`; the mock datasets of :mod:`occbench.testing` do): code is trusted, so they
count as registered. :func:`load_protocol` is the one lookup: by name, by id, by the path of a registered
file, and a file of the person running the command only with ``allow_path``.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from occbench.errors import ProtocolError, UsageError, printable
from occbench.io.safe_json import load_json_file
from occbench.protocols.spec import MAX_PROTOCOL_BYTES, Protocol, parse_protocol
from occbench.registry import Registry


def protocol_dir() -> Path:
    """The folder of the shipped protocol files (package data of ``occbench.protocols``)."""
    return Path(str(resources.files("occbench.protocols")))


def read_protocol_file(path: Path, *, registered: bool) -> Protocol:
    """A protocol file read through :mod:`occbench.io.safe_json` (bounded) and validated
    (:func:`occbench.protocols.spec.parse_protocol`; ProtocolError, one line per problem)."""
    data = load_json_file(path, ProtocolError, what="protocol file", max_bytes=MAX_PROTOCOL_BYTES)
    return parse_protocol(data, str(path), registered=registered)


def _shipped_protocols() -> dict[str, Protocol]:
    shipped = {}
    for path in sorted(protocol_dir().glob("*.json")):
        proto = read_protocol_file(path, registered=True)
        shipped[proto.name] = proto
    _SHIPPED.update(shipped)
    return shipped


#: every registered protocol by name: the shipped ones (found on first use) and those registered in code
PROTOCOLS: Registry[Protocol] = Registry("protocol", discover=_shipped_protocols)
#: the shipped protocols by name (what :func:`list_protocols` lists)
_SHIPPED: dict[str, Protocol] = {}
#: the protocol files registered in code: real path -> protocol name
_FILES: dict[str, str] = {}


def _shipped() -> dict[str, Protocol]:
    PROTOCOLS.names()  # runs the discovery once
    return _SHIPPED


def register_protocol_file(path: str | Path, *, replace: bool = False) -> Protocol:
    """Register the protocol file at ``path`` (read and validated now) under its name; returns it.

    For code, not for files from other people: a registered protocol can score a leaderboard entry. A shipped
    protocol is never replaced; with ``replace`` a protocol registered from another file is (the file it came
    from is then no longer registered).

    Raises:
        ProtocolError: the file cannot be read or is malformed.
        ValueError: a shipped protocol has this name, or (without ``replace``) another registered file does.
    """
    proto = read_protocol_file(Path(path), registered=True)
    if proto.name in _shipped():
        raise ValueError(f"protocol {proto.name!r} is shipped with occbench; a registered file cannot replace it")
    PROTOCOLS.register(proto.name, proto, replace=replace)
    for real in [r for r, name in _FILES.items() if name == proto.name]:
        del _FILES[real]
    _FILES[os.path.realpath(path)] = proto.name
    return proto


def unregister_protocol(name: str) -> None:
    """Remove a protocol registered with :func:`register_protocol_file` (shipped ones stay)."""
    if name in _shipped():
        return
    PROTOCOLS.unregister(name)
    for real in [r for r, n in _FILES.items() if n == name]:
        del _FILES[real]


def list_protocols() -> list[str]:
    """Names of all shipped protocols, sorted."""
    return sorted(_shipped())


def load_protocol(name_or_path: str, *, allow_path: bool = False) -> Protocol:
    """A registered protocol by name (``nyuv2``), by id (``nyuv2_monoscene_v1``) or by the path of a registered
    file; a JSON file only when the person running the command gave it (``allow_path=True``: the CLI's
    ``--protocol path.json``).

    Registered = shipped in ``occbench/protocols/``, or registered in code (:func:`register_protocol_file`). A
    file given with ``allow_path`` is read through :mod:`occbench.io.safe_json`, validated like a shipped one,
    and marked ``registered=False`` (results record ``protocol.registered: false``, and the leaderboard
    refuses them). Names that come from files (a submission's manifest, a result's protocol name) are
    always looked up with the default, so a submission can never choose its own scoring rules.

    Raises:
        UsageError: not a registered protocol (a path without ``allow_path``, an unknown name, not a string).
        ProtocolError: a protocol file that cannot be read or is malformed.
    """
    if not isinstance(name_or_path, str):
        raise UsageError(f"protocol {name_or_path!r}: a protocol is named by a string")
    shipped = _shipped()
    if name_or_path in shipped:
        return shipped[name_or_path]
    for proto in shipped.values():
        if proto.id == name_or_path:
            return proto
    if name_or_path.endswith(".json"):
        name = _FILES.get(os.path.realpath(name_or_path))
        if name is not None:
            return PROTOCOLS.get(name)
    if name_or_path in PROTOCOLS:
        return PROTOCOLS.get(name_or_path)
    for name in PROTOCOLS.names():
        proto = PROTOCOLS.get(name)
        if proto.id == name_or_path:
            return proto
    known = ", ".join(sorted(shipped))
    looks_like_path = name_or_path.endswith(".json") or "/" in name_or_path or os.sep in name_or_path
    if looks_like_path and not allow_path:
        raise UsageError(f"protocol {printable(name_or_path)!r} is not a registered protocol; a protocol file is "
                         f"accepted only from the command line (--protocol path.json); known: {known}")
    if looks_like_path:
        return read_protocol_file(Path(name_or_path), registered=False)
    raise UsageError(f"unknown protocol {name_or_path!r}; known: {known}")


def protocols_for_dataset(dataset: str) -> list[Protocol]:
    """All shipped protocols whose ``dataset`` field is ``dataset``."""
    return [p for p in _shipped().values() if p.dataset == dataset]


__all__ = ["PROTOCOLS", "list_protocols", "load_protocol", "protocol_dir", "protocols_for_dataset",
           "read_protocol_file", "register_protocol_file", "unregister_protocol"]
