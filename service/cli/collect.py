"""``roadfriction collect --broker HOST[:PORT] --out DATASET``: live events from MQTT into the
events dataset.

Subscribes (QoS 1, a persistent session: the broker keeps what arrives while the collector is
away) to ``--topic`` (default ``roadfriction/+/events``) and appends each vehicle's events to
its partition of the Parquet dataset that ``replay --manifest`` writes, in batches
(``live-*.parquet``). Idempotent: an event whose ``event_id`` is already in the dataset, or
arrived before, is dropped (a sender resends what it has no acknowledgement for). A message is
acknowledged to the broker only once its batch is on disk, so a killed collector loses nothing
either. Ends after ``--count`` new events, ``--duration`` seconds, or on SIGTERM / Ctrl-C
(after writing what it has; Ctrl-C then exits 130).

Exit status: 0; 69 when the broker cannot be reached or its certificate is not trusted (one
line); 65 for a TLS file that is not PEM; 73 when the dataset cannot be written; 2 for usage
errors (the fleet extra not installed). A message that is not an event is counted and skipped.
"""

from __future__ import annotations

import argparse
import json
import signal
import ssl
import sys
import threading
import time
from pathlib import Path
from typing import Any

from service.errors import InputDataError, ServiceUnavailableError, UsageError
from service.extras import require_extra
from service.fleet.manifest import vehicle_name_ok

FLUSH_EVERY = 50
FLUSH_AFTER_S = 1.0
CONNECT_TIMEOUT_S = 10.0


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser("collect", help="subscribe to live events over MQTT and append them to "
                       "the events dataset", description=__doc__.split("\n\n")[1])
    p.add_argument("--broker", required=True, metavar="HOST[:PORT]",
                   help="the MQTT broker (port default 1883, 8883 with --tls-ca)")
    p.add_argument("--out", type=Path, required=True, metavar="DATASET",
                   help="the events dataset directory (as replay --manifest writes)")
    p.add_argument("--topic", default="roadfriction/+/events",
                   help="topic filter (default roadfriction/+/events)")
    p.add_argument("--client-id", default="roadfriction-collector",
                   help="the persistent session's id (default roadfriction-collector)")
    p.add_argument("--tls-ca", type=Path, metavar="CA.pem", help="trust this CA (enables TLS)")
    p.add_argument("--tls-cert", type=Path, metavar="CERT.pem",
                   help="this client's certificate (PEM, mutual TLS)")
    p.add_argument("--tls-key", type=Path, metavar="KEY.pem",
                   help="the client certificate's private key (PEM)")
    p.add_argument("--count", type=int, metavar="N", help="stop after N new events")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.set_defaults(func=run)


def _broker(text: str, tls: bool) -> tuple[str, int]:
    host, _, port = text.rpartition(":") if text.count(":") == 1 else (text, "", "")
    if not host:
        raise UsageError(f"--broker {text!r}: not HOST[:PORT]")
    if not port:
        return host, 8883 if tls else 1883
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise UsageError(f"--broker {text!r}: port must be 1-65535")
    return host, int(port)


class _Collector:
    def __init__(self, args: argparse.Namespace, client: Any) -> None:
        from service.io.events_parquet import read_event_ids

        self.args = args
        self.client = client
        self.seen = read_event_ids(args.out)
        self.pending: list[tuple[int, dict[str, Any]]] = []  # (mid, event) not yet on disk
        self.lock = threading.Lock()
        self.new = 0
        self.duplicates = 0
        self.bad = 0
        self.batches = 0
        self.last_flush = time.monotonic()
        self.done = threading.Event()

    def on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        try:
            event = json.loads(msg.payload)
            ok = (isinstance(event, dict) and isinstance(event.get("event_id"), str)
                  and vehicle_name_ok(str(event.get("vehicle", ""))))
        except (ValueError, UnicodeDecodeError):
            ok = False
        with self.lock:
            if not ok:
                self.bad += 1
                client.ack(msg.mid, msg.qos)
                return
            self.pending.append((msg.mid, event))
            if len(self.pending) >= FLUSH_EVERY:
                self.flush()

    def flush(self) -> None:
        """Write the pending events (new ones only), then acknowledge them (lock held)."""
        from service.io.events_parquet import append_events

        self.last_flush = time.monotonic()
        if not self.pending:
            return
        fresh: dict[str, list[dict[str, Any]]] = {}
        for _, event in self.pending:
            eid = event["event_id"]
            if eid in self.seen:
                self.duplicates += 1
                continue
            self.seen.add(eid)
            fresh.setdefault(str(event["vehicle"]), []).append(event)
        stamp = f"{time.time():.6f}".replace(".", "")
        for vehicle, events in fresh.items():
            append_events(self.args.out, vehicle, events, f"live-{stamp}-{self.batches}.parquet")
            self.new += len(events)
        self.batches += 1
        for mid, _ in self.pending:
            self.client.ack(mid, 1)
        self.pending.clear()
        if self.args.count is not None and self.new >= self.args.count:
            self.done.set()


def run(args: argparse.Namespace) -> int:
    """Subscribe and collect until told to stop."""
    require_extra("collect", "paho", "pyarrow")  # said before connecting
    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion

    from service.io.paths import prepare_output_directory

    prepare_output_directory(args.out, "--out")
    host, port = _broker(args.broker, args.tls_ca is not None)
    client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=args.client_id,
                         clean_session=False)
    client.manual_ack_set(True)
    if args.tls_ca is not None:
        try:
            client.tls_set(ca_certs=str(args.tls_ca),
                           certfile=None if args.tls_cert is None else str(args.tls_cert),
                           keyfile=None if args.tls_key is None else str(args.tls_key))
        except (ssl.SSLError, OSError) as exc:
            raise InputDataError(f"--tls-ca/--tls-cert/--tls-key: not usable PEM files ({exc})"
                                 ) from None
    collector = _Collector(args, client)
    client.on_message = collector.on_message
    topic = args.topic

    subscribed = threading.Event()

    def on_connect(c: Any, userdata: Any, flags: Any, reason: Any, properties: Any) -> None:
        if not getattr(reason, "is_failure", False):
            c.subscribe(topic, qos=1)

    def on_subscribe(c: Any, userdata: Any, mid: int, reasons: Any, properties: Any) -> None:
        if not subscribed.is_set():
            subscribed.set()
            print(f"collect: subscribed to {topic} on {host}:{port}", flush=True)

    client.on_connect = on_connect
    client.on_subscribe = on_subscribe
    client.reconnect_delay_set(min_delay=1, max_delay=5)
    try:
        client.connect(host, port, keepalive=30)
    except ssl.SSLCertVerificationError as exc:
        raise ServiceUnavailableError(f"--broker {args.broker}: TLS: the broker's certificate "
                                      f"is not trusted ({exc.verify_message})") from None
    except (OSError, ssl.SSLError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ServiceUnavailableError(f"--broker {args.broker}: cannot connect ({why})"
                                      ) from None
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    client.loop_start()
    start = time.monotonic()
    interrupted = False
    try:
        while not stop.is_set() and not collector.done.is_set():
            if args.duration is not None and time.monotonic() - start >= args.duration:
                break
            time.sleep(0.1)
            with collector.lock:
                if time.monotonic() - collector.last_flush >= FLUSH_AFTER_S:
                    collector.flush()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        with collector.lock:
            collector.flush()
        client.loop_stop()
        client.disconnect()
        signal.signal(signal.SIGTERM, previous)
    print(f"collected {collector.new:,} new event(s) into {args.out} ({collector.duplicates:,} "
          f"already there, {collector.bad:,} not events)", file=sys.stdout)
    if interrupted:  # what arrived is written: Ctrl-C ends it as every command, with 130
        raise KeyboardInterrupt
    return 0
