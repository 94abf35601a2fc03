"""The daemon without a kernel CAN stack: sd_notify, journald logging, the bus manager's fault
handling with a scripted bus, and ``roadfriction run`` as a process on python-can's virtual
bus (signals, readiness, watchdog, reload, exit codes). The real-kernel checks on vcan are in
``tests/test_vcan_daemon.py`` (run inside the VM, ``tests/vm/run.sh``)."""

from __future__ import annotations

import errno
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from conftest import REPO, can_os_error
from service.daemon.bus import BusManager, BusState
from service.daemon.journal import JournalFormatter
from service.daemon.notify import Notifier


@pytest.fixture
def notify_socket(tmp_path: Path):  # type: ignore[no-untyped-def]
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(5.0)
    yield path, sock
    sock.close()


def _messages(sock: socket.socket, until: str, timeout: float = 10.0) -> list[str]:
    got: list[str] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        sock.settimeout(max(0.01, end - time.monotonic()))
        try:
            data = sock.recv(4096).decode()
        except TimeoutError:
            break
        got.append(data)
        if until in data:
            return got
    raise AssertionError(f"no {until!r} within {timeout} s; got {got}")


def test_notifier_speaks_to_a_path_and_an_abstract_socket(notify_socket) -> None:  # type: ignore[no-untyped-def]
    path, sock = notify_socket
    n = Notifier({"NOTIFY_SOCKET": str(path)})
    assert n.ready("up") and n.watchdog() and n.status("line\nbreak") and n.stopping()
    msgs = [sock.recv(4096).decode() for _ in range(4)]
    assert msgs[0].startswith("READY=1\nSTATUS=up\nMAINPID=")
    assert msgs[1] == "WATCHDOG=1" and msgs[2] == "STATUS=line break" and msgs[3] == "STOPPING=1"
    abstract = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    name = f"roadfriction-test-{os.getpid()}"
    abstract.bind("\0" + name)
    try:
        assert Notifier({"NOTIFY_SOCKET": "@" + name}).watchdog()
        assert abstract.recv(100) == b"WATCHDOG=1"
    finally:
        abstract.close()


def test_notifier_without_socket_or_with_a_dead_one_is_harmless(tmp_path: Path) -> None:
    assert not Notifier({}).ready("x")
    assert not Notifier({"NOTIFY_SOCKET": str(tmp_path / "missing")}).watchdog()


@pytest.mark.parametrize("env, interval", [
    ({"WATCHDOG_USEC": "4000000"}, 2.0),
    ({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())}, 2.0),
    ({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": "1"}, None),  # meant for another process
    ({"WATCHDOG_USEC": "bogus"}, None),
    ({}, None),
])
def test_watchdog_interval_is_half_the_timeout(env: dict[str, str], interval: float | None
                                               ) -> None:
    assert Notifier(env).watchdog_interval_s == interval


def test_journal_formatter_prefixes_priorities() -> None:
    fmt = JournalFormatter("%(message)s")
    rec = logging.LogRecord("x", logging.WARNING, __file__, 1, "two\nlines", None, None)
    assert fmt.format(rec) == "<4>two\n<4>lines"


# -- the bus manager with a scripted bus ------------------------------------------------------

class ScriptedBus(can.BusABC):
    """Raises the errors a test scripts, else returns nothing."""

    def __init__(self, script: list[BaseException | can.Message | None], **kwargs: object
                 ) -> None:
        self.script = script
        self.sent: list[can.Message] = []
        self.send_errors: list[BaseException] = []
        self.closed = False
        super().__init__(channel="scripted")

    def _recv_internal(self, timeout: float | None):  # type: ignore[no-untyped-def]
        item = self.script.pop(0) if self.script else None
        if isinstance(item, BaseException):
            raise item
        return item, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.send_errors:
            raise self.send_errors.pop(0)
        self.sent.append(msg)

    def shutdown(self) -> None:
        self.closed = True
        super().shutdown()



def test_bus_manager_rides_through_down_gone_and_full_queues() -> None:
    clock = [0.0]
    buses: list[ScriptedBus] = []
    fail_opens = [0]

    def factory(**kwargs: object) -> can.BusABC:
        if fail_opens[0]:
            fail_opens[0] -= 1
            raise OSError(errno.ENODEV, "No such device")
        bus = ScriptedBus(script=[], **kwargs)
        buses.append(bus)
        return bus

    mgr = BusManager("socketcan", "vcan0", [], factory=factory, monotonic=lambda: clock[0],
                     sleep=lambda s: None)
    assert mgr.open() and mgr.state is BusState.OPEN
    msg = can.Message(arbitration_id=0xB0, data=bytes(8))
    # interface set down: the socket is kept, nothing raises, then it recovers
    buses[0].script[:] = [can_os_error(errno.ENETDOWN), msg]
    assert mgr.recv(0.01) is None and mgr.state is BusState.DOWN
    assert mgr.recv(0.01) is msg and mgr.state is BusState.OPEN
    assert mgr.stats.received == 1 and mgr.stats.errors == {"recv_ENETDOWN": 1}
    # transmit queue full: dropped and counted, not fatal
    buses[0].send_errors[:] = [can_os_error(errno.ENOBUFS)]
    assert not mgr.send(msg) and mgr.stats.send_dropped == 1 and mgr.send(msg)
    # interface removed: the bus is closed and recreated with back-off
    buses[0].script[:] = [can_os_error(errno.ENODEV)]
    fail_opens[0] = 2
    assert mgr.recv(0.01) is None and mgr.state is BusState.GONE and buses[0].closed
    assert not mgr.send(msg) and mgr.stats.send_failed == 1
    clock[0] += 0.05
    mgr.recv(0.01)  # before the back-off: no attempt
    assert fail_opens[0] == 2
    for _ in range(3):
        clock[0] += 5.0
        mgr.recv(0.01)
    assert mgr.state is BusState.OPEN and len(buses) == 2 and mgr.stats.opens == 2


# -- roadfriction run as a process on the virtual bus ----------------------------------------

def _write_config(path: Path, tmp: Path, extra: str = "") -> Path:
    path.write_text(
        "can:\n  bus: {interface: virtual, channel: rf-test}\n"
        f"files:\n  state_file: {tmp / 'state' / 'calibration.json'}\n"
        f"  tap_cache_dir: {tmp / 'cache'}\n" + extra
    )
    (tmp / "state").mkdir(exist_ok=True)
    return path


def _start(cfg: Path, sock_path: Path, watchdog_usec: int = 1_000_000) -> subprocess.Popen[str]:
    env = dict(os.environ, NOTIFY_SOCKET=str(sock_path), WATCHDOG_USEC=str(watchdog_usec))
    env.pop("WATCHDOG_PID", None)
    return subprocess.Popen([sys.executable, "-m", "service", "run", "--config", str(cfg)],
                            env=env, cwd=REPO, stderr=subprocess.PIPE, text=True)


def test_run_reaches_ready_feeds_the_watchdog_and_stops_on_sigterm(
    tmp_path: Path, notify_socket  # type: ignore[no-untyped-def]
) -> None:
    sock_path, sock = notify_socket
    cfg = _write_config(tmp_path / "c.yaml", tmp_path)
    started = time.monotonic()
    proc = _start(cfg, sock_path)
    try:
        msgs = _messages(sock, "READY=1")
        ready_after = time.monotonic() - started
        assert ready_after < 10.0  # includes the interpreter start; the figure is in the note
        watchdogs = 0
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            try:
                watchdogs += sock.recv(4096) == b"WATCHDOG=1"
            except TimeoutError:
                break
        assert watchdogs >= 3  # every 0.5 s for WATCHDOG_USEC = 1 s
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        assert proc.wait(timeout=5) == 0
        assert time.monotonic() - t0 < 1.0
        assert any("STOPPING=1" in m for m in _messages(sock, "STOPPING=1", 2.0) + msgs)
        assert (tmp_path / "state" / "calibration.json").exists()  # flushed at exit
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def test_sighup_refuses_a_bad_config_and_applies_a_good_one(
    tmp_path: Path, notify_socket  # type: ignore[no-untyped-def]
) -> None:
    sock_path, sock = notify_socket
    cfg = _write_config(tmp_path / "c.yaml", tmp_path)
    proc = _start(cfg, sock_path)
    try:
        _messages(sock, "READY=1")
        cfg.write_text(cfg.read_text() + "estimator:\n  vehicle: {mass_kg: -5}\n")
        proc.send_signal(signal.SIGHUP)
        _messages(sock, "READY=1")  # back to ready with the old configuration
        _write_config(cfg, tmp_path, "estimator:\n  vehicle: {mass_kg: 1800}\n")
        proc.send_signal(signal.SIGHUP)
        _messages(sock, "READY=1")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        err = proc.stderr.read() if proc.stderr else ""
        assert "reload refused" in err and "mass_kg" in err
        assert "configuration reloaded" in err
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def test_run_with_a_bad_config_exits_78_with_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("estimator:\n  vehicle: {mass_kg: -5}\n")
    proc = subprocess.run([sys.executable, "-m", "service", "run", "--config", str(cfg)],
                          capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 78
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "mass_kg" in lines[0] and "Traceback" not in proc.stderr


def test_demo_runs_the_daemon_on_a_virtual_bus() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "service", "demo", "--maneuvers", "3", "--speed", "20"],
        capture_output=True, text=True, cwd=REPO, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert out.count("brake:") == 3
    assert "RoadFriction: HIGH" in out
    assert "0 dangerous" in out
