"""``roadfriction run`` on vcan with live events over MQTT (``bash tests/vm/run.sh``): a real
Mosquitto in the VM (the host's Debian package, on loopback), ``roadfriction collect``
subscribed, a four-brake drive played onto vcan0 in real time.

The broker is stopped after the second brake; the daemon meets the last two brakes with the
broker gone (their events wait in its disk queue), is SIGKILLed, the broker comes back and the
daemon is started again on the same queue. Then the collector's dataset must hold every
maneuver event exactly once, with the classes ``replay`` gives for the same drive, and the
queue must be empty. Measured figures are printed as ``[vcan-mqtt] ...`` lines.
Skipped wherever vcan0 is not up, or Mosquitto or the fleet extra are missing.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mosquitto import MOSQUITTO, Broker
from test_vcan_daemon import (
    DRIVE_PLAN,
    LIVE_ESTIMATOR,
    DaemonProcess,
    open_bus,
    play,
    wait_until,
    write_config,
)
from vcan_link import CHANNEL, VCAN_MARKS, sayer

REPO = Path(__file__).resolve().parents[1]

pytestmark = [*VCAN_MARKS,
              pytest.mark.skipif(MOSQUITTO is None, reason="needs mosquitto (apt-get install "
                                 "mosquitto)")]


@pytest.fixture(scope="module")
def say(request: pytest.FixtureRequest) -> Callable[[str], None]:
    return sayer(request, "vcan-mqtt")


def _drive(tmp: Path) -> tuple[list[Any], Path]:
    """The drive of test_vcan_daemon.py (DRIVE_PLAN: dry, soapy, dry, soapy), in memory and as
    a candump log for ``replay``."""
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
        for i, (surface, d) in enumerate(DRIVE_PLAN))
    program = Program("vcan-mqtt", maneuvers, "front_left", FRONT_LEFT_SHARE, False)
    frames: list[Any] = []
    Simulator(program, 3, SimulationConfig(end_cruise_s=1.0)).run(frames.append)
    path = tmp / "drive.log"
    with open_log_writer(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    return frames, path


def test_broker_outage_and_sigkill_lose_and_duplicate_no_event(
        tmp_path: Path, say: Callable[[str], None]) -> None:
    pytest.importorskip("paho.mqtt")
    pytest.importorskip("pyarrow")
    frames, log = _drive(tmp_path)
    broker = Broker(tmp_path / "broker")
    broker.start()
    queue = tmp_path / "queue"
    cfg = write_config(tmp_path / "mqtt.yaml", tmp_path, CHANNEL,
                       LIVE_ESTIMATOR + f"mqtt:\n  broker: 127.0.0.1\n  port: {broker.port}\n"
                       f"  vehicle: car-vm\n  queue_dir: {queue}\n")
    dataset = tmp_path / "events"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    collector = subprocess.Popen(
        [sys.executable, "-m", "service", "collect", "--broker", f"127.0.0.1:{broker.port}",
         "--out", str(dataset), "--duration", "900"], cwd=REPO, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    daemons: list[DaemonProcess] = []
    try:
        assert collector.stdout is not None
        line = collector.stdout.readline()  # "collect: subscribed to ..." once it listens
        assert "subscribed" in line, line + (collector.stderr.read() if collector.stderr else "")
        first = DaemonProcess(cfg, tmp_path, "first")
        daemons.append(first)
        say(f"first daemon READY after {first.wait_ready():.1f} s")
        # The broker goes away halfway: after the second brake has ended (its release) and
        # before the third begins.
        t0 = frames[0].timestamp
        split = t0 + (frames[-1].timestamp - t0) / 2
        head = [m for m in frames if m.timestamp < split]
        tail = [m for m in frames if m.timestamp >= split]
        tx = open_bus(CHANNEL)
        try:
            play(tx, head)
            time.sleep(2.0)  # the first events acknowledged
            broker.stop()
            outage_start = time.monotonic()
            play(tx, tail)
        finally:
            tx.shutdown()
        time.sleep(2.0)  # the last maneuver's event on disk
        waiting = sorted(p.name for p in queue.glob("*.json"))
        disk = sum(p.stat().st_size for p in queue.glob("*.json"))
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait(10)
        first.kill()
        say(f"broker stopped for the second half of the drive; {len(waiting)} event(s), "
            f"{disk:,} bytes waited on disk when the daemon was SIGKILLed")
        assert waiting, "no event waited in the queue while the broker was away"
        broker.start()
        outage_s = time.monotonic() - outage_start
        second = DaemonProcess(cfg, tmp_path, "second")
        daemons.append(second)
        say(f"broker back after {outage_s:.0f} s; second daemon READY after "
            f"{second.wait_ready():.1f} s")
        assert wait_until(lambda: not list(queue.glob("*.json")), 120.0, 0.2), \
            "the queue did not empty after the broker returned"
        time.sleep(3.0)  # the collector's batch written (it flushes every second)
        second.stop()
    finally:
        for d in daemons:
            d.kill()
        collector.send_signal(signal.SIGTERM)
        out, err = collector.communicate(timeout=60)
        broker.stop()
    assert collector.returncode == 0, err
    say(out.strip().splitlines()[-1])

    from service.io.events_parquet import read_events

    got = read_events(dataset)
    vehicle = [e for e in got if e["kind"] == "vehicle"]
    ids = [str(e["event_id"]) for e in got]
    assert len(ids) == len(set(ids)), "an event is in the dataset twice"
    assert all(e["vehicle"] == "car-vm" for e in got)
    # What replay says of the same drive, same configuration.
    events = tmp_path / "replay.jsonl"
    proc = subprocess.run([sys.executable, "-m", "service", "replay", str(log), "--config",
                           str(cfg), "--events", str(events), "--no-progress"], cwd=REPO,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    expected = [json.loads(s) for s in events.read_text().splitlines()]
    expected = [e for e in expected if e["kind"] == "vehicle"]
    vehicle.sort(key=lambda e: float(e["t_start"]))
    say(f"collected {len(got)} events, {len(vehicle)} maneuvers: "
        f"{[e['friction_class'] for e in vehicle]}; replay: "
        f"{[e['friction_class'] for e in expected]}")
    assert [e["friction_class"] for e in vehicle] == [e["friction_class"] for e in expected]
    assert len(vehicle) == len(DRIVE_PLAN)
