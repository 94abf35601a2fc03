"""Reading wheel-speed samples from CSV: ``t_s, fl_mps, fr_mps, rl_mps, rr_mps[, velocity_mps]``.

A header line is required (it tells whether a velocity column is present). Blank lines and
lines starting with ``#`` are skipped; a malformed line is reported with its location and
skipped; a file that is not such a CSV at all raises :class:`InputDataError` (the series of
``replay --series``, the estimator's output, is named as such).

Bounded whatever the file holds: it is read in binary, one line of at most
:data:`~service.io.input_file.MAX_LINE_BYTES` at a time (a longer one is a bad line, skipped in
chunks; as the header, the file is no sample CSV), each line decoded on its own (a line that
is not UTF-8 is a bad line). Skipped lines are counted, and only the first
:data:`MAX_BAD_LINES_KEPT` are kept for the report (``estimate /dev/zero`` used to end in a
MemoryError, and 3 million bad lines took 743 MB to list).
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Final, cast

from service.errors import InputDataError
from service.io.input_file import MAX_LINE_BYTES, InputFileError, open_input, skip_rest_of_line
from service.io.timeseries_csv import SERIES_COLUMNS

WHEEL_COLUMNS = ("t_s", "fl_mps", "fr_mps", "rl_mps", "rr_mps")
VELOCITY_COLUMN = "velocity_mps"
MAX_BAD_LINES_KEPT: Final = 20
"""Skipped lines kept with their reason (the rest are only counted)."""


@dataclass(frozen=True)
class SampleRow:
    """One sample: timestamp s, wheel speeds m/s (fl, fr, rl, rr), optional velocity m/s."""

    line: int
    t_s: float
    wheels: tuple[float, float, float, float]
    velocity_mps: float | None


@dataclass
class BadLine:
    """A skipped line and why."""

    line: int
    reason: str


@dataclass
class BadLines:
    """The skipped lines: all counted, the first ``keep`` kept."""

    keep: int = MAX_BAD_LINES_KEPT
    count: int = 0
    kept: list[BadLine] = field(default_factory=list)

    def add(self, line: int, reason: str) -> None:
        """Count one skipped line (and keep it while fewer than ``keep`` are kept)."""
        self.count += 1
        if len(self.kept) < self.keep:
            self.kept.append(BadLine(line, reason))


def _lines(stream: BinaryIO) -> Iterator[tuple[int, str, str | None]]:
    """(line number, text, problem) per line: problem ``None`` for a readable line, else why
    it is not (over-long: skipped to its end in chunks once the caller reads on; not UTF-8)
    and the text empty."""
    readline = stream.readline
    lineno = 0
    while True:
        raw = readline(MAX_LINE_BYTES)
        if not raw:
            return
        lineno += 1
        if len(raw) == MAX_LINE_BYTES and raw[-1] != 10:
            # said first: as the header, the caller stops here, without reading on through
            # what may be an endless line (estimate /dev/zero)
            yield lineno, "", f"line longer than {MAX_LINE_BYTES} bytes"
            skip_rest_of_line(cast("io.BufferedReader", stream))
            continue
        try:
            yield lineno, raw.decode("utf-8"), None
        except UnicodeDecodeError as exc:
            yield lineno, "", f"not UTF-8 text ({exc.reason} at byte {exc.start})"


def read_samples(
    stream: BinaryIO, source: str, bad_lines: BadLines | None = None
) -> Iterator[SampleRow]:
    """Yield samples from a stream opened in binary (:func:`open_samples`); count skipped
    lines in ``bad_lines`` (if given)."""
    header: list[str] | None = None
    for lineno, raw, problem in _lines(stream):
        if problem is not None:
            if header is None:
                raise InputDataError(f"{source}:{lineno}: not a sample CSV: {problem}")
            _add(bad_lines, lineno, problem)
            continue
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        fields = [f.strip() for f in text.split(",")]
        if header is None:
            if tuple(fields[:len(SERIES_COLUMNS)]) == SERIES_COLUMNS:
                raise InputDataError(
                    f"{source}:{lineno}: not a sample CSV: this is the per-sample series that "
                    "replay --series writes (the estimator's output); estimate reads wheel-speed "
                    f"samples with the header '{','.join(WHEEL_COLUMNS)}[,{VELOCITY_COLUMN}]'"
                )
            if tuple(fields[:5]) != WHEEL_COLUMNS or fields[5:] not in ([], [VELOCITY_COLUMN]):
                raise InputDataError(
                    f"{source}:{lineno}: not a sample CSV: expected the header "
                    f"'{','.join(WHEEL_COLUMNS)}[,{VELOCITY_COLUMN}]'"
                )
            header = fields
            continue
        if len(fields) != len(header):
            _add(bad_lines, lineno, f"expected {len(header)} fields, got {len(fields)}")
            continue
        try:
            values = [float(f) for f in fields]
        except ValueError as exc:
            _add(bad_lines, lineno, f"not a number ({exc})")
            continue
        if not all(math.isfinite(v) for v in values):
            _add(bad_lines, lineno, "non-finite value")
            continue
        yield SampleRow(
            line=lineno,
            t_s=values[0],
            wheels=(values[1], values[2], values[3], values[4]),
            velocity_mps=values[5] if len(values) == 6 else None,
        )
    if header is None:
        raise InputDataError(f"{source}: empty file: no header line")


def _add(bad_lines: BadLines | None, line: int, reason: str) -> None:
    if bad_lines is not None:
        bad_lines.add(line, reason)


def open_samples(path: Path) -> BinaryIO:
    """Open a sample CSV for reading (a regular file, or a FIFO or character device streaming
    one), mapping every problem to :class:`InputDataError`."""
    try:
        return open_input(path, streams=True)
    except InputFileError as exc:
        raise InputDataError(str(exc)) from None
