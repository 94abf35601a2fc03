"""Large DBC files: what parsing one costs, and what a reload with one does to publishing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_reload.py --cost [--size MiB] [--dbc FILE ...]
    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_reload.py --gap [--messages N]

(``PYTHONPATH`` names the code measured: the daemon runs the ``service`` this imports.)

``--cost`` parses generated DBCs of several shapes in fresh interpreters (whole-vehicle-like
messages of 8 byte-signals; 64 one-bit signals with short names, the densest objects per byte;
value tables) and prints peak RSS above the interpreter's and seconds per DBC byte: the
figures :data:`service.can.database.MAX_DBC_BYTES` is set from.

``--gap`` runs ``roadfriction run`` (the real command, on python-can's virtual bus) with the
project DBC, then points ``can.dbc`` at a generated DBC of ``--messages`` filler messages and
sends SIGHUP; it prints the reload's duration (from SIGHUP to READY=1), the longest gap
between two published frames around it, and the daemon's peak RSS. The daemon's frames are
recorded by :func:`run_recording_daemon` (the command with an ``on_publish`` that appends
each frame's monotonic time to a file), which the tests use too.
"""

from __future__ import annotations

import argparse
import itertools
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROJECT_DBC = REPO / "dbc" / "roadfriction.dbc"
PY = sys.executable


def generate_dbc(messages: int, shape: str = "vehicle") -> str:
    """The project DBC with ``messages`` filler messages (extended IDs 0x10000 + i) added.

    ``vehicle``: eight 8-bit signals per message (about 530 bytes per message, like a
    whole-vehicle DBC); ``bits``: 64 one-bit signals with two-letter names (the most objects
    per byte); ``values``: one signal with a 200-entry value table per message.
    """
    base = PROJECT_DBC.read_text(encoding="cp1252")
    head, sep, tail = base.partition("\nCM_ ")
    out = [head]
    vals = []
    for i in range(messages):
        fid = 0x80000000 | (0x10000 + i)
        if shape == "vehicle":
            out.append(f"BO_ {fid} Filler{i:05d}: 8 ESC\n")
            out += [f' SG_ Filler{i:05d}_Sig{s} : {s * 8}|8@1+ (1,0) [0|255] "" ROADFRICTION\n'
                    for s in range(8)]
        elif shape == "bits":
            out.append(f"BO_ {fid} M{i}: 8 ESC\n")
            out += [f' SG_ s{s} : {s}|1@1+ (1,0) [0|1] "" ESC\n' for s in range(64)]
        elif shape == "values":
            out.append(f'BO_ {fid} M{i}: 8 ESC\n SG_ s : 0|16@1+ (1,0) [0|65535] "" ESC\n')
            vals.append(f"VAL_ {fid} s " + " ".join(f'{v} ""' for v in range(200)) + " ;\n")
        else:
            raise ValueError(shape)
        out.append("\n")
    return "".join(out) + sep + tail + "".join(vals)


def messages_for_bytes(size: int, shape: str = "vehicle") -> int:
    """How many filler messages make a DBC of about ``size`` bytes."""
    base = len(generate_dbc(0, shape))
    per = (len(generate_dbc(100, shape)) - base) / 100
    return max(0, int((size - base) / per))


# --------------------------------------------------------------------------- --cost

COST_SCRIPT = """
import resource, sys, time
from pathlib import Path
from service.can.database import parse_dbc
raw = Path(sys.argv[1]).read_bytes()
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t, cpu = time.perf_counter(), time.process_time()
parse_dbc(raw, Path(sys.argv[1]))
took, cpu = time.perf_counter() - t, time.process_time() - cpu
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(len(raw), (after - before) * 1024, took, cpu)
"""
"""Parses the DBC named by its argument; prints bytes, peak RSS growth (bytes), wall and CPU
seconds."""


def cost(shapes: list[str], size: int, files: list[Path]) -> None:
    """Print peak RSS and parse time per DBC byte for each shape and file (fresh
    interpreters)."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for shape in shapes:
            path = Path(tmp) / f"{shape}.dbc"
            path.write_text(generate_dbc(messages_for_bytes(size, shape), shape),
                            encoding="cp1252")
            paths.append(path)
        for path in [*paths, *files]:
            out = subprocess.run([PY, "-c", COST_SCRIPT, str(path)], check=True,
                                 capture_output=True, text=True).stdout.split()
            n, rss, took, cpu = int(out[0]), int(out[1]), float(out[2]), float(out[3])
            print(f"{path.name:24s} {n / 2**20:5.2f} MiB: peak RSS +{rss / 2**20:6.1f} MiB "
                  f"({rss / n:5.1f} B per DBC byte), {took:5.2f} s wall, {cpu:5.2f} s CPU "
                  f"({cpu / (n / 2**20):4.2f} CPU s per MiB)", flush=True)


# --------------------------------------------------------------------------- --gap

DAEMON = """
import sys, time
import service.daemon.loop as loop
from service.cli import main

out = open(sys.argv[1], "a", buffering=1)
original = loop.Daemon.__init__

def recording(self, *args, **kwargs):
    kwargs.setdefault("on_publish", lambda frame: out.write(f"{time.monotonic():.6f}\\n"))
    original(self, *args, **kwargs)

loop.Daemon.__init__ = recording
sys.exit(main(sys.argv[2:]))
"""


def run_recording_daemon(config: Path, published: Path, notify: Path,
                         watchdog_usec: int = 10_000_000) -> subprocess.Popen[str]:
    """``roadfriction run --config CONFIG`` as a process, each published frame's monotonic
    time appended to ``published``, sd_notify to the datagram socket at ``notify``."""
    import service  # the daemon runs the code this process imports

    root = Path(service.__file__).resolve().parents[1]
    env = dict(os.environ, NOTIFY_SOCKET=str(notify), WATCHDOG_USEC=str(watchdog_usec),
               PYTHONPATH=str(root))
    env.pop("WATCHDOG_PID", None)
    return subprocess.Popen([PY, "-c", DAEMON, str(published), "run", "--config", str(config)],
                            cwd=root, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def wait_for(sock: socket.socket, text: str, timeout: float) -> float:
    """Receive datagrams until one contains ``text``; its monotonic arrival time."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        sock.settimeout(max(0.01, end - time.monotonic()))
        try:
            if text in sock.recv(65536).decode():
                return time.monotonic()
        except TimeoutError:
            break
    raise TimeoutError(f"no {text!r} within {timeout} s")


def publish_times(path: Path) -> list[float]:
    """The recorded publish times (monotonic s)."""
    return [float(x) for x in path.read_text().split()] if path.exists() else []


def longest_gap(times: list[float], start: float, end: float) -> float:
    """Longest interval between consecutive frames published in [start, end] (the edges
    count as frames, so silence at either end counts too)."""
    inside = [start, *(t for t in times if start <= t <= end), end]
    return max(b - a for a, b in itertools.pairwise(inside))


def peak_rss(pid: int, field: str = "VmHWM") -> float:
    """The process's peak resident set (``VmHWM``; ``VmRSS``: the present one), bytes."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return float(line.split()[1]) * 1024
    return float("nan")


def daemon_config(tmp: Path, dbc: Path | None = None) -> str:
    """A configuration for the virtual bus with its state and taps under ``tmp``."""
    (tmp / "state").mkdir(exist_ok=True)
    return ("can:\n  bus: {interface: virtual, channel: rf-reload}\n"
            + (f"  dbc: {dbc}\n" if dbc is not None else "")
            + f"files:\n  state_file: {tmp / 'state' / 'calibration.json'}\n"
            f"  tap_cache_dir: {tmp / 'cache'}\n")


def gap(messages: int, shape: str = "vehicle") -> dict[str, float]:
    """One reload onto a generated DBC; its figures (see the module docstring)."""
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        big = tmp / "big.dbc"
        big.write_text(generate_dbc(messages, shape), encoding="cp1252")
        cfg = tmp / "c.yaml"
        cfg.write_text(daemon_config(tmp))
        published = tmp / "published.txt"
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            sock.bind(str(tmp / "notify.sock"))
            proc = run_recording_daemon(cfg, published, tmp / "notify.sock")
            try:
                wait_for(sock, "READY=1", 60)
                time.sleep(1.0)
                before = peak_rss(proc.pid)
                cfg.write_text(daemon_config(tmp, big))
                hup = time.monotonic()
                proc.send_signal(signal.SIGHUP)
                ready = wait_for(sock, "READY=1", 300)
                time.sleep(1.0)
                peak, after = peak_rss(proc.pid), peak_rss(proc.pid, "VmRSS")
                proc.send_signal(signal.SIGTERM)
                rc = proc.wait(30)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        err = proc.stderr.read() if proc.stderr else ""
        if rc != 0 or "configuration reloaded" not in err:
            raise RuntimeError(f"daemon exit {rc}:\n{err}")
        times = publish_times(published)
        return {"bytes": big.stat().st_size, "reload_s": ready - hup, "peak_rss": peak,
                "rss_before": before, "rss_after": after,
                "longest_gap_s": longest_gap(times, hup - 0.5, ready + 0.5),
                "frames_during": sum(hup <= t <= ready for t in times)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cost", action="store_true")
    parser.add_argument("--gap", action="store_true")
    parser.add_argument("--size", type=float, default=1.0, help="--cost: MiB per file")
    parser.add_argument("--dbc", type=Path, nargs="*", default=[],
                        help="--cost: real DBC files to measure too")
    parser.add_argument("--messages", type=int, default=None,
                        help="--gap: filler messages (default: a DBC at the size cap)")
    args = parser.parse_args()
    from service.can.database import MAX_DBC_BYTES

    if args.cost:
        cost(["vehicle", "bits", "values"], int(args.size * 2**20), args.dbc)
    if args.gap:
        n = args.messages if args.messages is not None else messages_for_bytes(
            MAX_DBC_BYTES - 4096)
        figures = gap(n)
        print(f"reload onto {n} messages ({figures['bytes'] / 2**20:.2f} MiB): "
              f"SIGHUP to READY {figures['reload_s']:.2f} s, "
              f"{figures['frames_during']:.0f} frames published meanwhile, longest gap "
              f"{figures['longest_gap_s'] * 1000:.0f} ms (cycle 100 ms); daemon RSS: peak "
              f"{figures['rss_before'] / 2**20:.0f} MiB before, {figures['peak_rss'] / 2**20:.0f}"
              f" MiB during, {figures['rss_after'] / 2**20:.0f} MiB after", flush=True)


if __name__ == "__main__":
    main()
