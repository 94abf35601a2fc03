"""Vector BLF logs (``.blf``): python-can's :class:`~can.io.blf.BLFReader` over
:class:`~service.io.blf_objects.BlfObjects`, which checks every object before it sees it."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator
from typing import BinaryIO, cast

import can
from can.io.blf import BLFParseError, BLFReader

from service.io.blf_objects import BlfDamage, BlfObjects, NotBlf, RefusedObject
from service.io.can_log.problems import (
    LogFormatError,
    LogProblem,
    ProblemHandler,
    describe,
    stream_reason,
)


def read_blf(
    name: str, stream: BinaryIO, report: ProblemHandler, gz: bool,
    file_bytes: Callable[[], int],
) -> Iterator[can.Message]:
    """The messages of a BLF file: every size checked, inflation bounded, refused objects
    reported (``byte N``: where in the file, after gzip is undone for a ``.blf.gz``). A binary
    format cannot resume after damage: the messages before it are yielded, the damage is
    reported, then :class:`LogFormatError` is raised."""
    where = " (uncompressed)" if gz else ""

    def refused(obj: RefusedObject) -> None:
        report(LogProblem(name, f"byte {obj.offset}{where}", obj.reason))

    source = BlfObjects(stream, file_bytes, refused)
    count = 0
    try:
        try:
            reader = BLFReader(cast("BinaryIO", source))
        except NotBlf as exc:
            raise LogFormatError(f"{name}: not a BLF log ({exc})") from None
        except struct.error:
            if source.pos == 0:
                return  # an empty file: no messages
            raise LogFormatError(f"{name}: not a BLF log (file too short)") from None
        except Exception as exc:
            raise LogFormatError(
                f"{name}: not a readable BLF log: {stream_reason(exc, gz)}"
            ) from None
        try:
            for count, message in enumerate(reader, 1):  # noqa: B007 - count is used below
                yield message
        except Exception as exc:
            if isinstance(exc, BlfDamage):
                location, reason = exc.offset, exc.reason
            else:
                location = source.pos
                if isinstance(exc, struct.error):
                    reason = f"BLF object cut short ({describe(exc)})"
                elif isinstance(exc, (BLFParseError, zlib.error)):
                    reason = f"unreadable BLF data ({describe(exc)})"
                else:
                    reason = stream_reason(exc, gz)
            problem = LogProblem(name, f"byte {location}{where}", reason)
            report(problem)
            raise LogFormatError(f"{problem} (after {count} messages)") from None
    finally:
        stream.close()
