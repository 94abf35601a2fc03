"""What ``service.io.can_log`` relies on in python-can, each checked against python-can itself.

When a python-can release changes one of these, this file fails by name, before a hostile-log
test fails somewhere less obvious. ``pyproject.toml`` pins python-can to the minor series these
pass on; a new series is taken once they pass on it.
"""

from __future__ import annotations

import io
import logging
from importlib.metadata import version
from pathlib import Path

import can
import can.io.mf4
import pytest
from can.io.asc import ASCReader
from can.io.blf import BLFReader, BLFWriter
from can.io.canutils import CanutilsLogReader
from can.io.csv import CSVReader
from can.io.trc import TRCReader

from service.io.can_log.asc import AscSession
from service.io.can_log.csv import CsvSession
from service.io.can_log.trc import SHORT_LINE, TRC_LOGGER, TrcSession


class _Lines:
    """The smallest file a text reader accepts, as :class:`service.io.can_log.text.LineSource`
    is: ``__iter__``/``__next__`` over lines, ``close``; with a line to give first."""

    def __init__(self, text: str) -> None:
        self._lines = iter(text.splitlines(keepends=True))
        self.pushed: str | None = None

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        if self.pushed is not None:
            line, self.pushed = self.pushed, None
            return line
        return next(self._lines)

    def close(self) -> None:
        pass


def _resumed(reader: can.io.generic.TextIOMessageReader, file: _Lines,
             resume_line: str | None) -> tuple[list[can.Message], int]:
    """Iterate ``reader``, iterating it again (``resume_line`` first) after each failure."""
    out: list[can.Message] = []
    failures = 0
    while True:
        try:
            for message in reader:
                out.append(message)
            return out, failures
        except ValueError:
            failures += 1
            if resume_line is not None:
                file.pushed = resume_line


def test_version_is_the_pinned_series() -> None:
    major, minor = (int(p) for p in version("python-can").split(".")[:2])
    assert (major, minor) == (4, 6)


def test_text_readers_take_any_iterable_of_lines() -> None:
    text = "(1.5) can0 123#0102\n"
    [msg] = list(CanutilsLogReader(_Lines(text)))  # type: ignore[arg-type]
    assert (msg.arbitration_id, bytes(msg.data), msg.timestamp) == (0x123, b"\x01\x02", 1.5)


def test_asc_reader_resumed_with_an_empty_line_keeps_its_number_base() -> None:
    text = ("date Mon Nov 13 10:00:00.000 am 2023\nbase dec  timestamps absolute\n"
            "internal events logged\n"
            "   1.000000 1  100             Rx   d 2 01 02\n"
            "   2.000000 1  1ZZ             Rx   d 2 01 02\n"
            "   3.000000 1  200             Rx   d 2 10 20\n")
    file = _Lines(text)
    reader = ASCReader(file)  # type: ignore[arg-type]
    messages, failures = _resumed(reader, file, AscSession.resume_line)
    assert failures == 1
    assert [m.arbitration_id for m in messages] == [100, 200]  # decimal after the resume
    assert reader.date is not None and reader.timestamps_format == "absolute"


def test_trc_reader_resumed_with_an_empty_line_keeps_its_columns() -> None:
    text = (";$FILEVERSION=2.1\n;$STARTTIME=45243.5\n;$COLUMNS=N,O,T,B,I,d,R,L,D\n"
            "      1       1.000 DT  1     0123 Rx -  2    01 02\n"
            "      2       2.000 DT  1     01ZZ Rx -  2    01 02\n"
            "      3       3.000 DT  1     0124 Rx -  2    03 04\n")
    file = _Lines(text)
    messages, failures = _resumed(TRCReader(file), file,  # type: ignore[arg-type]
                                  TrcSession.resume_line)
    assert failures == 1
    assert [m.arbitration_id for m in messages] == [0x123, 0x124]


def test_trc_reader_logs_the_short_line_it_skips(caplog: pytest.LogCaptureFixture) -> None:
    text = (";$FILEVERSION=2.1\n;$STARTTIME=45243.5\n;$COLUMNS=N,O,T,B,I,d,R,L,D\n"
            "      1       1.000 DT  1\n"
            "      2       2.000 DT  1     0124 Rx -  2    03 04\n")
    with caplog.at_level(logging.WARNING, logger=TRC_LOGGER):
        messages = list(TRCReader(_Lines(text)))  # type: ignore[arg-type]
    assert [m.arbitration_id for m in messages] == [0x124]
    [record] = [r for r in caplog.records if r.name == TRC_LOGGER]
    assert record.msg == SHORT_LINE
    assert record.args == ("1       1.000 DT  1",)


def test_trc_reader_fails_on_a_bad_header_alone() -> None:
    """The header check reads the leading ';' lines with a reader of their own."""
    with pytest.raises(ValueError, match="column"):
        list(TRCReader(io.StringIO(";$FILEVERSION=2.1\n;$STARTTIME=45243.5\n\n")))
    assert list(TRCReader(io.StringIO(";$FILEVERSION=2.1\n;$STARTTIME=45243.5\n"
                                      ";$COLUMNS=N,O,T,B,I,d,R,L,D\n\n"))) == []


def test_csv_reader_skips_one_line_then_parses_every_line() -> None:
    file = _Lines("1700000000.5,0x123,0,0,0,2,AQI=\n")
    file.pushed = CsvSession.start_line
    [msg] = list(CSVReader(file))  # type: ignore[arg-type]
    assert msg.arbitration_id == 0x123
    with pytest.raises(ValueError):  # a blank line is not skipped: it raises
        list(CSVReader(_Lines("header\n\n")))  # type: ignore[arg-type]


def test_candump_reader_drops_error_classes() -> None:
    """What ``candump.with_error_class`` repairs: a bus-off line read as an extended data
    frame of ID 0x40, and a bus-error line as an error frame without its class or channel."""
    bus_off, bus_error = CanutilsLogReader(_Lines(  # type: ignore[arg-type]
        "(1.0) can0 20000040#0000000000000000\n(2.0) can0 20000080#0000000000000000\n"))
    assert not bus_off.is_error_frame
    assert (bus_off.arbitration_id, bus_off.is_extended_id) == (0x40, True)
    assert bus_error.is_error_frame and bus_error.channel is None


def test_candump_reader_id_rules() -> None:
    """The raw-line filter judges an ID text as python-can reads it: longer than three
    digits is extended, any spelling ``int(text, 16)`` takes."""
    short, long, prefixed = CanutilsLogReader(_Lines(  # type: ignore[arg-type]
        "(1.0) can0 B0#01\n(2.0) can0 000000B0#01\n(3.0) can0 0x0B0#01\n"))
    assert (short.arbitration_id, short.is_extended_id) == (0xB0, False)
    assert (long.arbitration_id, long.is_extended_id) == (0xB0, True)
    assert (prefixed.arbitration_id, prefixed.is_extended_id) == (0xB0, True)


def test_blf_reader_reads_any_object_with_read(tmp_path: Path) -> None:
    """``blf.read_blf`` gives it :class:`service.io.blf_objects.BlfObjects`, not a file."""
    path = tmp_path / "one.blf"
    writer = BLFWriter(path)
    writer.on_message_received(can.Message(timestamp=1.0, arbitration_id=0x123, data=b"\x01"))
    writer.stop()
    data = path.read_bytes()

    class Reads:
        def __init__(self, raw: bytes) -> None:
            self._io = io.BytesIO(raw)

        def read(self, size: int = -1) -> bytes:
            return self._io.read(size)

        def close(self) -> None:
            pass

    [msg] = list(BLFReader(Reads(data)))  # type: ignore[arg-type]
    assert msg.arbitration_id == 0x123


def test_mf4_module_says_whether_asammdf_is_there() -> None:
    assert hasattr(can.io.mf4, "asammdf")
