"""The daemon's live events in a process of their own: the CAN loop never waits for them.

The daemon (:class:`EventSender`, in its loop) hands each event over as one line of JSON on a
pipe, non-blocking: a write is a few microseconds and never waits. A child process
(``python -m service.daemon.event_process``, this module's :func:`main`) reads the pipe and
runs the :class:`service.daemon.mqtt_publisher.EventPublisher`: the disk queue and paho-mqtt.

Why a process and not a thread: a thread of the daemon shares its interpreter lock, and the
publisher's Python work (JSON, the queue's writes, paho's packets) then holds the loop up by up
to the interpreter's switch interval (5 ms) each time a frame arrives while it runs. On the
test VM, with a class change every 35 ms, that took the error frame → ``RoadFriction`` latency
from 2.7 to 12 ms at the median (``docs/results/fleet_live.md``). The child also runs at a
lower CPU priority where it may (``os.setpriority``, 10 nice levels below the daemon: the
shipped unit's system-call filter forbids it, ``systemd/roadfriction-mqtt.conf`` lets it back
in; where it is refused the child keeps the unit's ``Nice=``).

The pipe is the hand-over, not the store: the child writes each event to the disk queue as it
reads it. If the daemon dies, even by SIGKILL, the child reads to the end of the pipe (what the
daemon had handed over), queues it, gives the broker ``stop_timeout_s`` and exits. If the child
is slow or still starting, lines wait in the daemon (at most :data:`MAX_PENDING`, then the
oldest are dropped and counted). One child per queue directory at a time: a child takes an
exclusive lock on ``<queue_dir>/.lock`` (a child of the daemon's previous run may still be
draining).
"""

from __future__ import annotations

import collections
import contextlib
import errno
import fcntl
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from service.config import MqttConfig

log = logging.getLogger(__name__)

MAX_PENDING = 10_000
"""Events the daemon keeps while the child cannot take them (as ``queue_max_events``)."""
CHILD_NICE = 10
"""How much lower the child's CPU priority is than the daemon's, where that is allowed."""


class EventSender:
    """The daemon's side: start the child, hand events over, stop it.

    Args:
        cfg: the ``mqtt:`` section.
        queue_dir: the disk queue's directory (resolved).
        tls: (CA, client certificate, client key) files, resolved and checked, or ``None``.
    """

    def __init__(self, cfg: MqttConfig, queue_dir: Path,
                 tls: tuple[Path, Path | None, Path | None] | None = None,
                 stop_timeout_s: float = 2.0) -> None:
        self.cfg = cfg
        self.queue_dir = queue_dir
        self.tls = tls
        self.stop_timeout_s = stop_timeout_s
        self._proc: subprocess.Popen[bytes] | None = None
        self._pending: collections.deque[bytes] = collections.deque()
        self._partial = b""  # the rest of a line the pipe took only part of
        self.dropped = 0
        """Events dropped in the daemon because the child could not take them."""
        self.published: int | None = None
        """Events the broker acknowledged in this run (known once :meth:`stop` returned)."""
        self.waiting: int | None = None
        """Events left in the disk queue at the child's exit (known after :meth:`stop`)."""

    def start(self) -> None:
        """Start the child process (it connects in the background)."""
        spec = {"mqtt": self.cfg.model_dump(mode="json"), "queue_dir": str(self.queue_dir),
                "tls": None if self.tls is None else [None if p is None else str(p)
                                                      for p in self.tls],
                "stop_timeout_s": self.stop_timeout_s}
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "service.daemon.event_process", json.dumps(spec)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, close_fds=True)
        assert self._proc.stdin is not None
        os.set_blocking(self._proc.stdin.fileno(), False)
        with contextlib.suppress(OSError):  # EPERM under the unit's system-call filter
            os.setpriority(os.PRIO_PROCESS, self._proc.pid,
                           min(19, os.getpriority(os.PRIO_PROCESS, 0) + CHILD_NICE))
        log.info("mqtt: events to %s:%d through process %d", self.cfg.broker,
                 self.cfg.port or (8883 if self.tls else 1883), self._proc.pid)

    def submit(self, event: dict[str, Any]) -> None:
        """Hand an event over: one non-blocking pipe write (the CAN loop calls this)."""
        self._pending.append(json.dumps(event, separators=(",", ":")).encode("utf-8") + b"\n")
        if len(self._pending) > MAX_PENDING:
            self._pending.popleft()
            self.dropped += 1
            if self.dropped == 1:
                log.error("mqtt: the event process does not keep up: the oldest events are "
                          "dropped (%d kept)", MAX_PENDING)
        self.flush()

    def flush(self) -> None:
        """Write what waits to the pipe, as far as it takes it now (the loop calls this
        periodically too)."""
        proc = self._proc
        if proc is None or proc.stdin is None:
            return
        fd = proc.stdin.fileno()
        while self._partial or self._pending:
            if not self._partial:
                self._partial = self._pending.popleft()
            try:
                n = os.write(fd, self._partial)
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno == errno.EPIPE:
                    self._restart(f"the event process exited ({proc.poll()})")
                    return
                raise
            self._partial = self._partial[n:]

    def _restart(self, why: str) -> None:
        """The child is gone (it should never be): say so and start another one; what it had
        read is in the disk queue, the rest is still here."""
        log.error("mqtt: %s; starting it again", why)
        with contextlib.suppress(OSError):
            if self._proc is not None and self._proc.stdin is not None:
                self._proc.stdin.close()
        self._partial = b""  # a line the old child took only part of is lost with it
        self.start()

    def stop(self) -> None:
        """Hand over what waits (blocking, bounded), close the pipe, and let the child queue
        everything, give the broker ``stop_timeout_s`` and exit."""
        proc = self._proc
        if proc is None or proc.stdin is None:
            return
        deadline = time.monotonic() + self.stop_timeout_s
        while (self._partial or self._pending) and time.monotonic() < deadline:
            self.flush()
            if self._partial or self._pending:
                time.sleep(0.01)
        if self._partial or self._pending:
            log.error("mqtt: %d event(s) not handed to the event process at stop: lost",
                      len(self._pending) + bool(self._partial))
        with contextlib.suppress(OSError):
            proc.stdin.close()
        try:
            proc.wait(timeout=self.stop_timeout_s + 10.0)
        except subprocess.TimeoutExpired:
            log.error("mqtt: the event process did not end: killed (its queue stays on disk)")
            proc.kill()
            proc.wait()
        out = b""
        if proc.stdout is not None:
            out = proc.stdout.read()  # one line, written at its exit
            proc.stdout.close()
        with contextlib.suppress(ValueError, UnicodeDecodeError):
            summary = json.loads(out.decode("utf-8").strip().splitlines()[-1])
            self.published = int(summary["published"])
            self.waiting = int(summary["waiting"])
        self._proc = None


def _lock(queue_dir: Path) -> int:
    """An exclusive lock on ``queue_dir/.lock``, waiting for another child that holds it."""
    queue_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd = os.open(queue_dir / ".lock", os.O_RDWR | os.O_CREAT, 0o600)
    said = False
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd
        except BlockingIOError:
            if not said:
                log.info("mqtt: waiting for %s: another event process still uses it", queue_dir)
                said = True
            time.sleep(0.1)


def main(argv: list[str]) -> int:
    """The child: read events from stdin until it closes, publish them (module docstring)."""
    from service.daemon.journal import configure_logging
    from service.daemon.mqtt_publisher import EventPublisher

    configure_logging()
    # The daemon's stop (its SIGTERM from systemd reaches this process too: the unit's
    # control group) ends this process by closing the pipe, after it handed everything over.
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    spec = json.loads(argv[0])
    cfg = MqttConfig.model_validate(spec["mqtt"])
    queue_dir = Path(spec["queue_dir"])
    tls = None if spec["tls"] is None else tuple(None if p is None else Path(p)
                                                  for p in spec["tls"])
    lock = _lock(queue_dir)
    publisher = EventPublisher(cfg, queue_dir, tls)  # type: ignore[arg-type]
    publisher.start()
    bad = 0
    for line in sys.stdin.buffer:
        try:
            event = json.loads(line)
        except ValueError:
            bad += 1  # a line cut by a daemon killed mid-write
            continue
        if isinstance(event, dict):
            publisher.submit(event)
    publisher.stop(float(spec.get("stop_timeout_s", 2.0)))
    waiting = len(publisher.queue)
    log.info("mqtt: event process done: %d acknowledged by the broker, %d waiting on disk%s",
             publisher.published, waiting, f", {bad} unreadable line(s)" if bad else "")
    print(json.dumps({"published": publisher.published, "waiting": waiting}), flush=True)
    os.close(lock)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
