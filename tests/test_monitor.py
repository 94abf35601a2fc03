"""``roadfriction monitor``: the daemon's pipeline on a listen-only bus (python-can's virtual
bus here; vcan0 in the VM: ``tests/test_vcan_monitor.py``). It shows the inputs, each verdict
and the frame that would carry it, and warnings as they happen, and it sends nothing: a spy on
the same virtual channel receives every frame sent there."""

from __future__ import annotations

import io
import itertools
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import cantools
import pytest

from conftest import REPO, default_sigint
from service.can.checksums import e2e_crc8
from service.can.database import PROJECT_DBC
from service.cli import main
from service.cli.monitor import Monitor
from service.core.estimator import VehicleRecord
from service.daemon.bus import BusManager
from service.daemon.listen_only import ListenOnlyBus, ListenOnlyError, listen_only_factory
from service.io.config_file import load_config
from service.startup import build_pipeline

sys.path.insert(0, str(REPO / "benchmarks"))

from bench_vcan import write_config  # the benchmarks' daemon configuration

_channels = itertools.count()
DB = cantools.database.load_file(str(PROJECT_DBC))
WHEELS = DB.get_message_by_name("WheelSpeeds")
BRAKE = DB.get_message_by_name("BrakeStatus")
OUTPUT = DB.get_message_by_name("RoadFriction")
CLASSES = {0: "NOT_AVAILABLE", 1: "HIGH", 2: "REDUCED", 3: "LOW", 4: "ERROR"}
QUALIFIERS = ("OK", "NO_DATA", "NOT_WITHIN_SPEC", "FAULTY")


@pytest.fixture(scope="module")
def drive() -> list[can.Message]:
    return make_drive()


def make_drive() -> list[can.Message]:
    """Two simulated front-left brakes, dry then soapy (a HIGH and a REDUCED verdict), 17 s.

    Played onto :func:`bench_vcan.write_config`'s configuration: the project DBC with the brake
    frame mapped, its counter and CRC checked."""
    import numpy as np

    from service.sim.drive import SimulationConfig, Simulator
    from service.sim.program import BrakeManeuver, Program
    from service.sim.scenario import FRONT_LEFT_SHARE
    from service.sim.surface import SURFACES, sample_surface

    rng = np.random.default_rng(3)
    maneuvers = tuple(
        BrakeManeuver(index=i, surface=sample_surface(SURFACES[s], rng), peak_demand=d,
                      ramp_s=2.5, hold_s=0.4, release_s=0.6, v_start_mps=20.0, cruise_s=1.0)
        for i, (s, d) in enumerate((("dry", 0.75), ("soapy", 0.50)))
    )
    program = Program("monitor", maneuvers, "front_left", FRONT_LEFT_SHARE, False)
    frames: list[can.Message] = []
    Simulator(program, 3, SimulationConfig(end_cruise_s=1.0)).run(frames.append)
    return frames


class Bench:
    """A monitor on a virtual channel with a feeder and a spy there; the monitor's clock is
    set by the test (frames keep their simulated timestamps)."""

    def __init__(self, tmp: Path, t0: float) -> None:
        self.channel = f"rf-monitor-{os.getpid()}-{next(_channels)}"
        self.config = write_config(tmp, self.channel, "virtual")
        self.now = t0
        self.out = io.StringIO()
        self.monitor = Monitor(self.config, clock=lambda: self.now, stream=self.out)
        self.spy = can.Bus(interface="virtual", channel=self.channel,
                           receive_own_messages=False)
        self.feeder = can.Bus(interface="virtual", channel=self.channel,
                              receive_own_messages=False, preserve_timestamps=True)
        self.monitor.open()
        self.sent = 0

    def feed(self, frames: list[can.Message], chunk_s: float = 0.1) -> None:
        """Send ``frames`` in chunks of ``chunk_s`` of their time; after each, the clock is at
        its last frame and the monitor has processed it."""
        def chunk(msg: can.Message) -> int:
            return int((msg.timestamp - frames[0].timestamp) // chunk_s)
        for _, group in itertools.groupby(frames, key=chunk):
            for msg in group:
                self.feeder.send(msg)
                self.sent += 1
                self.now = max(self.now, msg.timestamp)
            end = time.monotonic() + 10.0
            while self.monitor.frames < self.sent:
                assert time.monotonic() < end, "the monitor does not keep up"
                self.monitor.step()

    def advance(self, seconds: float, step_s: float = 0.05) -> None:
        """Let the clock run on without frames."""
        for _ in range(round(seconds / step_s)):
            self.now += step_s
            self.monitor.step()

    def lines(self) -> list[str]:
        return self.out.getvalue().splitlines()

    def spied(self) -> list[can.Message]:
        got = []
        while (msg := self.spy.recv(0.0)) is not None:
            got.append(msg)
        return got

    def close(self) -> None:
        self.monitor.finish()
        self.spy.shutdown()
        self.feeder.shutdown()


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[Callable[[float], Bench]]:
    made: list[Bench] = []

    def make(t0: float) -> Bench:
        made.append(Bench(tmp_path, t0))
        return made[-1]
    yield make
    for b in made:
        b.close()


def offline_verdicts(config: Path, frames: list[can.Message]) -> list[str]:
    """The classes the same pipeline gives the same frames, without any bus."""
    pipe = build_pipeline(load_config(config), config)
    got: list[str] = []

    def on_vehicle(record: VehicleRecord) -> None:
        got.append(record.estimate.friction_class.name)
    pipe.processor.estimator.on_vehicle.add(on_vehicle)
    pipe.processor.process_all(frames)
    return got


STAMP = re.compile(r"^t=\s*(-?\d+\.\d)s  (.*)$")


def _text(line: str) -> str:
    """A line without its ``t=`` stamp."""
    m = STAMP.match(line)
    assert m, line
    return m[2]


def _stamped(lines: list[str], prefix: str) -> list[tuple[float, str]]:
    out = []
    for line in lines:
        m = STAMP.match(line)
        if m and m[2].startswith(prefix):
            out.append((float(m[1]), m[2]))
    return out


def test_monitor_shows_verdicts_and_the_frames_it_would_publish_and_sends_nothing(
        bench: Callable[[float], Bench], drive: list[can.Message]) -> None:
    b = bench(drive[0].timestamp)
    b.feed(drive)
    b.advance(1.5)  # the car goes silent
    lines = b.lines()
    assert lines[0].startswith(f"monitor: listening on virtual {b.channel}, listen-only "
                               "(nothing is sent); taps package, k* ")
    assert [t for _, t in _stamped(lines, "receiving")] == [
        "receiving WheelSpeeds (0x0B0)", "receiving BrakeStatus (0x0D0)"]

    # Each verdict, as the offline pipeline gives it, then the frame that carries it.
    expected = offline_verdicts(b.config, drive)
    assert expected == ["HIGH", "REDUCED"]
    brakes = [i for i, line in enumerate(lines) if " brake: " in line]
    assert [re.search(r"brake: (\w+)", lines[i])[1] for i in brakes] == expected  # type: ignore[index]
    for i, cls in zip(brakes, expected, strict=True):
        assert re.search(r"k=( *\d+\.\d|  -  ) k\*= *\d+\.\d demand \d\.\d\d \(\w+\)$",
                         lines[i]), lines[i]
        m = re.search(r"  would publish 3E0#([0-9A-F]{16}): (\w+), qualifier (\w+), "
                      r"k=(\d+\.\d|-) k\*=\d+\.\d demand=\d\.\d\d$", lines[i + 1])
        assert m, lines[i + 1]
        decoded = OUTPUT.decode(bytes.fromhex(m[1]), decode_choices=False)
        assert CLASSES[int(decoded["FrictionClass"])] == m[2] == cls
        assert QUALIFIERS[int(decoded["FrictionQualifier"])] == m[3] == "OK"

    # The inputs at most once a second, with what was decoded.
    inputs = _stamped(lines, "in: ")
    assert len(inputs) >= 10
    assert all(b2 - a2 >= 0.95 for (a2, _), (b2, _) in itertools.pairwise(inputs))
    assert re.fullmatch(r"in: fl \d+\.\d\d fr \d+\.\d\d rl \d+\.\d\d rr \d+\.\d\d m/s  v -  "
                        r"brake (on|off) \d+\.\d bar  ABS off  "
                        r"\[WheelSpeeds 100/s, BrakeStatus 50/s\]", inputs[3][1]), inputs[3]

    # Silence: the frame would say NO_DATA at once, both messages are stale, no more inputs.
    tail = [_text(x) for x in lines[-3:]]
    assert re.fullmatch(r"warning: WheelSpeeds \(0x0B0\) stale: no valid frame for 0\.1\d s "
                        r"\(timeout 0\.10 s\)", tail[0]), tail
    assert re.fullmatch(r"would publish 3E0#[0-9A-F]{16}: NOT_AVAILABLE, qualifier NO_DATA, "
                        r"k=- k\*=\d+\.\d demand=-", tail[1]), tail
    assert re.fullmatch(r"warning: BrakeStatus \(0x0D0\) stale: no valid frame for 0\.2\d s "
                        r"\(timeout 0\.20 s\)", tail[2]), tail

    # Nothing sent: the spy saw the feeder's frames and nothing else.
    spied = b.spied()
    assert len(spied) == len(drive) and not any(m.arbitration_id == 0x3E0 for m in spied)
    assert b.monitor.bus.stats.sent == 0 and b.monitor.view.would_publish > 50
    b.monitor.finish()
    assert re.fullmatch(r"monitor: \d+ frames in \d+\.\d s \(\d+ mapped\), 2 maneuvers, "
                        r"\d+ frames it would have published, 0 sent", b.lines()[-1])


def _brake_frame(counter: int, t: float, crc_ok: bool = True) -> can.Message:
    data = bytearray(BRAKE.encode({"BrakeStatusCrc": 0, "BrakeStatusCounter": counter,
                                   "BrakeSwitch": 0, "AbsActive": 0, "BrakePressure": 0.0}))
    data[0] = e2e_crc8(BRAKE.frame_id, data, 0, BRAKE.dbc.attributes["E2EDataID"].value)
    if not crc_ok:
        data[0] ^= 0xFF
    return can.Message(timestamp=t, arbitration_id=BRAKE.frame_id, data=data,
                       is_extended_id=False)


def _wheel_frame(t: float, kmh: float = 72.0) -> can.Message:
    data = WHEELS.encode({f"WheelSpeed{w}": kmh for w in ("FL", "FR", "RL", "RR")})
    return can.Message(timestamp=t, arbitration_id=WHEELS.frame_id, data=data,
                       is_extended_id=False)


def test_monitor_warns_as_things_happen(bench: Callable[[float], Bench]) -> None:
    t0 = 1000.0
    b = bench(t0)
    # Only frames the configuration does not map: after 2 s, which IDs do arrive.
    b.feed([can.Message(timestamp=t0 + 0.1 * i, arbitration_id=0x123, data=bytes(8),
                        is_extended_id=False) for i in range(5)])
    b.advance(2.0)
    (warn,) = [x for _, x in _stamped(b.lines(), "warning")]
    assert warn == ("warning: no mapped frame in 2 s (waiting for WheelSpeeds (0x0B0), "
                    "BrakeStatus (0x0D0)); 5 other frames arrived (0x123 ×5)")
    # The wheels arrive, the brake frame does not: said once, 2 s after the first wheel frame.
    start = b.now
    b.feed([_wheel_frame(start + 0.01 * i) for i in range(1, 250)])
    assert [x for _, x in _stamped(b.lines(), "warning: no BrakeStatus")] == [
        "warning: no BrakeStatus (0x0D0) frame in 4 s"]
    # Bad checksums: the first at once, the next ones summed up a second later.
    t = b.now
    b.feed([_brake_frame(i % 15, t + 0.02 * i, crc_ok=False) for i in range(1, 4)]
           + [_wheel_frame(t + 0.01 * i) for i in range(7, 150)])
    crc = [x for _, x in _stamped(b.lines(), "warning: BrakeStatus (0x0D0)")]
    assert crc == ["warning: BrakeStatus (0x0D0): checksum error",
                   # every BrakeStatus failed its check: none is valid, however many arrive
                   "warning: BrakeStatus (0x0D0) stale: no valid frame yet (timeout 0.20 s)",
                   "warning: BrakeStatus (0x0D0): checksum error ×2 in the last 1.0 s"], crc
    assert "qualifier NOT_WITHIN_SPEC" in b.lines()[-4]  # what a checksum error leads to
    # The wheels stop: stale once; then they come back.
    mark = len(b.lines())
    b.advance(0.5)
    b.feed([_wheel_frame(b.now + 0.01)])
    new = [_text(x) for x in b.lines()[mark:] if not _text(x).startswith("in: ")]
    assert new[0] == ("warning: WheelSpeeds (0x0B0) stale: no valid frame for 0.15 s "
                      "(timeout 0.10 s)")
    assert new[1].startswith("would publish 3E0#") and "qualifier NO_DATA" in new[1]
    assert new[2:] == ["WheelSpeeds (0x0B0) arriving again"]
    # An error frame: what the controller says, then the FAULTY frame it leads to.
    b.feed([can.Message(timestamp=b.now + 0.01, is_error_frame=True,
                        arbitration_id=0x40, data=bytes(8))])
    last = [_text(x) for x in b.lines()[-2:]]
    assert last[0] == "warning: error frame: bus-off"
    assert re.fullmatch(r"would publish 3E0#[0-9A-F]{16}: ERROR, qualifier FAULTY, .*", last[1])
    assert b.monitor.bus.stats.sent == 0
    assert not [m for m in b.spied() if m.arbitration_id == 0x3E0]


def test_listen_only_bus_cannot_send(tmp_path: Path) -> None:
    channel = f"rf-listen-{os.getpid()}"
    spy = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    bus = ListenOnlyBus(can.Bus(interface="virtual", channel=channel))
    try:
        msg = can.Message(arbitration_id=0x3E0, data=bytes(8), is_extended_id=False)
        with pytest.raises(ListenOnlyError, match="refusing to send 0x3E0"):
            bus.send(msg)
        with pytest.raises(ListenOnlyError):
            bus.send_periodic(msg, 0.01)
        assert not issubclass(ListenOnlyError, can.CanError)  # no send handler swallows it
        # Through the daemon's bus manager too: the error propagates, it is not a "drop".
        manager = BusManager("virtual", channel, factory=listen_only_factory())
        assert manager.open()
        with pytest.raises(ListenOnlyError):
            manager.send(msg)
        manager.close()
        assert spy.recv(0.1) is None
        assert not bus.passive  # the virtual bus has no listen-only state
        other = can.Bus(interface="virtual", channel=channel)
        other.send(msg)
        assert bus.recv(1.0) is not None  # receiving works
        other.shutdown()
    finally:
        bus.shutdown()
        spy.shutdown()


def test_monitor_command_runs_and_exits_0(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    cfg = write_config(tmp_path, f"rf-monitor-cli-{os.getpid()}", "virtual")
    before = sorted(tmp_path.rglob("*"))
    assert main(["monitor", "--config", str(cfg), "--duration", "0.3"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("monitor: listening on virtual") and "nothing is sent" in out[0]
    assert out[-1].startswith("monitor: 0 frames in ") and out[-1].endswith(", 0 sent")
    assert sorted(tmp_path.rglob("*")) == before  # wrote nothing: no state, no tap cache


@pytest.mark.parametrize(("argv", "code", "message"), [
    (["--every", "0.1"], 2, "--every must be at least 0.5 s, not 0.1"),
    (["--every", "nan"], 2, "--every must be at least 0.5 s, not nan"),
    (["--state", "{tmp}/missing.json"], 65, "no such calibration state file"),
    (["--state", "{tmp}/config.yaml"], 65, "invalid calibration state"),
])
def test_monitor_refuses_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       argv: list[str], code: int, message: str) -> None:
    cfg = write_config(tmp_path, f"rf-monitor-bad-{os.getpid()}", "virtual")
    argv = [a.format(tmp=tmp_path) for a in argv]
    assert main(["monitor", "--config", str(cfg), *argv]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_monitor_exits_130_quietly_on_ctrl_c(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, f"rf-monitor-sigint-{os.getpid()}", "virtual")
    proc = subprocess.Popen([sys.executable, "-m", "service", "monitor", "--config", str(cfg)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_sigint)
    assert proc.stdout is not None
    header = proc.stdout.readline()
    assert header.startswith("monitor: listening on virtual"), header
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    *_, summary = out.strip().splitlines()
    assert summary.startswith("monitor: 0 frames in ") and summary.endswith(", 0 sent")


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_monitor_on_an_unwritable_stdout_exits_74_or_141(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, f"rf-monitor-full-{os.getpid()}", "virtual")
    argv = [sys.executable, "-m", "service", "monitor", "--config", str(cfg), "--duration", "0.3"]
    with Path("/dev/full").open("w") as full:
        proc = subprocess.run(argv, cwd=REPO, stdout=full, stderr=subprocess.PIPE, text=True,
                              timeout=120)
    assert proc.returncode == 74
    assert proc.stderr == "roadfriction: standard output: cannot write (No space left on device)\n"
    r, w = os.pipe()
    os.close(r)
    try:
        proc = subprocess.run(argv, cwd=REPO, stdout=w, stderr=subprocess.PIPE, text=True,
                              timeout=120)
    finally:
        os.close(w)
    assert proc.returncode == 141 and proc.stderr == ""
