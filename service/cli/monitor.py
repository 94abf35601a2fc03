"""``roadfriction monitor --config CFG``: watch a bus before trusting it, without sending.

Opens the configured bus (``can.bus``: socketcan ``can0``/``vcan0``, or any python-can
interface) listen-only and runs the daemon's own pipeline on what arrives — the same
:func:`service.startup.build_pipeline`, decoder, estimator, encoder and publishing schedule —
but never sends: the bus is a :class:`~service.daemon.listen_only.ListenOnlyBus`, whose send
raises, and the frames the service would publish are only printed. It prints the decoded
inputs about once a second, each maneuver's verdict with the frame that would carry it, every
change of the published class or qualifier, and warnings as they happen (no mapped frame yet,
a message stale, a checksum or counter error, error frames): see
:mod:`service.cli.monitor_view` for the lines.

Unlike the daemon it opens the bus without kernel filters, so that with nothing mapped
arriving it can say which IDs do arrive. It writes nothing: no calibration state (factory k*
unless ``--state FILE`` names a calibration to start from, only read, as for ``replay``), no
sd_notify. The tap cache is used as by every command (a filter design not cached yet is cached).

SocketCAN has no listen-only mode per socket: the interface still acknowledges frames, as
candump's does. For a controller that must stay silent on the wire, set the link listen-only
(``ip link set can0 down; ip link set can0 type can bitrate 500000 listen-only on;
ip link set can0 up``, root).

Exit status: 130 on Ctrl-C (SIGINT), after a one-line summary; 78 for a bad configuration;
65 for a ``--state`` that is not a usable calibration; 2 for usage errors.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import can

from service.can.encoder import FrameContent
from service.can.error_frames import decode_error_frame
from service.cli.config_option import add_config_option, config_path, missing_default
from service.cli.monitor_view import MonitorView, message_label, reason_text
from service.config import Config
from service.core.estimator import VehicleRecord
from service.daemon.bus import BusManager, BusState
from service.daemon.listen_only import listen_only_factory
from service.errors import InputDataError, UsageError
from service.io.config_file import load_config
from service.startup import build_pipeline

MAX_WAIT_S = 0.05
"""The loop comes round at least this often (as the daemon's)."""
MAX_BATCH = 1000
NO_FRAME_WARN_S = 2.0
"""A mapped message not seen this long after the start (or after the first mapped frame, for
the others) is reported; again every :data:`NO_FRAME_REPEAT_S` while nothing mapped arrives."""
NO_FRAME_REPEAT_S = 10.0
MIN_INPUTS_EVERY_S = 0.5


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "monitor",
        help="watch the configured CAN bus listen-only: inputs, verdicts, the frames it "
        "would publish (never sends)",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    add_config_option(p, "the configuration to watch the bus with, as the daemon's",
                      Path("/etc/roadfriction/config.yaml"))
    p.add_argument("--state", type=Path, metavar="FILE",
                   help="start from this calibration (only read; default: factory k*)")
    p.add_argument("--every", type=float, default=1.0, metavar="S",
                   help=f"seconds between two input lines (>= {MIN_INPUTS_EVERY_S}, default 1)")
    p.add_argument("--duration", type=float, metavar="S", help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Monitor until Ctrl-C (or the hidden ``--duration``)."""
    if not (math.isfinite(args.every) and args.every >= MIN_INPUTS_EVERY_S):
        raise UsageError(f"--every must be at least {MIN_INPUTS_EVERY_S} s, not {args.every:g}")
    path, given = config_path(args)
    if not given and not path.exists():
        raise missing_default(path)
    monitor = Monitor(path, state_path=args.state, inputs_every_s=args.every)
    try:
        monitor.open()
        monitor.run(max_seconds=args.duration)
    finally:  # Ctrl-C too: the summary, then main() turns KeyboardInterrupt into 130
        monitor.finish()
    return 0


class Monitor:
    """The daemon's pipeline on a listen-only bus, printing instead of sending.

    Args:
        config_path: the configuration file.
        config: the configuration, if already loaded (default: read ``config_path``).
        state_path: a calibration to start from (only read; ``None``: factory values).
        clock: "now" on the frames' time base (default ``time.time``, as SocketCAN stamps).
        stream: where the lines go (default stdout).
        bus_factory: opens the python-can bus (default ``can.Bus``); wrapped listen-only.
        inputs_every_s: least time between two ``in:`` lines.
    """

    def __init__(
        self,
        config_path: Path,
        *,
        config: Config | None = None,
        state_path: Path | None = None,
        clock: Callable[[], float] = time.time,
        stream: TextIO | None = None,
        bus_factory: Callable[..., can.BusABC] | None = None,
        inputs_every_s: float = 1.0,
    ) -> None:
        self.config = config if config is not None else load_config(config_path)
        self.pipeline = build_pipeline(self.config, config_path, state_path=state_path,
                                       use_state=state_path is not None)
        if state_path is not None and not self.pipeline.startup.state_restored:
            raise InputDataError(f"--state {state_path}: no such calibration state file")
        self.processor = self.pipeline.processor
        self.clock = clock
        bus_cfg = self.config.can.bus
        # No kernel filters: with nothing mapped arriving, the IDs that do arrive are the clue.
        self.bus = BusManager(bus_cfg.interface, bus_cfg.channel, None,
                              factory=listen_only_factory(bus_factory or can.Bus))
        self.started = clock()
        self.view = MonitorView(stream if stream is not None else sys.stdout, self.started,
                                inputs_every_s)
        self.processor.on_publish.add(self._on_publish)
        self.processor.estimator.on_vehicle.add(self._on_vehicle)
        self._mapping = self.pipeline.mapping
        self._labels = {key: message_label(m.name, m.frame_id, m.is_extended)
                        for key, m in self._mapping.messages.items()}
        self.frames = 0
        self.mapped: Counter[tuple[int, bool]] = Counter()
        self.others: Counter[tuple[int, bool]] = Counter()
        self._first_seen: dict[tuple[int, bool], float] = {}
        self._last_valid: dict[tuple[int, bool], float] = {}
        """When each mapped message last passed the decoder's checks (checksum, counter...)."""
        self._held: list[Callable[[], None]] | None = None
        self._first_mapped_t: float | None = None
        self._next_no_frame = self.started + NO_FRAME_WARN_S
        self._not_seen_warned: set[tuple[int, bool]] = set()
        self._stale: set[str] = set()
        self._rate_window: tuple[float, Counter[tuple[int, bool]]] = (self.started, Counter())
        self._stop = False

    # -- running -----------------------------------------------------------------------------

    def open(self) -> None:
        """Open the bus (a missing interface is retried, as by the daemon) and say so."""
        self.bus.open()
        bus_cfg = self.config.can.bus
        startup = self.pipeline.startup
        verdict = self.processor.estimator.verdict(self.clock())
        where = f"{bus_cfg.interface} {bus_cfg.channel}"
        if self.bus.state is BusState.OPEN:
            passive = getattr(self.bus.bus, "passive", False)
            how = f"listening on {where}, " + (
                "the interface in listen-only state" if passive else "listen-only")
        else:  # the bus manager has logged why; it retries, as the daemon's does
            how = f"waiting for {where} (cannot open it yet), listen-only"
        self.view.line(None, f"monitor: {how} (nothing is sent); taps {startup.taps_source}, "
                             f"k* {verdict.k_star:.1f} ({verdict.k_star_source}); "
                             "Ctrl-C to stop")

    def stop(self) -> None:
        """Ask :meth:`run` to return (thread-safe: a flag)."""
        self._stop = True

    def run(self, max_seconds: float | None = None) -> None:
        """Process until :meth:`stop` (or ``max_seconds`` of the monotonic clock)."""
        end = math.inf if max_seconds is None else time.monotonic() + max_seconds
        while not self._stop and time.monotonic() < end:
            self.step()

    def step(self) -> None:
        """One pass, as the daemon's: drain the frames queued (waiting at most until the next
        output cycle is due), then the watches and the cyclic output due by the clock."""
        proc = self.processor
        due = proc.next_due
        wait = MAX_WAIT_S if due is None else min(MAX_WAIT_S, max(0.0, due - self.clock()))
        msg = self.bus.recv(wait)
        drained = 0
        while msg is not None:
            self._frame(msg)
            drained += 1
            if drained >= MAX_BATCH:
                break
            msg = self.bus.recv(0.0)
        now = self.clock()
        self._watch(now)  # first: a warning about the inputs precedes what it leads to
        proc.tick(now)  # what it returns is never sent: _on_publish has shown it

    def finish(self) -> None:
        """Close the bus and print the summary line."""
        self.bus.close()
        self.view.summary(self.frames, sum(self.mapped.values()), self.bus.stats.sent,
                          max(0.0, self.clock() - self.started))

    # -- per frame ---------------------------------------------------------------------------

    def _frame(self, msg: can.Message) -> None:
        """Process one frame; what it says about the inputs is printed before what it led to
        (verdicts and frames are held back while it is processed)."""
        self.frames += 1
        key = (msg.arbitration_id, msg.is_extended_id)
        t = msg.timestamp
        self._held = []
        try:
            if msg.is_error_frame:
                self.processor.process(msg)
                self.view.error_frame(t, decode_error_frame(msg.arbitration_id, msg.data))
            elif key not in self._labels:
                self.processor.process(msg)
                self.others[key] += 1
            else:
                self._mapped_frame(key, msg)
        finally:
            held, self._held = self._held, None
            for show in held or ():
                show()

    def _mapped_frame(self, key: tuple[int, bool], msg: can.Message) -> None:
        stats = self.processor.decoder.stats
        before, accepted = _problem_counts(stats), stats.accepted
        self.processor.process(msg)
        t = msg.timestamp
        label = self._labels[key]
        if key not in self._first_seen:
            self._first_seen[key] = t
            if self._first_mapped_t is None:
                self._first_mapped_t = t
                self._rate_window = (t, Counter())
            self.view.first_frame(t, label)
        self.mapped[key] += 1
        self._rate_window[1][key] += 1
        if stats.accepted != accepted:
            self._last_valid[key] = t
        after = _problem_counts(stats)
        if after != before:
            for reason, n in after.items():
                for _ in range(n - before.get(reason, 0)):
                    self.view.problem(t, label, reason_text(reason))

    def _on_vehicle(self, record: VehicleRecord) -> None:
        t = self.processor.decoder.last_t
        self._show(lambda: self.view.verdict(t if t is not None else record.estimate.t_end,
                                             record))

    def _on_publish(self, frame: can.Message, content: FrameContent) -> None:
        self._show(lambda: self.view.published(frame, content))

    def _show(self, line: Callable[[], None]) -> None:
        """Print now, or, while a frame is processed, after what it says about the inputs."""
        if self._held is not None:
            self._held.append(line)
        else:
            line()

    # -- watches (by the clock) --------------------------------------------------------------

    def _watch(self, now: float) -> None:
        self.view.flush_problems(now)
        if not self.mapped:
            if now >= self._next_no_frame:
                expected = [self._labels[k] for k in sorted(self._labels)]
                top = [(i, ext, n) for (i, ext), n in self.others.most_common(5)]
                self.view.no_mapped_frame(now, now - self.started, expected, top,
                                          sum(self.others.values()), self.bus.describe())
                self._next_no_frame = now + NO_FRAME_REPEAT_S
            return
        first = self._first_mapped_t if self._first_mapped_t is not None else now
        for key, label in self._labels.items():
            if (key not in self._first_seen and key not in self._not_seen_warned
                    and now - first >= NO_FRAME_WARN_S):
                self._not_seen_warned.add(key)
                self.view.not_seen(now, label, now - self.started)
        self._watch_staleness(now)
        self._show_inputs(now)

    def _watch_staleness(self, now: float) -> None:
        decoder = self.processor.decoder
        stale = set(decoder.stale_messages(now))
        for key, spec in self._mapping.messages.items():
            if key not in self._first_seen:
                continue
            label = self._labels[key]
            if spec.name in stale and label not in self._stale:
                self._stale.add(label)
                last = self._last_valid.get(key)
                self.view.stale(now, label, None if last is None else now - last,
                                spec.timeout_s)
            elif spec.name not in stale and label in self._stale:
                self._stale.discard(label)
                self.view.fresh_again(now, label)

    def _show_inputs(self, now: float) -> None:
        since, counts = self._rate_window
        if now - since < self.view.inputs_every_s:
            return
        if len(self._stale) == len(self._first_seen):  # all silent: the warnings say so
            self._rate_window = (now, Counter())
            return
        span = now - since
        rates = [(self._mapping.messages[k].name, n / span) for k, n in sorted(counts.items())]
        self._rate_window = (now, Counter())
        d = self.processor.decoder
        self.view.inputs(now, d.wheel_values(), d.velocity_at(now), d.brake_pressed,
                         d.brake_pressure_bar, d.abs_active, rates)


def _problem_counts(stats: Any) -> dict[str, int]:
    """Every per-frame problem the decoder counts, by key (dropped frames, bad values,
    counter events)."""
    return {**stats.dropped, **stats.invalid_values, **stats.counter_events}
