"""PEAK TRC logs (``.trc``): python-can's :class:`~can.io.trc.TRCReader`, its header checked
and the short lines it skips silently reported."""

from __future__ import annotations

import io
import logging
from collections.abc import Iterator
from typing import BinaryIO, Final

import can
from can.io.trc import TRCReader

from service.io.can_log.problems import ProblemHandler, quote
from service.io.can_log.text import Escape, TextLogSession

TRC_LOGGER: Final = "can.io.trc"
"""python-can's TRC module logs here ..."""
SHORT_LINE: Final = "TRCReader: Failed to parse message '%s'"
"""... this warning, for a line with too few fields, which it then skips."""
_MAX_HEADER_LINES: Final = 1000


class _ShortLines(logging.Filter):
    """Turns python-can's warning about the session's current line into a reported problem
    (and keeps it off the log)."""

    def __init__(self, session: TrcSession) -> None:
        super().__init__()
        self.session = session

    def filter(self, record: logging.LogRecord) -> bool:
        if record.msg != SHORT_LINE or not isinstance(record.args, tuple) or not record.args:
            return True
        line = str(record.args[0])
        if not line or line.startswith(";"):
            # the resume line, a blank line python-can took as data, or the last header line
            # of a file that holds nothing else (its header step returns it as data)
            return False
        session = self.session
        if line != session.lines.line.strip():
            return True  # another reader's line
        try:
            session.problem(f"unparseable TRC line: {quote(session.lines.line)} "
                            "(too few fields)")
        except BaseException as exc:
            raise Escape(exc) from exc
        return False


class TrcSession(TextLogSession):
    """A TRC log. A failure before the first message is a bad header when python-can's reader
    fails on the header lines alone (the leading ``;`` lines, read again by a reader of their
    own): then the file is not a TRC log."""

    fmt = "TRC"
    reader_class = TRCReader
    resume_line = ""  # ends TRCReader's header step at once; version and columns stay

    def __init__(self, name: str, stream: BinaryIO, gz: bool, report: ProblemHandler) -> None:
        super().__init__(name, stream, gz, report)
        self.header: list[str] | None = []
        """The leading ``;`` lines (``None`` once more than can be a header)."""
        self.header_open = True
        self.header_checked = False
        self._short_lines = _ShortLines(self)

    def messages(self) -> Iterator[can.Message]:
        logger = logging.getLogger(TRC_LOGGER)
        logger.addFilter(self._short_lines)
        try:
            yield from super().messages()
        finally:
            logger.removeFilter(self._short_lines)

    def probation_line(self, lineno: int, text: str) -> None:
        header = self.header
        if not self.header_open or header is None:
            return
        if text.startswith(";"):
            if len(header) < _MAX_HEADER_LINES:
                header.append(text + "\n")
            else:
                self.header = None
        else:
            self.header_open = False  # python-can's header step stops at this line

    def header_failed(self, exc: Exception) -> bool:
        if not self.probation or self.header_checked or self.header is None:
            return False
        self.header_checked = True
        try:
            # a blank line ends the header, as the data line did in the file
            for _ in TRCReader(io.StringIO("".join(self.header) + "\n")):
                pass
        except Exception:
            return True
        return False
