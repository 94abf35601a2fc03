"""ASAM MDF4 logs (``.mf4``): python-can's :class:`~can.io.mf4.MF4Reader` (the optional
``mf4`` extra, asammdf)."""

from __future__ import annotations

import contextlib
import gc
import sys
from collections.abc import Iterator
from typing import Any, Final

import can
import can.io.mf4
from can.io.mf4 import MF4Reader

from service.io.can_log.problems import LogFormatError, LogProblem, ProblemHandler, describe

MF4_EXTRA: Final = "reading .mf4 needs the optional extra: pip install 'roadfriction[mf4]'"


def have_asammdf() -> bool:
    """python-can found asammdf (its MF4 reader and writer need it): python-can's own test,
    the module attribute it sets to ``None`` when the import fails."""
    return getattr(can.io.mf4, "asammdf", None) is not None


def _is_mdf_finaliser_noise(unraisable: Any) -> bool:
    qualname = getattr(unraisable.object, "__qualname__", "")
    return isinstance(qualname, str) and qualname.startswith("MDF") and "__del__" in qualname


@contextlib.contextmanager
def _quiet_mdf_finalisers() -> Iterator[None]:
    """asammdf's ``MDF4.__del__`` raises on an object whose ``__init__`` failed, which Python
    prints as a traceback on stderr; silence exactly that while opening a file."""
    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        if not _is_mdf_finaliser_noise(unraisable):
            previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous


def read_mf4(name: str, report: ProblemHandler, empty: bool) -> Iterator[can.Message]:
    """The messages of an MF4 file (``empty``: it has no bytes, so no messages). Damage
    part-way is reported, then :class:`LogFormatError` raised, as for BLF."""
    if empty:
        return
    failure = ""
    with _quiet_mdf_finalisers():
        try:
            reader = MF4Reader(name)
        except Exception as exc:
            failure = describe(exc)
        if failure:
            gc.collect()  # finalise the half-built MDF object while the hook is in place
    if failure:
        raise LogFormatError(f"{name}: not an MF4 log ({failure})")
    count = 0
    try:
        for count, message in enumerate(reader, 1):  # noqa: B007 - count is used below
            yield message
    except Exception as exc:
        problem = LogProblem(
            name, f"message {count + 1}", f"unreadable MF4 data ({describe(exc)})"
        )
        report(problem)
        raise LogFormatError(f"{problem} (after {count} messages)") from None
    finally:
        with contextlib.suppress(Exception):
            reader.stop()
