"""A GNSS position track from a CSV file recorded beside a CAN log (``replay --track``).

The first line names the columns; these are recognised (any order, other columns ignored):

- time, seconds of the CAN log's clock: ``t``, ``t_s`` or ``timestamp``;
- latitude, degrees north: ``lat_deg``, ``lat`` or ``latitude``;
- longitude, degrees east: ``lon_deg``, ``lon``, ``lng`` or ``longitude``;
- fix quality (optional, an integer): ``fix``, ``fix_quality`` or ``quality``.

comma2k19's ``gnss_ublox.csv`` (``t,lat_deg,lon_deg,speed_mps,...``) reads as it is. A line
that is not a fix (not numbers, a position off the globe, a time not after the previous one) is
reported ``FILE:line N: reason`` and skipped; a file without the time, latitude and longitude
columns, or without a single fix, is not a track (:class:`TrackError`, exit 65).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from service.errors import InputDataError
from service.fleet.position import Fix, PositionTrack, valid_fix
from service.io.input_file import InputFileError, read_input

MAX_TRACK_BYTES = 256 * 1024 * 1024
"""A 10 Hz track is about 100 bytes per fix: 256 MiB is some 70 hours."""

COLUMNS = {
    "t": ("t", "t_s", "timestamp"),
    "lat": ("lat_deg", "lat", "latitude"),
    "lon": ("lon_deg", "lon", "lng", "longitude"),
    "fix": ("fix", "fix_quality", "quality"),
}


class TrackError(InputDataError):
    """A file given as a position track is not one."""


def _column(header: list[str], role: str) -> int | None:
    names = [h.strip().lower() for h in header]
    for name in COLUMNS[role]:
        if name in names:
            return names.index(name)
    return None


def read_track(path: Path) -> tuple[PositionTrack, list[str]]:
    """The track in ``path`` and the problems of the lines skipped (``FILE:line N: why``).

    Raises:
        TrackError: the file cannot be read, has no time/latitude/longitude columns, or holds
            no usable fix.
    """
    try:
        data = read_input(path, MAX_TRACK_BYTES, "a position track")
    except InputFileError as exc:
        raise TrackError(f"--track {exc}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TrackError(f"--track {path}: not a CSV text file ({exc.reason} at byte "
                         f"{exc.start})") from None
    rows = csv.reader(io.StringIO(text))
    header = next(rows, None)
    if header is None:
        raise TrackError(f"--track {path}: empty, not a position track")
    cols = {role: _column(header, role) for role in COLUMNS}
    missing = [COLUMNS[r][0] for r in ("t", "lat", "lon") if cols[r] is None]
    if missing:
        raise TrackError(
            f"--track {path}:line 1: no {', '.join(missing)} column (the header names "
            f"{', '.join(h.strip() for h in header) or 'nothing'}; expected "
            f"{'/'.join(COLUMNS['t'])}, {'/'.join(COLUMNS['lat'])}, {'/'.join(COLUMNS['lon'])})")
    it, ilat, ilon, ifix = cols["t"], cols["lat"], cols["lon"], cols["fix"]
    assert it is not None and ilat is not None and ilon is not None
    need = max(i for i in (it, ilat, ilon, ifix) if i is not None) + 1
    fixes: list[Fix] = []
    problems: list[str] = []
    last_t = float("-inf")
    for row in rows:
        line = rows.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < need:
            problems.append(f"{path}:line {line}: {len(row)} columns, the header names {need}")
            continue
        try:
            t, lat, lon = float(row[it]), float(row[ilat]), float(row[ilon])
            quality = int(float(row[ifix])) if ifix is not None and row[ifix].strip() else None
        except ValueError as exc:
            problems.append(f"{path}:line {line}: not a number ({exc})")
            continue
        why = valid_fix(lat, lon) if t == t and abs(t) != float("inf") else "time not finite"
        if why is None and not t > last_t:
            why = f"time {t} not after the previous fix's {last_t}"
        if why is not None:
            problems.append(f"{path}:line {line}: {why}")
            continue
        fixes.append(Fix(t, lat, lon, quality))
        last_t = t
    if not fixes:
        first = f" (first problem: {problems[0]})" if problems else ""
        raise TrackError(f"--track {path}: no usable fix in {rows.line_num} lines{first}")
    return PositionTrack(fixes), problems
