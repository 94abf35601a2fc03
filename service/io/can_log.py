"""Reading and writing CAN logs in every format python-can knows, robustly.

:func:`read_log` streams the messages of a ``.log`` (``candump -L``), ``.asc``, ``.trc``,
``.csv``, ``.blf`` or ``.mf4`` file, the text formats and ``.blf`` also gzip-compressed
(``bus0.log.gz``). Every message is parsed by python-can's own reader class for the format;
this module only feeds it and survives its failures:

* Text formats are read in binary, one line at a time with a length limit (memory stays bounded
  whatever the file holds), and each line is decoded as UTF-8 before the python-can reader sees
  it. A line that is not UTF-8, is longer than :data:`MAX_LINE_BYTES`, or makes the python-can
  reader raise is reported as a :class:`LogProblem` (``PATH:line 17: reason``) and skipped;
  reading resumes with the reader's state (ASC number base, TRC start time and columns) intact.
  Lines python-can itself ignores on purpose (ASC events and comments, TRC bus-info lines) are
  not problems.
* A text file whose first 20 non-empty lines are all unreadable, with no message among them (a
  binary file, a JSON file, a file of NUL bytes) raises :class:`LogFormatError` (the problems
  among those lines are not reported separately); so does a line over the length limit before
  anything readable, without scanning the rest of it. An empty file is a log of no messages.
* Binary formats cannot resume after damage: the messages before it are yielded, the damage is
  reported as a problem, then :class:`LogFormatError` is raised. A BLF file shorter than its
  header says (python-can stops silently at the cut) and a truncated or corrupt gzip stream are
  treated the same way. BLF objects are checked before python-can's reader sees them
  (:mod:`service.io.blf_objects`: sizes, inflation, objects spanning containers); an object
  it skips is a problem, and reading goes on.
* Every file is opened by :func:`service.io.input_file.open_input`: a regular file, or a FIFO
  or character device streaming a log; never a directory, socket or block device.
* A candump error frame (``CAN_ERR_FLAG`` in the ID) is the frame the daemon's SocketCAN
  socket delivers: class bits and details kept (python-can's reader keeps neither).

:class:`IdFilter` and :class:`ChannelFilter` let through only what the daemon's kernel filter
and its one interface would; what they leave out is counted.

Timestamps are python-can's: ``.asc`` ones are relative to the trigger block (python-can's
``relative_timestamp=True`` default), every other format's are absolute.

:func:`open_log_writer` returns python-can's writer for a path's suffix (``.log`` files name
``can0`` for messages without a channel, so ``canplayer`` can replay them).
"""

from __future__ import annotations

import contextlib
import gc
import gzip
import io
import logging
import os
import struct
import sys
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any, BinaryIO, Final, TextIO, cast

import can
import can.io.mf4
from can.io.asc import ASCReader, ASCWriter
from can.io.blf import BLFParseError, BLFReader
from can.io.canutils import CanutilsLogReader, CanutilsLogWriter
from can.io.csv import CSVReader, CSVWriter
from can.io.generic import MessageWriter, TextIOMessageReader, TextIOMessageWriter
from can.io.mf4 import MF4Reader
from can.io.trc import TRCReader, TRCWriter

from service.errors import InputDataError, OutputError, UsageError
from service.io.blf_objects import BlfDamage, BlfObjects, NotBlf, RefusedObject
from service.io.input_file import (
    MAX_LINE_BYTES,
    InputFileError,
    open_input,
    skip_rest_of_line,
)

__all__ = [
    "MAX_LINE_BYTES",
    "NO_CHANNEL",
    "READ_SUFFIXES",
    "ChannelFilter",
    "IdFilter",
    "LogFormatError",
    "LogProblem",
    "LogWriteError",
    "channel_name",
    "open_log_writer",
    "read_log",
]

READ_SUFFIXES: Final[tuple[str, ...]] = (".log", ".asc", ".blf", ".trc", ".csv", ".mf4")
"""Suffixes :func:`read_log` reads (python-can's readers minus ``.db``); all but ``.mf4`` also
with ``.gz`` appended."""


_PROBATION_LINES: Final = 20
"""This many unreadable non-empty lines before any message: the file is not a log at all."""

_QUOTE_CHARS: Final = 60
_BUFFER_BYTES: Final = 1 << 16

_MF4_EXTRA: Final = "reading .mf4 needs the optional extra: pip install 'roadfriction[mf4]'"

_TEXT_READERS: Final[dict[str, tuple[type[TextIOMessageReader], str]]] = {
    ".log": (CanutilsLogReader, "candump"),
    ".asc": (ASCReader, "ASC"),
    ".trc": (TRCReader, "TRC"),
    ".csv": (CSVReader, "CSV"),
}
_TEXT_WRITERS: Final[dict[str, type[TextIOMessageWriter]]] = {
    ".log": CanutilsLogWriter,
    ".asc": ASCWriter,
    ".trc": TRCWriter,
    ".csv": CSVWriter,
}
_GZIP_READ: Final = (".log", ".asc", ".trc", ".csv", ".blf")
_SUPPORTED_READ: Final = (
    ", ".join(READ_SUFFIXES) + "; gzip-compressed: " + ", ".join(s + ".gz" for s in _GZIP_READ)
)
_SUPPORTED_WRITE: Final = (
    ", ".join(READ_SUFFIXES) + "; gzip-compressed: " + ", ".join(s + ".gz" for s in _TEXT_WRITERS)
)

_log = logging.getLogger(__name__)


class IdFilter:
    """Reads only the frames of these IDs (and every error frame), like the kernel's CAN
    filter in front of the daemon: ``replay`` sees exactly what the daemon would.

    For candump ``.log`` files the test runs on the raw line, before python-can parses it (most
    of a full bus is skipped unparsed), by python-can's own rules for the ID text, so that it
    drops exactly the lines python-can would read as unmapped frames; for the other formats
    after parsing. The first message
    of a file always passes (it anchors the output cycle of ``replay``; with a
    :class:`ChannelFilter`, the first message on its channel). ``skipped`` counts
    the frames left out and ``last_t`` is the latest timestamp among them.
    """

    __slots__ = ("_last_line", "_last_t", "decisions", "ids", "skipped", "tokens")

    def __init__(self, ids: Iterable[tuple[int, bool]]) -> None:
        self.ids = frozenset(ids)
        tokens: set[str] = set()
        for can_id, extended in self.ids:
            text = f"{can_id:08X}" if extended else f"{can_id:03X}"
            tokens.update((text, text.lower()))
        self.tokens = frozenset(tokens)
        """The usual spellings of the mapped IDs (candump's): a line with one passes at once."""
        self.decisions: dict[str, bool] = {}
        """Per ID text of a candump line: does it pass (see ``_FilteredLines``)."""
        self.skipped = 0
        self._last_t: float | None = None
        self._last_line: str | None = None

    def skip_message(self, msg: can.Message) -> None:
        """Count a parsed frame left out."""
        self.skipped += 1
        t = msg.timestamp
        if self._last_t is None or t > self._last_t:
            self._last_t = t

    @property
    def last_t(self) -> float | None:
        """Latest timestamp of a frame left out (``None`` if none was)."""
        line = self._last_line
        if line is not None:  # parsed only once, at the end
            self._last_line = None
            try:
                t = float(line[line.index("(") + 1 : line.index(")")])
            except ValueError:
                t = None
            if t is not None and (self._last_t is None or t > self._last_t):
                self._last_t = t
        return self._last_t


NO_CHANNEL: Final = "(none)"
"""How :func:`channel_name` names the channel of a frame that has none."""


def channel_name(channel: object) -> str:
    """python-can's ``Message.channel`` as text: ``can0`` stays ``can0``, ``1`` (an ``.asc``,
    ``.blf``, ``.trc``, ``.mf4`` or all-digit candump channel) becomes ``"1"``, ``None`` becomes
    :data:`NO_CHANNEL`. All-digit text is read as a number (``01`` is ``1``), as python-can reads
    an all-digit candump interface name."""
    if channel is None:
        return NO_CHANNEL
    text = channel if isinstance(channel, str) else str(channel)
    if text.isdigit():
        return str(int(text))
    return text


class ChannelFilter:
    """Reads only the frames of one channel, as the daemon's socket, bound to one interface,
    sees only that bus.

    A frame passes when :func:`channel_name` of its python-can ``channel`` equals ``channel``:
    the interface name of a candump ``.log`` (``can0``); for ``.asc`` and ``.blf`` python-can's
    number, counted from 0 (the file's channel 1 is ``0``); for ``.trc`` and ``.mf4`` the
    file's bus number as it stands. A frame without a channel (python-can's ``.csv`` format has
    no channel column) passes too — nothing says it is from another bus — and is counted in
    ``unnamed``. ``skipped`` counts the frames left out, per channel name; ``passed`` the frames
    handed on (to the :class:`IdFilter`, if any; candump lines it skips unparsed are not among
    them, so use it to tell whether the channel was seen at all).

    Used together with an :class:`IdFilter`, this filter applies first: the frame that always
    passes is the file's first frame *on this channel*, so the output grid is anchored where
    the daemon on that interface would anchor it. Candump lines of other channels are skipped
    unparsed when an :class:`IdFilter` is used too (as lines of unmapped IDs are).
    """

    __slots__ = ("channel", "passed", "skipped", "unnamed")

    def __init__(self, channel: str) -> None:
        self.channel = channel_name(channel)
        self.passed = 0
        self.unnamed = 0
        self.skipped: dict[str, int] = {}

    def skip(self, name: str) -> None:
        """Count a frame of channel ``name`` left out."""
        self.skipped[name] = self.skipped.get(name, 0) + 1

    @property
    def skipped_total(self) -> int:
        """Frames left out, all channels together."""
        return sum(self.skipped.values())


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


# --------------------------------------------------------------------------------------------
# public API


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
    suffix, gz = _split_suffix(PurePath(path))
    if suffix not in READ_SUFFIXES:
        raise LogFormatError(f"{name}: {_unknown(suffix, gz)} (supported: {_SUPPORTED_READ})")
    if gz and suffix not in _GZIP_READ:
        raise LogFormatError(
            f"{name}: gzip-compressed {suffix} is not supported (decompress it first; "
            f"supported: {_SUPPORTED_READ})"
        )
    if suffix == ".mf4" and not _have_asammdf():
        raise UsageError(_MF4_EXTRA)
    try:  # a FIFO or a character device is a stream of log lines (a live recording)
        raw = open_input(path, streams=True, buffering=_BUFFER_BYTES)
    except InputFileError as exc:
        raise InputDataError(str(exc)) from None
    report = on_problem if on_problem is not None else _warn
    stream: BinaryIO = raw
    counted = _Counted(raw)
    file_bytes: Callable[[], int] = counted.total
    if gz:
        gzip_file = gzip.GzipFile(fileobj=cast("BinaryIO", counted), mode="rb")
        stream = cast("BinaryIO", io.BufferedReader(_GzipRaw(gzip_file, raw), _BUFFER_BYTES))
    messages: Iterator[can.Message]
    if suffix in _TEXT_READERS:
        reader_cls, fmt = _TEXT_READERS[suffix]
        session = _TextSession(name, fmt, reader_cls, stream, gz, report)
        if id_filter is not None and reader_cls is CanutilsLogReader:
            session.id_filter = id_filter  # filtered on the raw line, after probation
            session.channel_filter = channel_filter
        messages = session.messages()
    elif suffix == ".blf":
        if not gz:
            stream = cast("BinaryIO", counted)
        messages = _read_blf(name, stream, report, gz, file_bytes)
    else:
        with raw:
            empty = os.fstat(raw.fileno()).st_size == 0
        messages = _read_mf4(name, report, empty)
    if channel_filter is not None:
        messages = _on_channel(messages, channel_filter)
    return messages if id_filter is None else _filtered(messages, id_filter)


def _on_channel(messages: Iterator[can.Message], flt: ChannelFilter) -> Iterator[can.Message]:
    want = flt.channel
    for msg in messages:
        channel = msg.channel
        if channel is None:
            flt.unnamed += 1
        elif channel != want:  # the common case (a str equal to ``want``) needs no conversion
            name = channel_name(channel)
            if name != want:
                flt.skip(name)
                continue
        flt.passed += 1  # before the yield: the raw-line filter reads it for the next line
        yield msg


def _filtered(messages: Iterator[can.Message], flt: IdFilter) -> Iterator[can.Message]:
    # The file's first message always passes, so that whoever anchors a time grid on the
    # first frame gets the same origin with and without the filter.
    ids = flt.ids
    for first in messages:
        yield first
        break
    for msg in messages:
        if msg.is_error_frame or (msg.arbitration_id, msg.is_extended_id) in ids:
            yield msg
        else:
            flt.skip_message(msg)


def open_log_writer(path: Path | str) -> MessageWriter:
    """Return python-can's writer for ``path``'s suffix (like ``can.Logger``), file created.

    ``.log`` files get the channel ``can0`` for messages that have none. ``.gz`` works for the
    text formats. The parent directory must exist. Close the writer with ``stop()`` (or use it
    as a context manager): BLF and MF4 files are only complete after that.

    :raises UsageError: unknown suffix, ``.blf.gz``/``.mf4.gz``, or ``.mf4`` without asammdf.
    :raises LogWriteError: the file cannot be created.
    """
    name = str(path)
    suffix, gz = _split_suffix(PurePath(path))
    if suffix not in READ_SUFFIXES:
        raise UsageError(f"{name}: {_unknown(suffix, gz)} (supported: {_SUPPORTED_WRITE})")
    if gz and suffix not in _TEXT_WRITERS:
        raise UsageError(
            f"{name}: python-can cannot write gzip-compressed {suffix} "
            f"(supported: {_SUPPORTED_WRITE})"
        )
    if suffix == ".mf4" and not _have_asammdf():
        raise UsageError(_MF4_EXTRA.replace("reading", "writing"))
    kwargs: dict[str, Any] = {"channel": "can0"} if suffix == ".log" else {}
    try:
        if not gz:
            return can.Logger(path, **kwargs)
        text = gzip.open(path, "wt", encoding="utf-8")  # noqa: SIM115 - the writer owns it
        try:
            return _TEXT_WRITERS[suffix](text, **kwargs)
        except BaseException:
            text.close()
            raise
    except OSError as exc:
        raise LogWriteError(f"{name}: cannot create ({exc.strerror or exc})") from None


# --------------------------------------------------------------------------------------------
# helpers shared by all formats


def _split_suffix(path: PurePath) -> tuple[str, bool]:
    """(format suffix, gzip-compressed?) — ``bus0.log.gz`` gives ``(".log", True)``."""
    suffix = path.suffix.lower()
    if suffix == ".gz":
        return PurePath(path.stem).suffix.lower(), True
    return suffix, False


def _unknown(suffix: str, gz: bool) -> str:
    label = suffix + (".gz" if gz else "")
    if not label:
        return "no file suffix to tell the CAN log format by"
    return f"unknown CAN log format '{label}'"


def _have_asammdf() -> bool:
    """python-can imported asammdf (its MF4 reader and writer need it)."""
    return getattr(can.io.mf4, "asammdf", None) is not None


def _warn(problem: LogProblem) -> None:
    _log.warning("%s", problem)


def _quote(text: str) -> str:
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


def _quote_bytes(raw: bytes) -> str:
    """Like :func:`_quote`, undecodable bytes shown as ``\\xNN``."""
    return _quote(raw[: _QUOTE_CHARS + 2].decode("utf-8", "backslashreplace"))


def _describe(exc: BaseException) -> str:
    """``ValueError: invalid literal ...``, one line, at most about 100 characters."""
    kind = type(exc).__name__
    if kind == "error":  # struct.error, zlib.error
        kind = f"{type(exc).__module__}.error"
    text = " ".join(str(exc).split())
    if len(text) > 100:
        text = text[:97] + "..."
    return f"{kind}: {text}" if text else kind


class _Escape(Exception):
    """Carries an exception raised by our line source through python-can's reader untouched.

    The readers catch only specific exceptions (ValueError, IndexError, StopIteration) around
    their own parsing; wrapping keeps them from mistaking ours for a bad line.
    """

    def __init__(self, inner: BaseException) -> None:
        super().__init__(str(inner))
        self.inner = inner


class _Counted:
    """A file read through ``read``, counting the bytes (what a ``.blf.gz`` holds on disk,
    for the BLF inflation bound)."""

    __slots__ = ("_file", "_total")

    def __init__(self, file: BinaryIO) -> None:
        self._file = file
        self._total = 0

    def read(self, size: int = -1) -> bytes:
        data = self._file.read(size)
        self._total += len(data)
        return data

    def total(self) -> int:
        """Bytes read so far."""
        return self._total

    def close(self) -> None:
        self._file.close()


class _GzipRaw(io.RawIOBase):
    """Raw stream over a GzipFile using ``read1``: a corrupt or truncated gzip stream raises
    only after every byte before the damage was delivered (``GzipFile.read`` loses its buffer)."""

    def __init__(self, gzip_file: gzip.GzipFile, raw: BinaryIO) -> None:
        super().__init__()
        self._gzip = gzip_file
        self._raw = raw

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        data = self._gzip.read1(len(buffer))
        size = len(data)
        buffer[:size] = data
        return size

    def close(self) -> None:
        try:
            self._gzip.close()
        finally:
            self._raw.close()
            super().close()


def _stream_reason(exc: BaseException, gz: bool) -> str:
    if gz and isinstance(exc, gzip.BadGzipFile) and str(exc).startswith("Not a gzipped file"):
        return "not gzip-compressed data"
    if gz and isinstance(exc, EOFError):
        return "compressed data ends early (gzip stream truncated)"
    if gz and isinstance(exc, (gzip.BadGzipFile, zlib.error)):
        return f"corrupt gzip data ({_describe(exc)})"
    return f"read error ({_describe(exc)})"


# --------------------------------------------------------------------------------------------
# text formats


def _no_header() -> None:
    """Stands in for a reader's ``_extract_header`` when it resumes after a bad line."""
    return None


class _Lines:
    """The file handed to a python-can text reader: decoded lines, counted, bad ones skipped.

    Kept minimal: one bounded ``readline``, one length test, one decode per line.
    """

    __slots__ = ("_readline", "_session", "line", "lineno")

    def __init__(self, readline: Callable[[int], bytes], session: _TextSession) -> None:
        self._readline = readline
        self._session = session
        self.lineno = 0
        self.line = ""

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        while True:
            try:
                raw = self._readline(MAX_LINE_BYTES)
            except Exception as exc:  # gzip damage, I/O error
                raise _Escape(self._session.stream_failed(exc)) from exc
            if not raw:
                raise StopIteration
            self.lineno += 1
            if len(raw) < MAX_LINE_BYTES or raw[-1] == 10:
                try:
                    self.line = line = raw.decode()
                    return line
                except UnicodeDecodeError:
                    self._session.source_problem(f"not UTF-8 text: {_quote_bytes(raw)}")
            else:
                self._session.overlong(raw)

    def close(self) -> None:
        """The readers close their file when done; the session owns the real one."""


class _ProbationLines(_Lines):
    """:class:`_Lines` until the first message: counts the non-empty lines, and reports a line
    with control characters itself (no text log has them; python-can's ASC and TRC readers
    would skip such a line silently, hiding that the file is binary)."""

    __slots__ = ()

    def __next__(self) -> str:
        while True:
            line = _Lines.__next__(self)
            if self.lineno == 1 and line.startswith("\ufeff"):
                self.line = line = line[1:]  # a byte-order mark is not part of the first line
            text = line.strip()
            if not text:
                return line
            if text.isprintable() or text.replace("\t", " ").isprintable():
                session = self._session
                session.nonempty += 1
                if session.asc:
                    session.check_asc(self.lineno, text)
                return line
            self._session.source_problem(f"binary data in a text line: {_quote(text)}")


_ODD_HEX: Final = "odd number of data digits (a line cut short?)"
"""python-can reads ``0B0#DC1CDC1`` as 4 bytes, the last one from a single digit (0x01)."""

CAN_ERR_FLAG: Final = 0x20000000
"""``linux/can.h``: the ID of an error frame has this bit (candump prints it: ``20000040#…``)."""
CAN_ERR_MASK: Final = 0x1FFFFFFF
CAN_EFF_FLAG: Final = 0x80000000
CAN_SFF_MASK: Final = 0x7FF
_MAX_DECISIONS: Final = 1 << 16
"""ID spellings whose verdict the raw-line filter remembers (a bus has a few hundred IDs)."""


class _FilteredLines(_Lines):
    """:class:`_Lines` that drops candump lines python-can would read as a frame of an ID
    outside the session's :class:`IdFilter`, before python-can parses them, and, with a
    :class:`ChannelFilter`, lines of other channels.

    Dropped is only what python-can itself would read so: the line splits into the fields its
    reader unpacks (``(time) channel id#data [R|T]``, any blanks), and ``int(id, 16)`` with
    ``len(id) > 3`` as "extended" (python-can's rules) names an unmapped data frame; ``B0``,
    ``0b0``, ``0B0``, ``000000B0`` (extended), ``800000B0`` are each judged as python-can reads
    them. Every error frame (``CAN_ERR_FLAG`` in the ID), every line whose ID python-can would
    not read, and every line of another shape passes, for python-can to parse or report.
    The canonical spelling of a mapped ID (``0B0``, ``0b0``) passes without splitting the line.
    """

    __slots__ = ()

    def __next__(self) -> str:
        session = self._session
        flt = session.id_filter
        assert flt is not None
        cflt = session.channel_filter
        tokens = flt.tokens
        decisions = flt.decisions
        ids = flt.ids
        while True:
            line = _Lines.__next__(self)
            h = line.find("#")
            if h <= 0:
                return line
            s = line.rfind(" ", 0, h)
            can_id = line[s + 1 : h]
            if cflt is None and can_id in tokens:
                return line  # a mapped ID's usual spelling: passing is always safe
            head = line[:h]
            # "(time) channel id#…" with two single spaces and no other blank (a tab, a
            # Unicode space: not printable) before the first '#': python-can's second field
            # and ID text are exactly these
            plain = (head.count(" ") == 2 and head[0] != " " and line[s - 1] != " "
                     and head.isprintable())
            if cflt is None and plain and decisions.get(can_id) is False:
                flt.skipped += 1  # the common case of a full bus: an unmapped ID again
                flt._last_line = line
                continue
            if plain:
                channel = line[head.find(" ") + 1 : s]
                hashes = "#"
            else:
                fields = line.split()  # as python-can splits it, then its shape check
                count = len(fields)
                if count != 3 and not (count == 4 and line.rstrip()[-2:].lower() in (" r",
                                                                                      " t")):
                    return line  # python-can fails on it: let it report the line
                channel = fields[1]
                can_id, hashes, _ = fields[2].partition("#")
            if cflt is not None:
                if channel != cflt.channel:
                    channel = channel_name(channel)
                    if channel != cflt.channel:
                        cflt.skip(channel)
                        continue
                if not cflt.passed:
                    return line  # the channel's first frame anchors the output grid
            keep = decisions.get(can_id)
            if keep is None:
                keep = _keeps(can_id, hashes, ids)
                if len(decisions) < _MAX_DECISIONS:
                    decisions[can_id] = keep
            if keep:
                return line
            flt.skipped += 1
            flt._last_line = line


def _keeps(can_id: str, hashes: str, ids: frozenset[tuple[int, bool]]) -> bool:
    """Whether python-can would read the ID text ``can_id`` of a candump frame as an error
    frame or a mapped ID, or fail on it (then it must see the line to report it)."""
    if not hashes:
        return True  # no '#': python-can fails on the line
    try:
        value = int(can_id, 16)  # exactly python-can's conversion (0x, _, Unicode digits...)
    except ValueError:
        return True
    return bool(value & CAN_ERR_FLAG) or (value & CAN_ERR_MASK, len(can_id) > 3) in ids


def _with_error_class(message: can.Message, line: str) -> can.Message:
    """A candump frame whose ID has ``CAN_ERR_FLAG`` as the daemon's socket delivers it: an
    error frame whose ``arbitration_id`` holds the error class bits (bus-off 0x40, controller
    0x04, ...) and whose data holds the details (``data[1]``: error-passive, warning), masked
    as python-can's SocketCAN interface masks the kernel's ``can_id``.

    python-can's candump reader makes an error frame only when the bus-error bit 0x80 is set,
    and then drops the class, the data and the channel; any other error frame (a bus-off
    ``20000040#…``, an error-passive ``20000004#0010…``) it reads as an extended data frame of
    ID 0x40 or 0x04. The line is read again by python-can with the flag cleared (so that data,
    direction and channel are parsed by its rules), and the error frame built from that.
    ``20000080#`` without data is what python-can's own writer makes of *every* error frame
    (candump writes 8 data bytes): its class is unknown, so it stays an error frame without
    details, as in the formats that keep no class (ASC, BLF). ``message`` is returned as it is
    when the line is not an error frame."""
    fields = line.split()
    can_id, _, rest = fields[2].partition("#")
    value = int(can_id, 16)
    if not value & CAN_ERR_FLAG:
        return message
    if message.is_error_frame:
        fields[2] = f"{value & CAN_ERR_MASK:08X}#{rest}"
        message = next(iter(CanutilsLogReader(io.StringIO(" ".join(fields)))))
        if not rest:
            value = 0  # python-can's writer: no class, no details
    extended = bool(value & CAN_EFF_FLAG)
    return can.Message(
        timestamp=message.timestamp,
        arbitration_id=value & (CAN_ERR_MASK if extended else CAN_SFF_MASK),
        is_extended_id=extended,
        is_error_frame=True,
        is_rx=message.is_rx,
        dlc=message.dlc,
        data=message.data,
        channel=message.channel,
    )


class _AfterDummy:
    """Gives python-can's CSVReader a throw-away line for the header it skips, then the lines."""

    __slots__ = ("_lines", "_pending")

    def __init__(self, lines: _Lines) -> None:
        self._lines = lines
        self._pending = True

    def __iter__(self) -> _AfterDummy | _Lines:
        return self if self._pending else self._lines

    def __next__(self) -> str:
        if self._pending:
            self._pending = False
            return ""
        return next(self._lines)

    def close(self) -> None:
        """Nothing to close: the session owns the file."""


class _TextSession:
    """One pass of a python-can text reader over a file, with problem reporting and resuming."""

    def __init__(
        self,
        name: str,
        fmt: str,
        reader_cls: type[TextIOMessageReader],
        stream: BinaryIO,
        gz: bool,
        report: ProblemHandler,
    ) -> None:
        self.name = name
        self.fmt = fmt
        self.a_fmt = ("an " if fmt[0] in "AEIOU" else "a ") + fmt
        self.stream = stream
        self.gz = gz
        self.report = report
        self.id_filter: IdFilter | None = None
        self.channel_filter: ChannelFilter | None = None  # raw-line part; only with id_filter
        self.lines: _Lines = _ProbationLines(stream.readline, self)
        self.reader = reader_cls(cast("TextIO", self.lines))
        self.probation = True
        self.nonempty = 0
        self.held: list[LogProblem] = []  # problems seen during probation
        self.header_done = not isinstance(self.reader, TRCReader)
        self.asc = isinstance(self.reader, ASCReader)
        self.first_text: tuple[int, str] | None = None  # (line, text) of the first non-empty
        if isinstance(self.reader, TRCReader):
            self._watch_trc_header(self.reader)
        if isinstance(self.reader, CSVReader):
            # The real first line (normally the header) goes through the parser like any other:
            # a header is ignored when it fails to parse, and a non-UTF-8 one is reported.
            self.reader.file = cast("TextIO", _AfterDummy(self.lines))

    # -- driving the reader

    def messages(self) -> Iterator[can.Message]:
        """The reader's messages; bad lines reported, the reader restarted after each."""
        candump = isinstance(self.reader, CanutilsLogReader)
        lines = self.lines
        try:
            generator = iter(self.reader)
            while self.probation:
                try:
                    message = next(generator)
                    if candump and (message.is_extended_id or message.is_error_frame):
                        message = _with_error_class(message, self.lines.line)
                    if candump and message.dlc != len(message.data) and not (
                            message.is_remote_frame):
                        raise ValueError(_ODD_HEX)
                except StopIteration:
                    self._eof_in_probation()
                    return
                except _Escape as escape:
                    raise escape.inner from None
                except Exception as exc:
                    self._reader_failed(exc)
                    generator = self._resume()
                    continue
                self._end_probation()
                yield message
            while True:
                try:
                    for message in generator:
                        if candump:
                            if message.is_extended_id or message.is_error_frame:
                                message = _with_error_class(message, lines.line)
                            if message.dlc != len(message.data) and not (
                                    message.is_remote_frame):
                                raise ValueError(_ODD_HEX)  # reported, skipped: a bad line
                        yield message
                    return
                except _Escape as escape:
                    raise escape.inner from None
                except Exception as exc:
                    self._reader_failed(exc)
                    generator = self._resume()
        finally:
            self.stream.close()

    def _resume(self) -> Iterator[can.Message]:
        """A new generator of the same reader, its header state kept."""
        reader = self.reader
        if isinstance(reader, CSVReader):
            reader.file = cast("TextIO", _AfterDummy(self.lines))
        elif hasattr(reader, "_extract_header"):
            reader._extract_header = _no_header
        return iter(reader)

    def _watch_trc_header(self, reader: TRCReader) -> None:
        """Note when TRCReader's header parsing completes; make its silent skips reported.

        TRCReader swallows an IndexError on a short line (logging a warning); turned into a
        ValueError it reaches :meth:`_reader_failed` like every other bad line.
        """
        extract = reader._extract_header

        def extract_and_watch() -> str | None:
            first_line = extract()
            parse = reader._parse_cols

            def parse_strict(cols: tuple[str, ...]) -> can.Message | None:
                try:
                    return parse(cols)
                except IndexError as exc:
                    raise ValueError(f"too few fields ({exc})") from exc

            reader._parse_cols = parse_strict
            self.header_done = True
            if not first_line or first_line.startswith(";"):
                return None  # the file holds nothing but its header
            return first_line

        reader._extract_header = extract_and_watch  # type: ignore[method-assign,assignment]

    # -- problems

    def _reader_failed(self, exc: Exception) -> None:
        """The python-can reader raised on the current line: report it (or fail)."""
        lines = self.lines
        line = lines.line
        if not self.header_done:
            raise LogFormatError(
                f"{self.name}: not {self.a_fmt} log (bad header at line {lines.lineno}: "
                f"{_quote(line)} ({_describe(exc)}))"
            )
        if not line.strip():
            return  # CSVReader does not skip blank lines; every other reader does
        if lines.lineno == 1 and isinstance(self.reader, CSVReader):
            if self.probation:
                self.nonempty -= 1  # the CSV header line: neither readable data nor garbage
            return
        self._problem(
            LogProblem(
                self.name,
                f"line {lines.lineno}",
                f"unparseable {self.fmt} line: {_quote(line)} ({_describe(exc)})",
            )
        )

    def source_problem(self, reason: str) -> None:
        """A line the python-can reader never sees (not UTF-8, over-long)."""
        try:
            if self.probation:
                self.nonempty += 1
            self._problem(LogProblem(self.name, f"line {self.lines.lineno}", reason))
        except BaseException as exc:
            raise _Escape(exc) from exc

    def overlong(self, head: bytes) -> None:
        """A line longer than the limit: report it and skip to its end in chunks.

        Before any message, if nothing readable came first, the file is no log: stop at once
        rather than scan what may be gigabytes without a newline.
        """
        reason = f"line longer than {MAX_LINE_BYTES} bytes: {_quote_bytes(head)}"
        if self.probation and len(self.held) == self.nonempty:
            lineno = self.lines.lineno
            if self.held:
                first = self.held[0]
                detail = (
                    f"{len(self.held)} unreadable lines, then line {lineno} is longer than "
                    f"{MAX_LINE_BYTES} bytes; {first.location}: {first.reason}"
                )
            else:
                detail = (
                    f"line {lineno} is longer than {MAX_LINE_BYTES} bytes: {_quote_bytes(head)}"
                )
            raise _Escape(LogFormatError(f"{self.name}: not {self.a_fmt} log ({detail})"))
        try:
            skip_rest_of_line(cast("io.BufferedReader", self.stream))
        except Exception as exc:
            raise _Escape(self.stream_failed(exc)) from exc
        self.source_problem(reason)

    def stream_failed(self, exc: BaseException) -> BaseException:
        """Reading the file itself failed: report where, return the error to raise."""
        after = self.lines.lineno
        reason = _stream_reason(exc, self.gz)
        if self.probation and not self.held and self.nonempty == 0 and after == 0:
            return LogFormatError(f"{self.name}: not a readable {self.fmt} log: {reason}")
        problem = LogProblem(self.name, f"line {after + 1}", reason)
        try:
            self._flush()
            self.report(problem)
        except BaseException as callback_exc:
            return callback_exc
        return LogFormatError(f"{problem} (after {after} lines)")

    def _problem(self, problem: LogProblem) -> None:
        if not self.probation:
            self.report(problem)
            return
        self.held.append(problem)
        if len(self.held) < self.nonempty:
            self._end_probation()  # something readable came first: this is a log
        elif len(self.held) >= _PROBATION_LINES:
            raise LogFormatError(self._not_a_log(f"first {len(self.held)} lines unreadable"))

    def _not_a_log(self, summary: str) -> str:
        first = self.held[0]
        return f"{self.name}: not {self.a_fmt} log ({summary}; {first.location}: {first.reason})"

    def _end_probation(self) -> None:
        self.probation = False
        # Drop the per-line counting from here on (and filter raw lines, if asked to).
        self.lines.__class__ = _Lines if self.id_filter is None else _FilteredLines
        self._flush()

    def _flush(self) -> None:
        held, self.held = self.held, []
        for problem in held:
            self.report(problem)

    def _eof_in_probation(self) -> None:
        count = len(self.held)
        if count and count == self.nonempty:
            summary = (
                "its only line is unreadable" if count == 1 else f"all {count} lines unreadable"
            )
            raise LogFormatError(self._not_a_log(summary))
        if self.asc and self.nonempty > count and not self._asc_header_seen():
            raise LogFormatError(self._not_asc(
                "its only line" if self.nonempty == 1 else f"its {self.nonempty} lines"))
        self._end_probation()

    def _asc_header_seen(self) -> bool:
        reader = cast("ASCReader", self.reader)
        return reader.date is not None or reader.timestamps_format is not None

    def check_asc(self, lineno: int, text: str) -> None:
        """python-can's ASC reader skips every line it does not recognise, so any text file
        named ``.asc`` (a candump log, a CSV) would read as a log of no messages: before the
        first message, 20 lines without an ASC header (``date …``, ``base …``) make it none."""
        if self.first_text is None:
            self.first_text = (lineno, text)
        if self.nonempty > _PROBATION_LINES and not self._asc_header_seen():
            raise _Escape(LogFormatError(self._not_asc(f"the first {_PROBATION_LINES} lines")))

    def _not_asc(self, where: str) -> str:
        lineno, text = self.first_text or (0, "")
        return (f"{self.name}: not an ASC log (no 'date' or 'base' header line and no message "
                f"in {where}; line {lineno}: {_quote(text)})")


# --------------------------------------------------------------------------------------------
# binary formats


def _read_blf(
    name: str, stream: BinaryIO, report: ProblemHandler, gz: bool,
    file_bytes: Callable[[], int],
) -> Iterator[can.Message]:
    """python-can's BLFReader over :class:`~service.io.blf_objects.BlfObjects`: every size
    checked, inflation bounded, refused objects reported (``byte N``: where in the file, after
    gzip is undone for a ``.blf.gz``)."""
    where = " (uncompressed)" if gz else ""

    def refused(obj: RefusedObject) -> None:
        report(LogProblem(name, f"byte {obj.offset}{where}", obj.reason))

    source = BlfObjects(stream, file_bytes, refused)
    count = 0
    try:
        try:
            reader = BLFReader(cast("BinaryIO", source))
        except NotBlf as exc:
            raise LogFormatError(f"{name}: not a BLF log ({exc})") from None
        except struct.error:
            if source.pos == 0:
                return  # an empty file: no messages
            raise LogFormatError(f"{name}: not a BLF log (file too short)") from None
        except Exception as exc:
            raise LogFormatError(
                f"{name}: not a readable BLF log: {_stream_reason(exc, gz)}"
            ) from None
        try:
            for count, message in enumerate(reader, 1):  # noqa: B007 - count is used below
                yield message
        except Exception as exc:
            if isinstance(exc, BlfDamage):
                location, reason = exc.offset, exc.reason
            else:
                location = source.pos
                if isinstance(exc, struct.error):
                    reason = f"BLF object cut short ({_describe(exc)})"
                elif isinstance(exc, (BLFParseError, zlib.error)):
                    reason = f"unreadable BLF data ({_describe(exc)})"
                else:
                    reason = _stream_reason(exc, gz)
            problem = LogProblem(name, f"byte {location}{where}", reason)
            report(problem)
            raise LogFormatError(f"{problem} (after {count} messages)") from None
    finally:
        stream.close()


def _is_mdf_finaliser_noise(unraisable: Any) -> bool:
    qualname = getattr(unraisable.object, "__qualname__", "")
    return isinstance(qualname, str) and qualname.startswith("MDF") and "__del__" in qualname


@contextlib.contextmanager
def _quiet_mdf_finalisers() -> Iterator[None]:
    """asammdf's ``MDF4.__del__`` raises on an object whose ``__init__`` failed, which Python
    prints as a traceback on stderr; silence exactly that while opening a file."""
    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        if not _is_mdf_finaliser_noise(unraisable):
            previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous


def _read_mf4(name: str, report: ProblemHandler, empty: bool) -> Iterator[can.Message]:
    if empty:
        return
    failure = ""
    with _quiet_mdf_finalisers():
        try:
            reader = MF4Reader(name)
        except Exception as exc:
            failure = _describe(exc)
        if failure:
            gc.collect()  # finalise the half-built MDF object while the hook is in place
    if failure:
        raise LogFormatError(f"{name}: not an MF4 log ({failure})")
    count = 0
    try:
        for count, message in enumerate(reader, 1):  # noqa: B007 - count is used below
            yield message
    except Exception as exc:
        problem = LogProblem(
            name, f"message {count + 1}", f"unreadable MF4 data ({_describe(exc)})"
        )
        report(problem)
        raise LogFormatError(f"{problem} (after {count} messages)") from None
    finally:
        with contextlib.suppress(Exception):
            reader.stop()
