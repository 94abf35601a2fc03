"""Replay = the daemon, for every frame python-can can read.

The daemon receives each frame from the kernel through python-can's SocketCAN interface and
gives the python-can message to :class:`service.processor.FrameProcessor`; ``replay`` reads a
recorded log with python-can's readers (behind ``service.io.can_log``: the raw-line ID filter,
the channel filter, the error-frame classes) and gives the messages to the same processor. For
generated frames (standard and extended IDs, remote frames, CAN FD, error frames with their
class bits and details, frames of another channel) around a braking maneuver of a valid drive,
written as ``candump -L`` lines in the spellings python-can accepts (ID case and padding, the
extended-frame flag, blanks, direction suffixes, line ends) or by python-can's own writers
(ASC, BLF, TRC, CSV, gzip), three properties must hold:

1. what replay hands the processor is what the daemon hands it: the kernel-filtered frames
   (mapped IDs and every error frame) of the bound channel, plus the log's first frame (it
   anchors the output cycle); without the ID filter, every frame;
2. the published frames and the maneuver verdicts are the same;
3. for the candump format, the daemon's message is built by python-can's own
   ``capture_message`` from the ``struct can_frame`` bytes the kernel delivers (a socket stand-in
   returns them, as ``recvmsg`` on a CAN_RAW socket does); for the other formats it is python-can's
   reader's message (those formats keep no error class, so both sides see the same).

Before the fixes this found (``docs/reliability.md``, "Replay and the daemon"), the ID filter
dropped frames spelled ``B0#…`` or with a tab before the ID (0 maneuvers where ``--no-filter``
found 5), and a bus-off or error-passive candump frame reached the processor as a data frame
of ID 0x40 or 0x04, so replay never showed FAULTY where the daemon did.
"""

from __future__ import annotations

import functools
import gzip
import json
import random
import socket
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest
from can.interfaces.socketcan import constants as sc
from can.interfaces.socketcan.socketcan import (
    CAN_FRAME_HEADER_STRUCT,
    RECEIVED_TIMESTAMP_STRUCT,
    capture_message,
)
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from conftest import REPO
from service.cli import main
from service.core.estimator import VehicleRecord
from service.io.can_log import ChannelFilter, IdFilter, channel_name, read_log
from service.io.events_jsonl import vehicle_event_dict
from service.replay import Replayer

sys.path.insert(0, str(REPO / "benchmarks"))

from fuzz_frames import build_processor, valid_stream

CONFIG = REPO / "config.yaml"
DRIVE = REPO / "examples" / "two_surfaces.log"
MAPPED = (0xB0, 0xD0)  # WheelSpeeds and BrakeStatus of the default configuration
EFF, RTR, ERR = sc.CAN_EFF_FLAG, sc.CAN_RTR_FLAG, sc.CAN_ERR_FLAG
CAN_ERR_MASK, CAN_EFF_MASK, CAN_SFF_MASK = 0x1FFFFFFF, 0x1FFFFFFF, 0x7FF  # linux/can.h
FD_LENGTHS = (12, 16, 20, 24, 32, 48, 64)


# -- the daemon's side: a kernel frame through python-can's SocketCAN code ---------------------

@dataclass(frozen=True)
class KernelFrame:
    """One frame as the kernel hands it to a CAN_RAW socket: ``can_id`` with its EFF/RTR/ERR
    flags, the payload (``len`` bytes; a remote frame's ``len`` is its DLC), CAN FD flags."""

    t: float
    channel: str
    can_id: int
    data: bytes
    fd: bool = False
    fd_flags: int = 0
    rtr_dlc: int = 0


class _CanRawSocket:
    """What ``recvmsg`` on a bound CAN_RAW socket returns for one frame (the bytes of
    ``struct can_frame``/``canfd_frame``, the SO_TIMESTAMPNS control message, the interface),
    for python-can's ``capture_message`` to decode as it decodes the daemon's frames."""

    def __init__(self, frame: KernelFrame) -> None:
        self._frame = frame

    def recvmsg(self, bufsize: int, ancbufsize: int) -> tuple[bytes, list[Any], int, Any]:
        f = self._frame
        size = f.rtr_dlc if f.can_id & RTR else len(f.data)
        payload = bytes(size) if f.can_id & RTR else f.data
        mtu_data = 64 if f.fd else 8
        head = CAN_FRAME_HEADER_STRUCT.pack(f.can_id, size, f.fd_flags if f.fd else 0, 0)
        ns = round(f.t * 1e9)
        stamp = RECEIVED_TIMESTAMP_STRUCT.pack(ns // 10**9, ns % 10**9)
        return (head + payload.ljust(mtu_data, b"\0"),
                [(socket.SOL_SOCKET, sc.SO_TIMESTAMPNS, stamp)], 0, (f.channel, 0))


def daemon_message(frame: KernelFrame) -> can.Message:
    """The message the daemon's bus gives the processor for ``frame``; stamped with the
    timestamp the log records (microseconds), which is all a log can replay."""
    msg = capture_message(_CanRawSocket(frame), get_channel=True)  # type: ignore[arg-type]
    assert msg is not None
    msg.timestamp = frame.t
    return msg


# -- the log's side: candump -L lines in spellings python-can accepts -------------------------

def _hex_case(text: str, rnd: random.Random) -> str:
    mode = rnd.randrange(3)
    if mode == 0:
        return text.upper()
    if mode == 1:
        return text.lower()
    return "".join(c.lower() if rnd.random() < 0.5 else c.upper() for c in text)


def _id_text(frame: KernelFrame, rnd: random.Random) -> str:
    """The ID as a candump line may spell it: what python-can's ``int(text, 16)`` and
    ``len(text) > 3`` read back as the same ID and frame format."""
    if frame.can_id & ERR:
        value = frame.can_id & (ERR | CAN_ERR_MASK)
        return _hex_case(f"{value:0{rnd.choice((8, 8, 9))}X}", rnd)
    if frame.can_id & EFF:
        value = frame.can_id & CAN_EFF_MASK
        if rnd.random() < 0.2:
            return _hex_case(f"{value | EFF:08X}", rnd)  # the flag, as the kernel has it
        width = max(4, len(f"{value:X}"))
        return _hex_case(f"{value:0{rnd.randint(width, 9)}X}", rnd)
    value = frame.can_id & CAN_SFF_MASK
    return _hex_case(f"{value:0{rnd.randint(len(f'{value:X}'), 3)}X}", rnd)


def candump_line(frame: KernelFrame, rnd: random.Random) -> str:
    """``(time) channel id#data [R|T]`` with blanks, cases and suffixes varied."""
    if frame.can_id & RTR:
        data = rnd.choice("Rr") + (str(frame.rtr_dlc) if frame.rtr_dlc else "")
    elif frame.fd:
        data = "#" + f"{frame.fd_flags:X}" + _hex_case(frame.data.hex(), rnd)
    else:
        data = _hex_case(frame.data.hex(), rnd)

    def blank() -> str:
        return rnd.choice((" ", " ", " ", "  ", "\t", " \t"))

    line = f"({frame.t:.6f}){blank()}{frame.channel}{blank()}{_id_text(frame, rnd)}#{data}"
    suffix = rnd.choice(("", " R", " T", " r", " t", "\t R", "  T"))
    lead = rnd.choice(("", "", "", " ", "\t"))
    tail = rnd.choice(("", "", " ", "\t"))
    return lead + line + suffix + tail + rnd.choice(("\n", "\n", "\r\n"))


# -- generated frames around a maneuver -------------------------------------------------------

@functools.cache
def drive() -> tuple[KernelFrame, ...]:
    """The default configuration's valid drive as kernel frames on can0, around its first
    two maneuvers (1001.5 s to 1014.5 s: 1,950 frames)."""
    out = []
    for m in valid_stream("default"):
        if 1001.5 <= m.timestamp <= 1014.5:
            out.append(KernelFrame(float(f"{m.timestamp:.6f}"), "can0", m.arbitration_id,
                                   bytes(m.data)))
    return tuple(out)


error_details = st.one_of(
    st.tuples(st.sampled_from((0x40, 0x44, 0x140, 0x100, 0x80, 0x08, 0x20)),
              st.sampled_from((0, 0x04, 0x08, 0x10, 0x20, 0x40))),
    st.tuples(st.just(0x04), st.sampled_from((0x01, 0x02, 0x04, 0x08, 0x10, 0x20, 0x40))),
    st.tuples(st.integers(0, CAN_ERR_MASK), st.integers(0, 255)),
)


@st.composite
def inserted(draw: st.DrawFn) -> tuple[str, int, int, bytes, bool, int, int]:
    """(channel, can_id with flags, rtr dlc, data, fd, fd flags, position weight)."""
    kind = draw(st.sampled_from(("mapped", "mapped", "unmapped", "extended", "remote", "fd",
                                 "error", "error", "error")))
    channel = draw(st.sampled_from(("can0", "can0", "can0", "can1")))
    data = draw(st.binary(min_size=0, max_size=8))
    can_id, rtr_dlc, fd, flags = 0, 0, False, 0
    if kind == "mapped":
        can_id = draw(st.sampled_from(MAPPED))
    elif kind == "unmapped":
        can_id = draw(st.integers(0, 0x7FF))
    elif kind == "extended":
        can_id = EFF | draw(st.one_of(st.sampled_from(MAPPED), st.integers(0, CAN_EFF_MASK)))
    elif kind == "remote":
        can_id = RTR | draw(st.sampled_from((*MAPPED, 0x123)))
        if draw(st.booleans()):
            can_id |= EFF
        rtr_dlc = draw(st.integers(0, 8))
        data = b""
    elif kind == "fd":
        can_id = draw(st.sampled_from((*MAPPED, 0x3E0, 0x555)))
        size = draw(st.sampled_from((*range(9), *FD_LENGTHS)))
        data = draw(st.binary(min_size=size, max_size=size))
        fd, flags = True, draw(st.integers(0, 3))
    else:
        error_class, detail = draw(error_details)
        can_id = ERR | error_class
        data = bytes([0, detail]) + draw(st.binary(min_size=6, max_size=6))
    return channel, can_id, rtr_dlc, data, fd, flags, draw(st.integers(0, 10**6))


def with_insertions(base: Sequence[KernelFrame], inserts: Sequence[Any]) -> list[KernelFrame]:
    """``base`` with the inserted frames at their positions, each stamped between its
    neighbours (or at the same time as one): timestamps never decrease."""
    frames = list(base)
    for channel, can_id, rtr_dlc, data, fd, flags, where in inserts:
        i = 1 + where % (len(frames) - 1)
        lo, hi = frames[i - 1].t, frames[i].t
        t = float(f"{(lo + hi) / 2 if where % 3 else lo:.6f}")
        t = min(max(t, lo), hi)
        frames.insert(i, KernelFrame(t, channel, can_id, data, fd, flags, rtr_dlc))
    return frames


# -- comparing ---------------------------------------------------------------------------------

def seen(msg: can.Message) -> tuple[Any, ...]:
    """What the processor can act on, normalised (a remote frame's data is not a payload; the
    direction flag is not used)."""
    return (msg.timestamp, channel_name(msg.channel), msg.arbitration_id, msg.is_extended_id,
            msg.is_remote_frame, msg.is_error_frame, msg.is_fd, msg.bitrate_switch,
            msg.error_state_indicator, msg.dlc,
            b"" if msg.is_remote_frame else bytes(msg.data))


def kernel_filtered(messages: Sequence[can.Message], ids: frozenset[tuple[int, bool]]
                    ) -> list[can.Message]:
    """What the daemon's kernel filter passes (mapped IDs and every error frame), after the
    log's first frame (replay always passes it: it anchors the output cycle)."""
    return messages[:1] + [m for m in messages[1:] if m.is_error_frame or (
        m.arbitration_id, m.is_extended_id) in ids]


Outputs = tuple[list[tuple[float, bytes]], list[dict[str, Any]]]
"""(published frames: time and data; vehicle verdicts as ``--events`` writes them)."""


def replay(path: Path, *, filter_ids: bool, channel: str | None) -> Outputs:
    """What ``replay`` publishes and decides for the log (a fresh factory-calibrated
    processor, as ``replay`` without ``--state``)."""
    published: list[tuple[float, bytes]] = []

    class _Out:
        def on_message_received(self, f: can.Message) -> None:
            published.append((f.timestamp, bytes(f.data)))

    replayer = Replayer(build_processor("default"), output_log=_Out(),  # type: ignore[arg-type]
                        filter_ids=filter_ids, channel=channel)
    result = replayer.run([path])
    assert result.fatal is None and not result.problems, result.problems[:3]
    # Where an event came from (vehicle, log, the id made of them, position) names the log
    # file, which the daemon's bus has no name for; the verdicts themselves must be equal.
    assert all(e["log"] == path.name and e["event_id"] for e in result.vehicle_events)
    return published, [{k: v for k, v in e.items() if k not in _PROVENANCE}
                       for e in result.vehicle_events]


_PROVENANCE = ("vehicle", "log", "event_id", "position")


def daemon(messages: Sequence[can.Message]) -> Outputs:
    """What the daemon's loop publishes and decides for the messages its bus delivers: each
    given to ``process``, then a ``tick`` at the last one's time (replay's end); a verdict
    with the qualifier in force when it was reached."""
    proc = build_processor("default")
    published: list[tuple[float, bytes]] = []
    verdicts: list[dict[str, Any]] = []

    def on_vehicle(record: VehicleRecord) -> None:
        now = proc.decoder.last_t
        verdicts.append(vehicle_event_dict(
            record, proc.qualifier(record.estimate.t_end if now is None else now)))

    proc.estimator.on_vehicle.add(on_vehicle)
    for m in messages:
        published += [(f.timestamp, bytes(f.data)) for f in proc.process(m)]
    if messages:
        published += [(f.timestamp, bytes(f.data)) for f in proc.tick(messages[-1].timestamp)]
    return published, verdicts


def _write_with_python_can(path: Path, messages: Sequence[can.Message]) -> Path:
    with can.Logger(str(path)) as writer:
        for m in messages:
            writer.on_message_received(m)
    return path


PROPERTY = settings(max_examples=30, deadline=None, derandomize=True,
                    phases=(Phase.explicit, Phase.generate),  # no shrinking: ~1 s an example
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@PROPERTY
@given(inserts=st.lists(inserted(), max_size=30), seed=st.integers(0, 2**32 - 1),
       channel=st.sampled_from((None, "can0")), packed=st.booleans())
def test_candump_replay_is_the_daemon(tmp_path_factory: pytest.TempPathFactory,
                                      inserts: list[Any], seed: int,
                                      channel: str | None, packed: bool) -> None:
    frames = with_insertions(drive(), inserts)
    rnd = random.Random(seed)
    text = "".join(candump_line(f, rnd) for f in frames).encode("utf-8")
    log = tmp_path_factory.mktemp("log") / ("drive.log.gz" if packed else "drive.log")
    log.write_bytes(gzip.compress(text) if packed else text)
    on_bus = [daemon_message(f) for f in frames if channel is None or f.channel == channel]
    ids = build_processor("default").mapped_ids
    cflt = None if channel is None else ChannelFilter(channel)
    problems: list[Any] = []
    read = list(read_log(log, problems.append, IdFilter(ids), cflt))
    assert problems == []
    assert [seen(m) for m in read] == [seen(m) for m in kernel_filtered(on_bus, ids)]
    unfiltered = list(read_log(log, problems.append, None,
                               None if channel is None else ChannelFilter(channel)))
    assert [seen(m) for m in unfiltered] == [seen(m) for m in on_bus]
    expected = daemon(on_bus)
    assert replay(log, filter_ids=True, channel=channel) == expected
    assert replay(log, filter_ids=False, channel=channel) == expected


@PROPERTY
@given(inserts=st.lists(inserted(), max_size=30),
       fmt=st.sampled_from((".asc", ".blf", ".trc", ".csv", ".blf.gz")))
def test_other_formats_replay_what_python_can_reads(tmp_path_factory: pytest.TempPathFactory,
                                                   inserts: list[Any], fmt: str) -> None:
    """For the formats python-can writes, the daemon's path is python-can's own reader's
    message to the processor (TRC keeps no remote, FD or error frames: python-can's writer
    leaves them out; ASC and BLF keep no error class)."""
    frames = with_insertions(drive(), inserts)
    folder = tmp_path_factory.mktemp("log")
    messages = [daemon_message(f) for f in frames]
    plain = fmt.removesuffix(".gz")
    log = _write_with_python_can(folder / f"drive{plain}", messages)
    if fmt.endswith(".gz"):
        packed = folder / f"drive{fmt}"
        packed.write_bytes(gzip.compress(log.read_bytes()))
        python_can = list(can.LogReader(str(log)))
        log = packed
    else:
        python_can = list(can.LogReader(str(log)))
    ids = build_processor("default").mapped_ids
    problems: list[Any] = []
    read = list(read_log(log, problems.append, IdFilter(ids)))
    assert problems == []
    assert [seen(m) for m in read] == [seen(m) for m in kernel_filtered(python_can, ids)]
    expected = daemon(python_can)
    assert replay(log, filter_ids=True, channel=None) == expected


def test_the_examples_reach_verdicts_and_faults() -> None:
    """The window the properties insert into has two maneuvers with verdicts, and a bus-off
    inserted into it makes the daemon publish FAULTY: the comparisons compare something."""
    published, verdicts = daemon([daemon_message(f) for f in drive()])
    assert len(verdicts) == 2 and len(published) > 120
    bus_off = ("can0", ERR | 0x40, 0, bytes(8), False, 0, 700)
    frames = with_insertions(drive(), [bus_off])
    faulty, _ = daemon([daemon_message(f) for f in frames])
    assert faulty != published
    assert any(f.can_id == ERR | 0x40 for f in frames)


# -- the two defects, through the command line ----------------------------------------------

def _summary(capsys: pytest.CaptureFixture[str], *args: str | Path) -> dict[str, Any]:
    rc = main(["replay", *map(str, args), "--config", str(CONFIG), "--no-progress", "--json"])
    out = capsys.readouterr()
    assert rc == 0 and "Traceback" not in out.err, out.err
    result: dict[str, Any] = json.loads(out.out)
    return result


@pytest.mark.parametrize("spelling", [
    (" 0B0#", " B0#"),          # the leading zero left out: python-can reads 0x0B0
    (" can0 0B0#", " can0\t0B0#"),  # a tab before the ID
    (" 0B0#", " 0b0#"),
    ("(", " ("),                 # a blank before the timestamp
])
def test_id_filter_keeps_every_spelling_python_can_reads(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], spelling: tuple[str, str]) -> None:
    """Regression: ``B0#…`` (or a tab before the ID) is WheelSpeeds to python-can, but the raw
    line filter looked for ``0B0``/``0b0`` after a space and dropped it: 0 maneuvers, where
    ``--no-filter`` found 5."""
    log = tmp_path / "respelled.log"
    log.write_text(DRIVE.read_text().replace(*spelling))
    clean = _summary(capsys, DRIVE)
    filtered = _summary(capsys, log)
    unfiltered = _summary(capsys, log, "--no-filter")
    assert clean["maneuvers"] == 5
    for s in (filtered, unfiltered):
        assert s["maneuvers"] == 5 and s["mapped_accepted"] == clean["mapped_accepted"]
        assert s["published_classes"] == clean["published_classes"]


@pytest.mark.parametrize(("line", "faulty"), [
    ("20000040#0000000000000000", True),   # bus-off
    ("20000004#0010000000000000", True),   # controller: RX error-passive
    ("20000004#0020000000000000", True),   # controller: TX error-passive
    ("20000004#0004000000000000", False),  # controller: RX warning only
    ("20000080#0000000000000000", False),  # a bus error (protocol violation), no state change
    ("20000040#", True),                   # bus-off, no details
    ("20000080#", True),                   # python-can's writer: every error frame, class lost
])
def test_candump_error_frames_keep_their_class(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str],
                                               line: str, faulty: bool) -> None:
    """Regression: python-can reads ``20000040#…`` (bus-off) and ``20000004#0010…``
    (error-passive) as extended data frames of ID 0x40 and 0x04; replay never published
    FAULTY where the daemon would. Now the daemon's classes hold, with and without the ID
    filter and with ``--channel``."""
    text = DRIVE.read_text().splitlines(keepends=True)
    at = next(i for i, ln in enumerate(text) if ln.startswith("(1020.000000)"))
    text.insert(at, f"(1020.000100) can0 {line}\n")
    log = tmp_path / "error.log"
    log.write_text("".join(text))
    daemon_side = daemon_message(KernelFrame(1020.0001, "can0", int(line.split("#")[0], 16),
                                             bytes.fromhex(line.split("#")[1])))
    for extra in ((), ("--no-filter",), ("--channel", "can0")):
        s = _summary(capsys, log, *extra)
        assert s["error_frames"] == 1
        assert ("FAULTY" in s["published_qualifiers"]) is faulty, (extra, s)
    if line.split("#")[1]:  # what a kernel can deliver: 8 data bytes
        proc = build_processor("default")
        proc.process(daemon_side)
        assert (proc.qualifier(1020.0002).name == "FAULTY") is faulty


def test_error_frames_of_another_channel_are_not_this_bus(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    """A bus-off on can1 is not the daemon's bus when it reads can0 (python-can gave candump
    error frames no channel, so ``--channel can0`` kept every one of them)."""
    text = DRIVE.read_text().splitlines(keepends=True)
    text.insert(3000, "(1020.000100) can1 20000040#0000000000000000\n")
    log = tmp_path / "other.log"
    log.write_text("".join(text))
    s = _summary(capsys, log, "--channel", "can0")
    assert s["error_frames"] == 0 and "FAULTY" not in s["published_qualifiers"]
    assert s["other_channels"] == {"can1": 1}
    s = _summary(capsys, log)
    assert s["error_frames"] == 1 and "FAULTY" in s["published_qualifiers"]
