""":func:`read_log`: the messages of a log file, by its suffix, through the format's module."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path, PurePath
from typing import BinaryIO, Final

import can

from service.errors import InputDataError, UsageError
from service.io.can_log.asc import AscSession
from service.io.can_log.blf import read_blf
from service.io.can_log.candump import CandumpSession
from service.io.can_log.csv import CsvSession
from service.io.can_log.filters import ChannelFilter, IdFilter, filtered, on_channel
from service.io.can_log.mf4 import MF4_EXTRA, have_asammdf, read_mf4
from service.io.can_log.problems import LogFormatError, ProblemHandler, warn
from service.io.can_log.source import (
    BUFFER_BYTES,
    Counted,
    gunzipped,
    split_suffix,
    unknown_format,
)
from service.io.can_log.text import TextLogSession
from service.io.can_log.trc import TrcSession
from service.io.input_file import InputFileError, open_input

READ_SUFFIXES: Final[tuple[str, ...]] = (".log", ".asc", ".blf", ".trc", ".csv", ".mf4")
"""Suffixes :func:`read_log` reads (python-can's readers minus ``.db``); all but ``.mf4`` also
with ``.gz`` appended."""

TEXT_SESSIONS: Final[dict[str, type[TextLogSession]]] = {
    ".log": CandumpSession,
    ".asc": AscSession,
    ".trc": TrcSession,
    ".csv": CsvSession,
}
GZIP_READ: Final = (".log", ".asc", ".trc", ".csv", ".blf")
SUPPORTED_READ: Final = (
    ", ".join(READ_SUFFIXES) + "; gzip-compressed: " + ", ".join(s + ".gz" for s in GZIP_READ)
)


def read_log(
    path: Path | str,
    on_problem: ProblemHandler | None = None,
    id_filter: IdFilter | None = None,
    channel_filter: ChannelFilter | None = None,
) -> Iterator[can.Message]:
    """Stream the CAN messages of a log file, format chosen by its suffix.

    Checks the suffix and opens the file at once; parsing happens while iterating. Each skipped
    line or damaged region is passed to ``on_problem`` (default: a ``logging`` warning), in file
    order and before the messages that follow it.

    :raises UsageError: ``.mf4`` without asammdf installed.
    :raises LogFormatError: a suffix that names no format read here (``README.md``: a file
        that is not a log, 65 like one whose content is not).
    :raises InputDataError: the file cannot be opened.
    :raises LogFormatError: (while iterating) not a log of its format, or damaged binary data.

    With ``id_filter``, only its IDs and error frames are yielded (see :class:`IdFilter`);
    with ``channel_filter``, only the frames of its channel (see :class:`ChannelFilter`, applied
    before the ID filter).
    """
    name = str(path)
    suffix, gz = split_suffix(PurePath(path))
    if suffix not in READ_SUFFIXES:
        raise LogFormatError(
            f"{name}: {unknown_format(suffix, gz)} (supported: {SUPPORTED_READ})")
    if gz and suffix not in GZIP_READ:
        raise LogFormatError(
            f"{name}: gzip-compressed {suffix} is not supported (decompress it first; "
            f"supported: {SUPPORTED_READ})"
        )
    if suffix == ".mf4" and not have_asammdf():
        raise UsageError(MF4_EXTRA)
    try:  # a FIFO or a character device is a stream of log lines (a live recording)
        raw = open_input(path, streams=True, buffering=BUFFER_BYTES)
    except InputFileError as exc:
        raise InputDataError(str(exc)) from None
    report = on_problem if on_problem is not None else warn
    stream: BinaryIO = raw
    counted = Counted(raw)
    file_bytes: Callable[[], int] = counted.total
    if gz:
        stream = gunzipped(counted, raw)
    messages: Iterator[can.Message]
    session_class = TEXT_SESSIONS.get(suffix)
    if session_class is CandumpSession:
        # filtered on the raw line, after probation
        messages = CandumpSession(name, stream, gz, report, id_filter, channel_filter).messages()
    elif session_class is not None:
        messages = session_class(name, stream, gz, report).messages()
    elif suffix == ".blf":
        messages = read_blf(name, stream if gz else counted, report, gz,  # type: ignore[arg-type]
                            file_bytes)
    else:
        with raw:
            empty = os.fstat(raw.fileno()).st_size == 0
        messages = read_mf4(name, report, empty)
    if channel_filter is not None:
        messages = on_channel(messages, channel_filter)
    return messages if id_filter is None else filtered(messages, id_filter)
