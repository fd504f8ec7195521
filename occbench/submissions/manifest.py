"""The optional manifest of a submission: ``submission.json`` at the top of a directory, or a JSON string
attribute of an HDF5 file's root group (bounded from the file's bytes before it is read). Its ``dataset``,
``protocol`` and ``split`` are declarations, type-checked here and checked against the evaluation's choices
later (:mod:`occbench.evaluation.choose`); its ``protocol`` may name registered protocols only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from occbench.errors import OccbenchError, SubmissionError, printable
from occbench.io.safe_json import load_json_file, loads_json
from occbench.protocols import list_protocols, load_protocol
from occbench.submissions.hdf5_extent import ExtentUnknown, FileLayout, vlen_attribute_extent
from occbench.submissions.sources import MANIFEST_FILE, MAX_MANIFEST_BYTES, MAX_NPY_HEADER


def _vlen_manifest_bounded(fd: int, layout: FileLayout, where: str, problems: list[str]) -> bool:
    """Whether a variable-length ``submission.json`` attribute may be read (see hdf5_extent)."""
    try:
        extent = vlen_attribute_extent(fd, layout, MANIFEST_FILE)
        reason = "it is not in the root group's object header (dense or shared attribute storage)"
    except (ExtentUnknown, OSError) as exc:
        extent, reason = None, str(exc)
    if extent is None:
        problems.append(f"{where}: cannot bound this variable-length string before reading it ({reason}); "
                        "store the manifest as a fixed-length string (h5py: "
                        "attrs['submission.json'] = np.bytes_(text))")
        return False
    if extent.length > MAX_MANIFEST_BYTES or extent.collection_size > MAX_MANIFEST_BYTES + MAX_NPY_HEADER:
        problems.append(f"{where}: a manifest is one JSON string of at most {MAX_MANIFEST_BYTES} bytes (this "
                        f"one declares {extent.length} bytes in a heap collection of {extent.collection_size})")
        return False
    return True


def read_hdf5_manifest(fh: Any, fd: int, layout: FileLayout, where: str, problems: list[str]) -> dict[str, Any] | None:
    """The ``submission.json`` root attribute: a (fixed or variable length) string of at most
    :data:`MAX_MANIFEST_BYTES`, checked as a manifest file is."""
    import h5py

    try:
        aid = h5py.h5a.open(fh.id, MANIFEST_FILE.encode())
        atype = aid.get_type()
        if (aid.get_storage_size() > MAX_MANIFEST_BYTES or aid.shape not in ((), (1,))
                or atype.get_class() != h5py.h5t.STRING):
            problems.append(f"{where}: a manifest is one JSON string of at most {MAX_MANIFEST_BYTES} bytes")
            return None
        if atype.is_variable_str() and not _vlen_manifest_bounded(fd, layout, where, problems):
            return None
        raw = fh.attrs[MANIFEST_FILE]
    except (OSError, KeyError, TypeError, ValueError) as exc:
        problems.append(f"{where}: cannot read the attribute ({str(exc)[:120]})")
        return None
    if isinstance(raw, np.ndarray) and raw.shape == (1,):
        raw = raw[0]
    if isinstance(raw, bytes | np.bytes_):
        raw = bytes(raw)
    if not isinstance(raw, str | bytes):
        problems.append(f"{where}: a manifest is one JSON string")
        return None
    if len(raw) > MAX_MANIFEST_BYTES:
        problems.append(f"{where}: a manifest is one JSON string of at most {MAX_MANIFEST_BYTES} bytes")
        return None
    try:
        data = loads_json(raw, where, SubmissionError)
    except SubmissionError as exc:
        problems.extend(exc.problems)
        return None
    return check_manifest(data, where, problems)


#: manifest fields with a fixed type; other fields are free-form
_MANIFEST_TYPES: dict[str, tuple[type, ...]] = {"dataset": (str,), "protocol": (str, list), "split": (str,),
                                                "method": (str,)}


def read_manifest(path: Path, problems: list[str]) -> dict[str, Any] | None:
    try:
        data = load_json_file(path, SubmissionError, what="manifest", max_bytes=MAX_MANIFEST_BYTES)
    except SubmissionError as exc:
        problems.extend(exc.problems)
        return None
    return check_manifest(data, str(path), problems)


def check_manifest(data: Any, where: str, problems: list[str]) -> dict[str, Any] | None:
    """Type-check a manifest; its ``protocol`` may only name registered protocols (by name or id, a comma
    list, a list, or ``all``). It is a declaration, checked against the protocols the person running the
    command chose (:func:`occbench.evaluation.choose.resolve_protocols`): the scoring rules never come from the
    submission. A protocol file path is refused here (it is accepted only as ``--protocol`` on the command
    line)."""
    if not isinstance(data, dict):
        problems.append(f"{where}: the manifest must be a JSON object")
        return None
    bad = False
    for key, types in _MANIFEST_TYPES.items():
        if key in data and not isinstance(data[key], types):
            problems.append(f"{where}: field {key!r} must be {' or '.join(t.__name__ for t in types)}")
            bad = True
    if "protocol" in data and not bad:
        problem = _manifest_protocol_problem(data["protocol"])
        if problem is not None:
            problems.append(f"{where}: field 'protocol' {problem}")
            bad = True
    return data if not bad else {k: v for k, v in data.items() if k not in ("protocol",)}


def _manifest_protocol_problem(value: Any) -> str | None:
    names = value if isinstance(value, list) else [p.strip() for p in value.split(",") if p.strip()]
    if not names:
        return "names no protocol"
    for name in names:
        if not isinstance(name, str):
            return "must be a protocol name or a list of protocol names"
        if name == "all":
            continue
        try:
            load_protocol(name)  # registered protocols only (no allow_path)
        except OccbenchError:
            shown = printable(name)[:80]
            return (f"names {shown!r}, which is not a registered protocol (known: {', '.join(list_protocols())}); "
                    "a protocol file is accepted only from the command line (--protocol)")
    return None
