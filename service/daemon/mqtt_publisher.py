"""Live maneuver events to an MQTT broker, without ever holding up the CAN loop.

It runs in the daemon's event process (:mod:`service.daemon.event_process`, which feeds
:meth:`EventPublisher.submit` from the daemon's pipe), so that none of its work shares the CAN
loop's interpreter. A background thread writes each event to the bounded crash-safe queue on disk
(:class:`service.io.event_queue.EventQueue`) and publishes the queue's oldest event, QoS 1,
one at a time so that they arrive in order; an event leaves the queue at the broker's PUBACK.
While the broker is unreachable events wait on disk, and paho-mqtt reconnects with a back-off
of 1-30 s; after a restart (even a SIGKILL) the queue is published first. An event whose
PUBACK was lost with the connection is sent again: the consumer deduplicates by ``event_id``
(``roadfriction collect`` does). An event is on disk within milliseconds of the maneuver's end;
a SIGKILL of the daemon alone loses nothing it handed over (the event process reads the pipe to
its end), one of both processes inside that window loses that event.

Payload: the vehicle event of ``replay --events`` (with ``event_id``, ``vehicle`` and
``position``) and ``vss``: the COVESA VSS signals the estimator can honestly fill
(:func:`vss_signals`). Topic ``mqtt.topic`` with ``{vehicle}`` replaced.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any

from service.config import MqttConfig
from service.io.event_queue import EventQueue

log = logging.getLogger(__name__)


def vss_signals(event: dict[str, Any]) -> dict[str, float | None]:
    """COVESA VSS (4.x) ``Vehicle.ADAS.ESC.RoadFriction.*`` in its unit, percent of µ = 1.

    ``LowerBound``: the friction the car has proven, the demand it reached without a wheel
    going unstable (the frame's ``MuLowerBound``). ``MostProbable`` and ``UpperBound`` stay
    ``None``: the estimator classifies µmax (HIGH: above 0.71; REDUCED: possibly lower) and has
    no value or upper bound to give.
    """
    demand = event.get("friction_demand")
    lower = None if demand is None else round(100.0 * min(float(demand), 1.0), 1)
    return {"Vehicle.ADAS.ESC.RoadFriction.LowerBound": lower,
            "Vehicle.ADAS.ESC.RoadFriction.MostProbable": None,
            "Vehicle.ADAS.ESC.RoadFriction.UpperBound": None}


class EventPublisher:
    """The queue and the MQTT client of one daemon (module docstring)."""

    def __init__(self, cfg: MqttConfig, queue_dir: Path,
                 tls_files: tuple[Path, Path | None, Path | None] | None = None) -> None:
        import paho.mqtt.client as mqtt
        from paho.mqtt.enums import CallbackAPIVersion

        self.cfg = cfg
        self.topic = cfg.topic.replace("{vehicle}", cfg.vehicle)
        self.queue = EventQueue(queue_dir, cfg.queue_max_events)
        self._inbox: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        self._lock = threading.RLock()  # paho may call back inside publish (QoS 0)
        self._wake = threading.Event()
        self._stop = False
        self._connected = False
        self._inflight: tuple[int, int] | None = None  # (mid, queue sequence)
        self.published = 0
        """Events the broker acknowledged."""
        self.connects = 0
        client = mqtt.Client(CallbackAPIVersion.VERSION2,
                             client_id=cfg.client_id or f"roadfriction-{cfg.vehicle}")
        if tls_files is not None:
            ca, cert, key = tls_files
            client.tls_set(ca_certs=str(ca), certfile=None if cert is None else str(cert),
                           keyfile=None if key is None else str(key))
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        client.on_publish = self._on_publish
        client.on_connect_fail = self._on_connect_fail
        self._last_failure = ""
        client.reconnect_delay_set(min_delay=1, max_delay=30)
        client.enable_logger(log)  # paho's reasons (a TLS failure says which) in the journal
        self.client = client
        self.port = cfg.port or (8883 if tls_files is not None else 1883)
        self._thread = threading.Thread(target=self._run, name="mqtt-events", daemon=True)

    # -- the loop's side ---------------------------------------------------------------------

    def submit(self, event: dict[str, Any]) -> None:
        """Hand an event over (no I/O here: the CAN loop calls this)."""
        self._inbox.put(event)
        self._wake.set()

    # -- life cycle --------------------------------------------------------------------------

    def start(self) -> None:
        """Connect in the background and start publishing (the queue first)."""
        self.client.connect_async(self.cfg.broker, self.port, self.cfg.keepalive_s)
        self.client.loop_start()
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Write what was handed over to the queue, give the broker up to ``timeout_s`` to
        acknowledge what waits (not while it is known to be unreachable), and disconnect;
        what is unacknowledged stays queued for the next start."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                idle = (self._inbox.empty() and self._inflight is None and not len(self.queue))
                unreachable = not self._connected and self._last_failure == "failing"
            if idle or unreachable:
                break
            self._wake.set()
            time.sleep(0.02)
        self._stop = True
        self._wake.set()
        self._thread.join(timeout_s)
        self._drain()
        try:
            self.client.disconnect()
        finally:
            self.client.loop_stop()

    # -- paho's callbacks (its network thread) -----------------------------------------------

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                    properties: Any) -> None:
        ok = not getattr(reason, "is_failure", False)
        with self._lock:
            self._connected = ok
            self._inflight = None  # resend the oldest: its PUBACK may have been lost
        if ok:
            self._last_failure = ""
            self.connects += 1
            log.info("mqtt: connected to %s:%d, %d event(s) queued", self.cfg.broker,
                     self.port, len(self.queue))
        else:
            log.warning("mqtt: %s:%d refused the connection: %s", self.cfg.broker, self.port,
                        reason)
        self._wake.set()

    def _on_connect_fail(self, client: Any, userdata: Any) -> None:
        # No reason is passed: the socket error (refused, unreachable, TLS: certificate verify
        # failed) is in paho's own log. Said once per run of failures, not per retry.
        if self._last_failure != "failing":
            self._last_failure = "failing"
            log.warning("mqtt: cannot connect to %s:%d (retrying every 1-30 s; events wait on "
                        "disk in %s)", self.cfg.broker, self.port, self.queue.path)

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                       properties: Any) -> None:
        with self._lock:
            was = self._connected
            self._connected = False
            self._inflight = None
        if was and not self._stop:
            log.warning("mqtt: connection to %s:%d lost (%s); events wait on disk",
                        self.cfg.broker, self.port, reason)

    def _on_publish(self, client: Any, userdata: Any, mid: int, reason: Any,
                    properties: Any) -> None:
        with self._lock:
            inflight = self._inflight
            if inflight is None or inflight[0] != mid:
                return
            self.queue.ack(inflight[1])
            self._inflight = None
            self.published += 1
        self._wake.set()

    # -- the publishing thread ---------------------------------------------------------------

    def _drain(self) -> None:
        while True:
            try:
                event = self._inbox.get_nowait()
            except queue.Empty:
                return
            try:
                self.queue.put(event)
            except OSError as exc:  # a full or read-only disk: said, never raised into paho
                log.error("mqtt: cannot queue an event in %s (%s): it is lost",
                          self.queue.path, exc)

    def _run(self) -> None:
        while not self._stop:
            self._drain()
            with self._lock:
                if self._connected and self._inflight is None:
                    item = self.queue.peek()
                    if item is not None:
                        seq, event = item
                        payload = json.dumps(event, allow_nan=False, sort_keys=True)
                        info = self.client.publish(self.topic, payload, qos=self.cfg.qos)
                        if self.cfg.qos == 0:
                            self.queue.ack(seq)
                            self.published += 1
                        else:
                            self._inflight = (info.mid, seq)
            self._wake.wait(0.5)
            self._wake.clear()
