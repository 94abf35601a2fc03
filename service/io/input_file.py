"""Opening the files a command reads: only what can be read, and never more than a bound.

Every input file of the product goes through here: the configuration, the DBC files, the
calibration state, the tap cache, a ``--truth`` file (read whole: :func:`read_input`, with a
byte cap per kind) and the CAN logs and sample CSVs (streamed: :func:`open_input`, memory
bounded per line by their readers). The rules are the same everywhere:

* **Only a regular file is read whole.** A FIFO would block the open (a configuration named
  ``mkfifo cfg.yaml`` hung ``check-config`` for ever), ``/dev/zero`` never ends, a directory
  has no content: each is refused before it is opened, with one line saying what it is
  (``cfg.yaml: is a FIFO, not a regular file``). The open itself is non-blocking, and the
  descriptor is checked again with ``fstat`` (what was opened is what was checked).
* **A stream is read only where it means something.** A CAN log or a sample CSV may be a FIFO
  or a character device (``replay /dev/stdin``, a pipe from a recorder); the open then waits
  for the writer, as ``cat`` would. A block device, a socket or a directory is never an input.
* **Every whole read has a cap** (:func:`read_input`'s ``limit``): a file larger than it is
  refused by its size before reading, and a file that grows while read is cut at ``limit + 1``
  bytes and refused, so memory is bounded whatever is at the path.

Problems are :class:`InputFileError`; each caller turns them into its own error (a
configuration error 78, bad input data 65, a calibration state warning) with the path first.
"""

from __future__ import annotations

import errno
import io
import os
import stat
from collections.abc import Callable
from enum import Enum
from pathlib import Path
from typing import BinaryIO, Final

from service.io.paths import describe_mode

__all__ = [
    "MAX_LINE_BYTES",
    "InputFileError",
    "InputProblem",
    "open_input",
    "read_input",
    "skip_rest_of_line",
]

MAX_LINE_BYTES: Final = 65536
"""A line of a text input (a log, a sample CSV) longer than this, without its newline, is one
unreadable line: it is skipped in bounded chunks, never held whole."""
_SKIP_CHUNK: Final = 1 << 16


class InputProblem(Enum):
    """Why an input cannot be used."""

    MISSING = "missing"
    NOT_REGULAR = "not a regular file"
    TOO_LARGE = "too large"
    UNREADABLE = "unreadable"


class InputFileError(Exception):
    """An input file that cannot be used. ``detail`` says why, without the path
    (``"is a FIFO, not a regular file"``); ``str()`` is ``PATH: detail``. ``os_error`` is the
    cause of an UNREADABLE or MISSING one, ``mode`` the ``st_mode`` of a NOT_REGULAR one."""

    def __init__(self, path: Path | str, problem: InputProblem, detail: str, *,
                 os_error: OSError | None = None, mode: int | None = None) -> None:
        super().__init__(f"{path}: {detail}")
        self.path = str(path)
        self.problem = problem
        self.detail = detail
        self.os_error = os_error
        self.mode = mode

    @classmethod
    def from_os_error(cls, path: Path | str, exc: OSError) -> InputFileError:
        """What opening or reading ``path`` failing with ``exc`` means: MISSING for ENOENT,
        else UNREADABLE (``cannot read (Permission denied)``)."""
        if isinstance(exc, FileNotFoundError) or exc.errno == errno.ENOENT:
            return cls(path, InputProblem.MISSING, "no such file", os_error=exc)
        return cls(path, InputProblem.UNREADABLE, f"cannot read ({exc.strerror or exc})",
                   os_error=exc)


def _mib(size: int) -> str:
    return f"{size / (1 << 20):g} MiB" if size >= 1 << 20 else f"{size:,} bytes"


def _streamable(mode: int) -> bool:
    return stat.S_ISFIFO(mode) or stat.S_ISCHR(mode)


def _refuse(path: Path | str, mode: int) -> InputFileError:
    return InputFileError(path, InputProblem.NOT_REGULAR,
                          f"is {describe_mode(mode)}, not a regular file", mode=mode)


def open_input(path: Path | str, *, streams: bool = False, follow_symlinks: bool = True,
               buffering: int = -1) -> BinaryIO:
    """Open ``path`` for reading in binary.

    Only a regular file, or with ``streams`` also a FIFO or a character device (the open then
    waits for a FIFO's writer). Anything else is refused before it is opened. With
    ``follow_symlinks=False`` a symbolic link is refused too (``O_NOFOLLOW``).

    Raises:
        InputFileError: missing, not a regular file (or stream), cannot be opened.
    """
    try:
        st = os.stat(path, follow_symlinks=follow_symlinks)
    except (OSError, ValueError) as exc:
        if isinstance(exc, ValueError):  # a NUL byte in the name
            raise InputFileError(path, InputProblem.MISSING, "no such file") from None
        raise InputFileError.from_os_error(path, exc) from None
    allowed = stat.S_ISREG(st.st_mode) or (streams and _streamable(st.st_mode))
    if not allowed:
        raise _refuse(path, st.st_mode)
    flags = os.O_RDONLY | os.O_CLOEXEC | os.O_NOCTTY
    if not follow_symlinks:
        flags |= os.O_NOFOLLOW
    if stat.S_ISREG(st.st_mode):
        flags |= os.O_NONBLOCK  # swapped for a FIFO since the stat: do not wait for a writer
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        if exc.errno == errno.ELOOP and not follow_symlinks:
            raise _refuse(path, stat.S_IFLNK) from None
        raise InputFileError.from_os_error(path, exc) from None
    try:
        opened = os.fstat(fd)
        if not (stat.S_ISREG(opened.st_mode) or (streams and _streamable(opened.st_mode))):
            raise _refuse(path, opened.st_mode)
        if flags & os.O_NONBLOCK:
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb", buffering=buffering)
    except BaseException:
        os.close(fd)
        raise


def read_input(path: Path | str, limit: int, what: str, *, follow_symlinks: bool = True,
               check: Callable[[os.stat_result], None] | None = None) -> bytes:
    """The whole content of the regular file ``path``, at most ``limit`` bytes.

    ``what`` names the kind in the refusal (``"a DBC file"`` gives ``too large for a DBC file
    (over 1 MiB)``). ``check`` is called with the opened file's ``fstat`` before anything is
    read (what it raises propagates: a trust check on the very file that is read).

    Raises:
        InputFileError: as :func:`open_input` (streams never allowed), or larger than
            ``limit`` (by its size, or by what a read returned), or a read error.
    """
    with open_input(path, follow_symlinks=follow_symlinks) as fh:
        too_large = InputFileError(path, InputProblem.TOO_LARGE,
                                   f"too large for {what} (over {_mib(limit)})")
        try:
            st = os.fstat(fh.fileno())
            if check is not None:
                check(st)
            if st.st_size > limit:
                raise too_large
            data = fh.read(limit + 1)
        except OSError as exc:
            raise InputFileError.from_os_error(path, exc) from None
    if len(data) > limit:
        raise too_large
    return data


def skip_rest_of_line(stream: io.BufferedReader) -> None:
    """Read past the next newline (or to the end) in bounded chunks: the rest of an over-long
    line, which may be gigabytes without a newline. Raises what reading raises."""
    while True:
        chunk = stream.peek(_SKIP_CHUNK)
        if not chunk:
            return
        end = chunk.find(b"\n", 0, _SKIP_CHUNK)
        if end >= 0:
            stream.read(end + 1)
            return
        stream.read(min(len(chunk), _SKIP_CHUNK))
