"""A GNSS position track and the position at an instant (pure: no file, no clock).

Positions are WGS-84 degrees, latitude north positive, longitude east positive; times are in
seconds of the CAN log's own clock (the track is recorded beside the log, as comma2k19's
``gnss_ublox.csv`` is). Between two fixes the position is interpolated linearly, which is
exact to well under a metre over 0.1-1 s at road speeds; across a gap longer than
``max_gap_s``, or outside the track, there is no position: an event gets none rather than
one from a fix far away in time.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable
from dataclasses import dataclass

MAX_GAP_S = 2.0
"""Longest gap between two fixes across which a position is interpolated (GNSS: 1-10 Hz)."""


@dataclass(frozen=True)
class Fix:
    """One position: time, s; latitude and longitude, degrees; the receiver's fix quality
    (``None``: not recorded)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    quality: int | None = None

    def to_json(self) -> dict[str, float | int | None]:
        """The event's ``position`` object."""
        return {"lat_deg": round(self.lat_deg, 7), "lon_deg": round(self.lon_deg, 7),
                "fix": self.quality}


def valid_fix(lat_deg: float, lon_deg: float) -> str | None:
    """Why (lat, lon) is no position, or ``None`` when it is one."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        return "latitude and longitude must be finite numbers"
    if not -90.0 <= lat_deg <= 90.0:
        return f"latitude {lat_deg} outside -90..90"
    if not -180.0 <= lon_deg <= 180.0:
        return f"longitude {lon_deg} outside -180..180"
    return None


class PositionTrack:
    """Fixes in time order; :meth:`at` gives the position of an instant.

    Args:
        fixes: in strictly increasing time (the reader drops the others, and says so).
        max_gap_s: see :data:`MAX_GAP_S`.
        capacity: keep at most about this many of the newest fixes (:meth:`append`, a live
            track: the daemon's and the replay's GNSS messages); ``None``: all.
    """

    def __init__(self, fixes: Iterable[Fix] = (), max_gap_s: float = MAX_GAP_S,
                 capacity: int | None = None) -> None:
        self.fixes: list[Fix] = list(fixes)
        self.max_gap_s = max_gap_s
        self.capacity = capacity
        self._t = [f.t_s for f in self.fixes]
        if any(b <= a for a, b in zip(self._t, self._t[1:], strict=False)):
            raise ValueError("fixes must be in strictly increasing time")

    def append(self, fix: Fix) -> bool:
        """Add the newest fix; one not after the last is dropped (``False``). A time going
        back (a new log, a clock jump) starts the track again."""
        ts = self._t
        if ts and fix.t_s <= ts[-1]:
            if fix.t_s < ts[-1] - self.max_gap_s:
                self.fixes.clear()
                ts.clear()
            else:
                return False
        self.fixes.append(fix)
        ts.append(fix.t_s)
        cap = self.capacity
        if cap is not None and len(ts) > 2 * cap:  # trimmed in batches: amortised O(1)
            del self.fixes[:-cap]
            del ts[:-cap]
        return True

    def __len__(self) -> int:
        return len(self.fixes)

    @property
    def span(self) -> tuple[float, float] | None:
        """(first, last) fix time, s; ``None`` for an empty track."""
        return (self._t[0], self._t[-1]) if self._t else None

    def at(self, t_s: float) -> Fix | None:
        """The position at ``t_s``, or ``None`` outside the track or inside a long gap."""
        ts = self._t
        i = bisect.bisect_left(ts, t_s)
        if i < len(ts) and ts[i] == t_s:
            return self.fixes[i]
        if i == 0 or i == len(ts):
            return None
        a, b = self.fixes[i - 1], self.fixes[i]
        if b.t_s - a.t_s > self.max_gap_s:
            return None
        w = (t_s - a.t_s) / (b.t_s - a.t_s)
        # Longitude across the antimeridian: interpolate the short way round.
        dlon = b.lon_deg - a.lon_deg
        if dlon > 180.0:
            dlon -= 360.0
        elif dlon < -180.0:
            dlon += 360.0
        lon = a.lon_deg + w * dlon
        if lon > 180.0:
            lon -= 360.0
        elif lon < -180.0:
            lon += 360.0
        quality = a.quality if a.quality == b.quality else (
            None if a.quality is None or b.quality is None else min(a.quality, b.quality))
        return Fix(t_s, a.lat_deg + w * (b.lat_deg - a.lat_deg), lon, quality)
