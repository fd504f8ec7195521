"""Reading files that other people made: regular files only, never blocking, bounded in size.

Every reader of untrusted input (submissions, manifests, result files, ``meta.json``, pickles) opens files
through these helpers, so three rules hold everywhere:

* only a **regular file** is ever opened. A path is ``stat``-ed first and a FIFO, socket, character or
  block device (``/dev/null``, ``/dev/zero``) or directory is refused by its type: opening a FIFO for
  reading waits for a writer (a hang), and a device is nobody's submission;
* files are opened with ``O_NONBLOCK`` and checked again with ``fstat`` on the open descriptor, so a path
  swapped for a FIFO between the check and the open still cannot hang the reader;
* the size is compared with a caller-given bound **before** anything is read, and reading stops at the
  bound even if the file grows meanwhile.

Problems are raised as the caller's :class:`~occbench.errors.OccbenchError` subclass, one line naming the
file (``where``) and the reason; nothing of the file's content is ever quoted.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from occbench.errors import OccbenchError

_OPEN_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


def file_kind(mode: int) -> str:
    """What a non-regular file is, for messages: ``a FIFO (named pipe)``, ``a character device`` ..."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISLNK(mode):
        return "a symlink"
    return "not a regular file"


def os_reason(exc: OSError) -> str:
    """A short reason for an ``OSError`` (``symlink loop``, ``not found``, ``permission denied`` ...)."""
    if exc.errno == errno.ELOOP:
        return "symlink loop (too many levels of symbolic links)"
    if exc.errno == errno.ENOENT:
        return "not found"
    if exc.errno == errno.ENOTDIR:
        return "a path component is not a directory"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    return exc.strerror or type(exc).__name__


def require_regular(path: str | Path, where: str, error: type[OccbenchError]) -> os.stat_result:
    """``os.stat(path)`` when it is a regular file (symlinks followed); else one line naming what it is.

    For a library that opens the file by name itself (h5py): a FIFO it opened would hang.
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        raise error(f"{where}: cannot read ({os_reason(exc)})") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{where}: {file_kind(st.st_mode)}, not a regular file")
    return st


def open_regular(path: str | Path, where: str, error: type[OccbenchError], *, stat_first: bool = True,
                 nofollow: bool = False) -> tuple[int, os.stat_result]:
    """Open a regular file for reading without ever blocking; returns ``(fd, fstat result)``.

    Args:
        stat_first: ``stat`` the path before opening it (skip only when the caller has just seen the entry's
            type, e.g. from ``os.scandir``; the ``fstat`` after opening still refuses a swapped FIFO).
        nofollow: refuse a symlink in the last component (the entry was a plain file when it was listed).

    Raises:
        error: not found, a loop, not a regular file, unreadable.
    """
    if stat_first:
        require_regular(path, where, error)
    try:
        fd = os.open(path, _OPEN_FLAGS | (_NOFOLLOW if nofollow else 0))
    except OSError as exc:
        if nofollow and exc.errno == errno.ELOOP:
            raise error(f"{where}: became a symlink after the submission was scanned") from None
        raise error(f"{where}: cannot read ({os_reason(exc)})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise error(f"{where}: {file_kind(st.st_mode)}, not a regular file")
    return fd, st


def read_fd(fd: int, limit: int, where: str, error: type[OccbenchError], what: str = "file") -> bytes:
    """Everything left in ``fd``, refusing more than ``limit`` bytes (the file may grow while it is read)."""
    chunks: list[bytes] = []
    total = 0
    while True:
        try:
            chunk = os.read(fd, min(limit + 1 - total, 1 << 24) or 1)
        except OSError as exc:
            raise error(f"{where}: cannot read ({os_reason(exc)})") from None
        if not chunk:
            break
        chunks.append(chunk)
        total += len(chunk)
        if total > limit:
            raise error(f"{where}: more than the {limit} bytes a {what} may have")
    return chunks[0] if len(chunks) == 1 else b"".join(chunks)


def read_regular(path: str | Path, where: str, error: type[OccbenchError], *, max_bytes: int,
                 what: str = "file", stat_first: bool = True, nofollow: bool = False) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (:func:`open_regular`, then a bounded read).

    Raises:
        error: as :func:`open_regular`, or the file is larger than ``max_bytes``.
    """
    fd, st = open_regular(path, where, error, stat_first=stat_first, nofollow=nofollow)
    try:
        if st.st_size > max_bytes:
            raise error(f"{where}: {st.st_size} bytes, more than the {max_bytes} a {what} may have")
        return read_fd(fd, max_bytes, where, error, what)
    finally:
        os.close(fd)
