"""The daemon on a real Linux CAN stack under load, its reaction latency, and its start-up.

    bash tests/vm/run.sh .venv/bin/python benchmarks/bench_vcan.py [--seconds 60]

Runs inside the test VM (vcan0 up, root, can-utils); every figure is measured in the same VM
run as its baseline, so the emulation's cost shows as the ratio between them.

1. Start-up: ``Popen`` → ``READY=1`` of ``python -m service run`` (median of ``--startup-runs``),
   ``main()`` entry → READY (a wrapper that stamps the time before calling
   ``service.cli.main``), and the interpreter/import share: ``python -c pass``,
   ``python -c "import service.cli"``, ``python -c "import service.cli, service.daemon.loop"``
   (all the daemon imports), ``-X importtime`` of the latter (largest top-level packages).
2. Load (``--seconds``, default 60): a simulated drive's ``WheelSpeeds`` (100 Hz) and
   ``BrakeStatus`` (50 Hz) played in real time plus filler frames of unmapped IDs from cangen
   (C), together ``--rate`` frames/s (8,000: the 1 Mbit/s ceiling). The daemon runs with its
   kernel filters. Reported: the actual input rate (the interface's kernel counters), the
   mapped frames the kernel delivered (a reference socket with the daemon's filters) against
   the frames the daemon processed (its ``STATUS=`` "frames N"), drops (interface counters,
   delivered − processed), the daemon's RSS every 5 s (growth after a 10 s warm-up), its CPU
   share (utime + stime over wall, /proc/PID/stat), and the ``RoadFriction`` frames against one
   per 100 ms cycle (count, largest gap, lateness against the cycle grid).
3. Latency: the daemon publishes at once when the class changes; error frames drive that
   (bus-off → ERROR, CAN_ERR_RESTARTED → back), alternated ``--alternations`` times with wheel
   speeds flowing at 100 Hz, on an idle bus and under the filler load. Latency = kernel
   timestamp of the ``RoadFriction`` frame − kernel timestamp of the error frame, both taken
   by one listening socket. Baseline: a bare python-can echo process (receive one frame, send
   one back), measured the same way under the same conditions. Daemon and echo run at the
   unit's ``Nice=-10`` (``--nice``): under emulation cangen's filler competes for the one vCPU,
   which on a gateway is the bus hardware's work.

Why cangen bursts: ``cangen -g 0.125`` (one frame, then one nanosleep) reaches only ~3,100
frames/s under TCG, since every sleep costs ~0.2 ms more than asked; frames are therefore sent
in bursts (``-c``) with the gap calibrated to the target rate at the start.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import itertools
import os
import random
import re
import shutil
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
RF_ID, WHEEL_ID, BRAKE_ID = 0x3E0, 0x0B0, 0x0D0
ECHO_IN, ECHO_OUT = 0x123, 0x124
CAN_ERR_FLAG, CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x20000000, 0x40, 0x100
ERROR_CLASS = 4
SO_RCVBUFFORCE = 33
CLK_TCK = os.sysconf("SC_CLK_TCK")
ECHO_SCRIPT = """
import sys, can
bus = can.Bus(interface="socketcan", channel=sys.argv[1], ignore_config=True,
              receive_own_messages=False,
              can_filters=[{"can_id": ECHO_IN, "can_mask": 0x7FF, "extended": False}])
print("ready", flush=True)
while True:
    msg = bus.recv(0.05)
    if msg is not None:
        bus.send(can.Message(arbitration_id=ECHO_OUT, data=msg.data, is_extended_id=False))
""".replace("ECHO_IN", str(ECHO_IN)).replace("ECHO_OUT", str(ECHO_OUT))
STATS_WRAPPER = (
    "import sys\nfrom pathlib import Path\nfrom service.daemon.loop import Daemon\n"
    "from service.daemon.journal import configure_logging\nconfigure_logging()\n"
    "d = Daemon(Path(sys.argv[1])); d.install_signal_handlers(); rc = d.run()\n"
    "s = d.pipeline.processor.stats\n"
    "ev = '' if d.events is None else f' mqtt_published={d.events.published} mqtt_waiting='"
    "f'{d.events.waiting}'\n"
    "print(f'@@STATS frames={s.frames} spontaneous={s.spontaneous} resyncs={s.resyncs}{ev}',"
    " file=sys.stderr)\nsys.exit(rc)\n"
)
WRAPPER = (
    "import sys, time\n"
    "sys.stderr.write(f'@@START {time.time():.6f}\\n')\n"
    "import service.cli\n"
    "sys.stderr.write(f'@@MAIN {time.time():.6f}\\n'); sys.stderr.flush()\n"
    "sys.exit(service.cli.main(sys.argv[1:]))\n"
)


def log(text: str) -> None:
    print(f"bench_vcan: {text}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- plumbing


class Notify:
    """The systemd side of sd_notify, recording (wall time, message)."""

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
            self.messages.append((time.time(), data.decode("utf-8", "replace")))

    def wait(self, pred: Callable[[str], bool], timeout: float, after: float = 0.0
             ) -> tuple[float, str] | None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, m in list(self.messages):
                if t >= after and pred(m):
                    return t, m
            time.sleep(0.02)
        return None

    def close(self) -> None:
        self._stop = True
        self._thread.join(2)
        self.sock.close()


def write_config(tmp: Path, channel: str, interface: str = "socketcan") -> Path:
    """The project DBC's mapping with BrakeStatus's counter and CRC checked; state and tap
    cache in ``tmp`` (also used by bench_startup.py and soak_vcan.py)."""
    (tmp / "state").mkdir(exist_ok=True)
    path = tmp / "config.yaml"
    path.write_text(
        "can:\n"
        f"  bus: {{interface: {interface}, channel: {channel}}}\n"
        "  brake: {message: BrakeStatus, switch: BrakeSwitch, pressure: BrakePressure,"
        " abs_active: AbsActive}\n"
        "  messages:\n"
        "    BrakeStatus:\n"
        "      counter: {signal: BrakeStatusCounter, modulus: 15}\n"
        "      checksum: {signal: BrakeStatusCrc, algorithm: e2e_crc8_j1850}\n"
        "files:\n"
        f"  state_file: {tmp / 'state' / 'calibration.json'}\n"
        f"  tap_cache_dir: {tmp / 'cache'}\n"
    )
    return path


@dataclass
class Started:
    proc: subprocess.Popen[str]
    notify: Notify
    popen_to_ready: float
    ready_wall: float
    stderr: list[str]


def start_daemon(argv: list[str], cfg: Path, tmp: Path, name: str,
                 timeout: float = 180.0) -> Started:
    notify = Notify(tmp / f"{name}.sock")
    env = dict(os.environ, NOTIFY_SOCKET=str(notify.path), WATCHDOG_USEC="10000000")
    env.pop("WATCHDOG_PID", None)
    lines: list[str] = []
    t0 = time.monotonic()
    proc = subprocess.Popen([*argv, "run", "--config", str(cfg)], cwd=REPO, env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
    threading.Thread(target=read, daemon=True).start()
    got = notify.wait(lambda m: "READY=1" in m, timeout)
    if got is None:
        proc.kill()
        raise SystemExit(f"bench_vcan: no READY=1 within {timeout} s: {''.join(lines)[-2000:]}")
    return Started(proc, notify, time.monotonic() - t0, got[0], lines)


def stop_daemon(d: Started) -> int:
    d.proc.send_signal(signal.SIGTERM)
    try:
        rc = d.proc.wait(20)
    except subprocess.TimeoutExpired:
        d.proc.kill()
        rc = d.proc.wait()
    d.notify.close()
    return rc


def timed(argv: list[str]) -> float:
    t0 = time.monotonic()
    subprocess.run(argv, cwd=REPO, check=True, capture_output=True)
    return time.monotonic() - t0


def open_bus(channel: str, **kw: Any) -> Any:
    import can
    return can.Bus(interface="socketcan", channel=channel, ignore_config=True,
                   receive_own_messages=False, **kw)


class Monitor:
    """One listening socket (forced 8 MiB buffer): the mapped inputs, RoadFriction, the echo
    frames and error frames, with kernel timestamps, in a thread."""

    def __init__(self, channel: str) -> None:
        ids = (WHEEL_ID, BRAKE_ID, RF_ID, ECHO_IN, ECHO_OUT)
        self.bus = open_bus(channel, can_filters=[
            {"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
        with contextlib.suppress(OSError):
            self.bus.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 8 << 20)
        self.frames: list[tuple[float, int, bool, bytes]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            msg = self.bus.recv(0.1)
            if msg is not None:
                self.frames.append((msg.timestamp, msg.arbitration_id, msg.is_error_frame,
                                    bytes(msg.data)))

    def window(self, t0: float, t1: float) -> list[tuple[float, int, bool, bytes]]:
        return [f for f in list(self.frames) if t0 <= f[0] < t1]

    def close(self) -> None:
        self._stop = True
        self._thread.join(2)
        self.bus.shutdown()


class RawSender:
    """A raw AF_CAN socket that only sends (its receive filter is empty)."""

    def __init__(self, channel: str) -> None:
        self.sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        self.sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, b"")
        self.sock.bind((channel,))

    def send(self, can_id: int, data: bytes = bytes(8)) -> None:
        self.sock.send(struct.pack("=IB3x8s", can_id, len(data), data.ljust(8, b"\0")))

    def close(self) -> None:
        self.sock.close()


class WheelFeeder:
    """WheelSpeeds at ``hz`` (100), constant 72 km/h: the latency phases, and the daemon's
    input load while the filler is calibrated."""

    def __init__(self, channel: str, hz: float = 100.0) -> None:
        self.period = 1.0 / hz
        self.sent = 0
        self.raw = RawSender(channel)
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        data = struct.pack("<4H", 7200, 7200, 7200, 7200)
        nxt = time.monotonic()
        while not self._stop:
            nxt += self.period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                nxt = time.monotonic()
            with contextlib.suppress(OSError):
                self.raw.send(WHEEL_ID, data)
                self.sent += 1

    def close(self) -> None:
        self._stop = True
        self._thread.join(2)
        self.raw.close()


def iface_stats(channel: str) -> dict[str, int]:
    base = Path(f"/sys/class/net/{channel}/statistics")
    return {k: int((base / k).read_text()) for k in
            ("rx_packets", "tx_packets", "rx_dropped", "tx_dropped", "rx_errors")}


def proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime


def proc_rss_kib(pid: int) -> int:
    m = re.search(r"^VmRSS:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text(), re.M)
    return int(m[1]) if m else -1


def vm_busy() -> tuple[float, float]:
    """(busy, total) jiffies of the whole VM (/proc/stat)."""
    v = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = v[3] + v[4]
    return sum(v) - idle, sum(v)


@dataclass
class Usage:
    """A process's CPU time and run-queue wait (/proc/PID/schedstat: runnable, not running)
    and the whole VM's busy share, as deltas over a wall-clock span."""

    wall: float
    cpu: float
    wait: float
    vm_busy: float
    vm_total: float

    @classmethod
    def now(cls, pid: int) -> Usage:
        run_ns, wait_ns, _ = Path(f"/proc/{pid}/schedstat").read_text().split()
        busy, total = vm_busy()
        return cls(time.monotonic(), int(run_ns) / 1e9, int(wait_ns) / 1e9, busy, total)

    def since(self, before: Usage) -> Usage:
        return Usage(self.wall - before.wall, self.cpu - before.cpu, self.wait - before.wait,
                     self.vm_busy - before.vm_busy, self.vm_total - before.vm_total)

    def __str__(self) -> str:
        return (f"CPU {self.cpu / self.wall:.0%}, run-queue wait {self.wait / self.wall:.0%}, "
                f"VM busy {self.vm_busy / max(1.0, self.vm_total):.0%}")


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))]


# --------------------------------------------------------------------------- cangen filler


@contextlib.contextmanager
def filler(channel: str, rate: float, ids: list[str], burst: int, gap_ms: float
           ) -> Iterator[list[subprocess.Popen[bytes]]]:
    procs = [subprocess.Popen(["cangen", channel, "-g", f"{gap_ms:.4f}", "-c", str(burst),
                               "-I", i, "-L", "8", "-D", "r", "-i"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for i in ids]
    try:
        yield procs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait()


def calibrate_filler(channel: str, rate: float, ids: list[str]) -> tuple[int, float, float]:
    """(burst, gap_ms, measured frames/s) giving about ``rate`` filler frames/s, measured on
    the interface's counters once cangen runs (not across its start and stop)."""
    burst = 8
    gap = burst * len(ids) / rate * 1000.0
    best = (float("inf"), burst, gap, 0.0)
    for _ in range(6):
        with filler(channel, rate, ids, burst, gap):
            time.sleep(0.5)
            before, t0 = iface_stats(channel)["rx_packets"], time.monotonic()
            time.sleep(2.0)
            measured = (iface_stats(channel)["rx_packets"] - before) / (time.monotonic() - t0)
        best = min(best, (abs(measured - rate), burst, gap, measured))
        if abs(measured - rate) < 0.02 * rate:
            break
        overhead = burst * len(ids) / measured * 1000.0 - gap  # what a burst took beyond -g
        want = burst * len(ids) / rate * 1000.0
        while want - overhead < 0.2 * want and burst < 256:
            burst *= 2
            want = burst * len(ids) / rate * 1000.0
        gap = max(0.01, want - overhead)
    return best[1], best[2], best[3]


# --------------------------------------------------------------------------- the drive


def simulated_frames(seconds: float) -> tuple[list[Any], list[tuple[float, float]]]:
    """The thesis scenario (front-left braking), enough brakes to cover ``seconds``; and
    (end time relative to the first frame, demand reached) of every brake."""
    from service.sim.drive import Simulator
    from service.sim.scenario import build_program

    program = build_program("thesis", max(1, int(seconds / 12) + 2), 7)
    frames: list[Any] = []
    truth = Simulator(program, 7).run(frames.append)
    t0 = frames[0].timestamp
    ends = [(m.t_end - t0, m.demand_reached) for m in truth if m.t_end - t0 <= seconds]
    return [f for f in frames if f.timestamp - t0 <= seconds], ends


def play(frames: list[Any], channel: str) -> tuple[int, float]:
    """Send each frame at its relative time; (frames sent, worst lateness s)."""
    import can
    bus = open_bus(channel)
    sent, worst = 0, 0.0
    t0 = frames[0].timestamp
    start = time.monotonic() + 0.05
    try:
        for msg in frames:
            delay = start + (msg.timestamp - t0) - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                worst = max(worst, -delay)
            bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                 is_extended_id=False))
            sent += 1
    finally:
        bus.shutdown()
    return sent, worst


# --------------------------------------------------------------------------- phases


def bench_startup(tmp: Path, cfg: Path, runs: int) -> dict[str, Any]:
    res: dict[str, Any] = {}
    res["python -c pass"] = statistics.median(timed([PY, "-c", "pass"]) for _ in range(runs))
    log("start-up: interpreter timed")
    res["import service.cli"] = statistics.median(
        timed([PY, "-c", "import service.cli"]) for _ in range(max(1, runs - 1)))
    res["import can"] = timed([PY, "-c", "import can"])
    res["import service.cli + service.daemon.loop"] = statistics.median(
        timed([PY, "-c", "import service.cli, service.daemon.loop"])
        for _ in range(max(1, runs - 1)))
    log("start-up: imports timed")
    ready = []
    for i in range(runs):
        d = start_daemon([PY, "-m", "service"], cfg, tmp, f"startup{i}")
        ready.append(d.popen_to_ready)
        stop_daemon(d)
        log(f"start-up: run {i + 1}: READY after {d.popen_to_ready:.2f} s")
    res["Popen → READY (median)"] = statistics.median(ready)
    res["Popen → READY (all)"] = ready
    d = start_daemon([PY, "-c", WRAPPER], cfg, tmp, "wrapper")
    stop_daemon(d)
    stamps = dict(re.findall(r"^@@(\w+) ([\d.]+)$", "".join(d.stderr), re.M))
    if "MAIN" in stamps:
        res["main() → READY"] = d.ready_wall - float(stamps["MAIN"])
        res["interpreter start → main()"] = float(stamps["MAIN"]) - float(stamps["START"])
    # where the import time goes: each module's own ("self") time, summed per top-level
    # package (-X importtime inflates every figure a little; the shares are what counts)
    out = subprocess.run([PY, "-X", "importtime", "-c", "import service.cli, service.daemon.loop"],
                         cwd=REPO, capture_output=True, text=True).stderr
    top: dict[str, int] = {}
    for line in out.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \| (.*)$", line)
        if m:
            package = m[3].strip().split(".")[0]
            top[package] = top.get(package, 0) + int(m[1])
    total = sum(top.values()) or 1
    res["importtime top"] = sorted(((k, v / 1e6, v / total) for k, v in top.items()),
                                   key=lambda x: -x[1])[:8]
    return res


def spontaneous_latencies(frames: list[tuple[float, int, bool, bytes]], trigger_ids: set[int],
                          is_answer: Callable[[int, bytes, int], bool]) -> list[float]:
    """For each trigger frame (error frame or echo request, kernel timestamp), the delay to
    its answer: the first answer frame after the trigger and after the previous answer (so a
    late answer is still paired with its own trigger, not dropped)."""
    triggers = [(ts, (can_id & 0x1FFFFFFF) if err else can_id)
                for ts, can_id, err, _ in frames
                if (err or can_id == ECHO_IN)
                and ((can_id & 0x1FFFFFFF) if err else can_id) in trigger_ids]
    answers = [(ts, can_id, data) for ts, can_id, err, data in frames if not err]
    out = []
    j = 0
    for ts, key in triggers:
        while j < len(answers) and not (answers[j][0] >= ts
                                        and is_answer(answers[j][1], answers[j][2], key)):
            j += 1
        if j == len(answers):
            break
        out.append(answers[j][0] - ts)
        j += 1
    return out


def rf_class(data: bytes) -> int:
    return (int.from_bytes(data, "little") >> 14) & 0x7


def daemon_answer(can_id: int, data: bytes, trigger: int) -> bool:
    if can_id != RF_ID:
        return False
    cls = rf_class(data)
    return cls == ERROR_CLASS if trigger == CAN_ERR_BUSOFF else cls != ERROR_CLASS


def echo_answer(can_id: int, data: bytes, trigger: int) -> bool:
    return can_id == ECHO_OUT


def alternate(raw: RawSender, n: int, first: int, second: int) -> tuple[float, float]:
    """``n`` pairs of trigger frames 25-45 ms apart; the wall-clock window."""
    rng = random.Random(1)
    t0 = time.time()
    for _ in range(n):
        for can_id in (first, second):
            raw.send(can_id)
            time.sleep(rng.uniform(0.025, 0.045))
    time.sleep(0.2)
    return t0, time.time()


def measure_mqtt(tmp: Path, ch: str, nice: list[str], n_idle: int, n_load: int,
                 measure: Callable[..., tuple[list[float], Usage]], burst: int, gap: float,
                 ids: list[str], rate: float, off_idle: list[float], off_load: list[float]
                 ) -> list[tuple[str, str, str]]:
    """The latency phase again with a daemon that publishes its events over MQTT (a Mosquitto
    from the host's Debian package, on loopback in the VM), against the phase without."""
    sys.path.insert(0, str(REPO / "tests"))
    from mosquitto import MOSQUITTO, Broker

    if MOSQUITTO is None:
        return [("mqtt", "latency with MQTT on", "not measured: mosquitto not installed")]
    broker = Broker(tmp / "broker")
    broker.start()
    cfg = tmp / "config-mqtt.yaml"
    cfg.write_text(write_config(tmp, ch).read_text() + f"mqtt:\n  broker: 127.0.0.1\n  port: "
                   f"{broker.port}\n  vehicle: bench\n  queue_dir: {tmp / 'queue'}\n")
    try:
        d = start_daemon([*nice, PY, "-c", STATS_WRAPPER, str(cfg)], cfg, tmp, "mqtt")
        time.sleep(2.0)  # connected, the drive's wheel feed flowing
        log(f"latency with MQTT on: {n_idle} pairs idle, {n_load} under load")
        lat_idle, use_idle = measure(d.proc.pid, n_idle, CAN_ERR_FLAG | CAN_ERR_BUSOFF,
                                     CAN_ERR_FLAG | CAN_ERR_RESTARTED,
                                     {CAN_ERR_BUSOFF, CAN_ERR_RESTARTED}, daemon_answer)
        with filler(ch, rate, ids, burst, gap):
            time.sleep(0.5)
            lat_load, use_load = measure(d.proc.pid, n_load, CAN_ERR_FLAG | CAN_ERR_BUSOFF,
                                         CAN_ERR_FLAG | CAN_ERR_RESTARTED,
                                         {CAN_ERR_BUSOFF, CAN_ERR_RESTARTED}, daemon_answer)
        time.sleep(2.0)  # the last events acknowledged
        rc = stop_daemon(d)
    finally:
        broker.stop()
    stats = re.search(r"@@STATS (.*)", "".join(d.stderr))

    def row(name: str, on: list[float], off: list[float], use: Usage) -> tuple[str, str, str]:
        if not on or not off:
            return ("mqtt", name, "no samples")
        return ("mqtt", name, f"p50 {pct(on, 50) * 1000:.2f} ms, p99 {pct(on, 99) * 1000:.2f} "
                f"ms ({len(on)} samples; MQTT off: p50 {pct(off, 50) * 1000:.2f}, p99 "
                f"{pct(off, 99) * 1000:.2f} ms; on/off p50 {pct(on, 50) / pct(off, 50):.2f}×, "
                f"p99 {pct(on, 99) / pct(off, 99):.2f}×); {use}")
    return [row("daemon, MQTT on: error frame → RoadFriction (idle bus)", lat_idle, off_idle,
                use_idle),
            row("daemon, MQTT on, filler load", lat_load, off_load, use_load),
            ("mqtt", f"MQTT daemon's publishing (exit {rc})", stats[1] if stats else "n/a")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="load phase length (60)")
    ap.add_argument("--rate", type=float, default=8000.0, help="total input frames/s (8000)")
    ap.add_argument("--alternations", type=int, default=300,
                    help="bus-off/restarted pairs for the latency (300; 1/3 of it under load)")
    ap.add_argument("--startup-runs", type=int, default=3)
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--filler-ids", default="1A0,2F0,555,7A0",
                    help="unmapped standard IDs for cangen (one process each)")
    ap.add_argument("--skip-startup", action="store_true")
    ap.add_argument("--mqtt", action="store_true",
                    help="also measure the latency with live MQTT events on: a second daemon "
                    "with an mqtt: section publishing to a Mosquitto on loopback (every "
                    "bus-off/restarted pair is two class changes, two events)")
    ap.add_argument("--nice", type=int, default=-10,
                    help="the daemon's nice value in the load and latency phases (the unit's)")
    args = ap.parse_args()
    ch = args.channel
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((ch,))
    except (OSError, AttributeError) as exc:
        print(f"bench_vcan: needs {ch} up (run it in the VM: bash tests/vm/run.sh "
              f".venv/bin/python benchmarks/bench_vcan.py): {exc}", file=sys.stderr)
        return 77
    if shutil.which("cangen") is None:
        print("bench_vcan: needs cangen (can-utils)", file=sys.stderr)
        return 77
    tmp = Path(tempfile.mkdtemp(prefix="bench_vcan."))
    cfg = write_config(tmp, ch)
    rows: list[tuple[str, str, str]] = []

    # 1. start-up (idle VM) ------------------------------------------------------------------
    if not args.skip_startup:
        st = bench_startup(tmp, cfg, args.startup_runs)
        ready = st["Popen → READY (median)"]
        rows += [
            ("start-up", "Popen → READY, median of "
             f"{len(st['Popen → READY (all)'])}",
             f"{ready:.2f} s (target 2 s; runs "
             + ", ".join(f"{x:.1f}" for x in st["Popen → READY (all)"]) + ")"),
            ("start-up", "interpreter start → main() (wrapper)",
             f"{st.get('interpreter start → main()', float('nan')):.2f} s"),
            ("start-up", "main() → READY (wrapper)",
             f"{st.get('main() → READY', float('nan')):.2f} s"),
            ("start-up", "python -c pass", f"{st['python -c pass']:.2f} s"),
            ("start-up", "python -c 'import can'", f"{st['import can']:.2f} s"),
            ("start-up", "python -c 'import service.cli'", f"{st['import service.cli']:.2f} s"),
            ("start-up", "… + service.daemon.loop (all daemon imports)",
             f"{st['import service.cli + service.daemon.loop']:.2f} s = "
             f"{st['import service.cli + service.daemon.loop'] / ready:.0%} of READY"),
            ("start-up", "-X importtime self time by package",
             ", ".join(f"{k} {s:.1f} s ({f:.0%})" for k, s, f in st["importtime top"][:6])),
        ]

    # 2. load ---------------------------------------------------------------------------------
    log("simulating the drive")
    frames, brake_ends = simulated_frames(args.seconds)
    nice = ["nice", "-n", str(args.nice)] if args.nice else []
    # A full collection over this process's objects stalls the player and the listener for
    # tens of ms under TCG; their timing is the harness's, not the daemon's: collector off.
    gc.collect()
    gc.disable()
    mapped_rate = len(frames) / (frames[-1].timestamp - frames[0].timestamp)
    ids = [i.strip() for i in args.filler_ids.split(",") if i.strip()]
    monitor = Monitor(ch)
    # the daemon as ``run`` starts it (same Daemon, same logging), plus its publishing counts
    # at exit: spontaneous frames and grid re-starts
    t_daemon = time.time()
    d = start_daemon([*nice, PY, "-c", STATS_WRAPPER, str(cfg)], cfg, tmp, "load")
    pid = d.proc.pid
    log(f"daemon up (READY after {d.popen_to_ready:.1f} s); calibrating cangen")
    # calibrated with the daemon at work on a mapped-frame stream of the drive's rate: it and
    # cangen share the vCPU, so an idle calibration overshoots what the loaded VM then sends
    calib_feed = WheelFeeder(ch, mapped_rate)
    burst, gap, cal_rate = calibrate_filler(ch, args.rate, ids)
    calib_feed.close()
    cal_rate -= mapped_rate
    log(f"cangen: {len(ids)} x -c {burst} -g {gap:.3f} ms -> {cal_rate:.0f} frames/s; "
        f"load for {args.seconds:.0f} s")
    idle_cpu0, idle_t0 = proc_cpu_s(pid), time.monotonic()
    time.sleep(10.0)
    idle_cpu = (proc_cpu_s(pid) - idle_cpu0) / (time.monotonic() - idle_t0)
    rss: list[tuple[float, int]] = []
    stop_sampling = threading.Event()

    def sample() -> None:
        t0 = time.monotonic()
        while not stop_sampling.is_set():
            rss.append((time.monotonic() - t0, proc_rss_kib(pid)))
            stop_sampling.wait(5.0)
    before_if, before_cpu, before_vm = iface_stats(ch), proc_cpu_s(pid), vm_busy()
    before_use = Usage.now(pid)
    w0, m0 = time.time(), time.monotonic()
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    with filler(ch, args.rate, ids, burst, gap):
        sent, worst = play(frames, ch)
    wall = time.monotonic() - m0
    w1 = time.time()
    after_if, after_cpu, after_vm = iface_stats(ch), proc_cpu_s(pid), vm_busy()
    load_use = Usage.now(pid).since(before_use)
    stop_sampling.set()
    sampler.join()
    status = d.notify.wait(lambda m: m.startswith("STATUS="), 7.0, after=w1 + 0.3)
    status_text = status[1] if status else ""
    processed = int(m[1]) if (m := re.search(r"frames (\d+)", status_text)) else -1
    accepted = int(m[1]) if (m := re.search(r"accepted (\d+)", status_text)) else -1
    window = monitor.window(w0 - 1, w1 + 0.2)
    # over the daemon's life (the calibration feeder's frames included: STATUS counts all)
    delivered = sum(1 for f in monitor.window(t_daemon, w1 + 0.2)
                    if f[1] in (WHEEL_ID, BRAKE_ID) and not f[2])
    sent += calib_feed.sent
    rf = [f[0] for f in monitor.window(w0, w1) if f[1] == RF_ID]
    gaps = [b - a for a, b in itertools.pairwise(rf)]
    drive_t0 = next(f[0] for f in window if f[1] in (WHEEL_ID, BRAKE_ID))
    worst_gaps = sorted(((b - a, a - drive_t0) for a, b in itertools.pairwise(rf)),
                        reverse=True)[:4]
    # a maneuver's verdict: the RoadFriction frame whose FrictionDemand (raw bits 35-42)
    # first changes, against the last input frame before it (the one that ended the maneuver)
    verdict_lat = []
    last_input, last_demand = None, None
    for ts, can_id, err, data in window:
        if err:
            continue
        if can_id in (WHEEL_ID, BRAKE_ID):
            last_input = ts
        elif can_id == RF_ID and len(data) == 8:
            raw = int.from_bytes(data, "little")
            if (raw >> 12) & 0x3 not in (0, 2):  # NO_DATA/FAULTY blank the demand: no verdict
                continue
            demand = (raw >> 35) & 0xFF
            if last_demand is not None and demand != last_demand and last_input is not None:
                verdict_lat.append(ts - last_input)
            last_demand = demand
    # lateness against the best-fitting 100 ms grid (spontaneous frames sit off the grid)
    resid = sorted((t - rf[0]) % 0.1 for t in rf)
    base = resid[len(resid) // 100] if resid else 0.0
    late = [((t - rf[0]) % 0.1 - base) % 0.1 for t in rf]
    late = [x for x in late if x < 0.05]
    total_rate = (after_if["rx_packets"] - before_if["rx_packets"]) / wall
    warm = [k for t, k in rss if t >= 10.0]
    cpu = (after_cpu - before_cpu) / wall
    vm = (after_vm[0] - before_vm[0]) / max(1, after_vm[1] - before_vm[1])
    rows += [
        ("load", "input frames/s on the bus (kernel counters)",
         f"{total_rate:,.0f} (target {args.rate:,.0f}; mapped {mapped_rate:.0f}/s from the "
         f"simulator, filler {total_rate - mapped_rate:,.0f}/s)"),
        ("load", "mapped frames (drive + calibration feed): sent / delivered / processed",
         f"{sent:,} / {delivered:,} / {processed:,} (accepted {accepted:,}); "
         f"player worst lateness {worst * 1000:.0f} ms"),
        ("load", "drops (delivered − processed; interface rx/tx dropped)",
         f"{delivered - processed:,}; {after_if['rx_dropped'] - before_if['rx_dropped']} / "
         f"{after_if['tx_dropped'] - before_if['tx_dropped']}"),
        ("load", "daemon RSS every 5 s (MiB)",
         " ".join(f"{k / 1024:.1f}" for _, k in rss)),
        ("load", "RSS growth after 10 s warm-up",
         f"{(warm[-1] - warm[0]) / 1024:+.2f} MiB (target < 1 MB)" if len(warm) > 1 else "n/a"),
        ("load", "daemon CPU (utime+stime / wall); whole VM busy",
         f"{cpu:.1%}; {vm:.1%} (daemon idle, no inputs: {idle_cpu:.1%}); daemon "
         f"run-queue wait {load_use.wait / load_use.wall:.1%}"),
        ("load", "RoadFriction frames / 100 ms cycles",
         f"{len(rf)} / {(w1 - w0) / 0.1:.0f}; largest gap {max(gaps) * 1000:.0f} ms; "
         f"lateness vs grid p50 {pct(late, 50) * 1000:.1f} ms, p99 {pct(late, 99) * 1000:.1f} "
         f"ms" if gaps else "none"),
        ("load", "verdict latency: input frame ending a maneuver → RoadFriction with it",
         ", ".join(f"{x * 1000:.1f}" for x in verdict_lat) + f" ms ({len(verdict_lat)} "
         f"maneuvers; median {statistics.median(verdict_lat) * 1000:.1f} ms)"
         if verdict_lat else "none"),
        ("load", "largest gaps (at s into the drive)",
         ", ".join(f"{g * 1000:.0f} ms at {t:.1f}" for g, t in worst_gaps)
         + "; brakes ended at " + ", ".join(f"{t:.1f} (demand {d:.2f})" for t, d in brake_ends)),
    ]

    # 3. latency ------------------------------------------------------------------------------
    raw = RawSender(ch)
    feeder = WheelFeeder(ch)
    time.sleep(0.5)
    n_idle, n_load = args.alternations, max(1, args.alternations // 3)
    busoff, restarted = CAN_ERR_FLAG | CAN_ERR_BUSOFF, CAN_ERR_FLAG | CAN_ERR_RESTARTED
    err_ids = {CAN_ERR_BUSOFF, CAN_ERR_RESTARTED}

    def measure(target: int, n: int, first: int, second: int, triggers: set[int],
                answer: Callable[[int, bytes, int], bool]) -> tuple[list[float], Usage]:
        before = Usage.now(target)
        t0, t1 = alternate(raw, n, first, second)
        usage = Usage.now(target).since(before)
        return spontaneous_latencies(monitor.window(t0 - 0.005, t1), triggers, answer), usage

    log(f"latency: {n_idle} bus-off/restarted pairs")
    rss_before = proc_rss_kib(pid)
    lat_idle, use_idle = measure(pid, n_idle, busoff, restarted, err_ids, daemon_answer)
    rss_after = proc_rss_kib(pid)
    log(f"latency: {n_load} pairs under the filler load")
    with filler(ch, args.rate, ids, burst, gap):
        time.sleep(0.5)
        lat_load, use_load = measure(pid, n_load, busoff, restarted, err_ids, daemon_answer)
    rc = stop_daemon(d)
    stats = re.search(r"@@STATS (.*)", "".join(d.stderr))
    log(f"daemon stopped (exit {rc}); starting the bare python-can echo")
    echo = subprocess.Popen([*nice, PY, "-c", ECHO_SCRIPT, ch], cwd=REPO, stdout=subprocess.PIPE,
                            text=True)
    assert echo.stdout is not None
    echo.stdout.readline()
    time.sleep(0.5)
    echo_idle, eu_idle = measure(echo.pid, n_idle, ECHO_IN, ECHO_IN, {ECHO_IN}, echo_answer)
    with filler(ch, args.rate, ids, burst, gap):
        time.sleep(0.5)
        echo_load, eu_load = measure(echo.pid, n_load, ECHO_IN, ECHO_IN, {ECHO_IN}, echo_answer)
    echo.terminate()
    echo.wait()
    mqtt_rows: list[tuple[str, str, str]] = []
    if args.mqtt:
        mqtt_rows = measure_mqtt(tmp, ch, nice, n_idle, n_load, measure, burst, gap, ids,
                                 args.rate, lat_idle, lat_load)
    feeder.close()
    raw.close()
    monitor.close()

    def lat_row(name: str, v: list[float], n: int, use: Usage) -> tuple[str, str, str]:
        if not v:
            return ("latency", name, "no samples")
        return ("latency", name, f"p50 {pct(v, 50) * 1000:.2f} ms, p99 {pct(v, 99) * 1000:.2f} "
                f"ms, max {max(v) * 1000:.2f} ms ({len(v)} of {n}); {use}")
    filler_rate = f"{args.rate - mapped_rate:,.0f}/s"
    rows += [
        lat_row("daemon: error frame → RoadFriction (idle bus)", lat_idle, 2 * n_idle, use_idle),
        lat_row("bare python-can echo (idle bus)", echo_idle, 2 * n_idle, eu_idle),
        lat_row(f"daemon, filler {filler_rate}", lat_load, 2 * n_load, use_load),
        lat_row(f"bare echo, filler {filler_rate}", echo_load, 2 * n_load, eu_load),
    ]
    rows += [
        ("latency", "daemon RSS over the idle-bus phase (no brakes)",
         f"{rss_before / 1024:.1f} → {rss_after / 1024:.1f} MiB "
         f"({(rss_after - rss_before) / 1024:+.2f}) in {use_idle.wall:.0f} s"),
        ("all", "daemon's publishing over its life (exit " + str(rc) + ")",
         (stats[1] if stats else "n/a")
         + f" (spontaneous expected: {2 * (n_idle + n_load)} from the error frames + class "
         "changes of the drive; resyncs: grid re-starts, 0 without clock jumps)"),
    ]
    rows += mqtt_rows
    if lat_idle and echo_idle:
        rows.append(("latency", "daemon p99 / echo p99 (idle; target p99 ≤ 2 ms)",
                     f"{pct(lat_idle, 99) / pct(echo_idle, 99):.2f}×"))

    width = max(len(r[1]) for r in rows)
    print(f"\nbench_vcan ({os.uname().release}, {os.cpu_count()} CPU, "
          f"{'VM' if os.environ.get('ROADFRICTION_VM') else 'host'})")
    for phase, what, value in rows:
        print(f"  {phase:9} {what:<{width}}  {value}")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
