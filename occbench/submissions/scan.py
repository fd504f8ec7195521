"""Scanning a submission (:func:`open_submission`): a directory of per-frame files, one HDF5 file, or the official
output pickles; nothing is loaded yet.

A directory is listed with ``os.scandir`` (no per-file ``stat``), at most
:data:`occbench.submissions.sources.MAX_SUBMISSION_ENTRIES` entries; only regular files inside the submission
are taken (a symlink is resolved and must stay inside and end at a regular file; FIFOs, devices and loops are
refused by type, never opened); dot-named data files are errors, other dotfiles warnings. An HDF5 file's
metadata is bounded from its bytes before h5py opens anything (:mod:`occbench.submissions.hdf5_extent`); only
datasets reached through hard links are frames, each checked before any data is read
(:func:`occbench.submissions.hdf5.hdf5_dataset_problems`).
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path
from typing import Any

from occbench.errors import SubmissionError
from occbench.io.outputs import is_inside
from occbench.io.safe_io import file_kind, open_regular, os_reason
from occbench.submissions.hdf5 import hdf5_dataset_problems
from occbench.submissions.hdf5_extent import MAX_HEADER_BYTES, ExtentUnknown, FileLayout, object_problems, read_layout
from occbench.submissions.manifest import read_hdf5_manifest, read_manifest
from occbench.submissions.sources import (
    ARRAY_SUFFIXES,
    HDF5_SUFFIXES,
    MANIFEST_FILE,
    MAX_LISTED_FRAMES,
    MAX_SUBMISSION_ENTRIES,
    FrameSource,
    SourceKind,
    frame_id_of,
)
from occbench.submissions.submission import Submission, add_source, refuse, refuse_frame

# ---------------------------------------------------------------------------------------------- scanning


def open_submission(path: str | Path) -> Submission:
    """Scan a submission directory or HDF5 file (nothing is loaded yet).

    The path is ``stat``-ed first: a FIFO, a device (``/dev/null``) or a symlink loop is refused by what it
    is, never opened.

    Raises:
        SubmissionError: the path does not exist, or is neither a directory nor an HDF5 file; it holds more
            than :data:`MAX_SUBMISSION_ENTRIES` entries (the scan stops there, so nothing else can be said of
            it); its manifest is unreadable or invalid.
    """
    root = Path(path)
    try:
        st = os.stat(root)
    except FileNotFoundError:
        raise SubmissionError(f"{root}: submission not found") from None
    except OSError as exc:
        raise SubmissionError(f"{root}: cannot read the submission ({os_reason(exc)})") from None
    if stat.S_ISREG(st.st_mode):
        if root.suffix.lower() in HDF5_SUFFIXES:
            sub = Submission(root=root, sources={}, manifest=None)
            _scan_hdf5(root, sub)
            return sub
        raise SubmissionError(f"{root}: a submission is a directory of per-frame files or one .h5 file")
    if not stat.S_ISDIR(st.st_mode):
        raise SubmissionError(f"{root}: {file_kind(st.st_mode)}; a submission is a directory of per-frame "
                              "files or one .h5 file")
    sub = Submission(root=root, sources={}, manifest=None)
    data_files, manifest_entry = _scan_directory(root, sub)
    if manifest_entry is not None:
        before = len(sub.problems)
        sub.manifest = read_manifest(manifest_entry, sub.problems) if isinstance(manifest_entry, Path) else None
        sub.manifest_where = str(manifest_entry) if isinstance(manifest_entry, Path) else None
        if manifest_entry is _UNREADABLE or len(sub.problems) > before:
            raise SubmissionError(sub.problems)
    h5_files = [(p, r) for p, r, _ in data_files if p.suffix.lower() in HDF5_SUFFIXES]
    if h5_files:
        others = [r for p, r, _ in data_files if p.suffix.lower() not in HDF5_SUFFIXES]
        if len(h5_files) > 1:
            sub.problems.append(f"{root}: more than one HDF5 file ({', '.join(r for _, r in h5_files[:8])}); "
                                "put all frames in one file")
        if others:
            sub.problems.append(f"{root}: an HDF5 file and per-frame files together ({others[0]}, ...); "
                                "use one format")
        _scan_hdf5(h5_files[0][0], sub)
        return sub
    unexpected = 0
    for full, rel, plain in data_files:
        stem, suffix = os.path.splitext(rel)
        suffix = suffix.lower()
        if suffix not in ARRAY_SUFFIXES:
            unexpected += 1
            if unexpected <= MAX_LISTED_FRAMES:
                sub.problems.append(f"{full}: unexpected file; a submission holds <frame_id>.npy / .npz / .pkl "
                                    f"files (or one .h5) and an optional {MANIFEST_FILE}")
            continue
        kind: SourceKind = suffix[1:]  # type: ignore[assignment]
        add_source(sub, FrameSource(frame_id=frame_id_of(rel), kind=kind, path=full, listed_regular=plain))
    if unexpected > MAX_LISTED_FRAMES:
        sub.problems.append(f"{root}: ... and {unexpected - MAX_LISTED_FRAMES} more unexpected files "
                            f"({unexpected} in all)")
    return sub


#: what :func:`_scan_directory` returns for a manifest that is there but cannot be read (a FIFO, a symlink
#: leaving the submission ...)
_UNREADABLE = object()


def _scan_directory(root: Path, sub: Submission) -> tuple[list[tuple[Path, str, bool]], Any]:
    """Every data file under ``root`` as ``(path, relative posix name, listed as a plain file)``, sorted, and
    the manifest's path (None when absent, :data:`_UNREADABLE` when it is not a readable regular file);
    layout problems and warnings go to ``sub``.

    ``os.scandir`` entries carry the file type, so a 20,000-file submission costs no per-file ``stat``
    (only symlinks are resolved, and checked to stay inside the submission and to end at a regular file).
    Dot-named entries are reported: a dot-named data file or manifest is an error (it would be ignored),
    any other dotfile a warning. At most :data:`MAX_SUBMISSION_ENTRIES` entries are looked at.
    """
    problems = sub.problems
    resolved_root = os.path.realpath(root)
    found: list[tuple[Path, str, bool]] = []
    manifest: Any = None
    dotfiles: list[str] = []
    suffixes = ARRAY_SUFFIXES + HDF5_SUFFIXES
    pending: list[tuple[str, str]] = [(str(root), "")]  # (directory path, relative prefix)
    seen = 0
    while pending:
        directory, prefix = pending.pop()
        try:
            with os.scandir(directory) as it:
                entries = []
                for entry in it:
                    seen += 1
                    if seen > MAX_SUBMISSION_ENTRIES:
                        # the scan stops here: the frames it did not list would read as missing, and with none
                        # listed as "no prediction files"; the bound is the one thing to say
                        problems.append(f"{root}: more than {MAX_SUBMISSION_ENTRIES} files and folders; a "
                                        "submission holds one file per frame")
                        raise SubmissionError(problems)
                    entries.append(entry)
        except OSError as exc:
            problems.append(f"{directory}: cannot list the folder ({os_reason(exc)})")
            continue
        entries.sort(key=lambda e: e.name)
        for entry in entries:
            name = entry.name
            rel = prefix + name
            if name.startswith("."):
                if os.path.splitext(name)[1].lower() in suffixes or name[1:] == MANIFEST_FILE:
                    problems.append(f"{entry.path}: dot-named file would be ignored; name it without the "
                                    "leading '.'")
                    refuse(sub, prefix + name.lstrip("."))
                    if name[1:] == MANIFEST_FILE and not prefix:
                        manifest = _UNREADABLE
                else:
                    dotfiles.append(rel)
                continue
            try:
                is_link = entry.is_symlink()
                if is_link:
                    target = _symlink_target(entry.path, resolved_root, problems)
                    if target is None:
                        refuse(sub, rel)
                        if rel == MANIFEST_FILE:
                            manifest = _UNREADABLE
                        continue
                    is_dir, is_file, kind = stat.S_ISDIR(target), stat.S_ISREG(target), file_kind(target)
                else:
                    is_dir = entry.is_dir(follow_symlinks=False)
                    is_file = not is_dir and entry.is_file(follow_symlinks=False)
                    kind = file_kind(entry.stat(follow_symlinks=False).st_mode) if not (is_dir or is_file) else ""
            except OSError as exc:
                problems.append(f"{entry.path}: cannot read ({os_reason(exc)})")
                refuse(sub, rel)
                if rel == MANIFEST_FILE:
                    manifest = _UNREADABLE
                continue
            if rel == MANIFEST_FILE:
                if is_file:
                    manifest = Path(entry.path)
                else:
                    problems.append(f"{entry.path}: {'a directory' if is_dir else kind}, not a regular file")
                    manifest = _UNREADABLE
                continue
            if is_dir:
                if is_link:
                    problems.append(f"{entry.path}: symlinked directory; store the files themselves")
                elif os.path.splitext(name)[1].lower() in suffixes:
                    problems.append(f"{entry.path}: is a directory where a prediction file was expected")
                    refuse(sub, rel)
                else:
                    pending.append((entry.path, rel + "/"))
            elif is_file:
                found.append((Path(entry.path), rel, not is_link))
            elif is_link:
                problems.append(f"{entry.path}: symlink to something that is not a file ({kind})")
                refuse(sub, rel)
            else:
                problems.append(f"{entry.path}: {kind}, not a regular file")
                refuse(sub, rel)
    if dotfiles:
        shown = ", ".join(dotfiles[:5]) + (f", ... ({len(dotfiles)} in all)" if len(dotfiles) > 5 else "")
        sub.warnings.append(f"{root}: ignored dotfile{'s' if len(dotfiles) > 1 else ''} {shown}")
    found.sort(key=lambda item: item[1])
    return found, manifest


def _symlink_target(link: str, resolved_root: str, problems: list[str]) -> int | None:
    """The ``st_mode`` of what a symlink inside the submission points to, or None (problem appended) when it
    leaves the submission, loops or dangles."""
    target = os.path.realpath(link)
    if not is_inside(target, resolved_root):
        problems.append(f"{link}: symlink pointing outside the submission (-> {target})")
        return None
    try:
        return os.stat(link).st_mode
    except OSError as exc:
        reason = "a symlink loop" if exc.errno == errno.ELOOP else f"a broken symlink ({os_reason(exc)})"
        problems.append(f"{link}: {reason}")
        return None


def _scan_hdf5(path: Path, sub: Submission) -> None:
    """List the datasets of an HDF5 submission. Only datasets reached through hard links inside the file
    are frames; soft and external links are refused by name, and each dataset's storage, type, filters and
    chunking are checked here, before any data is read (:func:`hdf5_dataset_problems`)."""
    import h5py

    try:
        fd, st = open_regular(path, str(path), SubmissionError)
    except SubmissionError as exc:
        sub.problems.extend(exc.problems)
        return
    names: list[str] = []  # datasets
    within_bound = True
    bad_manifest = False
    try:
        if st.st_size == 0:
            sub.problems.append(f"{path}: empty file")
            return
        # every object's metadata is bounded from the file's bytes before HDF5 loads it (names, attributes,
        # headers: occbench.submissions.hdf5_extent); the root group and superblock extension before the file is opened
        # (a file refused here is refused whole: nothing in it, the manifest included, can be read)
        try:
            layout = read_layout(fd)
        except (ExtentUnknown, OSError) as exc:
            raise SubmissionError([*sub.problems, f"{path}: not a readable HDF5 file ({exc})"]) from None
        before_open = object_problems(fd, layout, layout.root_addr, f"{path}:/", max_header_bytes=MAX_HEADER_BYTES)
        if layout.extension_addr is not None:
            before_open += object_problems(fd, layout, layout.extension_addr, f"{path}: superblock extension")
        if before_open:
            raise SubmissionError([*sub.problems, *before_open])
        with h5py.File(path, "r") as fh:
            if sub.manifest is None and MANIFEST_FILE in fh.attrs:
                before = len(sub.problems)
                sub.manifest_where = f"{path}:@{MANIFEST_FILE}"
                sub.manifest = read_hdf5_manifest(fh, fd, layout, sub.manifest_where, sub.problems)
                bad_manifest = len(sub.problems) > before
            within_bound = _walk_h5_group(fh, "", path, fd, layout, sub, names, {"objects": 0}, set())
    except (OSError, RuntimeError, ValueError, KeyError, TypeError) as exc:
        sub.problems.append(f"{path}: not a readable HDF5 file, truncated or corrupt ({str(exc)[:120]})")
        return
    finally:
        os.close(fd)
    if not within_bound:  # the walk stopped: the datasets it did not list would read as missing frames
        raise SubmissionError(sub.problems)
    for name in sorted(names):
        add_source(sub, FrameSource(frame_id=name, kind="hdf5", path=path, dataset=name))
    if bad_manifest:
        raise SubmissionError(sub.problems)


def _walk_h5_group(group: Any, prefix: str, path: Path, fd: int, layout: FileLayout, sub: Submission,
                   names: list[str], state: dict[str, int], seen: set[int]) -> bool:
    """List ``group``'s frames into ``names``: only hard links are followed (soft and external links are
    refused by name), each object's header and name storage is bounded (:func:`object_problems`) before
    h5py opens it, and each dataset's storage, type, filters and chunking are checked before any data is
    read (:func:`hdf5_dataset_problems`). Frames are ``/<frame>`` or ``/<scene>/<frame>``: a deeper group is
    a problem and is not entered. Returns False once more than :data:`MAX_SUBMISSION_ENTRIES` objects were
    seen (the walk stops)."""
    import h5py

    for name in group:  # names are bounded: this group's name storage was checked before it was opened
        full = f"{prefix}{name}"
        link = group.get(name, getlink=True)
        if not isinstance(link, h5py.HardLink):
            if isinstance(link, h5py.SoftLink):
                sub.problems.append(f"{path}:/{full}: soft link; store the dataset itself (links are not followed)")
            elif isinstance(link, h5py.ExternalLink):
                sub.problems.append(f"{path}:/{full}: external link to another file; a submission may not reach "
                                    "outside itself")
            else:
                sub.problems.append(f"{path}:/{full}: unsupported HDF5 link type")
            refuse_frame(sub, full)
            continue
        state["objects"] += 1
        if state["objects"] > MAX_SUBMISSION_ENTRIES:
            sub.problems.append(f"{path}: more than {MAX_SUBMISSION_ENTRIES} HDF5 objects; a submission holds "
                                "one dataset per frame")
            return False
        addr = group.id.links.get_info(name.encode()).u
        metadata = object_problems(fd, layout, addr, f"{path}:/{full}")
        if metadata:
            sub.problems.extend(metadata)
            refuse_frame(sub, full)
            continue
        obj = group[name]
        if isinstance(obj, h5py.Dataset):
            problems = hdf5_dataset_problems(obj, f"{path}:/{full}")
            if problems:
                sub.problems.extend(problems)
                refuse_frame(sub, full)
            else:
                names.append(full)
        elif prefix:
            sub.problems.append(f"{path}:/{full}: nested group; frames are /<frame> or /<scene>/<frame>")
        elif addr in seen:
            sub.problems.append(f"{path}:/{full}: a group linked twice; store each scene once")
        else:
            seen.add(addr)
            if not _walk_h5_group(obj, f"{full}/", path, fd, layout, sub, names, state, seen):
                return False
    return True

