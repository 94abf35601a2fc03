"""Tests of the CAN log adapter (service.io.can_log): every python-can format, damage, speed."""

from __future__ import annotations

import gzip
import json
import logging
import random
import shutil
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import can
import can.io.mf4
import pytest
from real_rav4 import RAV4

from service.errors import EX_CANTCREAT, InputDataError, RoadFrictionError, UsageError
from service.io.can_log import (
    MAX_LINE_BYTES,
    READ_SUFFIXES,
    LogFormatError,
    LogProblem,
    LogWriteError,
    open_log_writer,
    read_log,
)

T0 = 1_700_000_000.0


def _messages(count: int = 200) -> list[can.Message]:
    """Standard and extended IDs, DLC 0-8, an error frame every 37th message."""
    rng = random.Random(20240517)
    out = []
    for i in range(count):
        t = T0 + i * 0.0123457
        if i % 37 == 5:
            out.append(can.Message(timestamp=t, is_error_frame=True))
            continue
        extended = i % 3 == 0
        out.append(
            can.Message(
                timestamp=t,
                arbitration_id=rng.randrange(0x2000_0000 if extended else 0x800),
                is_extended_id=extended,
                data=bytes(rng.randrange(256) for _ in range(i % 9)),
            )
        )
    return out


def _write(path: Path, messages: list[can.Message]) -> None:
    writer = open_log_writer(path)
    try:
        for message in messages:
            writer.on_message_received(message)
    finally:
        writer.stop()


def _gzip(plain: Path) -> Path:
    target = plain.with_name(plain.name + ".gz")
    with plain.open("rb") as src, gzip.open(target, "wb") as dst:
        shutil.copyfileobj(src, dst)
    return target


def _read(path: Path) -> tuple[list[can.Message], list[LogProblem]]:
    problems: list[LogProblem] = []
    return list(read_log(path, problems.append)), problems


def _one_line_error(exc: BaseException, path: Path) -> str:
    text = str(exc)
    assert "\n" not in text
    assert text.startswith(str(path))
    return text


# --------------------------------------------------------------------------------------------
# round trips

# suffix -> (timestamp tolerance s, timestamps relative to the first message?, error frames kept?)
FORMATS = {
    ".log": (1.5e-6, False, True),
    ".asc": (1.5e-6, True, True),
    ".blf": (1e-6, False, True),
    ".trc": (1.5e-6, False, False),  # python-can's TRCWriter drops error frames
    ".csv": (1e-9, False, True),
    ".mf4": (1e-6, False, True),
}
WRITTEN = [*FORMATS, ".log.gz", ".asc.gz", ".csv.gz", ".trc.gz"]
GZIPPED_BY_HAND = [".log", ".asc", ".blf", ".trc", ".csv"]


def _check_round_trip(name: str, back: list[can.Message], sent: list[can.Message]) -> None:
    tolerance, relative, errors_kept = FORMATS["." + name.split(".")[1]]
    expected = [m for m in sent if errors_kept or not m.is_error_frame]
    assert len(back) == len(expected)
    offset = expected[0].timestamp if relative else 0.0
    for got, want in zip(back, expected, strict=True):
        assert got.timestamp == pytest.approx(want.timestamp - offset, abs=tolerance)
        assert got.is_error_frame == want.is_error_frame
        if not want.is_error_frame:
            assert got.arbitration_id == want.arbitration_id
            assert got.is_extended_id == want.is_extended_id
            assert got.dlc == want.dlc
            assert bytes(got.data) == bytes(want.data)


def test_read_suffixes_are_python_cans_readers() -> None:
    assert set(READ_SUFFIXES) == set(can.io.player.MESSAGE_READERS) - {".db"}


@pytest.mark.parametrize("suffix", WRITTEN)
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    sent = _messages()
    path = tmp_path / f"drive{suffix}"
    _write(path, sent)
    back, problems = _read(path)
    assert problems == []
    _check_round_trip(path.name, back, sent)


@pytest.mark.parametrize("suffix", GZIPPED_BY_HAND)
def test_round_trip_gzipped_after_writing(tmp_path: Path, suffix: str) -> None:
    sent = _messages()
    plain = tmp_path / f"drive{suffix}"
    _write(plain, sent)
    back, problems = _read(_gzip(plain))
    assert problems == []
    _check_round_trip(plain.name, back, sent)


def test_gz_with_dots_in_the_name(tmp_path: Path) -> None:
    sent = _messages(20)
    path = tmp_path / "drive.2024-05-17.log.gz"  # can.LogReader refuses three suffixes
    _write(path, sent)
    assert len(_read(path)[0]) == 20


def test_log_output_is_candump_format(tmp_path: Path) -> None:
    path = tmp_path / "out.log"
    _write(
        path,
        [
            can.Message(
                timestamp=12.5, arbitration_id=0x123, data=b"\x01\xab", is_extended_id=False
            ),
            can.Message(timestamp=12.75, arbitration_id=0x1ABCDE, data=b"", is_extended_id=True),
        ],
    )
    assert path.read_text().splitlines() == [
        "(12.500000) can0 123#01AB R",
        "(12.750000) can0 001ABCDE# R",
    ]


# --------------------------------------------------------------------------------------------
# damaged text logs


def test_garbled_candump_lines_are_reported_and_skipped(tmp_path: Path) -> None:
    lines = [
        b"(1.000000) can0 100#00 R",  # 1
        b"garbage here",  # 2
        b"(1.000001) can0 101#0011 R",  # 3
        b"(1.0) can0 12",  # 4: truncated frame
        b"(1.000002) can0 102#ZZ R",  # 5: invalid hex
        b"(1.000003) can0 103# R",  # 6
        b"\xff\xfe caf\xe9 not utf-8",  # 7
        b"A" * 200_000,  # 8: over-long
        b"",  # 9: blank lines are no problem
        b"(1.000004) can0 104#01020304 R",  # 10
        b"(1.000005) can0 105#02",  # 11: last line without newline
    ]
    path = tmp_path / "garbled.log"
    path.write_bytes(b"\n".join(lines))
    messages, problems = _read(path)
    assert [m.arbitration_id for m in messages] == [0x100, 0x101, 0x103, 0x104, 0x105]
    assert [m.timestamp for m in messages] == [1.0, 1.000001, 1.000003, 1.000004, 1.000005]
    assert [p.location for p in problems] == ["line 2", "line 4", "line 5", "line 7", "line 8"]
    assert all(p.path == str(path) for p in problems)
    assert "'garbage here'" in problems[0].reason
    assert "'(1.0) can0 12'" in problems[1].reason
    assert "ZZ" in problems[2].reason
    assert "UTF-8" in problems[3].reason
    assert str(MAX_LINE_BYTES) in problems[4].reason
    assert all(len(p.reason) < 200 for p in problems)
    assert str(problems[0]).startswith(f"{path}:line 2: unparseable candump line: 'garbage here'")


def test_problems_come_before_the_messages_after_them(tmp_path: Path) -> None:
    path = tmp_path / "first-bad.log"
    path.write_text("junk\n(1.0) can0 100#00\nmore junk\n(2.0) can0 101#00\n")
    events: list[str | int] = []
    for message in read_log(path, lambda problem: events.append(problem.location)):
        events.append(message.arbitration_id)
    assert events == ["line 1", 0x100, "line 3", 0x101]


def test_crlf_and_byte_order_mark(tmp_path: Path) -> None:
    path = tmp_path / "windows.log"
    path.write_bytes(b"\xef\xbb\xbf(1.0) can0 100#00 R\r\n(2.0) can0 101#0102 R\r\n")
    messages, problems = _read(path)
    assert problems == []
    assert [bytes(m.data) for m in messages] == [b"\x00", b"\x01\x02"]


def _inject(path: Path, after_prefix: str, bad: str) -> int:
    """Insert ``bad`` after the first line starting with ``after_prefix``; its line number."""
    lines = path.read_text().splitlines(keepends=True)
    index = next(i for i, line in enumerate(lines) if line.lstrip().startswith(after_prefix))
    lines.insert(index + 1, bad)
    path.write_text("".join(lines), newline="")
    return index + 2


@pytest.mark.parametrize(
    ("suffix", "after", "bad"),
    [
        (".asc", "0.617285", "   0.700000 1  1ZZ             Rx   d 2 01 02\n"),
        (".csv", "1700000000.617285", "1700000000.7,0xZZ,0,0,0,2,AQI=\n"),
        (".trc", "51", "     52       700.000 DT  1     01ZZ Rx -  2    01 02\r\n"),
        (".trc", "51", "     52       700.000 DT  1\r\n"),  # python-can skips it silently
    ],
)
def test_garbled_line_mid_file_keeps_reader_state(
    tmp_path: Path, suffix: str, after: str, bad: str
) -> None:
    sent = _messages()
    path = tmp_path / f"drive{suffix}"
    _write(path, sent)
    lineno = _inject(path, after, bad)
    back, problems = _read(path)
    assert [p.location for p in problems] == [f"line {lineno}"]
    _check_round_trip(path.name, back, sent)  # every frame, absolute (ASC: its own) time


def test_asc_number_base_survives_a_bad_line(tmp_path: Path) -> None:
    path = tmp_path / "dec.asc"
    path.write_text(
        "date Mon Nov 13 10:00:00.000 am 2023\n"
        "base dec  timestamps absolute\n"
        "internal events logged\n"
        "Begin Triggerblock Mon Nov 13 10:00:00.000 am 2023\n"
        "   0.000000 Start of measurement\n"
        "   1.000000 1  100             Rx   d 2 01 02\n"
        "   2.000000 1  1ZZ             Rx   d 2 01 02\n"
        "   2.500000 1  101             Rx   d\n"
        "   3.000000 1  200             Rx   d 2 10 20\n"
        "End TriggerBlock\n"
    )
    messages, problems = _read(path)
    assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in messages] == [
        (100, b"\x01\x02", 1.0),
        (200, b"\x0a\x14", 3.0),  # still decimal after the bad lines
    ]
    assert [p.location for p in problems] == ["line 7", "line 8"]


def test_csv_blank_lines_and_bad_header(tmp_path: Path) -> None:
    path = tmp_path / "odd.csv"
    path.write_bytes(
        b"\xfftimestamp,arbitration_id,extended,remote,error,dlc,data\n"
        b"1700000000.5,0x123,0,0,0,2,AQI=\n"
        b"\n"
        b"1700000002.5,0x124,1,0,0,2,AQI=\n"
    )
    messages, problems = _read(path)
    assert [(m.arbitration_id, m.is_extended_id) for m in messages] == [
        (0x123, False),
        (0x124, True),
    ]
    assert [p.location for p in problems] == ["line 1"]  # the non-UTF-8 header, nothing else


def test_trc_without_usable_header_is_not_a_log(tmp_path: Path) -> None:
    path = tmp_path / "headless.trc"
    path.write_text(
        ";$FILEVERSION=2.1\n;$STARTTIME=45243.5\n      1       1.000 DT  1  0123 Rx -  0\n"
    )
    with pytest.raises(LogFormatError, match="not a TRC log"):
        list(read_log(path))


def test_trc_with_only_a_header(tmp_path: Path) -> None:
    path = tmp_path / "header-only.trc"
    path.write_text(";$FILEVERSION=2.1\n;$STARTTIME=45243.5\n;$COLUMNS=N,O,T,B,I,d,R,L,D\n;\n")
    assert _read(path) == ([], [])


def test_logs_without_messages(tmp_path: Path) -> None:
    for suffix in (".blf", ".mf4", ".csv", ".asc"):
        path = tmp_path / f"none{suffix}"
        open_log_writer(path).stop()
        assert _read(path) == ([], []), suffix


# --------------------------------------------------------------------------------------------
# not a log at all


def _png_like() -> bytes:
    return b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + random.Random(2).randbytes(4000)


NOT_LOGS: dict[str, Callable[[], bytes]] = {
    "random": lambda: random.Random(1).randbytes(200_000),
    "png": _png_like,
    "nul": lambda: b"\x00" * 1024**2,
    "json": lambda: json.dumps({"frames": [{"id": 1, "data": [1, 2]}] * 50}, indent=2).encode(),
    "json-one-line": lambda: json.dumps({"frames": [1, 2, 3]}).encode(),
}


@pytest.mark.parametrize("kind", NOT_LOGS)
def test_not_a_candump_log(tmp_path: Path, kind: str) -> None:
    path = tmp_path / f"{kind}.log"
    path.write_bytes(NOT_LOGS[kind]())
    problems: list[LogProblem] = []
    start = time.perf_counter()
    with pytest.raises(LogFormatError) as info:
        list(read_log(path, problems.append))
    assert time.perf_counter() - start < 15.0  # a hang guard, not a speed test
    assert "not a candump log" in _one_line_error(info.value, path)
    assert info.value.exit_code == 65
    assert problems == []  # the error says it all


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".csv"])
@pytest.mark.parametrize("ascii_only", [False, True])
def test_random_bytes_are_not_a_text_log_of_any_format(
    tmp_path: Path, suffix: str, ascii_only: bool
) -> None:
    data = random.Random(3).randbytes(100_000)
    if ascii_only:  # valid UTF-8 throughout; python-can's ASC reader ignores every such line
        data = bytes(b & 0x7F for b in data)
    path = tmp_path / f"random{suffix}"
    path.write_bytes(data)
    with pytest.raises(LogFormatError, match=r"not an? (ASC|TRC|CSV) log"):
        list(read_log(path))


@pytest.mark.parametrize("suffix", [*READ_SUFFIXES, ".log.gz", ".blf.gz"])
def test_empty_file_is_a_log_of_no_messages(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    assert _read(path) == ([], [])


def test_empty_gzip_stream(tmp_path: Path) -> None:
    path = tmp_path / "empty.log.gz"
    path.write_bytes(gzip.compress(b""))
    assert _read(path) == ([], [])


@pytest.mark.parametrize("suffix", [".blf", ".mf4", ".blf.gz"])
def test_text_file_named_as_binary_format(
    tmp_path: Path, suffix: str, capfd: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / f"text{suffix}"
    text = b"(1.0) can0 123#0011 R\n" * 50
    path.write_bytes(gzip.compress(text) if suffix.endswith(".gz") else text)
    with pytest.raises(LogFormatError) as info:
        list(read_log(path))
    assert "not a" in _one_line_error(info.value, path)
    assert capfd.readouterr().err == ""  # no traceback from asammdf's finaliser either


def test_text_file_named_gz(tmp_path: Path) -> None:
    path = tmp_path / "plain.log.gz"
    path.write_text("(1.0) can0 123#00\n")
    with pytest.raises(LogFormatError, match="not gzip-compressed"):
        list(read_log(path))


# --------------------------------------------------------------------------------------------
# damaged binary and compressed logs


def test_truncated_blf_yields_what_is_there_then_fails(tmp_path: Path) -> None:
    sent = [
        can.Message(timestamp=T0 + i * 1e-3, arbitration_id=i % 0x800, data=bytes([i % 256] * 8))
        for i in range(20_000)
    ]
    whole = tmp_path / "whole.blf"
    _write(whole, sent)
    data = whole.read_bytes()
    for cut in (len(data) // 2, len(data) - 5, 150, 170):
        path = tmp_path / f"cut{cut}.blf"
        path.write_bytes(data[:cut])
        got: list[can.Message] = []
        problems: list[LogProblem] = []
        with pytest.raises(LogFormatError) as info:
            got.extend(read_log(path, problems.append))
        _one_line_error(info.value, path)
        assert len(problems) == 1 and problems[0].location.startswith("byte ")
        assert [m.arbitration_id for m in got] == [m.arbitration_id for m in sent[: len(got)]]
        if cut == len(data) // 2:
            assert 5_000 < len(got) < 15_000


def test_corrupt_blf_container(tmp_path: Path) -> None:
    path = tmp_path / "corrupt.blf"
    _write(
        path,
        [can.Message(timestamp=T0 + i, arbitration_id=1, data=b"12345678") for i in range(20_000)],
    )
    data = bytearray(path.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 50] = b"x" * 50
    path.write_bytes(bytes(data))
    count = 0
    with pytest.raises(LogFormatError, match="unreadable BLF data"):
        for _ in read_log(path, lambda p: None):
            count += 1
    assert count > 1000


def test_blf_with_absurd_object_size_does_not_read_the_file_into_memory(tmp_path: Path) -> None:
    path = tmp_path / "huge-object.blf"
    _write(path, [can.Message(timestamp=T0, arbitration_id=1, data=b"1")])
    data = bytearray(path.read_bytes())
    data[144 + 8 : 144 + 12] = (2**31).to_bytes(4, "little")  # first object's size field
    path.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match="corrupt size field"):
        list(read_log(path, lambda p: None))


def test_truncated_gzip_yields_every_complete_line_then_fails(tmp_path: Path) -> None:
    text = b"".join(b"(%d.000000) can0 123#0011223344556677 R\n" % i for i in range(50_000))
    path = tmp_path / "cut.log.gz"
    packed = gzip.compress(text)
    path.write_bytes(packed[:-3])  # only the trailer is missing
    got: list[can.Message] = []
    problems: list[LogProblem] = []
    with pytest.raises(LogFormatError, match="gzip stream truncated"):
        got.extend(read_log(path, problems.append))
    assert len(got) == 50_000
    assert [p.location for p in problems] == ["line 50001"]
    path.write_bytes(packed[: len(packed) // 2])
    got.clear()
    with pytest.raises(LogFormatError):
        got.extend(read_log(path, lambda p: None))
    assert 10_000 < len(got) < 50_000
    assert [m.timestamp for m in got] == [float(i) for i in range(len(got))]


def test_truncated_mf4(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    whole = tmp_path / "whole.mf4"
    _write(whole, _messages(50))
    data = whole.read_bytes()
    hook = sys.unraisablehook
    for cut in (10, 100, len(data) // 2, len(data) - 10):
        path = tmp_path / f"cut{cut}.mf4"
        path.write_bytes(data[:cut])
        with pytest.raises(LogFormatError) as info:
            list(read_log(path))
        assert "not an MF4 log" in _one_line_error(info.value, path)
    assert sys.unraisablehook is hook
    assert capfd.readouterr().err == ""


# --------------------------------------------------------------------------------------------
# usage errors


@pytest.mark.parametrize("name", ["drive.txt", "drive", "drive.db", "drive.gz", "drive.mf4.gz"])
def test_unsupported_suffix(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    path.write_bytes(b"")
    with pytest.raises(LogFormatError) as info:  # not a log (65), like one whose content is not
        read_log(path)
    assert str(path) in str(info.value)
    assert ".log" in str(info.value) and ".blf" in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.log"
    with pytest.raises(InputDataError) as info:
        read_log(path)  # raised at the call, before iterating
    assert str(info.value) == f"{path}: no such file"


def test_mf4_without_asammdf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "drive.mf4"
    path.write_bytes(b"")
    monkeypatch.setattr(can.io.mf4, "asammdf", None)
    with pytest.raises(UsageError, match=r"pip install 'roadfriction\[mf4\]'"):
        read_log(path)
    with pytest.raises(UsageError, match=r"roadfriction\[mf4\]"):
        open_log_writer(path)


def test_writer_errors(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"unknown CAN log format '\.txt'"):
        open_log_writer(tmp_path / "out.txt")
    with pytest.raises(UsageError, match=r"gzip-compressed \.blf"):
        open_log_writer(tmp_path / "out.blf.gz")
    for name in ("missing-dir/out.log", "missing-dir/out.blf", "missing-dir/out.log.gz"):
        path = tmp_path / name
        with pytest.raises(LogWriteError) as info:
            open_log_writer(path)
        assert str(info.value) == f"{path}: cannot create (No such file or directory)"
        assert isinstance(info.value, RoadFrictionError)
        assert info.value.exit_code == EX_CANTCREAT


# --------------------------------------------------------------------------------------------
# problem callback


def test_default_problem_handler_logs_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "one-bad.log"
    path.write_text("(1.0) can0 100#00\njunk\n")
    with caplog.at_level(logging.WARNING, logger="service.io.can_log"):
        assert len(list(read_log(path))) == 1
    assert [r.getMessage() for r in caplog.records] == [
        f"{path}:line 2: unparseable candump line: 'junk' "
        "(ValueError: not enough values to unpack (expected 3, got 1))"
    ]


@pytest.mark.parametrize("bad", [b"junk", b"\xff\xfe"])
def test_an_exception_from_the_callback_propagates(tmp_path: Path, bad: bytes) -> None:
    path = tmp_path / "callback.log"
    path.write_bytes(b"(1.0) can0 100#00\n" + bad + b"\n(2.0) can0 101#00\n")

    def refuse(problem: LogProblem) -> None:
        raise KeyError(problem.location)

    with pytest.raises(KeyError, match="line 2"):
        list(read_log(path, refuse))


# --------------------------------------------------------------------------------------------
# bounded memory


def test_two_gigabytes_without_a_newline(tmp_path: Path) -> None:
    path = tmp_path / "sparse.log"
    with path.open("wb") as f:
        f.truncate(2 * 1024**3)
    tracemalloc.start()
    start = time.perf_counter()
    try:
        with pytest.raises(LogFormatError) as info:
            list(read_log(path))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - start < 30.0  # a hang guard, not a speed test
    assert peak < 10 * 1024**2
    assert "longer than" in _one_line_error(info.value, path)


def test_long_hole_inside_a_log_is_skipped_in_bounded_memory(tmp_path: Path) -> None:
    path = tmp_path / "hole.log"
    with path.open("wb") as f:
        f.write(b"(1.0) can0 100#00\n")
        f.seek(64 * 1024**2, 1)  # a crashed writer's zero-filled tail, then more frames
        f.write(b"\n(2.0) can0 101#00\n")
    tracemalloc.start()
    try:
        messages, problems = _read(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert [m.arbitration_id for m in messages] == [0x100, 0x101]
    assert [p.location for p in problems] == ["line 2"]
    assert peak < 10 * 1024**2


# --------------------------------------------------------------------------------------------
# the real recording


def test_real_recording_matches_python_can() -> None:
    path = RAV4 / "bus0.log.gz"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    expected = list(can.LogReader(path))
    got, problems = _read(path)
    assert problems == []
    assert len(got) == len(expected) == 53_800
    for mine, theirs in zip(got, expected, strict=True):
        assert mine.equals(theirs, timestamp_delta=0)
