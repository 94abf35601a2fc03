"""The shared base of the text formats: python-can's reader fed one bounded, decoded line at
a time, its failures reported as located problems, and the reader resumed after each.

Only python-can's public reader API is used: a reader is constructed on a file-like object
(:class:`LineSource`, which is ours) and iterated. When its generator raises on a bad line,
the same reader is iterated again; what its ``__iter__`` reads first (a header, for ASC and
TRC; the header line CSV skips) is given the format's :attr:`TextLogSession.resume_line`, so
that the reader's state (ASC number base, TRC version and columns) is kept and no line of the
file is lost. ``tests/test_python_can_contract.py`` checks each reader still behaves so.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterator
from typing import BinaryIO, ClassVar, Final, TextIO, cast

import can
from can.io.generic import TextIOMessageReader

from service.io.can_log.problems import (
    LogFormatError,
    LogProblem,
    ProblemHandler,
    describe,
    quote,
    quote_bytes,
    stream_reason,
)
from service.io.input_file import MAX_LINE_BYTES, skip_rest_of_line

PROBATION_LINES: Final = 20
"""This many unreadable non-empty lines before any message: the file is not a log at all."""


class Escape(Exception):
    """Carries an exception raised by our line source through python-can's reader untouched.

    The readers catch only specific exceptions (ValueError, IndexError, StopIteration) around
    their own parsing; wrapping keeps them from mistaking ours for a bad line.
    """

    def __init__(self, inner: BaseException) -> None:
        super().__init__(str(inner))
        self.inner = inner


class LineSource:
    """The file handed to a python-can text reader: decoded lines, counted, bad ones skipped.

    Until the session's first message every non-empty line is counted and checked (the
    probation: is this a log at all?); after it, lines come from the session's steady line
    function (:meth:`read`, or a format's filter of raw lines). Kept minimal: one bounded
    ``readline``, one length test, one decode per line.
    """

    __slots__ = ("_next", "_phase", "_pushed", "_readline", "_session", "line", "lineno")

    def __init__(self, readline: Callable[[int], bytes], session: TextLogSession) -> None:
        self._readline = readline
        self._session = session
        self.lineno = 0
        """Lines read from the file so far (the current line's number)."""
        self.line = ""
        """The current line, as the reader got it."""
        self._phase: Callable[[], str] = self._probation_line
        self._next: Callable[[], str] = self._phase
        self._pushed: str | None = None

    def __iter__(self) -> LineSource:
        return self

    def __next__(self) -> str:
        return self._next()

    def close(self) -> None:
        """The readers close their file when done; the session owns the real one."""

    def push(self, line: str) -> None:
        """Give the reader ``line`` next, before the file's next line (not counted)."""
        self._pushed = line
        self._next = self._pushed_line

    def set_phase(self, phase: Callable[[], str]) -> None:
        """Take lines from ``phase`` from now on (after a pushed line, if one is pending)."""
        self._phase = phase
        if self._pushed is None:
            self._next = phase

    def _pushed_line(self) -> str:
        line = cast("str", self._pushed)
        self._pushed = None
        self._next = self._phase
        return line

    def read(self) -> str:
        """The file's next line that is UTF-8 and within the length limit (others reported)."""
        while True:
            try:
                raw = self._readline(MAX_LINE_BYTES)
            except Exception as exc:  # gzip damage, I/O error
                raise Escape(self._session.stream_failed(exc)) from exc
            if not raw:
                raise StopIteration
            self.lineno += 1
            if len(raw) < MAX_LINE_BYTES or raw[-1] == 10:
                try:
                    self.line = line = raw.decode()
                    return line
                except UnicodeDecodeError:
                    self._session.source_problem(f"not UTF-8 text: {quote_bytes(raw)}")
            else:
                self._session.overlong(raw)

    def _probation_line(self) -> str:
        """:meth:`read`, counting the non-empty lines and reporting a line with control
        characters itself (no text log has them; python-can's ASC and TRC readers would skip
        such a line silently, hiding that the file is binary)."""
        session = self._session
        while True:
            line = self.read()
            if self.lineno == 1 and line.startswith("\ufeff"):
                self.line = line = line[1:]  # a byte-order mark is not part of the first line
            text = line.strip()
            if text and not (text.isprintable() or text.replace("\t", " ").isprintable()):
                session.source_problem(f"binary data in a text line: {quote(text)}")
                continue
            if text:
                session.nonempty += 1
            session.probation_line(self.lineno, text)
            return line


class TextLogSession:
    """One pass of a python-can text reader over a file, with problem reporting and resuming.

    A format (one module each: ``candump``, ``asc``, ``trc``, ``csv``) sets the class
    attributes and overrides the hooks it needs.
    """

    fmt: ClassVar[str]
    """The format's name in messages (``candump``, ``ASC``)."""
    reader_class: ClassVar[type[TextIOMessageReader]]
    """python-can's reader of the format."""
    start_line: ClassVar[str | None] = None
    """Given to the reader before the file's first line (CSV: a dummy for the header it
    skips, so that the real first line is parsed and a bad one reported)."""
    resume_line: ClassVar[str | None] = None
    """Given to the reader when it is iterated again after a bad line: what its header step
    consumes and stops at, so that it keeps its state and loses no line of the file."""

    def __init__(self, name: str, stream: BinaryIO, gz: bool, report: ProblemHandler) -> None:
        self.name = name
        self.a_fmt = ("an " if self.fmt[0] in "AEIOU" else "a ") + self.fmt
        self.stream = stream
        self.gz = gz
        self.report = report
        self.lines = LineSource(stream.readline, self)
        self.reader = self.reader_class(cast("TextIO", self.lines))
        self.adapt: Callable[[can.Message], can.Message] | None = None
        """Applied to each message (may raise ValueError: a bad line)."""
        self.probation = True
        self.nonempty = 0
        self.held: list[LogProblem] = []  # problems seen during probation

    # -- hooks

    def probation_line(self, lineno: int, text: str) -> None:
        """Each line before the first message, stripped (``""`` for a blank one)."""

    def steady_line(self) -> Callable[[], str]:
        """Where lines come from after the first message."""
        return self.lines.read

    def header_failed(self, exc: Exception) -> bool:
        """Whether the reader's failure was its header (raise the error instead)."""
        return False

    def ignored_failure(self, lineno: int) -> bool:
        """A failure on this line that is no problem (CSV's header line)."""
        return False

    def no_message_at_eof(self) -> None:
        """The file ended before any message and not every line was unreadable."""

    # -- driving the reader

    def messages(self) -> Iterator[can.Message]:
        """The reader's messages; bad lines reported, the reader resumed after each."""
        adapt = self.adapt
        message: can.Message | None
        try:
            if self.start_line is not None:
                self.lines.push(self.start_line)
            generator = iter(self.reader)
            while True:
                try:
                    if self.probation:  # one message at a time until the first
                        message = next(generator, None)
                        if message is not None and adapt is not None:
                            message = adapt(message)
                    elif adapt is None:
                        yield from generator
                        return
                    else:
                        for message in generator:
                            yield adapt(message)  # a ValueError is a bad line: reported
                        return
                except Escape as escape:
                    raise escape.inner from None
                except Exception as exc:
                    self._reader_failed(exc)
                    generator = self._resume()
                    continue
                if message is None:
                    self._eof_in_probation()
                    return
                self._end_probation()
                yield message
        finally:
            self.stream.close()

    def _resume(self) -> Iterator[can.Message]:
        """The same reader iterated again, its state kept (see the module docstring)."""
        if self.resume_line is not None:
            self.lines.push(self.resume_line)
        return iter(self.reader)

    # -- problems

    def _reader_failed(self, exc: Exception) -> None:
        """The python-can reader raised on the current line: report it (or fail)."""
        lines = self.lines
        line = lines.line
        if self.header_failed(exc):
            raise LogFormatError(
                f"{self.name}: not {self.a_fmt} log (bad header at line {lines.lineno}: "
                f"{quote(line)} ({describe(exc)}))"
            )
        if not line.strip():
            return  # CSVReader does not skip blank lines; every other reader does
        if self.ignored_failure(lines.lineno):
            return
        self.problem(f"unparseable {self.fmt} line: {quote(line)} ({describe(exc)})")

    def problem(self, reason: str) -> None:
        """Report the current line as skipped for ``reason``."""
        self._problem(LogProblem(self.name, f"line {self.lines.lineno}", reason))

    def source_problem(self, reason: str) -> None:
        """A line the python-can reader never sees (not UTF-8, over-long)."""
        try:
            if self.probation:
                self.nonempty += 1
            self._problem(LogProblem(self.name, f"line {self.lines.lineno}", reason))
        except BaseException as exc:
            raise Escape(exc) from exc

    def overlong(self, head: bytes) -> None:
        """A line longer than the limit: report it and skip to its end in chunks.

        Before any message, if nothing readable came first, the file is no log: stop at once
        rather than scan what may be gigabytes without a newline.
        """
        reason = f"line longer than {MAX_LINE_BYTES} bytes: {quote_bytes(head)}"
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
                    f"line {lineno} is longer than {MAX_LINE_BYTES} bytes: {quote_bytes(head)}"
                )
            raise Escape(LogFormatError(f"{self.name}: not {self.a_fmt} log ({detail})"))
        try:
            skip_rest_of_line(cast("io.BufferedReader", self.stream))
        except Exception as exc:
            raise Escape(self.stream_failed(exc)) from exc
        self.source_problem(reason)

    def stream_failed(self, exc: BaseException) -> BaseException:
        """Reading the file itself failed: report where, return the error to raise."""
        after = self.lines.lineno
        reason = stream_reason(exc, self.gz)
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
        elif len(self.held) >= PROBATION_LINES:
            raise LogFormatError(self._not_a_log(f"first {len(self.held)} lines unreadable"))

    def _not_a_log(self, summary: str) -> str:
        first = self.held[0]
        return f"{self.name}: not {self.a_fmt} log ({summary}; {first.location}: {first.reason})"

    def _end_probation(self) -> None:
        self.probation = False
        self.lines.set_phase(self.steady_line())  # no per-line counting from here on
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
        self.no_message_at_eof()
        self._end_probation()
