"""The daemon's frame path with live MQTT events on and off (a real Mosquitto on loopback).

    .venv/bin/python benchmarks/bench_mqtt.py [--repeats 5] [--maneuvers 8]

The daemon (`service.daemon.loop.Daemon`, python-can's virtual bus) is fed a simulated drive's
frames through its own per-frame step (decode, estimate, encode, the listeners), once without
an ``mqtt:`` section and once with one (the publisher started, a broker listening), alternated;
µs per frame, medians, and the events the broker acknowledged. The CAN loop only hands an
event over (an in-memory queue); the disk write and the network are on the publisher's thread.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from mosquitto import Broker  # noqa: E402

from conftest import daemon_config_file  # noqa: E402
from service.daemon.loop import Daemon  # noqa: E402
from service.daemon.notify import Notifier  # noqa: E402
from service.sim.drive import SimulationConfig, Simulator  # noqa: E402
from service.sim.scenario import build_program  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--maneuvers", type=int, default=8)
    args = ap.parse_args()
    frames: list = []  # type: ignore[type-arg]
    Simulator(build_program("thesis", args.maneuvers, 3), 3, SimulationConfig()).run(
        frames.append)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        broker = Broker(tmp / "broker")
        broker.start()
        try:
            (tmp / "off").mkdir()
            (tmp / "on").mkdir()
            plain = daemon_config_file(tmp / "off")
            mqtt = daemon_config_file(tmp / "on")
            mqtt.write_text(mqtt.read_text() + f"\nmqtt:\n  broker: 127.0.0.1\n  port: "
                            f"{broker.port}\n  vehicle: bench\n  queue_dir: {tmp / 'queue'}\n")
            times: dict[str, list[float]] = {"off": [], "on": []}
            acked = 0
            for _ in range(args.repeats):
                for name, path in (("off", plain), ("on", mqtt)):
                    daemon = Daemon(path, notifier=Notifier({}))
                    if daemon.events is not None:
                        daemon.events.start()
                    step = daemon.pipeline.processor.process
                    guarded = daemon._guarded
                    t0 = time.perf_counter()
                    for msg in frames:
                        guarded(step, msg)
                    times[name].append((time.perf_counter() - t0) / len(frames) * 1e6)
                    if daemon.events is not None:
                        daemon.events.stop_timeout_s = 10.0
                        daemon.events.stop()
                        acked += daemon.events.published or 0
                    daemon.bus.close()
        finally:
            broker.stop()
    off, on = statistics.median(times["off"]), statistics.median(times["on"])
    print(f"{len(frames):,} frames per run, {args.repeats} runs each, alternated")
    for name, med in (("off", off), ("on ", on)):
        runs = ", ".join(f"{t:.2f}" for t in times[name.strip()])
        print(f"MQTT {name}: {med:.2f} µs/frame median (runs {runs})")
    print(f"ratio on/off {on / off:.3f}; events acknowledged by the broker: {acked}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
