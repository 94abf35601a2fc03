"""Smoke test of the real Linux CAN stack that the daemon relies on (python-can + socketcan).

Runs where a kernel with vcan0 up is available: in the test VM (``bash tests/vm/run.sh``),
or on a Linux machine with ``ip link add dev vcan0 type vcan && ip link set up vcan0``.
Elsewhere the whole module is skipped. The tests that change links (down, delete, qdisc)
need root and ``ip``/``tc``; they work on a temporary vcan interface of their own, so vcan0
stays untouched for the tests that run after these.

What is checked here is recorded in tests/vm/README.md ("What the kernel and python-can do").
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from vcan_link import CHANNEL, VCAN_MARKS

SO_RCVBUFFORCE = 33  # <asm-generic/socket.h>; not exported by the socket module
BURST = 10_000


pytestmark = VCAN_MARKS


def open_bus(channel: str = CHANNEL, **kwargs: object) -> can.BusABC:
    """The daemon's way of opening the bus."""
    return can.Bus(
        interface="socketcan",
        channel=channel,
        ignore_config=True,
        receive_own_messages=False,
        **kwargs,
    )


@pytest.fixture
def buses() -> Iterator[list[can.BusABC]]:
    """A list to put buses in; all are shut down at the end of the test."""
    opened: list[can.BusABC] = []
    yield opened
    for bus in opened:
        bus.shutdown()


def run(*argv: str) -> None:
    subprocess.run(argv, check=True, capture_output=True, text=True)


@pytest.fixture
def scratch_if() -> Iterator[str]:
    """A vcan interface of this test's own, up; deleted afterwards."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and ip(8) to change links")
    name = f"rfsmoke{os.getpid() % 100000}"
    subprocess.run(["ip", "link", "delete", name], capture_output=True, check=False)
    run("ip", "link", "add", "dev", name, "type", "vcan")
    run("ip", "link", "set", "up", name)
    yield name
    subprocess.run(["ip", "link", "delete", name], capture_output=True, check=False)


def recv_all(bus: can.BusABC, count: int, timeout: float = 10.0) -> list[can.Message]:
    """Up to ``count`` messages; stops at the first gap of ``timeout`` seconds."""
    got: list[can.Message] = []
    while len(got) < count:
        msg = bus.recv(timeout=timeout)
        if msg is None:
            break
        got.append(msg)
    return got


def force_rcvbuf(bus: can.BusABC, size: int = 8 << 20) -> int:
    sock: socket.socket = bus.socket  # type: ignore[attr-defined]
    sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, size)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def assert_can_error(exc: BaseException, code: int) -> None:
    """python-can wraps the socket's OSError: CanOperationError(error_code=errno)."""
    assert isinstance(exc, can.CanOperationError), repr(exc)
    assert exc.error_code == code, (exc.error_code, errno.errorcode.get(exc.error_code or 0))
    assert isinstance(exc.__cause__, OSError)
    assert exc.__cause__.errno == code


# --------------------------------------------------------------------------- basic traffic


def test_frames_pass_between_two_buses_with_monotonic_kernel_timestamps(
    buses: list[can.BusABC],
) -> None:
    tx, rx = open_bus(), open_bus()
    buses += [tx, rx]
    sent = [
        can.Message(arbitration_id=0x100 + i, data=bytes([i, 255 - i, 0xAA]), is_extended_id=False)
        for i in range(50)
    ]
    sent.append(can.Message(arbitration_id=0x18FEF100, data=b"\x01" * 8, is_extended_id=True))
    before = time.time()
    for msg in sent:
        tx.send(msg)
    got = recv_all(rx, len(sent), timeout=5)
    after = time.time()

    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in sent
    ]
    assert all(m.dlc == len(m.data) and not m.is_error_frame and m.channel == CHANNEL for m in got)
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps), "kernel timestamps go backwards"
    # SO_TIMESTAMPNS stamps are CLOCK_REALTIME (comparable to time.time()).
    assert before - 0.5 <= stamps[0] <= stamps[-1] <= after + 0.5
    # receive_own_messages=False: the sender does not see its own frames.
    assert tx.recv(timeout=0.2) is None


def test_every_frame_on_vcan_counts_as_locally_sent(buses: list[can.BusABC]) -> None:
    """On vcan all frames originate on this host: the kernel flags them MSG_DONTROUTE and
    python-can reports is_rx=False even on the receiving bus (real hardware: is_rx=True)."""
    tx, rx = open_bus(), open_bus()
    buses += [tx, rx]
    tx.send(can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False))
    msg = rx.recv(timeout=5)
    assert msg is not None
    assert msg.is_rx is False


def test_error_frames_are_received_unless_ignored(buses: list[can.BusABC]) -> None:
    """python-can sets CAN_RAW_ERR_FILTER to all classes by default
    (ignore_rx_error_frames=False)."""
    tx, rx, rx_quiet = open_bus(), open_bus(), open_bus(ignore_rx_error_frames=True)
    buses += [tx, rx, rx_quiet]
    tx.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8)))
    tx.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
    err = rx.recv(timeout=5)
    assert err is not None and err.is_error_frame and err.arbitration_id == 0x004
    quiet = rx_quiet.recv(timeout=5)
    assert quiet is not None and not quiet.is_error_frame and quiet.arbitration_id == 0x123


def test_so_rcvbufforce_raises_the_receive_buffer(buses: list[can.BusABC]) -> None:
    rx = open_bus()
    buses.append(rx)
    default = rx.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)  # type: ignore[attr-defined]
    if os.geteuid() != 0:
        pytest.skip("SO_RCVBUFFORCE needs CAP_NET_ADMIN")
    # The kernel doubles the value (bookkeeping overhead) and ignores net.core.rmem_max.
    assert force_rcvbuf(rx, 8 << 20) == 2 * (8 << 20) > default


# --------------------------------------------------------------------------- link events


def test_link_down_gives_enetdown_and_up_recovers(
    buses: list[can.BusABC], scratch_if: str
) -> None:
    tx, rx = open_bus(scratch_if), open_bus(scratch_if)
    buses += [tx, rx]
    msg = can.Message(arbitration_id=0x321, data=b"\x11\x22", is_extended_id=False)

    run("ip", "link", "set", "down", scratch_if)
    with pytest.raises(can.CanOperationError) as sent:
        tx.send(msg)
    assert_can_error(sent.value, errno.ENETDOWN)
    # The receiving socket gets the event too: one recv raises ENETDOWN, then it just waits.
    with pytest.raises(can.CanOperationError) as received:
        rx.recv(timeout=1)
    assert_can_error(received.value, errno.ENETDOWN)
    assert rx.recv(timeout=0.2) is None

    run("ip", "link", "set", "up", scratch_if)
    tx.send(msg)  # the same bus objects work again: no reopen needed after down/up
    got = rx.recv(timeout=5)
    assert got is not None and bytes(got.data) == b"\x11\x22"


def test_link_delete_gives_enodev_and_needs_a_new_bus(
    buses: list[can.BusABC], scratch_if: str
) -> None:
    tx, rx = open_bus(scratch_if), open_bus(scratch_if)
    buses += [tx, rx]
    msg = can.Message(arbitration_id=0x321, data=b"\x33", is_extended_id=False)

    run("ip", "link", "delete", scratch_if)
    # The receiver gets ENODEV once; afterwards the socket is unbound and recv only times out.
    with pytest.raises(can.CanOperationError) as received:
        rx.recv(timeout=1)
    assert_can_error(received.value, errno.ENODEV)
    assert rx.recv(timeout=0.2) is None
    # The sender's interface index is gone: ENXIO ("No such device or address").
    with pytest.raises(can.CanOperationError) as sent:
        tx.send(msg)
    assert_can_error(sent.value, errno.ENXIO)
    # Opening a bus on a missing interface raises a bare OSError, not a CanError.
    with pytest.raises(OSError) as opened:
        open_bus(scratch_if)
    assert not isinstance(opened.value, can.CanError)
    assert opened.value.errno == errno.ENODEV

    run("ip", "link", "add", "dev", scratch_if, "type", "vcan")
    run("ip", "link", "set", "up", scratch_if)
    # The old buses stay dead (the new link has a new ifindex) ...
    with pytest.raises(can.CanOperationError) as resent:
        tx.send(msg)
    assert_can_error(resent.value, errno.ENXIO)
    # ... new ones work.
    tx2, rx2 = open_bus(scratch_if), open_bus(scratch_if)
    buses += [tx2, rx2]
    tx2.send(msg)
    got = rx2.recv(timeout=5)
    assert got is not None and bytes(got.data) == b"\x33"
    assert rx.recv(timeout=0.2) is None


def test_full_tx_queue_gives_enobufs(buses: list[can.BusABC], scratch_if: str) -> None:
    """A real controller's queue fills up at the bus rate; a slow qdisc stands in for it.
    python-can does not retry: send() raises ENOBUFS, even with a timeout."""
    if shutil.which("tc") is None:
        pytest.skip("needs tc(8)")
    tx = open_bus(scratch_if)
    buses.append(tx)
    run("tc", "qdisc", "add", "dev", scratch_if, "root", "tbf", "rate", "8kbit", "burst",
        "100", "limit", "200")
    msg = can.Message(arbitration_id=0x321, data=bytes(8), is_extended_id=False)
    with pytest.raises(can.CanOperationError) as full:
        for _ in range(1000):
            tx.send(msg, timeout=0.1)
    assert_can_error(full.value, errno.ENOBUFS)

    run("tc", "qdisc", "del", "dev", scratch_if, "root")
    tx.send(msg)  # the bus recovers by itself once the queue drains


# --------------------------------------------------------------------------- bursts


def _counter_message(i: int) -> can.Message:
    return can.Message(arbitration_id=0x200, data=i.to_bytes(4, "little"), is_extended_id=False)


def test_burst_is_received_complete_with_forced_rcvbuf(buses: list[can.BusABC]) -> None:
    """10,000 frames sent back to back, read only afterwards: a forced 8 MiB receive buffer
    holds them all."""
    if os.geteuid() != 0:
        pytest.skip("SO_RCVBUFFORCE needs CAP_NET_ADMIN")
    tx, rx = open_bus(), open_bus()
    buses += [tx, rx]
    force_rcvbuf(rx)
    for i in range(BURST):
        tx.send(_counter_message(i))
    got = recv_all(rx, BURST + 1, timeout=2)
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(BURST))


def test_burst_overflows_the_default_rcvbuf_silently(buses: list[can.BusABC]) -> None:
    """Why the daemon forces its buffer: with the default one (net.core.rmem_default) an
    unread socket keeps only a few hundred frames, and the kernel drops the rest without
    any error on the socket."""
    tx, rx = open_bus(), open_bus()
    buses += [tx, rx]
    for i in range(BURST):
        tx.send(_counter_message(i))
    got = recv_all(rx, BURST, timeout=2)
    counters = [int.from_bytes(m.data, "little") for m in got]
    assert 0 < len(counters) < BURST
    assert counters == list(range(len(counters)))  # the oldest are kept, the rest dropped


@pytest.mark.skipif(shutil.which("cangen") is None, reason="needs can-utils")
def test_burst_from_cangen_is_received_complete(buses: list[can.BusABC]) -> None:
    if os.geteuid() != 0:
        pytest.skip("SO_RCVBUFFORCE needs CAP_NET_ADMIN")
    rx = open_bus()
    buses.append(rx)
    force_rcvbuf(rx)
    run("cangen", CHANNEL, "-g", "0", "-n", str(BURST), "-I", "2A5", "-L", "8", "-D", "i")
    got = recv_all(rx, BURST + 1, timeout=2)
    assert len(got) == BURST
    assert {m.arbitration_id for m in got} == {0x2A5}
    # -D i: the payload is an incrementing counter in the first byte (and carries over)
    assert [m.data[0] for m in got[:300]] == [i % 256 for i in range(300)]


def _receivers_on(channel: str) -> int:
    try:
        text = Path("/proc/net/can/rcvlist_all").read_text()
    except OSError:
        return -1
    return sum(1 for line in text.splitlines() if line.split()[:1] == [channel])


@pytest.mark.skipif(shutil.which("candump") is None, reason="needs can-utils")
def test_burst_to_candump_is_received_complete(buses: list[can.BusABC]) -> None:
    if os.geteuid() != 0:
        pytest.skip("candump -r uses SO_RCVBUFFORCE, which needs CAP_NET_ADMIN")
    tx = open_bus()
    buses.append(tx)
    before = _receivers_on(CHANNEL)
    dump = subprocess.Popen(
        ["candump", "-L", "-n", str(BURST), "-r", str(8 << 20), CHANNEL],
        stdout=subprocess.PIPE,
        text=True,
    )
    with contextlib.ExitStack() as stack:
        stack.callback(dump.kill)
        deadline = time.monotonic() + 60
        while _receivers_on(CHANNEL) <= before and time.monotonic() < deadline:
            time.sleep(0.05)  # until candump's socket is bound
        for i in range(BURST):
            tx.send(_counter_message(i))
        out, _ = dump.communicate(timeout=120)
    lines = out.splitlines()
    assert dump.returncode == 0
    assert len(lines) == BURST
    # "(1700000000.123456) vcan0 200#00000000"
    frames = [line.split()[2] for line in lines]
    assert frames[:3] == ["200#00000000", "200#01000000", "200#02000000"]
    assert frames[-1] == "200#" + (BURST - 1).to_bytes(4, "little").hex().upper()
