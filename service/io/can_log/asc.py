"""Vector ASC logs (``.asc``): python-can's :class:`~can.io.asc.ASCReader`, and a check that
the file is one at all."""

from __future__ import annotations

from typing import BinaryIO

from can.io.asc import ASCReader

from service.io.can_log.problems import LogFormatError, ProblemHandler, quote
from service.io.can_log.text import PROBATION_LINES, Escape, TextLogSession


class AscSession(TextLogSession):
    """An ASC log. python-can's reader skips every line it does not recognise, so any text
    file named ``.asc`` (a candump log, a CSV) would read as a log of no messages: before the
    first message, 20 lines without an ASC header (``date …``, ``base …``) make it none."""

    fmt = "ASC"
    reader_class = ASCReader
    resume_line = ""  # ends ASCReader's header step at once; its base and start time stay

    def __init__(self, name: str, stream: BinaryIO, gz: bool, report: ProblemHandler) -> None:
        super().__init__(name, stream, gz, report)
        self.first_text: tuple[int, str] | None = None  # (line, text) of the first non-empty

    def _header_seen(self) -> bool:
        reader = self.reader
        assert isinstance(reader, ASCReader)
        return reader.date is not None or reader.timestamps_format is not None

    def probation_line(self, lineno: int, text: str) -> None:
        if not text:
            return
        if self.first_text is None:
            self.first_text = (lineno, text)
        if self.nonempty > PROBATION_LINES and not self._header_seen():
            raise Escape(LogFormatError(self._not_asc(f"the first {PROBATION_LINES} lines")))

    def no_message_at_eof(self) -> None:
        if self.nonempty > len(self.held) and not self._header_seen():
            raise LogFormatError(self._not_asc(
                "its only line" if self.nonempty == 1 else f"its {self.nonempty} lines"))

    def _not_asc(self, where: str) -> str:
        lineno, text = self.first_text or (0, "")
        return (f"{self.name}: not an ASC log (no 'date' or 'base' header line and no message "
                f"in {where}; line {lineno}: {quote(text)})")
