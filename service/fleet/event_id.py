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


def event_id(vehicle: str, log: str, kind: str, t_start: float | None) -> str:
    """16 hex digits for (vehicle, log file name, kind, start time in s)."""
    start = "none" if t_start is None else f"{t_start:.6f}"
    key = "\x1f".join((vehicle, log, kind, start)).encode("utf-8")
    return hashlib.blake2b(key, digest_size=8).hexdigest()
