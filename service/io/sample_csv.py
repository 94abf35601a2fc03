"""Reading wheel-speed samples from CSV: ``t_s, fl_mps, fr_mps, rl_mps, rr_mps[, velocity_mps]``.

A header line is required (it tells whether a velocity column is present). Blank lines and
lines starting with ``#`` are skipped; a malformed line is reported with its location and
skipped; a file that is not such a CSV at all raises :class:`InputDataError` (the series of
``replay --series``, the estimator's output, is named as such). Streams: memory does not grow
with the file.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from service.errors import InputDataError
from service.io.timeseries_csv import SERIES_COLUMNS

WHEEL_COLUMNS = ("t_s", "fl_mps", "fr_mps", "rl_mps", "rr_mps")
VELOCITY_COLUMN = "velocity_mps"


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


def read_samples(
    stream: TextIO, source: str, bad_lines: list[BadLine] | None = None
) -> Iterator[SampleRow]:
    """Yield samples; append skipped lines to ``bad_lines`` (if given)."""
    header: list[str] | None = None
    for lineno, raw in enumerate(stream, start=1):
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
            _bad(bad_lines, lineno, f"expected {len(header)} fields, got {len(fields)}")
            continue
        try:
            values = [float(f) for f in fields]
        except ValueError as exc:
            _bad(bad_lines, lineno, f"not a number ({exc})")
            continue
        if not all(math.isfinite(v) for v in values):
            _bad(bad_lines, lineno, "non-finite value")
            continue
        yield SampleRow(
            line=lineno,
            t_s=values[0],
            wheels=(values[1], values[2], values[3], values[4]),
            velocity_mps=values[5] if len(values) == 6 else None,
        )
    if header is None:
        raise InputDataError(f"{source}: empty file: no header line")


def _bad(bad_lines: list[BadLine] | None, line: int, reason: str) -> None:
    if bad_lines is not None:
        bad_lines.append(BadLine(line, reason))


def open_samples(path: Path) -> TextIO:
    """Open a sample CSV for reading, mapping OS errors to :class:`InputDataError`."""
    try:
        return path.open("r", encoding="utf-8", newline="")
    except OSError as exc:
        raise InputDataError(f"{path}: cannot open: {exc.strerror or exc}") from None
