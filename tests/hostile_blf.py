"""Hand-built BLF files: the layout python-can's ``BLFReader`` reads, with the size fields and
container contents an attacker chooses. Used by the hostile-input tests to reproduce each attack
on the real reader (``docs/reliability.md``, "Hostile BLF files").

Layout (python-can 4.x, ``can/io/blf.py``): a 144-byte file header (``LOGG``), then objects,
each a 16-byte base header (``LOBJ``, header size, header version, object size, object type).
A ``LOG_CONTAINER`` object (type 10) holds a 16-byte container header (compression method,
uncompressed size) and data, raw (method 0) or zlib-deflated (method 2); that data is a stream
of inner objects (CAN messages: type 1, version-1 header of 16 more bytes, then 16 bytes).
"""

from __future__ import annotations

import gzip
import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path

from can.io.blf import (
    CAN_MSG_STRUCT,
    FILE_HEADER_SIZE,
    FILE_HEADER_STRUCT,
    LOG_CONTAINER_STRUCT,
    OBJ_HEADER_BASE_STRUCT,
    OBJ_HEADER_V1_STRUCT,
)

CAN_MESSAGE = 1
LOG_CONTAINER = 10


def file_header(file_size: int = 0) -> bytes:
    """A 144-byte BLF file header; ``file_size`` 0 means "not recorded" (no truncation check)."""
    fields = [b"LOGG", FILE_HEADER_SIZE, 5, 0, 0, 0, 2, 6, 8, 1, file_size, 0, 0, 0]
    fields += [0] * 16  # start and stop time: SYSTEMTIME zeros
    packed = FILE_HEADER_STRUCT.pack(*fields)
    return packed + bytes(FILE_HEADER_SIZE - len(packed))


def can_object(can_id: int, data: bytes, t_ns: int, *, size: int | None = None,
               obj_type: int = CAN_MESSAGE) -> bytes:
    """One inner CAN message object (48 bytes); ``size`` overrides its declared size."""
    header_size = OBJ_HEADER_BASE_STRUCT.size + OBJ_HEADER_V1_STRUCT.size
    body = CAN_MSG_STRUCT.pack(1, 0, len(data), can_id, data.ljust(8, b"\0"))
    declared = header_size + len(body) if size is None else size
    return (OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", header_size, 1, declared, obj_type)
            + OBJ_HEADER_V1_STRUCT.pack(2, 0, 0, t_ns) + body)


def container(payload: bytes, *, method: int = 0, uncompressed: int | None = None) -> bytes:
    """A LOG_CONTAINER object around ``payload`` (already deflated for method 2), padded as
    python-can's writer pads (``obj_size % 4`` zero bytes)."""
    size = OBJ_HEADER_BASE_STRUCT.size + LOG_CONTAINER_STRUCT.size + len(payload)
    head = OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", OBJ_HEADER_BASE_STRUCT.size, 1, size,
                                       LOG_CONTAINER)
    declared = len(payload) if uncompressed is None else uncompressed
    return head + LOG_CONTAINER_STRUCT.pack(method, declared) + payload + bytes(size % 4)


def zero_size_object() -> bytes:
    """224 bytes: a header and one container holding a CAN message whose declared size is 0.
    python-can's inner loop never advances (``next_pos = pos + 0``): it yields the same
    message for ever."""
    return file_header() + container(can_object(0xB0, bytes(8), 0, size=0))


def deflated_zeros(gigabytes: float) -> bytes:
    """A zlib stream that inflates to ``gigabytes`` GiB of zero bytes, built in O(output):
    after a sync flush, deflating the same 16 MiB of zeros gives the same bytes each time."""
    chunk = bytes(16 << 20)
    comp = zlib.compressobj(9)
    first = comp.compress(chunk) + comp.flush(zlib.Z_SYNC_FLUSH)
    repeat = comp.compress(chunk) + comp.flush(zlib.Z_SYNC_FLUSH)
    again = comp.compress(chunk) + comp.flush(zlib.Z_SYNC_FLUSH)
    assert again == repeat
    count = max(2, round(gigabytes * 64))
    return first + repeat * (count - 1) + comp.flush()


def container_bomb(gigabytes: float) -> bytes:
    """A BLF whose one zlib container inflates to ``gigabytes`` GiB of zeros (python-can
    inflates a container whole, in memory). gzip it: 7 GiB fit in about 6 kB."""
    return file_header() + container(deflated_zeros(gigabytes), method=2)


def spanning_object(containers: int, piece: int = 64, declared: int = 0xFFFFFFF0) -> bytes:
    """An object that declares ``declared`` bytes (4 GiB) and is continued in ``containers``
    containers of ``piece`` bytes each, never completed. python-can joins everything held back
    so far to every new container (quadratic) and, at the end, drops the unfinished object
    silently."""
    head = can_object(0xB0, bytes(8), 0, size=declared)[:32]
    return file_header() + b"".join(
        container(head if i == 0 else bytes(piece)) for i in range(containers))


def write_tiny_objects(path: Path, count: int, per_container: int = 4096) -> Path:
    """Write (gzip-compressed) ``count`` 16-byte objects of a type python-can ignores, in
    uncompressed containers: the most objects per byte a file can make anyone walk. Written
    container by container (the test process must not grow: a child's peak RSS starts from
    its parent's)."""
    obj = OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 16, 1, 16, 0)
    full, rest = divmod(count, per_container)
    block = container(obj * per_container)
    with gzip.open(path, "wb", compresslevel=9) as out:
        out.write(file_header())
        for _ in range(full):
            out.write(block)
        if rest:
            out.write(container(obj * rest))
    return path


def drive_containers(frames: Iterable[tuple[float, int, bytes]], *, method: int = 2,
                     per_container: int = 2000) -> Iterator[bytes]:
    """Containers of CAN message objects for (t s, id, data) frames (a well-formed file body)."""
    objs: list[bytes] = []
    for t, can_id, data in frames:
        objs.append(can_object(can_id, data, round(t * 1e9)))
        if len(objs) == per_container:
            payload = b"".join(objs)
            yield container(zlib.compress(payload) if method == 2 else payload, method=method,
                            uncompressed=len(payload))
            objs = []
    if objs:
        payload = b"".join(objs)
        yield container(zlib.compress(payload) if method == 2 else payload, method=method,
                        uncompressed=len(payload))


def unpack_header(data: bytes) -> tuple[bytes, int, int, int, int]:
    """The base header of the object at the start of ``data``."""
    return struct.unpack_from("<4sHHLL", data)
