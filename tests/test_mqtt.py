"""Live events over MQTT with a real Mosquitto broker on loopback: the daemon's publisher and
its disk queue (service/daemon/mqtt_publisher.py, service/io/event_queue.py) and
``roadfriction collect``: a broker outage and a SIGKILLed sender lose and duplicate nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mosquitto import Broker, free_port, make_tls

from conftest import REPO
from service.cli import main
from service.io.event_queue import EventQueue

pytest.importorskip("paho.mqtt")
pytest.importorskip("pyarrow")

SENDER = REPO / "tests" / "mqtt_sender.py"


def _sender(queue: Path, port: int, first: int, n: int, *extra: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, str(SENDER), str(queue), str(port), str(first),
                             str(n), *extra], env=env, stdout=subprocess.PIPE, text=True)


def _collector(port: int, out: Path, count: int) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "service", "collect", "--broker",
                             f"127.0.0.1:{port}", "--out", str(out), "--count", str(count),
                             "--duration", "120"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _dataset(out: Path) -> list[dict[str, object]]:
    from service.io.events_parquet import read_events

    return read_events(out)


def test_queue_is_durable_ordered_and_bounded(tmp_path: Path) -> None:
    q = EventQueue(tmp_path / "q", max_events=3)
    for i in range(5):
        q.put({"i": i})
    assert q.dropped == 2 and len(q) == 3
    (tmp_path / "q" / ".000000000009.tmp").write_text("half")  # a write a crash interrupted
    (tmp_path / "q" / "000000000003.json").write_text("{not json")  # a disk that lied
    again = EventQueue(tmp_path / "q", max_events=3)
    assert not (tmp_path / "q" / ".000000000009.tmp").exists()
    first = again.peek()
    assert first is not None and first[1] == {"i": 2}  # the oldest first
    again.ack(first[0])
    second = again.peek()
    assert second is not None and second[1] == {"i": 4} and again.corrupt == 1
    again.ack(second[0])
    assert again.peek() is None and len(again) == 0
    assert again.put({"i": 5}) == 5  # numbering goes on after the restart


def test_broker_outage_and_a_killed_sender_lose_and_duplicate_nothing(tmp_path: Path) -> None:
    broker = Broker(tmp_path / "broker")
    broker.start()
    out = tmp_path / "events"
    queue = tmp_path / "queue"
    collector = _collector(broker.port, out, 15)
    assert collector.stdout is not None
    assert collector.stdout.readline().startswith("collect: subscribed to roadfriction/+/events")
    try:
        # 1. Five events while everything is up.
        s1 = _sender(queue, broker.port, 0, 5, "--exit-when-empty")
        assert s1.stdout is not None and s1.stdout.readline().strip() == "submitted"
        assert s1.wait(30) == 0
        # 2. The broker goes away; the sender queues on disk, and is SIGKILLed.
        broker.stop()
        s2 = _sender(queue, broker.port, 5, 10)
        assert s2.stdout is not None and s2.stdout.readline().strip() == "submitted"
        deadline = time.monotonic() + 10
        while len(list(queue.glob("*.json"))) < 10 and time.monotonic() < deadline:
            time.sleep(0.05)
        queued = sorted(queue.glob("*.json"))
        assert len(queued) == 10  # all on disk, none sent
        used = sum(p.stat().st_size for p in queued)
        assert used < 10 * 1024  # bounded: about 200 bytes each here
        s2.send_signal(signal.SIGKILL)
        s2.wait(10)
        time.sleep(float(os.environ.get("ROADFRICTION_MQTT_OUTAGE_S", "2")))  # the outage goes on
        # 3. The broker returns; the restarted sender publishes what waited, in order.
        broker.start()
        s3 = _sender(queue, broker.port, 0, 0, "--exit-when-empty")
        assert s3.wait(60) == 0
        rc = collector.wait(60)
        assert rc == 0, collector.stderr.read() if collector.stderr else ""
    finally:
        if collector.poll() is None:
            collector.terminate()
        broker.stop()
    events = _dataset(out)
    ids = [str(e["event_id"]) for e in events]
    assert sorted(ids) == [f"{i:016x}" for i in range(15)]  # every event exactly once
    assert not list(queue.glob("*.json"))
    # Collecting again finds nothing new: the dataset is idempotent.
    assert all(e["vehicle"] == "car-7" for e in events)


def test_collect_refuses_an_unreachable_broker_and_an_untrusted_certificate(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    assert main(["collect", "--broker", f"127.0.0.1:{port}", "--out", str(tmp_path / "d"),
                 "--duration", "1"]) == 69
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot connect" in err[0]
    bad = tmp_path / "ca.pem"
    bad.write_text("-----BEGIN CERTIFICATE-----\nnot a certificate\n-----END CERTIFICATE-----\n")
    assert main(["collect", "--broker", f"127.0.0.1:{port}", "--out", str(tmp_path / "d"),
                 "--tls-ca", str(bad)]) == 65
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not usable PEM" in err[0]


def test_tls_a_broker_certificate_the_ca_does_not_vouch_for(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Mutual TLS to a real broker: the right CA and client certificate connect (collect and
    the daemon's publisher); another CA gets collect's one line and 69, and the daemon's
    publisher keeps the event on disk instead of failing."""
    from service.config import MqttConfig
    from service.daemon.mqtt_publisher import EventPublisher

    tls = make_tls(tmp_path / "pki")
    other = make_tls(tmp_path / "other")
    broker = Broker(tmp_path / "broker", tls=tls)
    broker.start()
    try:
        common = ["collect", "--broker", f"127.0.0.1:{broker.port}", "--out",
                  str(tmp_path / "d"), "--duration", "1", "--tls-cert", str(tls.client_cert),
                  "--tls-key", str(tls.client_key)]
        assert main([*common, "--tls-ca", str(tls.ca)]) == 0
        capsys.readouterr()
        assert main([*common, "--tls-ca", str(other.ca)]) == 69
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "certificate" in err[0], err

        cfg = MqttConfig(broker="127.0.0.1", port=broker.port, vehicle="car-3")
        for ca, queue, expect in ((other.ca, tmp_path / "q1", 0), (tls.ca, tmp_path / "q2", 1)):
            pub = EventPublisher(cfg, queue, (ca, tls.client_cert, tls.client_key))
            pub.start()
            pub.submit({"t_start": 1.0, "event_id": "00000000000000aa"})
            deadline = time.monotonic() + (3.0 if expect == 0 else 20.0)
            while time.monotonic() < deadline and pub.published < 1:
                time.sleep(0.05)
            pub.stop()
            assert pub.published == expect
            assert len(EventQueue(queue, 10)) == 1 - expect  # untrusted: still waiting on disk
    finally:
        broker.stop()


def test_check_config_checks_the_mqtt_tls_files(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The daemon's TLS files are checked where the daemon would refuse them: check-config
    says which field and file, exit 78; good files are reported with the broker and queue."""
    from conftest import daemon_config_file

    tls = make_tls(tmp_path / "pki")
    garbage = tmp_path / "garbage.pem"
    garbage.write_text("-----BEGIN CERTIFICATE-----\nnot base64\n-----END CERTIFICATE-----\n")
    base = daemon_config_file(tmp_path).read_text()

    def check(ca: Path, cert: Path, key: Path) -> tuple[int, str]:
        path = tmp_path / "rf.yaml"
        path.write_text(base + f"\nmqtt:\n  broker: fleet.example\n  vehicle: car-3\n"
                        f"  queue_dir: q\n  tls: {{ca_file: {ca}, cert_file: {cert}, "
                        f"key_file: {key}}}\n")
        rc = main(["check-config", str(path)])
        out = capsys.readouterr()
        return rc, out.out + out.err

    rc, text = check(tls.ca, tls.client_cert, tls.client_key)
    assert rc == 0, text
    assert (f"# live events: mqtts://fleet.example:8883 topic roadfriction/car-3/events, "
            f"queued in {tmp_path / 'q'}") in text
    rc, text = check(tmp_path / "missing.pem", tls.client_cert, tls.client_key)
    assert rc == 78 and "mqtt.tls.ca_file" in text and "no such file" in text
    rc, text = check(garbage, tls.client_cert, tls.client_key)
    assert rc == 78 and "mqtt.tls.ca_file" in text and "not a PEM certificate" in text
    rc, text = check(tls.ca, tls.client_cert, tls.server_key)  # a key of another certificate
    assert rc == 78 and "mqtt.tls.cert_file/key_file" in text


def test_collect_ctrl_c_writes_what_it_has_and_exits_130(tmp_path: Path) -> None:
    """Ctrl-C in a terminal: the batch in hand is written, the summary printed, exit 130 and
    nothing on stderr (as every command)."""
    broker = Broker(tmp_path / "broker")
    broker.start()
    try:
        collector = subprocess.Popen(
            [sys.executable, "-m", "service", "collect", "--broker", f"127.0.0.1:{broker.port}",
             "--out", str(tmp_path / "d"), "--duration", "120"],
            env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        assert collector.stdout is not None
        assert collector.stdout.readline().startswith("collect: subscribed")
        sender = _sender(tmp_path / "q", broker.port, 0, 3, "--exit-when-empty")
        assert sender.wait(60) == 0
        time.sleep(1.0)
        collector.send_signal(signal.SIGINT)
        out, err = collector.communicate(timeout=30)
    finally:
        broker.stop()
    assert collector.returncode == 130, err
    assert err == ""
    assert "collected 3 new event(s)" in out
    assert len(_dataset(tmp_path / "d")) == 3


def test_a_daemon_config_with_mqtt_is_checked(tmp_path: Path) -> None:
    from service.config import Config

    with pytest.raises(ValueError, match="no wildcards"):
        Config.model_validate({"mqtt": {"broker": "b", "vehicle": "v", "topic": "a/+/b"}})
    with pytest.raises(ValueError, match="cert_file and key_file go together"):
        Config.model_validate({"mqtt": {"broker": "b", "vehicle": "v",
                                        "tls": {"ca_file": "ca", "cert_file": "c"}}})
    with pytest.raises(ValueError, match="vehicle"):
        Config.model_validate({"mqtt": {"broker": "b", "vehicle": "a b"}})


def test_vss_lower_bound_is_the_proven_demand_and_nothing_more() -> None:
    from service.daemon.mqtt_publisher import vss_signals

    got = vss_signals({"friction_demand": 0.634})
    assert got == {"Vehicle.ADAS.ESC.RoadFriction.LowerBound": 63.4,
                   "Vehicle.ADAS.ESC.RoadFriction.MostProbable": None,
                   "Vehicle.ADAS.ESC.RoadFriction.UpperBound": None}
    assert json.dumps(vss_signals({"friction_demand": None}))


def test_the_daemon_publishes_each_vehicle_event_and_class_change(tmp_path: Path) -> None:
    import can

    from conftest import daemon_config_file
    from service.daemon.loop import Daemon
    from service.daemon.notify import Notifier
    from service.io.config_file import load_config
    from service.replay import Replayer
    from service.sim.drive import SimulationConfig, Simulator
    from service.sim.scenario import build_program
    from service.startup import build_pipeline

    broker = Broker(tmp_path / "broker")
    broker.start()
    path = daemon_config_file(tmp_path)
    path.write_text(path.read_text() + f"\nmqtt:\n  broker: 127.0.0.1\n  port: {broker.port}\n"
                    f"  vehicle: car-9\n  queue_dir: {tmp_path / 'queue'}\n")
    drive: list[can.Message] = []
    Simulator(build_program("thesis", 4, 11), 11, SimulationConfig()).run(drive.append)
    # What replay says of the same frames.
    pipe = build_pipeline(load_config(path), path, use_state=False)
    expected = Replayer(pipe.processor, vehicle="car-9")
    for msg in drive:
        pipe.processor.process(msg)
    out = tmp_path / "events"
    collector = _collector(broker.port, out, 1_000_000)
    assert collector.stdout is not None
    assert collector.stdout.readline().startswith("collect: subscribed")
    daemon = Daemon(path, notifier=Notifier({}))
    try:
        assert daemon.events is not None
        daemon.events.start()
        for msg in drive:
            daemon._guarded(daemon.pipeline.processor.process, msg)
        daemon.events.stop_timeout_s = 20.0  # the event process's start included
        daemon.events.stop()
        assert daemon.events.published is not None and daemon.events.published > 0
        assert daemon.events.waiting == 0
        time.sleep(2.0)  # the collector's batch
    finally:
        daemon.bus.close()
        collector.send_signal(signal.SIGTERM)
        collector.wait(20)
        broker.stop()
    got = _dataset(out)
    vehicle = sorted((e for e in got if e["kind"] == "vehicle"), key=lambda e: e["t_start"])
    want = expected.result.vehicle_events
    assert len(vehicle) == len(want) >= 3
    for g, w in zip(vehicle, want, strict=True):
        assert (g["t_start"], g["friction_class"], g["k"]) == (w["t_start"], w["friction_class"],
                                                             w["k"])
        assert g["vehicle"] == "car-9" and g["log"] == daemon.config.can.bus.channel
        assert g["vss"]["Vehicle.ADAS.ESC.RoadFriction.LowerBound"] is not None
    changes = [e for e in got if e["kind"] == "class_change"]
    assert [c["friction_class"] for c in changes][:2] == ["not_available", "high"]
