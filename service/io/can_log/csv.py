"""python-can's CSV logs (``.csv``): :class:`~can.io.csv.CSVReader`."""

from __future__ import annotations

from can.io.csv import CSVReader

from service.io.can_log.text import TextLogSession


class CsvSession(TextLogSession):
    """A python-can CSV log. Its reader skips the first line unread; it is given a dummy line
    instead, so that the real first line (normally the header) goes through the parser like
    any other: a header is ignored when it fails to parse, and a non-UTF-8 one is reported."""

    fmt = "CSV"
    reader_class = CSVReader
    start_line = ""
    resume_line = ""

    def ignored_failure(self, lineno: int) -> bool:
        if lineno != 1:
            return False
        if self.probation:
            self.nonempty -= 1  # the header line: neither readable data nor garbage
        return True
