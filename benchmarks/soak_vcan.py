"""Soak: the daemon on a real kernel's vcan at the bus ceiling for an hour (or ``--minutes``).

    .venv/bin/python benchmarks/soak_vcan.py [--minutes 60] [--rate 8000] [--seed 1]

On the host this simulates the drive (the thesis program, front-left braking, enough brakes to
fill the time) into a candump log under ``tests/vm/.cache/soak/``, then boots the test VM
(``tests/vm/run.sh``) and runs itself there with ``--in-vm``. Inside the VM:

* ``python -m service run`` (the daemon as systemd starts it: a test ``NOTIFY_SOCKET``, the
  unit's ``Nice=-10``) on vcan0 with its kernel filters;
* ``canplayer`` (C, keeps the log's timing under emulation) plays the drive in real time;
  ``cangen`` adds unmapped filler frames so that the total is ``--rate`` frames/s
  (8,000/s: the 1 Mbit/s ceiling);
* ``candump`` records the RoadFriction frames, and, through the daemon's own filters, every
  mapped frame the kernel delivered;
* every 10 s: the daemon's RSS and CPU time (/proc), its ``STATUS=`` counters, the
  interface counters.

Reported (and written as JSON next to the drive log): RSS growth after a 2-minute warm-up
(target < 1 MB), per-frame cost (daemon CPU time / frames it processed) per 5-minute window
and its trend, frames the kernel delivered against frames the daemon processed, RoadFriction
frames against 100 ms cycles (largest gap, gaps > 150 ms), their CRC and counter, the classes
published. Real time, not accelerated: on vcan the frames carry the kernel's receive time,
which the daemon's clock follows, so the hour is a wall-clock hour.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))

import bench_vcan as bv  # noqa: E402  (shared VM plumbing: notify, daemon start, cangen)

CACHE = REPO / "tests" / "vm" / ".cache" / "soak"
WARM_UP_S = 120.0
WINDOW_S = 300.0
SAMPLE_S = 10.0


def log(text: str) -> None:
    print(f"soak: {text}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- host side


def make_drive(minutes: float, seed: int) -> Path:
    """The simulated drive as a candump log (cached: same minutes and seed, same file)."""
    from service.io.can_log import open_log_writer
    from service.sim.drive import Simulator
    from service.sim.scenario import build_program

    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"drive-{minutes:g}min-seed{seed}.log"
    if path.exists():
        return path
    seconds = minutes * 60.0
    program = build_program("thesis", max(1, int(seconds / 12) + 2), seed)
    tmp = path.with_suffix(".tmp.log")
    t0: list[float] = []
    t_start = time.monotonic()
    with open_log_writer(tmp) as writer:
        def put(msg: Any) -> None:
            if not t0:
                t0.append(msg.timestamp)
            if msg.timestamp - t0[0] <= seconds:
                writer.on_message_received(msg)
        Simulator(program, seed).run(put)
    tmp.replace(path)
    log(f"drive simulated in {time.monotonic() - t_start:.0f} s: {path}")
    return path


def host_main(args: argparse.Namespace) -> int:
    drive = make_drive(args.minutes, args.seed)
    result = CACHE / f"result-{args.minutes:g}min-seed{args.seed}.json"
    result.unlink(missing_ok=True)
    env = dict(os.environ, VM_TIMEOUT=str(int(args.minutes * 60 + 1200)))
    cmd = ["bash", str(REPO / "tests" / "vm" / "run.sh"), str(REPO / ".venv" / "bin" / "python"),
           str(Path(__file__).resolve()), "--in-vm", "--drive", str(drive), "--result",
           str(result), "--minutes", str(args.minutes), "--rate", str(args.rate),
           "--nice", str(args.nice)]
    rc = subprocess.run(cmd, env=env).returncode
    if result.exists():
        log(f"result: {result}")
    return rc


# --------------------------------------------------------------------------- in the VM


def read_log(path: Path) -> list[tuple[float, int, bytes]]:
    pattern = re.compile(r"^\((\d+\.\d+)\)\s+\S+\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)")
    out = []
    with path.open() as f:
        for line in f:
            m = pattern.match(line)
            if m:
                out.append((float(m[1]), int(m[2], 16), bytes.fromhex(m[3])))
    return out


def count_lines(path: Path) -> int:
    with path.open("rb") as f:
        return sum(1 for _ in f)


def status_counters(text: str) -> dict[str, int]:
    """Numbers of a ``STATUS=`` line: frames, accepted, dropped, published, send drops."""
    out = {}
    for key in ("frames", "accepted", "dropped", "published", "send drops"):
        m = re.search(rf"{key} (\d+)", text)
        if m:
            out[key] = int(m[1])
    return out


def slope_per_hour(points: list[tuple[float, float]]) -> float:
    """Least-squares slope of (seconds, value), per hour."""
    n = len(points)
    if n < 2:
        return 0.0
    mt = sum(t for t, _ in points) / n
    mv = sum(v for _, v in points) / n
    den = sum((t - mt) ** 2 for t, _ in points) or 1.0
    return sum((t - mt) * (v - mv) for t, v in points) / den * 3600.0


CLASS_NAMES = {0: "NOT_AVAILABLE", 1: "HIGH", 2: "REDUCED", 3: "LOW", 4: "ERROR"}


def check_rf(frames: list[tuple[float, int, bytes]]) -> dict[str, Any]:
    """CRC (data ID = CAN ID, as the project DBC's E2EDataID), counter steps and the class
    census of the recorded RoadFriction frames (layout: docs/can.md section 1)."""
    from service.can.checksums import e2e_crc8

    bad_crc, counter_breaks, bad_length = 0, 0, 0
    classes: dict[str, int] = {}
    last_counter = None
    for _, _, data in frames:
        if len(data) != 8:
            bad_length += 1
            continue
        if e2e_crc8(bv.RF_ID, data, 0, bv.RF_ID) != data[0]:
            bad_crc += 1
        x = int.from_bytes(data, "little")
        counter, cls = (x >> 8) & 0xF, (x >> 14) & 0x7
        if last_counter is not None and counter != (last_counter + 1) % 15:
            counter_breaks += 1
        last_counter = counter
        name = CLASS_NAMES.get(cls, str(cls))
        classes[name] = classes.get(name, 0) + 1
    return {"bad_crc": bad_crc, "counter_breaks": counter_breaks, "bad_length": bad_length,
            "classes": classes}


def vm_main(args: argparse.Namespace) -> int:
    ch = args.channel
    tmp = Path(tempfile.mkdtemp(prefix="soak-"))
    cfg = bv.write_config(tmp, ch)
    seconds = args.minutes * 60.0
    drive = Path(args.drive)
    n_drive = count_lines(drive)
    first, last = read_log_span(drive)
    mapped_rate = n_drive / max(1e-9, last - first)
    log(f"drive: {n_drive} frames over {last - first:.0f} s ({mapped_rate:.0f}/s)")

    rf_path, mapped_path = tmp / "rf.log", tmp / "mapped.log"
    dumps = [
        subprocess.Popen(["candump", "-L", "-r", str(8 << 20), f"{ch},{bv.RF_ID:03X}:7FF"],
                         stdout=rf_path.open("w"), stderr=subprocess.DEVNULL),
        subprocess.Popen(["candump", "-L", "-r", str(8 << 20),
                          f"{ch},{bv.WHEEL_ID:03X}:7FF,{bv.BRAKE_ID:03X}:7FF"],
                         stdout=mapped_path.open("w"), stderr=subprocess.DEVNULL),
    ]
    # niced as the unit runs it (Nice=-10): under emulation the filler's senders compete for
    # the one vCPU, which on a gateway is the bus hardware's work, not the CPU's
    d = bv.start_daemon(["nice", "-n", str(args.nice), bv.PY, "-m", "service"], cfg, tmp,
                        "soak")
    pid = d.proc.pid
    log(f"daemon READY after {d.popen_to_ready:.1f} s; calibrating cangen")
    ids = [i.strip() for i in args.filler_ids.split(",")]
    # calibrated with the daemon at work on a mapped stream of the drive's rate (they share
    # the vCPU: an idle calibration overshoots what the loaded VM then sends)
    feed = bv.WheelFeeder(ch, mapped_rate)
    burst, gap, cal = bv.calibrate_filler(ch, args.rate, ids)
    feed.close()
    log(f"cangen: {len(ids)} x -c {burst} -g {gap:.3f} ms -> {cal:.0f} frames/s in all")
    time.sleep(3.0)  # the feeder's constant speed ends: a gap, the estimator restarts

    samples: list[dict[str, Any]] = []
    with bv.filler(ch, args.rate, ids, burst, gap):
        player = subprocess.Popen(["canplayer", "-I", str(drive), f"{ch}=can0"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        t0 = time.monotonic()
        w0 = time.time()
        if0 = bv.iface_stats(ch)
        nxt = t0
        while True:
            status = [m for _, m in d.notify.messages if m.startswith("STATUS=")]
            samples.append({
                "t": time.monotonic() - t0, "rss_kib": bv.proc_rss_kib(pid),
                "cpu_s": bv.proc_cpu_s(pid), "iface": bv.iface_stats(ch),
                "status": status_counters(status[-1]) if status else {},
            })
            if player.poll() is not None or time.monotonic() - t0 > seconds + 30:
                break
            if d.proc.poll() is not None:
                log(f"daemon exited with {d.proc.returncode}")
                break
            nxt += SAMPLE_S
            time.sleep(max(0.0, nxt - time.monotonic()))
            if len(samples) % 30 == 0:
                s = samples[-1]
                log(f"{s['t'] / 60:5.1f} min: RSS {s['rss_kib'] / 1024:.1f} MiB, "
                    f"{s['status']}")
        wall = time.monotonic() - t0
        w1 = time.time()
        if1 = bv.iface_stats(ch)
        player_err = player.stderr.read() if player.stderr else ""
        player.kill()
    time.sleep(2.0)  # inputs stopped: the last frames, then the final STATUS
    final = d.notify.wait(lambda m: m.startswith("STATUS="), 10.0, after=time.time())
    rc = bv.stop_daemon(d)
    for p in dumps:
        p.terminate()
        p.wait()

    mapped = read_log(mapped_path)
    rf = [f for f in read_log(rf_path) if w0 <= f[0] <= w1]
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(rf)]
    warm = [s for s in samples if s["t"] >= WARM_UP_S]
    rss = [(s["t"], s["rss_kib"] / 1024) for s in warm]
    # per-window cost: daemon CPU per frame processed between window boundaries
    marks = [s for s in warm if s.get("status", {}).get("frames") is not None]
    windows: list[dict[str, float]] = []
    i = 0
    while i < len(marks) - 1:
        j = i
        while j < len(marks) - 1 and marks[j]["t"] - marks[i]["t"] < WINDOW_S:
            j += 1
        frames = marks[j]["status"]["frames"] - marks[i]["status"]["frames"]
        if frames > 0:
            windows.append({"t_min": marks[i]["t"] / 60, "frames": frames,
                            "us_per_frame": (marks[j]["cpu_s"] - marks[i]["cpu_s"]) / frames
                            * 1e6})
        i = j
    cost = [(w["t_min"] * 60, w["us_per_frame"]) for w in windows]
    final_counts = status_counters(final[1]) if final else {}
    res: dict[str, Any] = {
        "minutes": args.minutes, "nice": args.nice, "wall_s": wall, "ready_s": d.popen_to_ready,
        "exit": rc,
        "player_stderr": player_err.strip()[-500:],
        "input_rate_per_s": (if1["rx_packets"] - if0["rx_packets"]) / wall,
        "filler": {"ids": ids, "burst": burst, "gap_ms": gap, "calibrated_per_s": cal},
        "iface_rx_dropped": if1["rx_dropped"] - if0["rx_dropped"],
        "drive_frames": n_drive,
        "mapped_delivered": len(mapped),
        "daemon_status_final": final_counts,
        "rss_mib_after_warmup": {"first": rss[0][1] if rss else None,
                                 "last": rss[-1][1] if rss else None,
                                 "min": min(v for _, v in rss) if rss else None,
                                 "max": max(v for _, v in rss) if rss else None,
                                 "slope_mib_per_h": slope_per_hour(rss)},
        "cost_windows": windows,
        "cost_slope_us_per_h": slope_per_hour(cost),
        "rf_frames": len(rf), "cycles": (w1 - w0) / 0.1,
        "rf_largest_gap_ms": max(gaps) * 1000 if gaps else None,
        "rf_gaps_over_150ms": sum(1 for g in gaps if g > 0.15),
        "rf_gap_histogram_ms": {f"<={edge}": sum(1 for g in gaps if lo < g * 1000 <= edge)
                                for lo, edge in ((0, 110), (110, 150), (150, 200), (200, 300),
                                                 (300, 500), (500, 1e9))},
        "rf_worst_gaps": sorted(((round(g * 1000, 1), round(a[0] - w0, 2))
                                 for g, a in zip(gaps, rf, strict=False)), reverse=True)[:20],
        "rf_check": check_rf(rf),
        "samples": samples,
    }
    Path(args.result).write_text(json.dumps(res, indent=1))
    summary = {k: v for k, v in res.items() if k != "samples"}
    print(json.dumps(summary, indent=1))
    shutil.rmtree(tmp, ignore_errors=True)
    return 0 if rc == 0 else 1


def read_log_span(path: Path) -> tuple[float, float]:
    """First and last timestamp of a candump log, without loading it."""
    first = last = None
    with path.open() as f:
        for line in f:
            if line.startswith("("):
                ts = float(line[1:line.index(")")])
                first = ts if first is None else first
                last = ts
    if first is None or last is None:
        raise SystemExit(f"soak: {path}: no frames")
    return first, last


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=8000.0, help="total input frames/s (8000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--nice", type=int, default=-10, help="the daemon's nice value (the unit's)")
    ap.add_argument("--filler-ids", default="1A0,2F0,555,7A0")
    ap.add_argument("--in-vm", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--drive", help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.in_vm:
        return vm_main(args)
    return host_main(args)


if __name__ == "__main__":
    raise SystemExit(main())
