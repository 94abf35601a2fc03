"""The stable id of a maneuver event: the same maneuver of the same log of the same vehicle
always gets the same id, so that re-processing a log (a fleet archive replayed again, an event
sent again after a broker outage) never duplicates an event downstream.

The id hashes the vehicle, the log's file name (not its directory: an archive moved or mounted
elsewhere keeps its ids), the event's kind (a wheel, or the vehicle and its phase) and its
start time rounded to the microsecond (the estimator is deterministic, so a replay reproduces
it exactly). BLAKE2b, 8 bytes, as 16 hex digits: a collision among 10⁹ events has a
probability of about 3·10⁻².
"""

from __future__ import annotations

import hashlib
from typing import Any

from service.fleet.position import PositionTrack


def event_id(vehicle: str, log: str, kind: str, t_start: float | None) -> str:
    """16 hex digits for (vehicle, log file name, kind, start time in s)."""
    start = "none" if t_start is None else f"{t_start:.6f}"
    # surrogateescape: a file name that is not UTF-8 (its undecodable bytes arrive as lone
    # surrogates) hashes as its own bytes, the same on every run.
    key = "\x1f".join((vehicle, log, kind, start)).encode("utf-8", "surrogateescape")
    return hashlib.blake2b(key, digest_size=8).hexdigest()


def identify(obj: dict[str, Any], vehicle: str, log: str, kind: str,
             track: PositionTrack | None) -> dict[str, Any]:
    """``obj`` (an event object) completed with ``vehicle``, ``log``, its ``event_id`` and its
    ``position`` at the maneuver's middle (``None`` without a track or outside it); the one
    rule of replay and of the daemon's live events."""
    t0, t1 = obj.get("t_start"), obj.get("t_end")
    fix = None
    if track is not None and t0 is not None and t1 is not None:
        fix = track.at(0.5 * (float(t0) + float(t1)))
    obj["vehicle"] = vehicle
    obj["log"] = log
    obj["event_id"] = event_id(vehicle, log, kind, None if t0 is None else float(t0))
    obj["position"] = None if fix is None else fix.to_json()
    return obj
