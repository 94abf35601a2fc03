""":func:`open_log_writer`: python-can's writer for a path's suffix, gzip for text formats."""

from __future__ import annotations

import gzip
from pathlib import Path, PurePath
from typing import Any, Final

import can
from can.io.asc import ASCWriter
from can.io.canutils import CanutilsLogWriter
from can.io.csv import CSVWriter
from can.io.generic import MessageWriter, TextIOMessageWriter
from can.io.trc import TRCWriter

from service.errors import UsageError
from service.io.can_log.mf4 import MF4_EXTRA, have_asammdf
from service.io.can_log.problems import LogWriteError
from service.io.can_log.reader import READ_SUFFIXES
from service.io.can_log.source import split_suffix, unknown_format

TEXT_WRITERS: Final[dict[str, type[TextIOMessageWriter]]] = {
    ".log": CanutilsLogWriter,
    ".asc": ASCWriter,
    ".trc": TRCWriter,
    ".csv": CSVWriter,
}
SUPPORTED_WRITE: Final = (
    ", ".join(READ_SUFFIXES) + "; gzip-compressed: " + ", ".join(s + ".gz" for s in TEXT_WRITERS)
)


def open_log_writer(path: Path | str) -> MessageWriter:
    """Return python-can's writer for ``path``'s suffix (like ``can.Logger``), file created.

    ``.log`` files get the channel ``can0`` for messages that have none. ``.gz`` works for the
    text formats. The parent directory must exist. Close the writer with ``stop()`` (or use it
    as a context manager): BLF and MF4 files are only complete after that.

    :raises UsageError: unknown suffix, ``.blf.gz``/``.mf4.gz``, or ``.mf4`` without asammdf.
    :raises LogWriteError: the file cannot be created.
    """
    name = str(path)
    suffix, gz = split_suffix(PurePath(path))
    if suffix not in READ_SUFFIXES:
        raise UsageError(f"{name}: {unknown_format(suffix, gz)} (supported: {SUPPORTED_WRITE})")
    if gz and suffix not in TEXT_WRITERS:
        raise UsageError(
            f"{name}: python-can cannot write gzip-compressed {suffix} "
            f"(supported: {SUPPORTED_WRITE})"
        )
    if suffix == ".mf4" and not have_asammdf():
        raise UsageError(MF4_EXTRA.replace("reading", "writing"))
    kwargs: dict[str, Any] = {"channel": "can0"} if suffix == ".log" else {}
    try:
        if not gz:
            return can.Logger(path, **kwargs)
        text = gzip.open(path, "wt", encoding="utf-8")  # noqa: SIM115 - the writer owns it
        try:
            return TEXT_WRITERS[suffix](text, **kwargs)
        except BaseException:
            text.close()
            raise
    except OSError as exc:
        raise LogWriteError(f"{name}: cannot create ({exc.strerror or exc})") from None
