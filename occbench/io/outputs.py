"""Small file helpers: atomic writes, so that a failed command never leaves a half-written output, and the
output-path check every writing command runs before it starts working (:func:`check_output_path`)."""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

from occbench.errors import OutputError, UsageError


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and ``os.replace``.

    Raises:
        OutputError: the file cannot be written (disk full, file-size limit, read-only): one line naming
            ``path``; nothing was written there and the temporary file is gone.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written ({exc.strerror or type(exc).__name__})", exc) from exc
    try:
        # mkstemp creates the file 0600; give the result the mode a plain open() would (0666 & ~umask)
        os.fchmod(fd, default_file_mode())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot be written ({exc.strerror or type(exc).__name__}); nothing was "
                          "written there", exc) from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def default_file_mode() -> int:
    """The mode a plain ``open(path, "w")`` gives a new file: ``0o666 & ~umask``."""
    return 0o666 & ~_current_umask()


def default_dir_mode() -> int:
    """The mode a plain ``os.mkdir(path)`` gives a new directory: ``0o777 & ~umask``."""
    return 0o777 & ~_current_umask()


def atomic_write_text(path: Path, text: str) -> None:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


# ------------------------------------------------------------------------------------------ output paths


def is_inside(path: str, folder: str) -> bool:
    """True when the resolved ``path`` is ``folder`` or lies below it (both already ``realpath``-ed)."""
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def resolves_below(path: str | Path, folder: str | Path) -> bool:
    """True when ``path``, symlinks followed (dangling ones too), lies strictly below ``folder`` (also resolved):
    the confinement of an entry's files and of a submissions folder's entries."""
    real, real_folder = os.path.realpath(path), os.path.realpath(folder)
    return real != real_folder and is_inside(real, real_folder)


def _nearest_existing(path: str) -> str:
    """``path`` or its nearest ancestor that exists (``lexists``: a dangling link counts as existing)."""
    current = path
    while not os.path.lexists(current):
        parent = os.path.dirname(current)
        if parent == current:
            break
        current = parent
    return current


def _creatable_problem(target: str, label: str, shown: Path) -> str | None:
    """Why no file could be created at ``target`` (its parents made as needed), or None when it can."""
    parent = os.path.dirname(target) or "."
    base = _nearest_existing(parent)
    if not os.path.isdir(base):
        return f"{label} {shown}: cannot be created, {base} is not a directory"
    # os.access answers for root as if every mode bit were set; a real probe file also sees read-only
    # mounts, /proc and the like, and costs one create + unlink in a folder we are about to write to anyway
    try:
        fd, probe = tempfile.mkstemp(prefix=".occbench-write-probe.", dir=base)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        return f"{label} {shown}: cannot write in {base} ({reason})"
    os.close(fd)
    os.unlink(probe)
    return None


def _same_file_in(st: os.stat_result, folders: Iterable[str]) -> str | None:
    """A file under ``folders`` that is the same inode as ``st`` (a hard link), or None."""
    for folder in folders:
        for dirpath, _dirnames, filenames in os.walk(folder):
            for name in filenames:
                candidate = os.path.join(dirpath, name)
                try:
                    other = os.lstat(candidate)
                except OSError:
                    continue
                if (other.st_dev, other.st_ino) == (st.st_dev, st.st_ino):
                    return candidate
    return None


def output_path_problems(out: str | Path, *, inputs: Iterable[str | Path] = (),
                         input_dirs: Iterable[str | Path] = (), label: str = "--out") -> list[str]:
    """Every reason why a command must not write the file ``out`` (empty list: it may).

    Refused: ``out`` is a directory or another non-regular file (FIFO, device); no file can be created
    there (a parent that is a file, a read-only or missing place); ``out`` resolves (``os.path.realpath``:
    symlinks followed) to one of ``inputs`` or into one of ``input_dirs`` (a submission folder, a data root);
    ``out`` exists and is a hard link (same ``st_dev``/``st_ino``) of an input file. The hard-link scan of
    ``input_dirs`` runs only when ``out`` already exists with more than one link, so the usual case costs a
    few ``stat`` calls.
    """
    shown = Path(out)
    target = os.path.realpath(out)
    problems: list[str] = []
    real_inputs = {os.path.realpath(p): Path(p) for p in inputs}
    real_dirs = {os.path.realpath(d): Path(d) for d in input_dirs}
    if target in real_inputs:
        problems.append(f"{label} {shown}: is the input {real_inputs[target]}; it would be overwritten")
    for folder, given in real_dirs.items():
        if is_inside(target, folder):
            problems.append(f"{label} {shown}: lies inside the input folder {given}; write it elsewhere")
    try:
        st = os.stat(target)
    except (FileNotFoundError, NotADirectoryError):  # not there yet (or under a file: said below)
        st = None
    except OSError as exc:  # e.g. a symlink loop, a component that is not a directory
        return problems + [f"{label} {shown}: cannot be written ({exc.strerror or type(exc).__name__})"]
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            return problems + [f"{label} {shown}: is a directory; give a file name"]
        if not stat.S_ISREG(st.st_mode):
            return problems + [f"{label} {shown}: is not a regular file"]
        if st.st_nlink > 1 and not problems:
            for path, given in real_inputs.items():
                try:
                    other = os.stat(path)
                except OSError:
                    continue
                if (other.st_dev, other.st_ino) == (st.st_dev, st.st_ino):
                    problems.append(f"{label} {shown}: is a hard link of the input {given}; it would be "
                                    "overwritten")
                    break
            else:
                twin = _same_file_in(st, real_dirs)
                if twin is not None:
                    problems.append(f"{label} {shown}: is a hard link of the input {twin}; it would be "
                                    "overwritten")
    if not problems:
        creatable = _creatable_problem(target, label, shown)
        if creatable is not None:
            problems.append(creatable)
    return problems


def check_output_path(out: str | Path, *, inputs: Iterable[str | Path] = (),
                      input_dirs: Iterable[str | Path] = (), label: str = "--out") -> None:
    """Raise :class:`UsageError` (one line per reason) unless ``out`` may be written
    (:func:`output_path_problems`). Commands call it before any work starts."""
    problems = output_path_problems(out, inputs=inputs, input_dirs=input_dirs, label=label)
    if problems:
        raise UsageError(problems)


def check_output_paths(outs: Sequence[str | Path], *, inputs: Iterable[str | Path] = (),
                       input_dirs: Iterable[str | Path] = (), label: str = "--out") -> None:
    """:func:`check_output_path` for several files one command writes (all problems in one error); two
    outputs that resolve to the same file are refused too."""
    inputs, input_dirs = list(inputs), list(input_dirs)
    problems: list[str] = []
    seen: dict[str, Path] = {}
    for out in outs:
        real = os.path.realpath(out)
        if real in seen:
            problems.append(f"{label} {out}: the same file as {seen[real]}")
            continue
        seen[real] = Path(out)
        problems.extend(output_path_problems(out, inputs=inputs, input_dirs=input_dirs, label=label))
    if problems:
        raise UsageError(problems)


def check_output_dir(out: str | Path, *, inputs: Iterable[str | Path] = (),
                     input_dirs: Iterable[str | Path] = (), label: str = "--out") -> None:
    """Raise :class:`UsageError` unless files can be written in the folder ``out`` (created if missing).

    Refused: ``out`` exists and is not a directory; it cannot be created or written; it resolves into one of
    ``input_dirs``; it is one of ``inputs``.
    """
    shown = Path(out)
    target = os.path.realpath(out)
    problems: list[str] = []
    for path in inputs:
        if os.path.realpath(path) == target:
            problems.append(f"{label} {shown}: is the input {path}")
    for folder in input_dirs:
        if is_inside(target, os.path.realpath(folder)):
            problems.append(f"{label} {shown}: lies inside the input folder {folder}; write it elsewhere")
    if os.path.lexists(target) and not os.path.isdir(target):
        problems.append(f"{label} {shown}: exists and is not a directory")
    elif not problems:
        creatable = _creatable_problem(os.path.join(target, "probe"), label, shown)
        if creatable is not None:
            problems.append(creatable)
    if problems:
        raise UsageError(problems)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step with Linux ``renameat2(RENAME_EXCHANGE)``; False where unsupported."""
    import ctypes
    import errno

    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EPERM):
        return False  # old kernel, or a file system without exchange: fall back to two renames
    raise OSError(err, os.strerror(err), str(b))


def replace_dir(new: Path, target: Path) -> bool:
    """Put the directory ``new`` at ``target`` (same file system); the old ``target``, if any, ends up at ``new``.

    With an existing ``target`` the two are exchanged atomically where the kernel can (renameat2
    RENAME_EXCHANGE), else by two renames, rolled back if the second fails. The caller deletes (or, to undo,
    swaps back) the old content now at ``new``. Returns whether ``target`` existed.
    """
    new, target = Path(new), Path(target)
    if not target.exists():
        os.rename(new, target)
        return False
    if _exchange(new, target):
        return True
    aside = new.with_name(new.name + ".old")
    os.rename(target, aside)
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(aside, target)
        raise
    os.rename(aside, new)
    return True
