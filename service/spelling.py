"""Spelling suggestions for names a user typed (config keys, DBC message and signal names)."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def did_you_mean(name: str, options: Iterable[str], hint: str = "") -> str:
    """`` (did you mean X?)`` for the closest of ``options``, or ``""`` when none is close.

    Among close options, one containing ``hint`` wins (the wheel being mapped: a typo in the
    fl signal never suggests fr's).
    """
    close = difflib.get_close_matches(name, list(options), n=4, cutoff=0.6)
    if hint:
        close = sorted(close, key=lambda c: hint.lower() not in c.lower())
    return f" (did you mean {close[0]}?)" if close else ""
