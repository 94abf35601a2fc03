"""``roadfriction run`` on a real Linux CAN stack: vcan in the test VM (``bash tests/vm/run.sh``).

What runs here, as separate processes exactly as under systemd (``python -m service run``, a
test ``NOTIFY_SOCKET`` and ``WATCHDOG_USEC``):

- ``live``, on vcan0: READY, watchdog and STATUS; a simulated four-brake drive played onto the
  bus in real time while candump records everything on it; the published ``RoadFriction``
  frames compared with ``replay`` of the same drive and with a replay of the very frames the
  kernel delivered; the inputs stopping; SIGTERM (state flushed, exit 0 within 1 s).
- ``restarted``, on the state file ``live`` left and on a vcan interface of its own: the
  calibration survives the restart; then, in file order, the faults: no listening socket,
  link down/up, bus-off and error-passive error frames, an estimate ageing out and inputs
  stopping, a full transmit queue (ENOBUFS), the wall clock jumping 1 h forward and back, the
  interface deleted and re-added.
- a bad configuration: exit 78 with one line.

Why two long-lived daemons instead of one per test: under TCG a daemon start costs ~20 s of
interpreter and imports (``import can`` alone ~15 s), and this module must stay within ~6 min
of CI. The fault tests therefore share ``restarted`` and depend on the order they are written
in; each leaves the daemon as it found it (inputs flowing, qualifier OK).

Measured figures (READY time, fault latencies, ...) are printed as ``[vcan-daemon] ...`` lines.
Skipped wherever vcan0 is not up (the host).
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import json
import os
import re
import shutil
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from vcan_link import CHANNEL, VCAN_MARKS, sayer, vcan_available

REPO = Path(__file__).resolve().parents[1]
RF_ID = 0x3E0
WHEEL_ID = 0x0B0
WATCHDOG_USEC = 2_000_000          # the daemon pings every 1 s
UNIT_NICE = int(re.search(r"^Nice=(-?\d+)$", (REPO / "systemd" / "roadfriction.service")
                          .read_text(), re.M).group(1))  # type: ignore[union-attr]
"""The unit's ``Nice=``, given to the daemon under test as systemd would."""
FAULT_HOLD_S = 1.0                 # can.fault_hold_s (default)
MAX_AGE_S = 3.0                    # classifier.max_age_s of the restarted daemon
MAX_GAP_S = 0.5                    # estimator.sampling.max_gap_s here (default 0.05), see
                                   # LIVE_ESTIMATOR
START_TIMEOUT_S = 150.0            # READY under TCG takes ~20 s; systemd allows 60 s

CAN_ERR_FLAG = 0x20000000
CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_RESTARTED = 0x00000100
CAN_ERR_CRTL_RX_PASSIVE = 0x10

# qualifier and class raw values (docs/can.md section 1)
OK, NO_DATA, NOT_WITHIN_SPEC, FAULTY = 0, 1, 2, 3
NOT_AVAILABLE, HIGH, REDUCED, LOW, ERROR = 0, 1, 2, 3, 4
CLASS_NAMES = ("NOT_AVAILABLE", "HIGH", "REDUCED", "LOW", "ERROR")
DEMAND_NA = 255


pytestmark = VCAN_MARKS

if vcan_available():  # python-can and the service stack only where the tests can run
    import can

    from service.can.checksums import e2e_crc8


# --------------------------------------------------------------------------- helpers


@pytest.fixture(scope="module")
def say(request: pytest.FixtureRequest) -> Callable[[str], None]:
    """Print a measured figure on the console, also under ``-q`` and output capture."""
    return sayer(request, "vcan-daemon")


@dataclass(frozen=True)
class RF:
    """One ``RoadFriction`` frame, raw signal values (docs/can.md section 1)."""

    ts: float
    data: bytes
    counter: int
    qualifier: int
    cls: int
    k: int
    k_star: int
    demand: int
    mu_lb: int
    age: int
    mono: float = 0.0  # when the test received it (monitor frames only)

    @classmethod
    def decode(cls, ts: float, data: bytes, mono: float = 0.0) -> RF:
        x = int.from_bytes(data, "little")
        return cls(ts, bytes(data), (x >> 8) & 0xF, (x >> 12) & 0x3, (x >> 14) & 0x7,
                   (x >> 17) & 0x1FF, (x >> 26) & 0x1FF, (x >> 35) & 0xFF, (x >> 43) & 0xFF,
                   (x >> 51) & 0x7F, mono)

    @property
    def class_name(self) -> str:
        return CLASS_NAMES[self.cls] if self.cls < len(CLASS_NAMES) else str(self.cls)


def class_sequence(frames: list[RF]) -> list[str]:
    """Distinct consecutive classes of the frames that carry an estimate (qualifier OK or
    NOT_WITHIN_SPEC; NO_DATA and FAULTY force the class and say nothing about the road)."""
    seq: list[str] = []
    for f in frames:
        if f.qualifier in (OK, NOT_WITHIN_SPEC) and (not seq or seq[-1] != f.class_name):
            seq.append(f.class_name)
    return seq


def maneuver_records(frames: list[RF]) -> list[tuple[str, int, int, int, int]]:
    """One (class, k, k*, demand, µ lower bound) per maneuver: FrictionDemand, the last
    maneuver's demand, changes exactly when a maneuver ends."""
    out: list[tuple[str, int, int, int, int]] = []
    last = None
    for f in frames:
        if f.qualifier not in (OK, NOT_WITHIN_SPEC) or f.demand == DEMAND_NA:
            continue
        if f.demand != last:
            out.append((f.class_name, f.k, f.k_star, f.demand, f.mu_lb))
            last = f.demand
    return out


_LOG_LINE = re.compile(r"^\((\d+\.\d+)\)\s+\S+\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)")


def read_candump_log(path: Path) -> list[tuple[float, int, bytes]]:
    """(timestamp, CAN ID incl. flags, data) of every data frame in a ``candump -L`` log."""
    out = []
    for line in path.read_text().splitlines():
        m = _LOG_LINE.match(line)
        if m:
            out.append((float(m[1]), int(m[2], 16), bytes.fromhex(m[3])))
    return out


def rf_frames(log: list[tuple[float, int, bytes]]) -> list[RF]:
    return [RF.decode(t, d) for t, i, d in log if i == RF_ID and len(d) == 8]


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def wait_until(pred: Callable[[], Any], timeout: float, step: float = 0.02) -> Any:
    end = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() >= end:
            return value
        time.sleep(step)


class NotifyListener:
    """The systemd side of sd_notify: a datagram socket; every message with its arrival time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, str]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(8192)
            except TimeoutError:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode("utf-8", "replace")))

    def wait_for(self, pred: Callable[[str], bool], timeout: float, after: float = 0.0
                 ) -> tuple[float, str] | None:
        def find() -> tuple[float, str] | None:
            for t, m in list(self.messages):
                if t >= after and pred(m):
                    return t, m
            return None
        return wait_until(find, timeout)

    def close(self) -> None:
        self._stop = True
        self._thread.join(2)
        self.sock.close()


class DaemonProcess:
    """``python -m service run --config CFG`` with a notify socket and a watchdog."""

    def __init__(self, config: Path, tmp: Path, name: str) -> None:
        self.notify = NotifyListener(tmp / f"{name}.notify")
        env = dict(os.environ, NOTIFY_SOCKET=str(self.notify.path),
                   WATCHDOG_USEC=str(WATCHDOG_USEC))
        env.pop("WATCHDOG_PID", None)
        env.pop("JOURNAL_STREAM", None)
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service", "run", "--config", str(config)],
            cwd=REPO, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True, errors="replace",
        )
        # As its unit starts it: the unit's Nice= (the one vCPU is shared with the player,
        # candump and this process; on the gateway with everything else the gateway runs).
        os.setpriority(os.PRIO_PROCESS, self.proc.pid, UNIT_NICE)
        self.lines: list[tuple[float, str]] = []  # stderr lines with their arrival times
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.ready_at: float | None = None
        self.ready_message = ""
        self.sigterm_at = 0.0
        self.exit_after: float | None = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready(self, timeout: float = START_TIMEOUT_S) -> float:
        got = self.notify.wait_for(lambda m: "READY=1" in m, timeout)
        if got is None:
            self.kill()
            pytest.fail(f"no READY=1 within {timeout} s (exit {self.proc.poll()}); "
                        f"stderr: {self.stderr()[-2000:]}")
        self.ready_at, self.ready_message = got
        return self.ready_at - self.started

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append((time.monotonic(), line))

    def stderr(self) -> str:
        return "".join(line for _, line in list(self.lines))

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM; the exit status (``exit_after``: seconds from the signal to the exit)."""
        self.sigterm_at = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            return -9
        self.exit_after = time.monotonic() - self.sigterm_at
        self._reader.join(2)
        return rc

    def logged_after_sigterm(self, text: str) -> float | None:
        """Seconds from SIGTERM to the first stderr line containing ``text``."""
        return next((t - self.sigterm_at for t, line in self.lines
                     if t >= self.sigterm_at and text in line), None)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.notify.close()


def open_bus(channel: str, **kwargs: Any) -> can.BusABC:
    return can.Bus(interface="socketcan", channel=channel, ignore_config=True,
                   receive_own_messages=False, **kwargs)


@dataclass
class Rx:
    mono: float
    ts: float
    can_id: int
    data: bytes
    error: bool


class FrameMonitor:
    """Receives ``RoadFriction`` (and wheel-speed) frames and error frames on ``channel`` in a
    thread; survives the link going down; :meth:`reopen` after the interface was re-added."""

    def __init__(self, channel: str, ids: tuple[int, ...] = (RF_ID, WHEEL_ID)) -> None:
        self.channel = channel
        self.filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
        self.frames: list[Rx] = []
        self.bus: can.BusABC | None = open_bus(channel, can_filters=self.filters)
        self._reopen = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            if self._reopen.is_set():
                with contextlib.suppress(Exception):
                    if self.bus is not None:
                        self.bus.shutdown()
                try:
                    self.bus = open_bus(self.channel, can_filters=self.filters)
                except OSError:
                    time.sleep(0.05)
                    continue
                self._reopen.clear()
            bus = self.bus
            if bus is None:
                time.sleep(0.05)
                continue
            try:
                msg = bus.recv(0.1)
            except (can.CanError, OSError):
                time.sleep(0.02)  # ENETDOWN / ENODEV once; the bus stays (or is reopened)
                continue
            if msg is not None:
                self.frames.append(Rx(time.monotonic(), msg.timestamp, msg.arbitration_id,
                                      bytes(msg.data), msg.is_error_frame))

    def reopen(self, timeout: float = 5.0) -> None:
        self._reopen.set()
        assert wait_until(lambda: not self._reopen.is_set(), timeout), "monitor cannot reopen"

    def rf(self, after: float = 0.0) -> list[RF]:
        """RoadFriction frames received after ``after`` (monotonic)."""
        return [RF.decode(f.ts, f.data, f.mono) for f in list(self.frames)
                if f.mono >= after and not f.error and f.can_id == RF_ID]

    def wait_rf(self, pred: Callable[[RF], bool], timeout: float, after: float) -> RF | None:
        def find() -> RF | None:
            return next((f for f in self.rf(after) if pred(f)), None)
        return wait_until(find, timeout)

    def last(self, can_id: int) -> Rx | None:
        return next((f for f in reversed(self.frames) if f.can_id == can_id and not f.error),
                    None)

    def close(self) -> None:
        self._stop = True
        self._thread.join(2)
        if self.bus is not None:
            self.bus.shutdown()


def wheel_frame(mps: float) -> bytes:
    raw = round(mps * 3.6 / 0.01)
    return struct.pack("<4H", raw, raw, raw, raw)


@contextlib.contextmanager
def bus_priority() -> Iterator[None]:
    """The calling thread plays the car's bus: it runs above the daemon (its unit's ``Nice=``
    less 5), because the bus is hardware that never waits for the gateway's CPU — on the test
    VM's one vCPU a player at the daemon's priority or below falls behind it, and the daemon
    then sees another drive than the log it is compared with. Linux gives each thread its
    own nice value; as root (the VM) this can raise it."""
    tid = threading.get_native_id()
    old = os.getpriority(os.PRIO_PROCESS, tid)
    with contextlib.suppress(OSError):  # not permitted: play at the priority there is
        os.setpriority(os.PRIO_PROCESS, tid, UNIT_NICE - 5)
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, tid, old)


class Feeder:
    """WheelSpeeds every 10 ms on ``channel`` (constant speed), in a thread; send errors
    (link down, full queue, interface gone) are counted and ridden through."""

    def __init__(self, channel: str, mps: float = 20.0) -> None:
        self.channel = channel
        self.data = wheel_frame(mps)
        self.running = threading.Event()
        self.sent = 0
        self.errors = 0
        self.bus: can.BusABC | None = open_bus(channel)
        self._reopen = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        with bus_priority():
            self._play()

    def _play(self) -> None:
        next_t = time.monotonic()
        while not self._stop:
            if self._reopen.is_set():
                with contextlib.suppress(Exception):
                    if self.bus is not None:
                        self.bus.shutdown()
                try:
                    self.bus = open_bus(self.channel)
                except OSError:
                    time.sleep(0.05)
                    continue
                self._reopen.clear()
            if not self.running.wait(0.1):
                next_t = time.monotonic()
                continue
            next_t += 0.01
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                next_t = time.monotonic()  # held up: no burst
            if not self.running.is_set() or self.bus is None:
                continue
            try:
                self.bus.send(can.Message(arbitration_id=WHEEL_ID, data=self.data,
                                          is_extended_id=False))
                self.sent += 1
            except (can.CanError, OSError):
                self.errors += 1

    def resume(self) -> None:
        self.running.set()

    def pause(self) -> None:
        self.running.clear()
        time.sleep(0.03)  # let a send in progress finish

    def reopen(self, timeout: float = 5.0) -> None:
        self._reopen.set()
        assert wait_until(lambda: not self._reopen.is_set(), timeout), "feeder cannot reopen"

    def close(self) -> None:
        self._stop = True
        self.running.set()
        self._thread.join(2)
        if self.bus is not None:
            self.bus.shutdown()


def send_error_frame(channel: str, can_id: int, data: bytes = bytes(8)) -> None:
    """An error frame from user space: CAN_ERR_FLAG | class bits, on a raw AF_CAN socket."""
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
        sock.bind((channel,))
        sock.send(struct.pack("=IB3x8s", CAN_ERR_FLAG | can_id, 8, data))


LIVE_ESTIMATOR = f"estimator:\n  sampling: {{max_gap_s: {MAX_GAP_S}}}\n"
"""The daemons that get a drive played tolerate input gaps up to 0.5 s instead of 50 ms: the
Python player is sometimes held up by the emulation (up to 0.4 s measured while another VM ran
on the host), which with the default would restart the filters and lose a brake. The
estimator resamples across such a gap (the velocity is smooth over it); live, the replay of
the captured frames and ``replay drive.log`` all use this same configuration."""


def write_config(path: Path, tmp: Path, channel: str, extra: str = "") -> Path:
    """Project DBC with the brake frame mapped (as config.yaml), files in ``tmp``."""
    (tmp / "state").mkdir(exist_ok=True)
    path.write_text(
        "can:\n"
        f"  bus: {{interface: socketcan, channel: {channel}}}\n"
        "  brake: {message: BrakeStatus, switch: BrakeSwitch, pressure: BrakePressure,"
        " abs_active: AbsActive}\n"
        "  messages:\n"
        "    BrakeStatus:\n"
        "      counter: {signal: BrakeStatusCounter, modulus: 15}\n"
        "      checksum: {signal: BrakeStatusCrc, algorithm: e2e_crc8_j1850}\n"
        "files:\n"
        f"  state_file: {tmp / 'state' / 'calibration.json'}\n"
        f"  tap_cache_dir: {tmp / 'cache'}\n" + extra
    )
    return path


def play(bus: can.BusABC, frames: list[can.Message], until_rel_s: float = float("inf")
         ) -> float:
    """Send each frame at its time relative to the first; returns the worst lateness, s.

    The test process holds hundreds of thousands of objects (the service stack, the smoke
    tests' bursts): a full garbage collection there stalls the player for ~50-100 ms under
    TCG, longer than the estimator's max_gap_s, so the collector is off while it plays."""
    t0 = frames[0].timestamp
    start = time.monotonic() + 0.1
    worst = 0.0
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        with bus_priority():
            for msg in frames:
                rel = msg.timestamp - t0
                if rel > until_rel_s:
                    break
                delay = start + rel - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    worst = max(worst, -delay)
                bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                     is_extended_id=msg.is_extended_id))
    finally:
        if was_enabled:
            gc.enable()
    return worst


# --------------------------------------------------------------------------- the drive


DRIVE_PLAN = (("dry", 0.75), ("soapy", 0.50), ("dry", 0.55), ("soapy", 0.45))
"""Four crescendo brakes, front-left: the first proves a dry road (demand ≥ µcal 0.6) and
calibrates k*; it is HIGH by its demand (> high_bound_mu 0.71), not by its slope, which lies
within 1 % of 94 % of the factory k* (timestamp jitter could tip it either way). The soapy
brakes are REDUCED, the second dry one HIGH again: every class change the frame can make on a
road, in ~35 s of driving (the thesis scenario's 4 brakes take 49 s and are all dry, so their
classes never change)."""


@dataclass
class Drive:
    frames: list[Any]
    log: Path
    truth: list[Any]


@pytest.fixture(scope="module")
def tmp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("vcan_daemon")


@pytest.fixture(scope="module")
def drive(tmp: Path) -> Drive:
    """The simulated drive, in memory (for playing) and as a candump log (for ``replay``)."""
    import numpy as np

    from service.io.can_log import open_log_writer
    from service.sim.drive import SimulationConfig, Simulator
    from service.sim.program import BrakeManeuver, Program
    from service.sim.scenario import FRONT_LEFT_SHARE
    from service.sim.surface import SURFACES, sample_surface

    rng = np.random.default_rng(3)
    maneuvers = tuple(
        BrakeManeuver(index=i, surface=sample_surface(SURFACES[surface], rng), peak_demand=d,
                      ramp_s=2.5, hold_s=0.4, release_s=0.6, v_start_mps=20.0, cruise_s=1.0)
        for i, (surface, d) in enumerate(DRIVE_PLAN)
    )
    program = Program("vcan", maneuvers, "front_left", FRONT_LEFT_SHARE, False)
    frames: list[can.Message] = []
    truth = Simulator(program, 3, SimulationConfig(end_cruise_s=1.0)).run(frames.append)
    path = tmp / "drive.log"
    with open_log_writer(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    return Drive(frames, path, truth)


# --------------------------------------------------------------------------- bad configuration
# (first: it times the interpreter start on an idle VM)


def test_bad_config_exits_78_with_one_line(tmp: Path, say: Callable[[str], None]) -> None:
    cfg = tmp / "bad.yaml"
    cfg.write_text("estimator:\n  vehicle: {mass_kg: -5}\n"
                   "can:\n  bus: {interface: socketcan, channel: vcan0}\n")
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "service", "run", "--config", str(cfg)],
                          cwd=REPO, capture_output=True, text=True, timeout=180)
    took = time.monotonic() - t0
    say(f"bad config: exit {proc.returncode} after {took:.2f} s (interpreter + imports)")
    assert proc.returncode == 78
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "mass_kg" in lines[0] and "Traceback" not in proc.stderr


# --------------------------------------------------------------------------- the live daemon


@dataclass
class LiveRun:
    config: Path
    daemon: DaemonProcess
    ready_s: float
    capture: list[tuple[float, int, bytes]]
    worst_late_s: float
    rc: int
    exit_s: float | None
    stopped_at: float
    inputs: list[Any] = field(default_factory=list)

    @property
    def rf(self) -> list[RF]:
        return rf_frames(self.capture)


@pytest.fixture(scope="module")
def live(tmp: Path, drive: Drive, say: Callable[[str], None]) -> LiveRun:
    """The daemon on vcan0 while the drive is played in real time; candump records the bus."""
    if shutil.which("candump") is None:
        pytest.skip("needs candump (can-utils) to record the bus")
    cfg = write_config(tmp / "live.yaml", tmp, CHANNEL, LIVE_ESTIMATOR)
    capture_path = tmp / "capture.log"
    with capture_path.open("w") as out:
        dump = subprocess.Popen(["candump", "-L", "-r", str(8 << 20), CHANNEL], stdout=out,
                                stderr=subprocess.DEVNULL)
    daemon = DaemonProcess(cfg, tmp, "live")
    try:
        ready_s = daemon.wait_ready()
        say(f"live: READY {ready_s:.2f} s after Popen (first start, default taps shipped)")
        tx = open_bus(CHANNEL)
        try:
            worst = play(tx, drive.frames)
        finally:
            tx.shutdown()
        time.sleep(1.5)  # inputs stopped: NO_DATA must follow within ~1 s
        stopped_at = time.monotonic()
        rc = daemon.stop()
    finally:
        daemon.kill()
        dump.send_signal(signal.SIGTERM)  # candump flushes its output on SIGTERM
        try:
            dump.wait(10)
        except subprocess.TimeoutExpired:
            dump.kill()
    capture = read_candump_log(capture_path)
    say(f"live: drive of {len(drive.frames)} frames played, worst lateness "
        f"{worst * 1000:.1f} ms; {len(rf_frames(capture))} RoadFriction frames captured")
    return LiveRun(cfg, daemon, ready_s, capture, worst, rc, daemon.exit_after, stopped_at)


def _mapped_inputs(capture: list[tuple[float, int, bytes]]) -> list[Any]:
    """The frames the daemon's kernel filter passed (mapped IDs), as python-can messages."""
    return [can.Message(timestamp=t, arbitration_id=i, data=d, is_extended_id=False)
            for t, i, d in capture if i in (WHEEL_ID, 0x0D0)]


@pytest.fixture(scope="module")
def replay_of_capture(live: LiveRun) -> tuple[list[RF], float]:
    """The daemon's own path (replay's FrameProcessor) over the frames the kernel delivered to
    the daemon, in-process: published frames and the k* reached."""
    from service.io.config_file import load_config
    from service.startup import build_pipeline

    pipe = build_pipeline(load_config(live.config), live.config, use_state=False)
    proc = pipe.processor
    out: list[RF] = []
    for msg in _mapped_inputs(live.capture):
        out += [RF.decode(f.timestamp, bytes(f.data)) for f in proc.process(msg)]
    return out, proc.estimator.verdict().k_star


@pytest.fixture(scope="module")
def offline(live: LiveRun, drive: Drive, tmp: Path) -> tuple[list[RF], list[dict[str, Any]]]:
    """``python -m service replay drive.log --config <same> --output-log offline.log``."""
    out, events = tmp / "offline.log", tmp / "events.jsonl"
    proc = subprocess.run(
        [sys.executable, "-m", "service", "replay", str(drive.log), "--config",
         str(live.config), "--output-log", str(out), "--events", str(events), "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in events.read_text().splitlines()]
    return rf_frames(read_candump_log(out)), [e for e in lines if e["kind"] == "vehicle"]


def test_ready_then_watchdog_at_half_the_interval_and_status_lines(
    live: LiveRun, say: Callable[[str], None]
) -> None:
    msgs = live.daemon.notify.messages
    assert live.daemon.ready_message.startswith("READY=1\nSTATUS=vcan0 open; frames 0")
    assert f"MAINPID={live.daemon.pid}" in live.daemon.ready_message
    # Target 2 s; under TCG the interpreter and imports alone take ~20 s (bench_vcan.py
    # splits it). systemd's TimeoutStartSec is 60 s.
    assert live.ready_s < START_TIMEOUT_S
    ready_at = live.daemon.ready_at or 0.0
    pings = [t for t, m in msgs if m == "WATCHDOG=1" and t >= ready_at]
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    run_s = live.stopped_at - ready_at
    assert len(pings) >= run_s / 1.0 * 0.6, (len(pings), run_s)
    half = WATCHDOG_USEC / 1e6 / 2
    assert half * 0.95 <= statistics.median(gaps) <= half * 1.2, gaps
    assert max(gaps) < WATCHDOG_USEC / 1e6, f"watchdog gap {max(gaps):.2f} s: systemd kills"
    status = [(t, m) for t, m in msgs if m.startswith("STATUS=")]
    assert len(status) >= int(run_s / 5.0) - 1, (len(status), run_s)
    pattern = re.compile(r"STATUS=vcan0 open; frames \d+, accepted \d+, dropped \d+; class "
                         r"[A-Z_]+ \([A-Z_]+\); k\* \d+\.\d \((factory|adaptive)\); "
                         r"published \d+, send drops \d+$")
    assert all(pattern.match(m) for _, m in status), status
    assert any("class HIGH (OK)" in m or "class REDUCED (OK)" in m for _, m in status)
    say(f"live: watchdog every {statistics.median(gaps):.3f} s median, {max(gaps):.3f} s worst "
        f"(WATCHDOG_USEC {WATCHDOG_USEC}); {len(status)} STATUS= lines in {run_s:.0f} s")


def test_every_live_frame_has_a_valid_crc_and_a_counter_stepping_by_one(live: LiveRun) -> None:
    frames = live.rf
    assert len(frames) > 300
    bad = [f for f in frames if f.data[0] != e2e_crc8(RF_ID, f.data, 0, RF_ID)]
    assert not bad, bad[:3]
    counters = [f.counter for f in frames]
    assert counters[0] == 0 and max(counters) <= 14
    steps = {(b - a) % 15 for a, b in itertools.pairwise(counters)}
    assert steps == {1}, steps
    # one frame per 100 ms cycle (plus spontaneous ones): nothing missing over the run
    span = frames[-1].ts - frames[0].ts
    assert len(frames) >= span / 0.1 - 1


def test_live_output_equals_the_replay_of_the_frames_the_kernel_delivered(
    live: LiveRun, replay_of_capture: tuple[list[RF], float], say: Callable[[str], None]
) -> None:
    """Same frames in → same verdicts out: the live run and the shared FrameProcessor over the
    captured input frames (kernel timestamps as the daemon saw them, to the µs of candump)
    agree on every maneuver's class, k, k*, demand and µ bound, and on the class sequence."""
    replayed, _ = replay_of_capture
    live_records, replay_records = maneuver_records(live.rf), maneuver_records(replayed)
    say(f"live: maneuvers {live_records}")
    assert live_records == replay_records
    assert class_sequence(live.rf) == class_sequence(replayed)
    assert len(live_records) == len(DRIVE_PLAN), (
        f"a maneuver was lost: the player's worst wheel-frame gap was "
        f"{_worst_wheel_gap(live) * 1000:.0f} ms (filters restart beyond max_gap_s)")


def _worst_wheel_gap(live: LiveRun) -> float:
    wheel_ts = [t for t, i, _ in live.capture if i == WHEEL_ID]
    return max(b - a for a, b in itertools.pairwise(wheel_ts))


def test_live_output_equals_offline_replay_of_the_drive(
    live: LiveRun, offline: tuple[list[RF], list[dict[str, Any]]], drive: Drive,
    say: Callable[[str], None],
) -> None:
    """The live bus against ``replay drive.log``: the distinct classes in order and each
    maneuver's class must be equal. k and demand may differ a little: live timestamps are the
    kernel's receive times of frames sent by a Python player, i.e. the simulated timestamps
    plus the player's scheduling jitter and its occasional stalls under TCG (resampling then
    sees slightly different samples). If the player was held up longer than max_gap_s the
    estimator rightly restarts its filters where the log has no gap: then the live run cannot
    equal the log (the frames differ), and this comparison is expected to fail; the one above
    still holds."""
    offline_frames, events = offline
    gap = _worst_wheel_gap(live)
    live_records, off_records = maneuver_records(live.rf), maneuver_records(offline_frames)
    say(f"offline: maneuvers {off_records}; events {[e['friction_class'] for e in events]}; "
        f"live worst wheel-frame gap {gap * 1000:.1f} ms")
    if gap > MAX_GAP_S:
        pytest.xfail(f"the player was held up {gap * 1000:.0f} ms (> max_gap_s "
                     f"{MAX_GAP_S * 1000:.0f} ms) under TCG: the live frames differ from the log")
    assert class_sequence(live.rf) == class_sequence(offline_frames)
    assert [r[0] for r in live_records] == [r[0] for r in off_records]
    assert [r[0] for r in off_records] == [e["friction_class"].upper() for e in events]
    assert [r[0] for r in live_records] == ["HIGH", "REDUCED", "HIGH", "REDUCED"]
    for (_, k_live, ks_live, d_live, _), (_, k_off, ks_off, d_off, _) in zip(
            live_records, off_records, strict=True):
        assert abs(k_live - k_off) <= 0.05 * k_off  # raw 0.2 per unit: k within 5 %
        assert abs(ks_live - ks_off) <= 0.05 * ks_off
        assert abs(d_live - d_off) <= 3  # 0.03 of demand
    truth = drive.truth
    assert [t.lubricated for t in truth] == [False, True, False, True]


def test_inputs_stopping_give_no_data_within_a_second(live: LiveRun, say: Callable[[str], None]
                                                      ) -> None:
    last_input = max(t for t, i, _ in live.capture if i in (WHEEL_ID, 0x0D0))
    after = [f for f in live.rf if f.ts > last_input]
    first_no_data = next(f for f in after if f.qualifier == NO_DATA)
    delay = first_no_data.ts - last_input
    say(f"live: NO_DATA {delay * 1000:.0f} ms after the last input frame")
    assert delay <= 1.0
    assert first_no_data.cls == NOT_AVAILABLE and first_no_data.k == 511
    assert all(f.qualifier == NO_DATA for f in after if f.ts >= first_no_data.ts)


def test_sigterm_flushes_the_calibration_and_exits_0_within_a_second(
    live: LiveRun, replay_of_capture: tuple[list[RF], float], say: Callable[[str], None]
) -> None:
    assert live.rc == 0, live.daemon.stderr()[-2000:]
    assert live.exit_s is not None
    flushed = live.daemon.logged_after_sigterm("service.daemon.loop: stopped:")
    say(f"live: exit 0 {live.exit_s * 1000:.0f} ms after SIGTERM (state saved and bus closed "
        f"after {(flushed or 0) * 1000:.0f} ms, the rest is the interpreter's exit)")
    assert flushed is not None and flushed < live.exit_s
    assert live.exit_s < 1.0
    assert any(m == "STOPPING=1" for _, m in live.daemon.notify.messages)
    doc = json.loads((live.config.parent / "state" / "calibration.json").read_text())
    fl = doc["payload"]["main"]
    assert fl["source"] == "adaptive", (
        f"the calibrating brake did not calibrate (player's worst wheel-frame gap "
        f"{_worst_wheel_gap(live) * 1000:.0f} ms)")
    assert fl["k_star"] == pytest.approx(replay_of_capture[1], rel=1e-3)
    assert abs(fl["k_star"] - 30.0) > 0.3
    assert "Traceback" not in live.daemon.stderr()


# --------------------------------------------------------------------------- in-process


def test_a_slow_state_write_does_not_hold_up_the_cyclic_frames(
    tmp: Path, monkeypatch: pytest.MonkeyPatch, say: Callable[[str], None]
) -> None:
    """The calibration is written off the processing loop: a save that takes 0.6 s (slow
    flash; a full buffer takes ~0.12 s to encode and fsync under TCG) must not stretch the
    100 ms output cycle. The daemon runs in-process here, on a vcan interface of its own."""
    from types import SimpleNamespace

    from service.daemon import loop
    from service.daemon.notify import Notifier

    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and ip(8) to create a link")
    name = f"rfw{os.getpid() % 100000}"
    subprocess.run(["ip", "link", "delete", name], capture_output=True, check=False)
    ip("link", "add", "dev", name, "type", "vcan")
    ip("link", "set", "up", name)
    home = tmp / "writer"
    home.mkdir()
    written: list[float] = []

    def slow_write_state(path: Path, payload: dict[str, Any], **kwargs: Any) -> None:
        time.sleep(0.6)
        written.append(time.monotonic())

    monkeypatch.setattr(loop, "write_state", slow_write_state)
    monitor = FrameMonitor(name, ids=(RF_ID,))
    try:
        daemon = loop.Daemon(write_config(home / "c.yaml", home, name), notifier=Notifier({}))
        runner = threading.Thread(target=daemon.run, kwargs={"max_seconds": 2.5})
        runner.start()
        time.sleep(0.8)
        t_save = time.monotonic()
        daemon._on_vehicle(SimpleNamespace(  # type: ignore[arg-type]
            calibration_admitted=True, tyre_change=False,
            estimate=SimpleNamespace(plausible=True, problem=None)))
        runner.join(15)
        assert not runner.is_alive()
    finally:
        monitor.close()
        gc.unfreeze()  # Daemon.run froze the test process's objects
        subprocess.run(["ip", "link", "delete", name], capture_output=True, check=False)
    frames = [f for f in monitor.rf() if t_save - 0.2 <= f.mono <= t_save + 1.2]
    gaps = [b.ts - a.ts for a, b in itertools.pairwise(frames)]
    say(f"writer: cyclic frames around a 0.6 s state save: largest gap {max(gaps) * 1000:.0f} ms")
    assert len(frames) >= 10 and max(gaps) < 0.3, gaps
    assert len(written) == 2  # the save on the writer thread, then the final one at exit
    assert daemon.stats.state_saves == 2 and daemon.stats.state_save_failures == 0


# --------------------------------------------------------------------------- the restarted daemon


@dataclass
class Restarted:
    daemon: DaemonProcess
    channel: str
    monitor: FrameMonitor
    feeder: Feeder
    k_star: float
    ready_s: float

    def ok_now(self, timeout: float = 3.0) -> RF:
        """Inputs flowing and an OK frame (the state every fault test starts from)."""
        self.feeder.resume()
        t = time.monotonic()
        frame = self.monitor.wait_rf(lambda f: f.qualifier == OK, timeout, after=t)
        assert frame is not None, f"no OK frame within {timeout} s"
        return frame


@pytest.fixture(scope="module")
def restarted(live: LiveRun, tmp: Path, say: Callable[[str], None]) -> Iterator[Restarted]:
    """The daemon restarted on the state file ``live`` left, on a vcan interface of its own,
    with a short classifier.max_age_s; its inputs come from a feeder thread (constant speed)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and ip(8) to create and break links")
    state = live.config.parent / "state" / "calibration.json"
    k_star = json.loads(state.read_text())["payload"]["main"]["k_star"]
    name = f"rfd{os.getpid() % 100000}"
    subprocess.run(["ip", "link", "delete", name], capture_output=True, check=False)
    ip("link", "add", "dev", name, "type", "vcan")
    ip("link", "set", "up", name)
    cfg = write_config(tmp / "restarted.yaml", tmp, name,
                       f"{LIVE_ESTIMATOR}  classifier: {{max_age_s: {MAX_AGE_S}}}\n")
    monitor = FrameMonitor(name)
    feeder = Feeder(name)
    daemon = DaemonProcess(cfg, tmp, "restarted")
    try:
        ready_s = daemon.wait_ready()
        say(f"restarted: READY {ready_s:.2f} s after Popen (taps cached, state restored)")
        yield Restarted(daemon, name, monitor, feeder, k_star, ready_s)
        feeder.pause()
        rc = daemon.stop()
        say(f"restarted: exit {rc} {daemon.exit_after or 0:.2f} s after SIGTERM")
    finally:
        daemon.kill()
        feeder.close()
        monitor.close()
        subprocess.run(["ip", "link", "delete", name], capture_output=True, check=False)


def test_restart_keeps_the_calibration(restarted: Restarted) -> None:
    k_star = restarted.k_star
    assert f"k* {k_star:.1f} (adaptive)" in restarted.daemon.ready_message
    first = restarted.monitor.wait_rf(lambda f: True, 5.0, after=0.0)
    assert first is not None
    assert first.k_star == round(k_star / 0.2) != round(30.0 / 0.2)
    assert first.qualifier == NO_DATA  # nothing received yet


def _socket_inodes(pid: int) -> set[int]:
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        with contextlib.suppress(OSError):
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
            if target.startswith("socket:["):
                inodes.add(int(target[8:-1]))
    return inodes


def _table_inodes(name: str, column: int) -> set[int]:
    try:
        lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
    except OSError:
        return set()
    return {int(line.split()[column]) for line in lines if len(line.split()) > column}


def test_no_listening_network_socket(restarted: Restarted, say: Callable[[str], None]) -> None:
    pid = restarted.daemon.pid
    ours = _socket_inodes(pid)
    assert ours, "the daemon has no socket at all?"
    for table in ("tcp", "tcp6", "udp", "udp6", "udplite", "udplite6", "raw", "raw6"):
        assert not ours & _table_inodes(table, 9), f"the daemon owns a {table} socket"
    assert not ours & _table_inodes("packet", 8), "the daemon owns a packet socket"
    assert not ours & _table_inodes("netlink", 9), "the daemon owns a netlink socket"
    unix = {}
    for line in Path("/proc/net/unix").read_text().splitlines()[1:]:
        cols = line.split()
        if int(cols[6]) in ours:
            unix[int(cols[6])] = (int(cols[3], 16), int(cols[4], 16))  # flags, type
    assert not [i for i, (flags, _) in unix.items() if flags & 0x10000], "a listening unix socket"
    other = ours - set(unix)
    say(f"restarted: sockets of pid {pid}: {len(unix)} AF_UNIX (types "
        f"{sorted({t for _, t in unix.values()})}, none listening), {len(other)} other "
        f"(AF_CAN: in no /proc/net table); no TCP/UDP/raw/packet/netlink")
    assert len(other) == 1  # the CAN_RAW socket


def test_sighup_reload_is_invisible_to_a_receiver(
    restarted: Restarted, say: Callable[[str], None]
) -> None:
    """A real SIGHUP while inputs flow: the pipeline is rebuilt, and a receiver sees one
    sender: the counter steps by one across the swap, the frames stay OK and cyclic, and the
    calibration (k*) goes on."""
    r = restarted
    before = r.ok_now()
    time.sleep(1.0)  # frames of the old pipeline first
    err_before = len(r.daemon.stderr())
    os.kill(r.daemon.pid, signal.SIGHUP)
    done = wait_until(lambda: "configuration reloaded" in r.daemon.stderr()[err_before:], 60.0)
    assert done, r.daemon.stderr()[err_before:]
    time.sleep(1.0)
    frames = r.monitor.rf(after=before.mono)  # from the first OK frame on
    assert r.daemon.alive() and len(frames) > 10
    steps = {(b.counter - a.counter) % 15 for a, b in itertools.pairwise(frames)}
    assert steps == {1}, [f.counter for f in frames]
    assert all(f.qualifier == OK for f in frames), [f.qualifier for f in frames]
    assert {f.k_star for f in frames} == {before.k_star}
    gaps = [b.ts - a.ts for a, b in itertools.pairwise(frames)]
    assert max(gaps) < 0.5, max(gaps)  # the build runs beside the loop, not on it
    new = r.daemon.stderr()[err_before:]
    assert "Traceback" not in new and "refused" not in new, new
    say(f"reload: SIGHUP while inputs flow: {len(frames)} frames over the reload, counter "
        f"steps {sorted(steps)}, all OK, largest gap {max(gaps) * 1000:.0f} ms, k* unchanged")


def test_link_down_then_up(restarted: Restarted, say: Callable[[str], None]) -> None:
    r = restarted
    r.ok_now()
    err_before = r.daemon.stderr()
    r.feeder.pause()
    ip("link", "set", "down", r.channel)
    t_down = time.monotonic()
    time.sleep(2.0)
    assert r.daemon.alive()
    t_up = time.monotonic()
    assert not r.monitor.rf(after=t_down + 0.2)  # nothing can be sent while down
    ip("link", "set", "up", r.channel)
    first = r.monitor.wait_rf(lambda f: True, 3.0, after=t_up)
    assert first is not None, "no frame after the link came up"
    # The outage is told: FAULTY from the first frame out until fault_hold_s after it
    # (docs/can.md, the qualifier), then the inputs' own state (paused: NO_DATA).
    assert first.qualifier == FAULTY and first.cls == ERROR, first
    cleared = r.monitor.wait_rf(lambda f: f.qualifier != FAULTY, FAULT_HOLD_S + 2.0,
                                after=first.mono)
    assert cleared is not None, "still FAULTY long after the link came up"
    held = cleared.ts - first.ts
    assert FAULT_HOLD_S - 0.3 <= held <= FAULT_HOLD_S + 1.0, held
    assert cleared.qualifier == NO_DATA and cleared.cls == NOT_AVAILABLE, cleared
    r.feeder.resume()
    t_in = time.monotonic()
    ok = r.monitor.wait_rf(lambda f: f.qualifier == OK, 3.0, after=t_in)
    assert ok is not None, "no OK frame after the inputs resumed"
    say(f"faults: link down 2 s: frames again {(first.mono - t_up) * 1000:.0f} ms after up "
        f"(FAULTY for {held:.2f} s, then NO_DATA), OK {(ok.mono - t_in) * 1000:.0f} ms after "
        f"the inputs resumed")
    new = r.daemon.stderr()[len(err_before):]
    # one warning per outage, one line when it is over (not one pair per 100 ms cycle)
    assert new.count(" is down ") == 1, new
    assert new.count(" is up again") == 1, new
    assert new.count("they say FAULTY for") == 1, new
    assert "Traceback" not in new


def test_bus_off_and_error_passive_error_frames_make_it_faulty(
    restarted: Restarted, say: Callable[[str], None]
) -> None:
    r = restarted
    r.ok_now()
    # just after a cyclic frame, so that the next one is ~80 ms away: a frame within 60 ms of
    # the error frame can only be the spontaneous one
    t0 = time.monotonic()
    assert r.monitor.wait_rf(lambda f: True, 1.0, after=t0) is not None
    time.sleep(0.02)
    for _ in range(6):
        send_error_frame(r.channel, CAN_ERR_BUSOFF)
        time.sleep(0.25)
    errors = wait_until(lambda: [f for f in r.monitor.frames if f.error and f.mono >= t0
                                 and f.can_id & CAN_ERR_BUSOFF], 2.0)
    assert len(errors) == 6, "vcan did not deliver the error frames sent from user space"
    first_err, last_err = errors[0].ts, errors[-1].ts
    # A frame sent just after an error frame may still be a cyclic one due before it (and
    # saying so): the reaction is the first FAULTY frame, the recovery the first OK one.
    faulty = r.monitor.wait_rf(lambda f: f.ts > first_err and f.qualifier == FAULTY, 1.0,
                               after=t0)
    assert faulty is not None and faulty.cls == ERROR, "bus-off did not make the frame FAULTY"
    done = r.monitor.wait_rf(lambda f: f.ts > last_err and f.qualifier == OK,
                             FAULT_HOLD_S + 3.0, after=t0)
    assert done is not None, "still not OK after the bus-off error frames stopped"
    during = [f for f in r.monitor.rf(after=t0) if faulty.ts <= f.ts < done.ts]
    assert all(f.qualifier == FAULTY and f.cls == ERROR for f in during), during
    reaction = faulty.ts - first_err
    recovery = done.ts - last_err
    assert reaction < 0.06, f"ERROR {reaction * 1000:.0f} ms after the bus-off: not at once"
    assert FAULT_HOLD_S - 0.05 <= recovery <= FAULT_HOLD_S + 0.5, recovery
    # error-passive (controller class, RX passive) → FAULTY; "restarted" ends it at once
    t1 = time.monotonic()
    send_error_frame(r.channel, CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_RX_PASSIVE, 0, 0, 0, 0, 0,
                                                     0]))
    passive = r.monitor.wait_rf(lambda f: f.qualifier == FAULTY, 1.0, after=t1)
    assert passive is not None, "error-passive did not make the frame FAULTY"
    time.sleep(0.3)
    t2 = time.monotonic()
    send_error_frame(r.channel, CAN_ERR_RESTARTED)
    restarted_err = wait_until(lambda: [f for f in r.monitor.frames if f.error and
                                        f.mono >= t2], 1.0)
    assert restarted_err
    after = r.monitor.wait_rf(lambda f: f.ts > restarted_err[0].ts and f.qualifier != FAULTY,
                              1.0, after=t2)
    assert after is not None and after.qualifier == OK, after
    # without "restarted" the error-passive frame would hold FAULTY 0.7 s longer
    assert after.ts - restarted_err[0].ts < 0.3
    say(f"faults: bus-off → ERROR frame after {reaction * 1000:.1f} ms, OK again "
        f"{recovery:.2f} s after the last one (fault_hold_s {FAULT_HOLD_S}); error-passive "
        f"FAULTY, 'restarted' → OK after {(after.ts - restarted_err[0].ts) * 1000:.1f} ms")


def test_estimate_ages_out_and_stopped_inputs_give_no_data(
    restarted: Restarted, drive: Drive, say: Callable[[str], None]
) -> None:
    r = restarted
    r.ok_now()
    r.feeder.pause()
    t0 = time.monotonic()
    tx = open_bus(r.channel)
    try:
        play(tx, drive.frames, until_rel_s=drive.truth[0].t_end - drive.frames[0].timestamp + 1.5)
    finally:
        tx.shutdown()
    last = r.monitor.last(WHEEL_ID)
    assert last is not None
    r.feeder.data = last.data  # keep rolling at the speed the brake ended with
    r.feeder.resume()
    high = r.monitor.wait_rf(lambda f: f.cls == HIGH and f.qualifier == OK, 2.0, after=t0)
    assert high is not None, "the dry brake gave no HIGH estimate"
    estimate_t = high.ts
    aged = r.monitor.wait_rf(lambda f: f.ts > estimate_t and f.cls == NOT_AVAILABLE,
                             MAX_AGE_S + 3.0, after=t0)
    assert aged is not None and aged.qualifier == OK, "the estimate did not age out"
    assert MAX_AGE_S - 0.5 <= aged.ts - estimate_t <= MAX_AGE_S + 1.0
    assert aged.k == 511 and aged.age == 127  # no estimate: k and age "not available"
    # inputs stop → NO_DATA
    r.feeder.pause()
    t_stop = time.monotonic()
    last_in = r.monitor.last(WHEEL_ID)
    assert last_in is not None
    no_data = r.monitor.wait_rf(lambda f: f.qualifier == NO_DATA, 2.0, after=t_stop)
    assert no_data is not None
    delay = no_data.ts - last_in.ts
    assert delay <= 1.0
    r.ok_now()
    say(f"faults: estimate aged out {aged.ts - estimate_t:.2f} s after it was published "
        f"(max_age_s {MAX_AGE_S}); NO_DATA {delay * 1000:.0f} ms after the inputs stopped")


def test_full_transmit_queue_is_counted_and_ridden_through(
    restarted: Restarted, say: Callable[[str], None]
) -> None:
    r = restarted
    if shutil.which("tc") is None:
        pytest.skip("needs tc(8)")
    r.ok_now()
    add = subprocess.run(["tc", "qdisc", "add", "dev", r.channel, "root", "tbf", "rate", "1kbit",
                          "burst", "100", "latency", "1ms"], capture_output=True, text=True)
    if add.returncode != 0:
        pytest.skip(f"tc qdisc tbf not available: {add.stderr.strip()}")
    t0 = time.monotonic()
    try:
        time.sleep(2.0)
        assert r.daemon.alive()
    finally:
        subprocess.run(["tc", "qdisc", "del", "dev", r.channel, "root"], capture_output=True)
    t1 = time.monotonic()
    during = r.monitor.rf(after=t0 + 0.2)
    # A frame that gets out after SEND_FAULT_AFTER in a row were dropped says FAULTY; the
    # feeder's inputs pass the same qdisc, so a frame may say NO_DATA too. How many of each
    # depends on tbf's timing: told, not asserted.
    faulty = sum(f.qualifier == FAULTY for f in during)
    assert r.monitor.wait_rf(lambda f: f.qualifier == OK, FAULT_HOLD_S + 3.0, after=t1) is not None
    status = r.daemon.notify.wait_for(lambda m: _send_drops(m) > 0, 7.0, after=t1)
    assert status is not None, "ENOBUFS drops were not counted in STATUS="
    drops = _send_drops(status[1])
    assert "ENOBUFS" not in r.daemon.stderr()  # counted, not logged per frame
    say(f"faults: tbf 1kbit for 2 s: {len(during)} frames got through ({faulty} FAULTY, "
        f"{sum(f.qualifier == NO_DATA for f in during)} NO_DATA: the inputs were throttled too), "
        f"STATUS says send drops {drops}; OK frames again after the qdisc was removed")


def _send_drops(message: str) -> int:
    m = re.search(r"^STATUS=.*send drops (\d+)", message)
    return int(m[1]) if m else 0


def _set_clock(epoch: float) -> None:
    subprocess.run(["date", "-s", f"@{epoch:.6f}"], check=True, capture_output=True)


def test_wall_clock_jumping_an_hour_forward_and_back(
    restarted: Restarted, say: Callable[[str], None]
) -> None:
    r = restarted
    r.ok_now()
    wall0, mono0 = time.time(), time.monotonic()

    def true_time() -> float:
        return wall0 + (time.monotonic() - mono0)

    try:
        try:
            _set_clock(true_time() + 3600.0)
        except (OSError, subprocess.CalledProcessError) as exc:
            pytest.skip(f"cannot set the clock: {exc}")
        t1 = time.monotonic()
        fwd = r.monitor.wait_rf(lambda f: f.ts > wall0 + 3000 and f.qualifier == OK, 4.0,
                                after=t1)
        assert fwd is not None, "no OK frame after the clock jumped forward"
        assert wait_until(lambda: len([f for f in r.monitor.rf(after=t1)
                                       if f.ts > wall0 + 3000]) >= 5, 4.0), \
            "the daemon stopped publishing after the clock jumped forward"
        _set_clock(true_time())
        t2 = time.monotonic()
        back = r.monitor.wait_rf(lambda f: f.ts < wall0 + 1000 and f.qualifier == OK, 4.0,
                                 after=t2)
        assert back is not None, "no OK frame after the clock jumped back"
        assert wait_until(lambda: len([f for f in r.monitor.rf(after=t2)
                                       if f.ts < wall0 + 1000]) >= 5, 4.0), \
            "the daemon stopped publishing after the clock jumped back"
    finally:
        _set_clock(true_time())
    assert r.daemon.alive()
    frames = r.monitor.rf(after=t1 - 0.5)
    counters = [f.counter for f in frames]
    assert {(b - a) % 15 for a, b in itertools.pairwise(counters)} == {1}
    say(f"faults: clock +1 h: an OK frame {(fwd.mono - t1) * 1000:.0f} ms after the jump; "
        f"back: {(back.mono - t2) * 1000:.0f} ms; {len(frames)} frames, counter unbroken")


def test_link_deleted_and_readded(restarted: Restarted, say: Callable[[str], None]) -> None:
    r = restarted
    r.ok_now()
    err_before = r.daemon.stderr()
    ip("link", "delete", r.channel)
    time.sleep(2.0)
    assert r.daemon.alive()
    ip("link", "add", "dev", r.channel, "type", "vcan")
    ip("link", "set", "up", r.channel)
    t_add = time.monotonic()
    r.monitor.reopen()
    r.feeder.reopen()
    first = r.monitor.wait_rf(lambda f: True, 8.0, after=t_add)
    assert first is not None, "the daemon did not come back on the re-added interface"
    assert first.qualifier == FAULTY, first  # the outage is told, as for a link down
    resumed = first.mono
    ok = r.monitor.wait_rf(lambda f: f.qualifier == OK, FAULT_HOLD_S + 3.0, after=resumed)
    assert ok is not None
    new = r.daemon.stderr()[len(err_before):]
    assert "disappeared" in new and "open again" in new, new
    assert "Traceback" not in new
    say(f"faults: link deleted for 2 s: frames on the new link {resumed - t_add:.2f} s after it "
        f"was added (back-off ≤ 2 s)")
