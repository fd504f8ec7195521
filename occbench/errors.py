"""Error hierarchy of occbench.

Library code raises these; only :mod:`occbench.cli` turns them into one-line messages and an exit status
(``exit_status``: 2 for bad input, the default; 1 for a run that failed on its own, :class:`RunError`).
Every error carries a list of ``problems`` (one human-readable line each, naming the file or frame), so a
validator can report all problems at once instead of stopping at the first.
"""

from __future__ import annotations

from collections.abc import Iterable


class OccbenchError(Exception):
    """Base class of every error occbench reports to a user.

    Args:
        problems: one line per problem; each names the file or frame and what is wrong.
    """

    #: the CLI's exit status for this error (2: bad input or options, as click's usage errors)
    exit_status: int = 2

    def __init__(self, problems: str | Iterable[str]) -> None:
        if isinstance(problems, str):
            problems = [problems]
        self.problems: list[str] = [p for p in problems]
        if not self.problems:
            self.problems = ["unknown error"]
        super().__init__("\n".join(self.problems))


class ProtocolError(OccbenchError):
    """A protocol file is missing, malformed, or two protocols are mixed."""


class SubmissionError(OccbenchError):
    """A submission (prediction directory or file) is invalid."""


class DataError(OccbenchError):
    """Ground-truth data is missing, incomplete or malformed."""


class UnsafePickleError(DataError):
    """A pickle tried to build an object outside the allowed set (numpy arrays, dtypes, plain containers)."""


class ResultError(OccbenchError):
    """A result file is malformed, inconsistent with its confusion matrix, or from another protocol."""


class UsageError(OccbenchError):
    """Options that do not fit together (unknown split, unknown dataset, ...)."""


class RunError(OccbenchError):
    """A run that failed on its own, not from its input (training diverged): exit status 1."""

    exit_status = 1


class OutputError(OccbenchError, OSError):
    """An output file could not be written (disk full, file-size limit, read-only place); nothing was written
    there. Also an :class:`OSError` with the ``errno`` and ``strerror`` of ``cause``, so code that falls back
    on a failed write (an uncached pass) or names its reason still does."""

    def __init__(self, problems: str | Iterable[str], cause: OSError | None = None) -> None:
        super().__init__(problems)
        if cause is not None:
            self.errno, self.strerror, self.filename = cause.errno, cause.strerror, cause.filename


def printable(text: object) -> str:
    """``text`` with every non-printable character escaped (``\\n`` -> ``\\x0a``, ``\\u2028`` -> ``\\u2028``).

    Messages and tables quote names that come from files (file names, frame ids, dataset names, a
    submission's ``method``); a newline or a terminal escape in them must never start a line of its own or
    reach the terminal. Printable text (space included) is returned unchanged; a character that
    :meth:`str.isprintable` rejects (Unicode categories C* and Z* except the space: controls, line and
    paragraph separators, format characters such as the bidi overrides) is written as ``\\xNN``,
    ``\\uNNNN`` or ``\\UNNNNNNNN``. Backslashes are kept as they are, so ordinary messages never change.
    """
    s = str(text)
    if s.isprintable():
        return s
    out = []
    for ch in s:
        if ch.isprintable():
            out.append(ch)
        else:
            code = ord(ch)
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000
                       else f"\\U{code:08x}")
    return "".join(out)
