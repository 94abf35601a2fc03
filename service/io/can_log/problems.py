"""What goes wrong in a log file: the problems reported and skipped, the errors raised, and
how an offending line or exception is quoted in a message."""

from __future__ import annotations

import gzip
import logging
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from service.errors import InputDataError, OutputError

_QUOTE_CHARS: Final = 60

_log = logging.getLogger("service.io.can_log")


class LogFormatError(InputDataError):
    """The file is not a log of the format its suffix names, or is damaged beyond resuming.

    The message is one line and starts with the file name.
    """


class LogWriteError(OutputError):
    """A log file could not be created (missing directory, no permission, ...)."""


@dataclass(frozen=True)
class LogProblem:
    """One skipped piece of a log file: which file, where in it, and why."""

    path: str
    """The file as the caller named it."""
    location: str
    """``line 17`` for text formats; ``byte 4096`` or ``message 12`` for binary ones."""
    reason: str
    """Short, one line; quotes at most about 60 characters of the offending line."""

    def __str__(self) -> str:
        return f"{self.path}:{self.location}: {self.reason}"


ProblemHandler = Callable[[LogProblem], None]


def warn(problem: LogProblem) -> None:
    """The default :data:`ProblemHandler`: a ``logging`` warning."""
    _log.warning("%s", problem)


def quote(text: str) -> str:
    """A line quoted for a message: control characters escaped, about 60 characters at most."""
    shown: list[str] = []
    width = 0
    for char in text.rstrip("\r\n"):
        piece = char if char.isprintable() else char.encode("unicode_escape").decode("ascii")
        width += len(piece)
        if width > _QUOTE_CHARS:
            return "'" + "".join(shown) + "'..."
        shown.append(piece)
    return "'" + "".join(shown) + "'"


def quote_bytes(raw: bytes) -> str:
    """Like :func:`quote`, undecodable bytes shown as ``\\xNN``."""
    return quote(raw[: _QUOTE_CHARS + 2].decode("utf-8", "backslashreplace"))


def describe(exc: BaseException) -> str:
    """``ValueError: invalid literal ...``, one line, at most about 100 characters."""
    kind = type(exc).__name__
    if kind == "error":  # struct.error, zlib.error
        kind = f"{type(exc).__module__}.error"
    text = " ".join(str(exc).split())
    if len(text) > 100:
        text = text[:97] + "..."
    return f"{kind}: {text}" if text else kind


def stream_reason(exc: BaseException, gz: bool) -> str:
    """Why reading the file itself failed (gzip damage named as such)."""
    if gz and isinstance(exc, gzip.BadGzipFile) and str(exc).startswith("Not a gzipped file"):
        return "not gzip-compressed data"
    if gz and isinstance(exc, EOFError):
        return "compressed data ends early (gzip stream truncated)"
    if gz and isinstance(exc, (gzip.BadGzipFile, zlib.error)):
        return f"corrupt gzip data ({describe(exc)})"
    return f"read error ({describe(exc)})"
