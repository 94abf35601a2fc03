"""BLF files object by object, every size checked, before python-can's ``BLFReader`` sees them.

python-can's reader trusts the size fields and the compressed data of a BLF file. Three
attacks on it were measured (``docs/reliability.md``, "Hostile BLF files"):

* an inner object of declared size 0 never advances its loop: a 224-byte file replayed for ever;
* a container is inflated whole, in memory: 7 GiB of zeros deflate, then gzip, to a few kB
  (7.45 GB peak RSS);
* an object that continues into the next container is kept back and joined to every further
  container (quadratic time), and one never completed is dropped at the end without a word
  (a 223 kB ``.blf.gz``: 89 s of CPU, "no problems").

:class:`BlfObjects` stands between the file and the reader. It reads the file header and the
outer objects itself, inflates each ``LOG_CONTAINER`` with a bound, walks the inner objects
(the container data of the whole file is one stream, objects may span containers) and hands
the reader only complete CAN objects of a size their layout needs, re-packed in uncompressed
containers that end on an object boundary, so python-can never holds data back. The reader
still parses every message. Guarantees, whatever the file holds:

* every object consumes at least its 16-byte header, so reading advances with every byte;
* no object over :data:`MAX_OBJECT_BYTES`, no container inflating beyond
  :data:`MAX_CONTAINER_BYTES`, and in all at most :data:`FREE_INFLATED_BYTES` plus
  :data:`MAX_INFLATION` times the bytes read from the file are inflated (legitimate files
  inflate 5-12 fold): memory is bounded and time is linear in the file's size;
* what is refused is said, with where: :class:`BlfDamage` (fatal: reading cannot go on, as
  python-can would fail or loop) or a :class:`RefusedObject` (one object skipped, reading goes
  on: a CAN object too short for its layout, an unknown compression method). An object left
  unfinished at the end of the file is damage, not silence.

Objects python-can ignores (types other than CAN messages and error frames) are skipped here
too, without a report.
"""

from __future__ import annotations

import struct
import zlib
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import BinaryIO, Final

from can.io.blf import (
    CAN_ERROR_EXT_STRUCT,
    CAN_FD_MSG_64_STRUCT,
    CAN_FD_MSG_STRUCT,
    CAN_MSG_STRUCT,
    FILE_HEADER_SIZE,
    FILE_HEADER_STRUCT,
    LOG_CONTAINER_STRUCT,
    OBJ_HEADER_BASE_STRUCT,
    OBJ_HEADER_V1_STRUCT,
    OBJ_HEADER_V2_STRUCT,
)

__all__ = [
    "FREE_INFLATED_BYTES",
    "MAX_CONTAINER_BYTES",
    "MAX_INFLATION",
    "MAX_OBJECT_BYTES",
    "BlfDamage",
    "BlfObjects",
    "NotBlf",
    "RefusedObject",
]

MAX_OBJECT_BYTES: Final = 16 << 20
"""An object (a container, or one inside a container) declaring more is refused. Writers
make containers of 128 KiB; a CAN FD object is under 200 bytes."""
MAX_CONTAINER_BYTES: Final = 16 << 20
"""A container inflating to more is refused (python-can and Vector write 128 KiB)."""
MAX_INFLATION: Final = 256
"""Inflated container data per byte read from the file, beyond :data:`FREE_INFLATED_BYTES`.
Measured: 4.7-5.1 for a drive, 11.6-12.3 for 200,000 frames of one ID with constant data
(zlib containers, the file gzipped or not); a degenerate file of 200,000 identical frames at
one instant inflates 279 fold, but within the free allowance."""
FREE_INFLATED_BYTES: Final = 16 << 20
"""Inflated bytes always allowed, whatever the ratio (small files of very regular data)."""
MAX_HEADER_BYTES: Final = 1 << 16
"""A file header declaring more is not a BLF header (python-can and Vector write 144)."""

_LOG_CONTAINER: Final = 10
_BASE: Final = OBJ_HEADER_BASE_STRUCT
_BASE_SIZE: Final = _BASE.size
_CONTAINER_HEAD: Final = LOG_CONTAINER_STRUCT.size
_VERSION_HEADER: Final = {1: OBJ_HEADER_V1_STRUCT.size, 2: OBJ_HEADER_V2_STRUCT.size}
_CAN_LAYOUTS: Final = {  # the object types python-can parses: name, bytes after the headers
    1: ("CAN message", CAN_MSG_STRUCT.size),
    86: ("CAN message", CAN_MSG_STRUCT.size),
    73: ("CAN error frame", CAN_ERROR_EXT_STRUCT.size),
    100: ("CAN FD message", CAN_FD_MSG_STRUCT.size),
    101: ("CAN FD message", CAN_FD_MSG_64_STRUCT.size),
}
_FD64: Final = 101
_SKIP_CHUNK: Final = 1 << 16
_TRIM_BYTES: Final = 1 << 20


class NotBlf(Exception):
    """The file does not start with a BLF file header (message: the reason)."""


class BlfDamage(Exception):
    """Reading cannot go on at ``offset`` (bytes from the start of the BLF stream)."""

    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(reason)
        self.offset = offset
        self.reason = reason


@dataclass(frozen=True)
class RefusedObject:
    """One object skipped at ``offset``; reading went on."""

    offset: int
    reason: str


class BlfObjects:
    """The file object given to python-can's ``BLFReader``: ``read(size)`` returns the file
    header, then containers of checked CAN objects.

    Args:
        stream: the BLF data (gzip already undone), read sequentially.
        file_bytes: bytes read so far from the file itself (the gzip-compressed ones for a
            ``.blf.gz``), for the inflation bound.
        on_refused: called with each :class:`RefusedObject`, in file order, before any message
            that follows it reaches the reader.

    ``read`` raises :class:`NotBlf` before the header is served when the file is not BLF, and
    :class:`BlfDamage` when the data cannot be read on (the reader passes both through). An
    empty file reads as empty. ``file_size`` is the size the header declares (0: none).
    """

    def __init__(self, stream: BinaryIO, file_bytes: Callable[[], int],
                 on_refused: Callable[[RefusedObject], None]) -> None:
        self._read = stream.read
        self._file_bytes = file_bytes
        self._on_refused = on_refused
        self.pos = 0
        """Bytes of the BLF stream consumed."""
        self.file_size = 0
        self._inflated = 0
        self._chunks = self._produce()
        self._buffer = b""
        self._at = 0
        # inner object stream: data of the containers read so far, from the first unparsed byte
        self._inner = bytearray()
        self._p = 0
        self._need = 0  # len(self._inner) an unfinished object waits for
        self._origins: deque[tuple[int, int]] = deque()  # (index in _inner, container offset)

    # -- the file interface python-can uses

    def read(self, size: int = -1) -> bytes:
        """Up to ``size`` bytes (python-can asks for a header, then an object's rest)."""
        if size < 0:
            raise ValueError("BlfObjects reads only sized amounts")
        pieces: list[bytes] = []
        while size > 0:
            available = len(self._buffer) - self._at
            if available == 0:
                chunk = next(self._chunks, None)
                if chunk is None:
                    break
                self._buffer, self._at = chunk, 0
                continue
            take = min(size, available)
            pieces.append(self._buffer[self._at : self._at + take])
            self._at += take
            size -= take
        return b"".join(pieces)

    def close(self) -> None:
        """The caller owns the underlying stream."""

    # -- reading the file

    def _exactly(self, size: int) -> bytes:
        data = self._read(size)
        self.pos += len(data)
        return data

    def _skip(self, size: int) -> int:
        """Read and drop ``size`` bytes in bounded chunks; returns how many there were."""
        done = 0
        while done < size:
            data = self._read(min(_SKIP_CHUNK, size - done))
            if not data:
                break
            done += len(data)
        self.pos += done
        return done

    def _produce(self) -> Iterator[bytes]:
        header = self._exactly(FILE_HEADER_STRUCT.size)
        if not header:
            return
        if len(header) < FILE_HEADER_STRUCT.size:
            raise NotBlf("file too short")
        fields = FILE_HEADER_STRUCT.unpack(header)
        if fields[0] != b"LOGG":
            raise NotBlf("no BLF signature")
        header_size = fields[1]
        if not FILE_HEADER_STRUCT.size <= header_size <= MAX_HEADER_BYTES:
            raise NotBlf(f"header size {header_size} (expected {FILE_HEADER_SIZE})")
        rest = self._exactly(header_size - FILE_HEADER_STRUCT.size)
        if len(rest) < header_size - FILE_HEADER_STRUCT.size:
            raise NotBlf("file too short")
        self.file_size = fields[10]
        yield header + rest
        while True:
            offset = self.pos
            base = self._exactly(_BASE_SIZE)
            if not base:
                break
            if len(base) < _BASE_SIZE:
                raise BlfDamage(offset, "BLF object cut short (the file ends inside an "
                                "object header)")
            signature, _, _, size, obj_type = _BASE.unpack(base)
            if signature != b"LOBJ":
                raise BlfDamage(offset, "unreadable BLF data (no object signature where an "
                                "object should start)")
            damage = _size_damage(offset, size)
            if damage is not None:
                raise damage
            body_size = size - _BASE_SIZE
            padding = size % 4  # python-can's writer pads so; its reader skips as much
            if obj_type != _LOG_CONTAINER:
                if self._skip(body_size) < body_size:
                    raise _cut_short(offset, size)
                self._skip(padding)
                continue
            body = self._exactly(body_size)
            if len(body) < body_size:
                raise _cut_short(offset, size)
            self._skip(padding)
            if body_size < _CONTAINER_HEAD:
                raise BlfDamage(offset, f"BLF object cut short (a container of {size} bytes "
                                "has no room for its header)")
            method, _ = LOG_CONTAINER_STRUCT.unpack_from(body)
            if method == 0:
                data = body[_CONTAINER_HEAD:]
                self._admit(offset, len(data), max(self._budget(), 0))
            elif method == 2:
                data = self._inflate(offset, body)
            else:
                self._on_refused(RefusedObject(offset, f"a container with unknown compression "
                                               f"method {method}: skipped"))
                continue
            yield from self._objects(offset, data)
        self._end()

    def _budget(self) -> int:
        """Container data that may still be taken in (the inflation bound)."""
        return FREE_INFLATED_BYTES + MAX_INFLATION * self._file_bytes() - self._inflated

    def _admit(self, offset: int, size: int, limit: int) -> None:
        """Count ``size`` bytes of container data; refuse them beyond ``limit`` (at most
        MAX_CONTAINER_BYTES, and the inflation budget)."""
        if size > limit:
            if limit >= MAX_CONTAINER_BYTES:
                reason = (f"a container whose data inflates to more than "
                          f"{MAX_CONTAINER_BYTES >> 20} MiB")
            else:
                reason = (f"container data beyond {MAX_INFLATION} times the bytes read from "
                          f"the file (plus {FREE_INFLATED_BYTES >> 20} MiB)")
            raise BlfDamage(offset, f"refused: {reason} (a decompression bomb?)")
        self._inflated += size

    def _inflate(self, offset: int, body: bytes) -> bytes:
        """A zlib container's data, never inflating more than it may hold."""
        limit = min(MAX_CONTAINER_BYTES, max(self._budget(), 0))
        inflater = zlib.decompressobj()
        try:
            data = inflater.decompress(memoryview(body)[_CONTAINER_HEAD:], limit + 1)
        except zlib.error as exc:
            raise BlfDamage(offset, f"unreadable BLF data (corrupt zlib data in a container: "
                            f"{exc})") from None
        self._admit(offset, len(data), limit)
        return data

    # -- the inner object stream

    def _origin(self, index: int) -> tuple[int, int]:
        """(offset of the container holding ``_inner[index]``, offset inside its data)."""
        start, container = self._origins[0]
        for s, c in self._origins:
            if s > index:
                break
            start, container = s, c
        return container, index - start

    def _where(self, index: int) -> tuple[int, str]:
        """(offset of the container, `` at offset K of the container's data``)."""
        container, inside = self._origin(index)
        return container, f" at offset {inside} of the container's data"

    def _objects(self, offset: int, data: bytes) -> Iterator[bytes]:
        """Add a container's data to the inner stream; yield containers of complete checked
        CAN objects (and report refused ones in between)."""
        inner = self._inner
        self._origins.append((len(inner), offset))
        inner += data
        if len(inner) < self._need:
            return  # an object spanning containers: not complete yet (no rescan)
        self._need = 0
        found = inner.find
        unpack = _BASE.unpack_from
        ready: list[bytes] = []
        damage: BlfDamage | None = None  # raised once the objects before it are delivered
        p = self._p
        end = len(inner)
        while True:
            i = found(b"LOBJ", p, p + 8)  # python-can allows padding before an object
            if i < 0:
                if end - p >= 8:
                    where, inside = self._where(p)
                    damage = BlfDamage(where, f"unreadable BLF data (no object "
                                       f"signature{inside})")
                break
            if end - i < _BASE_SIZE:
                p = i
                break
            _, _, version, size, obj_type = unpack(inner, i)
            if size < _BASE_SIZE or size > MAX_OBJECT_BYTES:
                where, inside = self._where(i)
                damage = _size_damage(where, size, inside)
                break
            if end - i < size:
                p = i
                self._need = i + size
                break
            layout = _CAN_LAYOUTS.get(obj_type)
            if layout is not None:
                problem = _layout_problem(inner, i, version, size, obj_type, layout)
                if problem is None:
                    ready.append(bytes(inner[i : i + size]))
                else:
                    if ready:  # the reader asks for more only once it has these messages
                        yield _container(ready)
                        ready = []
                    where, inside = self._where(i)
                    self._on_refused(RefusedObject(where, f"{problem}{inside}: skipped"))
            p = i + size
        if ready:
            yield _container(ready)
        if damage is not None:
            raise damage
        self._p = p
        if p > _TRIM_BYTES and p * 2 > len(inner):
            del inner[:p]
            self._need = max(0, self._need - p) if self._need else 0
            self._origins = deque((s - p, c) for s, c in self._origins)
            self._p = 0
        while len(self._origins) > 1 and self._origins[1][0] <= self._p:
            self._origins.popleft()

    def _end(self) -> None:
        """At the end of the file: nothing may be left unfinished."""
        inner, p = self._inner, self._p
        rest = len(inner) - p
        if rest and (i := inner.find(b"LOBJ", p, p + 8)) >= 0:
            where, inside = self._where(i)
            if rest - (i - p) >= _BASE_SIZE:
                size = _BASE.unpack_from(inner, i)[3]
                detail = f"it declares {size:,} bytes, {len(inner) - i:,} are there"
            else:
                detail = "its header is incomplete"
            raise BlfDamage(where, f"BLF object cut short: the file ends inside the object"
                            f"{inside} ({detail})")
        if self.file_size > FILE_HEADER_SIZE and self.pos < self.file_size:
            raise BlfDamage(self.pos, f"file truncated: its header declares "
                            f"{self.file_size} bytes")


def _size_damage(offset: int, size: int, inside: str = "") -> BlfDamage | None:
    """Every object must hold at least its header (else reading would not advance) and at
    most MAX_OBJECT_BYTES; ``inside`` locates an object inside a container."""
    if size == 0:
        return BlfDamage(offset, f"refused: an object of declared size 0{inside} (reading "
                         "would never advance)")
    if size < _BASE_SIZE:
        return BlfDamage(offset, f"refused: an object of declared size {size}{inside}, "
                         f"smaller than its {_BASE_SIZE}-byte header (reading would not "
                         "advance)")
    if size > MAX_OBJECT_BYTES:
        return BlfDamage(offset, f"unreadable BLF data (corrupt size field: an object of "
                         f"{size:,} bytes{inside}, over the {MAX_OBJECT_BYTES >> 20} MiB "
                         "limit)")
    return None


def _cut_short(offset: int, size: int) -> BlfDamage:
    return BlfDamage(offset, f"BLF object cut short (the file ends inside an object of "
                     f"{size:,} bytes)")


def _layout_problem(data: bytearray, i: int, version: int, size: int, obj_type: int,
                    layout: tuple[str, int]) -> str | None:
    """Why python-can would read this CAN object beyond its end (``None``: it would not)."""
    name, body = layout
    head = _VERSION_HEADER.get(version)
    if head is None:
        return f"{name} with unknown object header version {version}"
    needed = _BASE_SIZE + head + body
    if size < needed:
        return f"{name} object of {size} bytes, shorter than its {needed}-byte layout"
    if obj_type == _FD64:
        # python-can reads min(valid_bytes, (ext_data_offset or size) - header_size - 40)
        # data bytes after the fixed part; they must lie inside the object
        header_size = struct.unpack_from("<H", data, i + 4)[0]
        fields = CAN_FD_MSG_64_STRUCT.unpack_from(data, i + _BASE_SIZE + head)
        valid_bytes, ext_data_offset = fields[2], fields[13]
        length = min(valid_bytes, (ext_data_offset or size) - header_size - body)
        if needed + max(length, 0) > size:
            return f"{name} whose data would extend beyond the object"
    return None


def _container(objects: list[bytes]) -> bytes:
    """An uncompressed LOG_CONTAINER of whole objects, laid out as python-can reads one."""
    payload = b"".join(objects)
    size = _BASE_SIZE + _CONTAINER_HEAD + len(payload)
    return (_BASE.pack(b"LOBJ", _BASE_SIZE, 1, size, _LOG_CONTAINER)
            + LOG_CONTAINER_STRUCT.pack(0, len(payload)) + payload + bytes(size % 4))
