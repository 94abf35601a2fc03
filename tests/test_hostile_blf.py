"""Hostile BLF files: the attacks on python-can's ``BLFReader`` reproduced, and what
``service.io.blf_objects`` makes of them (figures in ``docs/reliability.md``, "Hostile BLF
files").

Every attack runs in a subprocess with a timeout where, before the fix, it hung or ate
memory: a regression fails the test instead of stopping the suite. Files python-can writes
(any container size, compressed or not, gzipped or not) must still read exactly as python-can
reads them.
"""

from __future__ import annotations

import gzip
import zlib
from pathlib import Path

import can
import pytest
from can.io.blf import LOG_CONTAINER_STRUCT, OBJ_HEADER_BASE_STRUCT

from conftest import REPO
from hostile_blf import (
    can_object,
    container,
    container_bomb,
    file_header,
    spanning_object,
    write_tiny_objects,
    zero_size_object,
)
from measured import baseline_rss, measured, time_limit
from service.io.blf_objects import (
    FREE_INFLATED_BYTES,
    MAX_CONTAINER_BYTES,
    MAX_INFLATION,
    MAX_OBJECT_BYTES,
)
from service.io.can_log import LogFormatError, LogProblem, read_log

CONFIG = REPO / "config.yaml"
DRIVE = REPO / "examples" / "two_surfaces.log"


@pytest.fixture(scope="module")
def baseline() -> int:
    return baseline_rss(CONFIG)


def _replay_measured(path: Path, timeout: float = 120) -> tuple[int, str, int, float]:
    """(exit code, the one stderr line, peak RSS kB, seconds) of ``replay PATH``."""
    rc, err, _, rss, secs = measured("replay", path, "--config", CONFIG, "--no-progress",
                                     timeout=timeout)
    assert len(err) == 1 and err[0].startswith(f"roadfriction: {path}:byte "), err
    return rc, err[0], rss, secs


def _read(path: Path) -> tuple[list[can.Message], list[LogProblem], LogFormatError | None]:
    """(messages, problems, the error that ended reading) of ``read_log``, within 10 s."""
    problems: list[LogProblem] = []
    got: list[can.Message] = []
    try:
        with time_limit(10.0):
            for message in read_log(path, problems.append):
                got.append(message)
                assert len(got) < 100_000, "the same objects read again and again"
    except LogFormatError as exc:
        return got, problems, exc
    return got, problems, None


# -- the three attacks -----------------------------------------------------------------------

def test_zero_size_object_is_refused_not_read_for_ever(tmp_path: Path) -> None:
    """Regression: 224 bytes, one inner object declaring size 0: python-can's loop never
    advanced and yielded the same message for ever (replay never returned)."""
    path = tmp_path / "zero.blf"
    path.write_bytes(zero_size_object())
    assert path.stat().st_size == 224
    rc, line, _, secs = _replay_measured(path, timeout=60)
    assert rc == 65 and secs < 5
    assert ":byte 144: refused: an object of declared size 0 at offset 0 of the container's " \
           "data (reading would never advance)" in line


@pytest.mark.parametrize("size", [0, 1, 8, 15])
@pytest.mark.parametrize("where", ["inner", "outer"])
def test_objects_smaller_than_their_header_are_refused(tmp_path: Path, size: int,
                                                       where: str) -> None:
    good = can_object(0xB0, b"\x01" * 8, 1000)
    if where == "inner":
        body = file_header() + container(good + can_object(0xB0, bytes(8), 2000, size=size))
    else:
        bad = OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 16, 1, size, 10) + bytes(32)
        body = file_header() + container(good) + bad
    path = tmp_path / "small.blf"
    path.write_bytes(body)
    got, problems, exc = _read(path)
    assert [bytes(m.data) for m in got] == [b"\x01" * 8]
    assert exc is not None and len(problems) == 1
    assert f"declared size {size}" in problems[0].reason and "refused" in problems[0].reason


def test_container_bomb_is_refused_in_bounded_memory(tmp_path: Path, baseline: int) -> None:
    """Regression: one zlib container of 7 GiB of zeros, gzipped to 11 kB: python-can inflated
    it whole (7.45 GB peak RSS). Now it inflates at most 16 MiB and stops."""
    path = tmp_path / "bomb.blf.gz"
    path.write_bytes(gzip.compress(container_bomb(7), 9))
    assert path.stat().st_size < 16_000
    rc, line, rss, secs = _replay_measured(path)
    assert rc == 65 and secs < 10 and rss < baseline + 64 * 1024
    assert (f"refused: a container whose data inflates to more than "
            f"{MAX_CONTAINER_BYTES >> 20} MiB (a decompression bomb?)") in line


def test_inflation_is_bounded_by_the_file_size(tmp_path: Path, baseline: int) -> None:
    """Many containers each under the 16 MiB limit, deflated at 1000:1 and gzipped again:
    the data inflated in all is bounded by 256 times the bytes read from the file (16 MiB
    free), so time and memory stay linear in the file."""
    objects = OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 16, 1, 16, 0) * (1 << 19)  # 8 MiB
    packed = zlib.compress(objects, 9)
    path = tmp_path / "many.blf.gz"
    path.write_bytes(gzip.compress(file_header() + container(packed, method=2) * 200, 9))
    rc, line, rss, secs = _replay_measured(path)
    assert rc == 65 and secs < 30 and rss < baseline + 64 * 1024
    assert (f"refused: container data beyond {MAX_INFLATION} times the bytes read from the "
            f"file (plus {FREE_INFLATED_BYTES >> 20} MiB)") in line


def test_tiny_objects_are_walked_within_the_bound(tmp_path: Path, baseline: int) -> None:
    """The most objects per byte: 16-byte objects in uncompressed containers, gzipped
    (20 million of them in 650 kB). Walked at most 256 times the file's bytes, then refused."""
    path = write_tiny_objects(tmp_path / "tiny.blf.gz", 20_000_000)
    rc, line, rss, secs = _replay_measured(path)
    assert rc == 65 and secs < 30 and rss < baseline + 64 * 1024
    assert f"beyond {MAX_INFLATION} times" in line


def test_object_spanning_containers_is_joined_in_linear_time(tmp_path: Path) -> None:
    """Regression: an object continued over 200,000 containers of 64 bytes and never finished
    (gzipped: 65 kB). python-can joined everything held back to each new container (20,000
    containers: 5 s; the time grows with the square) and then dropped the object without a
    word: exit 0, "no problems". Now: linear, and reported."""
    path = tmp_path / "span.blf.gz"
    path.write_bytes(gzip.compress(spanning_object(200_000, 64, MAX_OBJECT_BYTES), 9))
    rc, line, _, secs = _replay_measured(path)
    assert rc == 65 and secs < 20
    assert ("BLF object cut short: the file ends inside the object at offset 0 of the "
            "container's data (it declares 16,777,216 bytes, 12,799,968 are there)") in line


def test_object_declaring_more_than_the_limit_is_refused_at_once(tmp_path: Path) -> None:
    path = tmp_path / "huge.blf.gz"
    path.write_bytes(gzip.compress(spanning_object(20_000), 9))
    rc, line, _, secs = _replay_measured(path)
    assert rc == 65 and secs < 5
    assert "corrupt size field: an object of 4,294,967,280 bytes at offset 0" in line


# -- refused objects: reported, reading goes on -----------------------------------------------

def test_refused_objects_are_reported_where_they_are(tmp_path: Path) -> None:
    """A CAN object too short for its layout (python-can would read the next object's bytes
    as its data), one with an unknown header version, a container with an unknown compression
    method: each skipped with one located problem, in file order; the good ones read."""
    first = can_object(0xB0, b"\x01" * 8, 1000)
    short = can_object(0xB0, b"\x02" * 8, 2000)[:40]
    short = short[:8] + (40).to_bytes(4, "little") + short[12:]  # its size field
    unknown = bytearray(can_object(0xB0, b"\x03" * 8, 3000))
    unknown[6:8] = (7).to_bytes(2, "little")  # header version 7
    last = can_object(0xB0, b"\x04" * 8, 4000)
    head = file_header()
    one = container(first + short + bytes(unknown))
    two = OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 16, 1, 48, 10) + LOG_CONTAINER_STRUCT.pack(
        5, 16) + bytes(16)
    path = tmp_path / "refused.blf"
    path.write_bytes(head + one + two + container(last))
    got, problems, exc = _read(path)
    assert exc is None
    assert [bytes(m.data) for m in got] == [b"\x01" * 8, b"\x04" * 8]
    assert [p.location for p in problems] == [f"byte {len(head)}"] * 2 + [
        f"byte {len(head) + len(one)}"]
    assert "CAN message object of 40 bytes, shorter than its 48-byte layout at offset 48" in (
        problems[0].reason)
    assert "CAN message with unknown object header version 7 at offset 88" in problems[1].reason
    assert "unknown compression method 5: skipped" in problems[2].reason


def test_refused_object_reported_after_the_messages_before_it(tmp_path: Path) -> None:
    """Problems come in file order relative to the messages (``read_log``'s contract)."""
    objs = [can_object(0xB0, bytes([i]) * 8, 1000 * i) for i in range(1, 4)]
    bad = bytearray(can_object(0xB0, bytes(8), 5000))
    bad[6:8] = (9).to_bytes(2, "little")
    path = tmp_path / "order.blf"
    path.write_bytes(file_header() + container(objs[0] + objs[1] + bytes(bad) + objs[2]))
    events: list[str] = []
    for m in read_log(path, lambda p: events.append("problem")):
        events.append(f"message {m.data[0]}")
    assert events == ["message 1", "message 2", "problem", "message 3"]


# -- what python-can writes still reads as python-can reads it -------------------------------

@pytest.mark.parametrize("level", [0, 6])
@pytest.mark.parametrize("max_container", [200, 1000, 128 * 1024])
@pytest.mark.parametrize("packed", [False, True])
def test_python_can_files_read_as_python_can_reads_them(tmp_path: Path, level: int,
                                                        max_container: int,
                                                        packed: bool) -> None:
    """Containers of 200 bytes make every fourth object span two (smaller ones than the
    largest object lose data in python-can's writer itself); error frames, remote, FD and
    extended frames included."""
    frames = list(can.LogReader(str(DRIVE)))[:1500]
    frames += [
        can.Message(timestamp=1020.0, is_error_frame=True, arbitration_id=0x40, data=bytes(8),
                    is_extended_id=False, channel="can0"),
        can.Message(timestamp=1020.1, arbitration_id=0xB0, is_remote_frame=True, dlc=8,
                    is_extended_id=False, channel="can0"),
        can.Message(timestamp=1020.2, arbitration_id=0x3E0, is_fd=True, data=bytes(range(48)),
                    is_extended_id=False, channel="can0"),
        can.Message(timestamp=1020.3, arbitration_id=0x1ABCDEF, data=b"xy", channel="can1"),
    ]
    path = tmp_path / "python-can.blf"
    writer = can.BLFWriter(str(path), compression_level=level, max_container_size=max_container)
    for m in frames:
        writer.on_message_received(m)
    writer.stop()
    reference = list(can.BLFReader(str(path)))
    assert len(reference) == len(frames)
    if packed:
        zipped = tmp_path / "python-can.blf.gz"
        zipped.write_bytes(gzip.compress(path.read_bytes()))
        path = zipped
    got, problems, exc = _read(path)
    assert exc is None and problems == []
    assert [(m.timestamp, m.arbitration_id, m.is_extended_id, m.is_error_frame,
             m.is_remote_frame, m.is_fd, m.dlc, bytes(m.data), m.channel) for m in got] == [
        (m.timestamp, m.arbitration_id, m.is_extended_id, m.is_error_frame,
         m.is_remote_frame, m.is_fd, m.dlc, bytes(m.data), m.channel) for m in reference]
