"""Opening a log file: the format its suffix names, gzip undone as a stream, bytes counted."""

from __future__ import annotations

import gzip
import io
from pathlib import PurePath
from typing import Any, BinaryIO, Final, cast

BUFFER_BYTES: Final = 1 << 16


def split_suffix(path: PurePath) -> tuple[str, bool]:
    """(format suffix, gzip-compressed?) — ``bus0.log.gz`` gives ``(".log", True)``."""
    suffix = path.suffix.lower()
    if suffix == ".gz":
        return PurePath(path.stem).suffix.lower(), True
    return suffix, False


def unknown_format(suffix: str, gz: bool) -> str:
    """Why a suffix names no format."""
    label = suffix + (".gz" if gz else "")
    if not label:
        return "no file suffix to tell the CAN log format by"
    return f"unknown CAN log format '{label}'"


class Counted:
    """A file read through ``read``, counting the bytes (what a ``.blf.gz`` holds on disk,
    for the BLF inflation bound)."""

    __slots__ = ("_file", "_total")

    def __init__(self, file: BinaryIO) -> None:
        self._file = file
        self._total = 0

    def read(self, size: int = -1) -> bytes:
        data = self._file.read(size)
        self._total += len(data)
        return data

    def total(self) -> int:
        """Bytes read so far."""
        return self._total

    def close(self) -> None:
        self._file.close()


class _GzipRaw(io.RawIOBase):
    """Raw stream over a GzipFile using ``read1``: a corrupt or truncated gzip stream raises
    only after every byte before the damage was delivered (``GzipFile.read`` loses its buffer)."""

    def __init__(self, gzip_file: gzip.GzipFile, raw: BinaryIO) -> None:
        super().__init__()
        self._gzip = gzip_file
        self._raw = raw

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        data = self._gzip.read1(len(buffer))
        size = len(data)
        buffer[:size] = data
        return size

    def close(self) -> None:
        try:
            self._gzip.close()
        finally:
            self._raw.close()
            super().close()


def gunzipped(counted: Counted, raw: BinaryIO) -> BinaryIO:
    """The decompressed stream of a gzip file read through ``counted`` (closing it closes
    ``raw``)."""
    gzip_file = gzip.GzipFile(fileobj=cast("BinaryIO", counted), mode="rb")
    return cast("BinaryIO", io.BufferedReader(_GzipRaw(gzip_file, raw), BUFFER_BYTES))
