"""The daemon's processing loop: one thread, the shared frame processor, its own clock.

Each pass: receive one frame (waiting at most until the next output cycle is due), process it
with :class:`service.processor.FrameProcessor` (the code ``replay`` runs), send what it
produced, then send the cyclic frames that are due by the loop's clock. The loop itself feeds
the watchdog, so a hang anywhere stops the pings and systemd restarts the service. Signals only
set flags: SIGTERM ends the loop (state flushed, exit 0 within a second), SIGHUP reloads the
configuration (an invalid one is logged and the running one kept). Two short-lived threads
keep slow work off the loop: a writer of the calibration file, so that a save never delays a
cyclic frame, and the reload's builder (below).

Reload: SIGHUP starts a thread that reads the configuration and builds the new pipeline (the
DBC parse is seconds for a large file: 12.7 s without a published frame when it ran on the
loop) while the loop keeps receiving and publishing with the old one. When it is ready the
loop swaps it in between two passes, carrying the calibration reached meanwhile over; when it
fails — any configuration or DBC problem, or anything else it raises — the reload is refused
with its reasons logged, and the old pipeline simply goes on. A SIGHUP during a build is
served by one more build after it (the file may have changed again).

Calibration state: the daemon owns its state file, so a corrupt one is set aside at start-up
(``*.corrupt-N``) and the calibration starts from factory values. One it could not *read*
(permission, I/O error) or that is not a regular file is different: its content may be a good
calibration, so it is never saved over. Each save first tries to read it again: once it reads,
its calibration is restored (and nothing needs saving); while it does not, the save is skipped
with one warning per reason and STATUS= ends in ``state NOT SAVED (unreadable: EACCES)``.
``roadfriction run --reset-state`` is the operator's word that such a file may be replaced.

Time base: socketcan frames carry kernel receive timestamps (wall clock); the loop's ``clock``
is the same wall clock, so output cycles and input ages are measured on one base. The demo
passes a scaled clock and timestamp map instead.
"""

from __future__ import annotations

import errno
import gc
import logging
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import can

from service.can.encoder import FrameContent
from service.config import Config
from service.core import core_build
from service.core.estimator import VehicleRecord
from service.core.listeners import Listeners
from service.daemon.bus import BusManager, BusState
from service.daemon.event_process import EventSender
from service.daemon.mqtt_publisher import vss_signals
from service.daemon.notify import Notifier
from service.errors import ConfigError, RoadFrictionError
from service.fleet.event_id import identify
from service.io.config_file import load_config
from service.io.events_jsonl import vehicle_event_dict
from service.io.state_file import LoadResult, LoadStatus, StateRefused, load_state, write_state
from service.startup import Pipeline, build_pipeline, check_mqtt

log = logging.getLogger(__name__)

MAX_WAIT_S = 0.05            # the loop comes round at least this often (signals, watchdog)
MAX_BATCH = 1000             # frames drained per pass before the watchdog and STATUS= are served
MAX_BATCH_S = MAX_WAIT_S     # ... or this long (s): a backlog never holds up the watchdog
STATUS_EVERY_S = 5.0
STATE_SAVE_MIN_INTERVAL_S = 5.0
UNHEALTHY_AFTER_ERRORS = 100  # consecutive internal errors: stop feeding the watchdog
SEND_FAULT_AFTER = 3  # consecutive frames not sent (queue full, interface down): FAULTY


@dataclass
class LoopStats:
    """What the loop counted (STATUS= and the exit summary)."""

    frames: int = 0
    published: int = 0
    internal_errors: int = 0
    consecutive_errors: int = 0
    state_saves: int = 0
    state_save_failures: int = 0
    state_save_error: str | None = None  # why the last save failed (errno name); None: saved
    reloads: int = 0
    reload_failures: int = 0
    longest_reload_s: float = 0.0  # start of a build to its swap (or refusal)


class _ReloadBuild:
    """One configuration read and pipeline built on a thread of its own (see the module
    docstring): ``result`` or ``error`` once ``done``."""

    def __init__(self, build: Callable[[], tuple[Config, Pipeline]]) -> None:
        self._build = build
        self.result: tuple[Config, Pipeline] | None = None
        self.error: BaseException | None = None
        self.started = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="reload", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        # No cyclic collection while building: parsing a large DBC allocates millions of
        # objects, and each full collection it triggered held the interpreter for up to
        # 0.3 s (measured on 1 MiB under load) — on whichever thread, so the loop's too. The
        # parse leaves no cyclic garbage; what the build leaves is collected at the swap.
        gc.disable()
        try:
            self.result = self._build()
        except Exception as exc:  # reported on the loop's thread: the reload is refused
            self.error = exc
        finally:
            gc.enable()

    @property
    def done(self) -> bool:
        """The build has finished (with a result or an error)."""
        return not self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> None:
        """Block until done (tests, and nothing on the loop)."""
        self._thread.join(timeout)


class Daemon:
    """``roadfriction run``: see the module docstring.

    Args:
        config_path: the configuration file (re-read on SIGHUP).
        state_path: overrides ``files.state_file``.
        bus_factory: creates the python-can bus (default ``can.Bus``).
        clock: the loop's clock on the frames' time base (default ``time.time``).
        stamp: maps a received frame's timestamp onto that base (default: unchanged).
        on_publish: called with every frame handed to the bus (the demo's live view); more
            can be added to :attr:`on_publish`.
        notifier: the systemd notifier (default: from the environment).
        reset_state: the operator allows replacing a state file that cannot be read or is not
            calibration state (``run --reset-state``); a readable one is still restored, and a
            directory, device, FIFO or socket is never replaced.
    """

    def __init__(
        self,
        config_path: Path,
        *,
        state_path: Path | None = None,
        bus_factory: Callable[..., can.BusABC] | None = None,
        clock: Callable[[], float] = time.time,
        stamp: Callable[[float], float] | None = None,
        on_publish: Callable[[can.Message], None] | None = None,
        notifier: Notifier | None = None,
        config: Config | None = None,
        reset_state: bool = False,
    ) -> None:
        self.config_path = config_path
        self.reset_state = reset_state
        self.state_path_override = state_path
        self.clock = clock
        self.stamp = stamp
        self.on_publish: Listeners[[can.Message]] = Listeners()
        """Called with every frame handed to the bus, sent or not (``.add`` a listener)."""
        if on_publish is not None:
            self.on_publish.add(on_publish)
        self.notifier = notifier or Notifier()
        self._bus_factory = bus_factory
        self.config = config if config is not None else load_config(config_path)
        self.events = self._make_events(self.config)
        """Live events to an MQTT broker (``mqtt:`` in the config), or ``None``."""
        self._event_class: str | None = None
        self._event_backlog: list[Callable[[], dict[str, Any]]] = []
        """Live events of the current step, handed over once its frames are sent."""
        self.pipeline = self._build(self.config)
        self.bus = self._make_bus(self.config, self.pipeline)
        self.stats = LoopStats()
        self._stop = False
        self._reload = False
        self._building: _ReloadBuild | None = None
        self._reload_again = False
        self._state_dirty = False
        self._warned: set[str] = set()
        self._last_save = -1e18
        self._writer: threading.Thread | None = None
        self._last_status = -1e18
        self._last_watchdog = -1e18
        self._send_failures = 0  # frames not sent in a row (see _update_bus_fault)
        # The state file start-up could not read, kept from being saved over (see the module
        # docstring); STATUS= says so from the start.
        self._state_held: tuple[Path, LoadResult] | None = None
        loaded = self.pipeline.startup.state_load
        if loaded is not None and loaded.status in _HELD and not reset_state:
            self._state_held = (self.pipeline.startup.state_path, loaded)
            self.stats.state_save_error = _held_reason(loaded)
            log.warning("%s: the calibration will not be saved over that file until it can be "
                        "read (start with --reset-state to allow replacing it)",
                        self.pipeline.startup.state_path)

    # -- construction ------------------------------------------------------------------------

    def _build(self, config: Config) -> Pipeline:
        """Start-up's pipeline, with the calibration from the state file."""
        pipe = build_pipeline(config, self.config_path, state_path=self.state_path_override,
                              own_state=True)
        pipe.processor.estimator.on_vehicle.add(self._on_vehicle)
        if self.events is not None:
            pipe.processor.on_publish.add(self._on_frame_content)
        return pipe

    def _make_events(self, config: Config) -> EventSender | None:
        """The MQTT event process of ``config.mqtt`` (files relative to the config file;
        checked here, so that a bad file refuses the start)."""
        files = check_mqtt(config, self.config_path)
        if files is None or config.mqtt is None:
            return None
        return EventSender(config.mqtt, files.queue_dir, files.tls)

    def _on_frame_content(self, frame: can.Message, content: FrameContent) -> None:
        """A change of the published class goes out as an event too."""
        name = content.friction_class.name.lower()
        if name == self._event_class or self.events is None:
            return
        self._event_class = name
        vehicle = self.config.mqtt.vehicle if self.config.mqtt is not None else "vehicle"
        t = float(frame.timestamp)
        channel, positions = self.config.can.bus.channel, self.pipeline.processor.positions
        qualifier, demand, bound = (content.qualifier.name, content.demand,
                                    content.mu_lower_bound)
        self._event_backlog.append(lambda: identify(
            {"kind": "class_change", "t_start": t, "t_end": t, "friction_class": name,
             "qualifier": qualifier, "friction_demand": demand, "mu_lower_bound": bound},
            vehicle, channel, "class_change", positions))

    def _build_for_reload(self) -> tuple[Config, Pipeline]:
        """On the reload thread: everything that may be slow (reading, parsing, taps), nothing
        the loop uses (the calibration is carried over at the swap)."""
        config = load_config(self.config_path)
        pipe = build_pipeline(config, self.config_path, state_path=self.state_path_override,
                              use_state=False, own_state=True)
        return config, pipe

    def _make_bus(self, config: Config, pipe: Pipeline) -> BusManager:
        return BusManager(
            config.can.bus.interface, config.can.bus.channel, pipe.mapping.can_filters(),
            factory=self._bus_factory,
        )

    def _on_vehicle(self, record: VehicleRecord) -> None:
        est = record.estimate
        if self.events is not None and self.config.mqtt is not None:
            proc = self.pipeline.processor
            now = proc.decoder.last_t
            qualifier = proc.qualifier(est.t_end if now is None else now)
            vehicle, channel = self.config.mqtt.vehicle, self.config.can.bus.channel

            def make() -> dict[str, Any]:
                obj = vehicle_event_dict(record, qualifier)
                identify(obj, vehicle, channel, f"vehicle:{est.phase}", proc.positions)
                obj["vss"] = vss_signals(obj)
                return obj
            self._event_backlog.append(make)
        if record.calibration_admitted:
            self._state_dirty = True
        if record.tyre_change:
            log.warning("change of tyre detected: k* %.1f -> %.1f, calibration restarted",
                        record.k_star_before, record.k_star_after)
        if not est.plausible and est.problem is not None:
            # Once per kind of problem (demand, slope, spread): the cause is the same brake
            # after brake; later ones go to the debug log.
            kind = getattr(est, "problem_kind", None) or est.problem
            if kind not in self._warned:
                self._warned.add(kind)
                log.warning("implausible maneuver, no verdict (NOT_WITHIN_SPEC): %s",
                            est.problem)
            else:
                log.debug("implausible maneuver: %s", est.problem)

    # -- signals -----------------------------------------------------------------------------

    def install_signal_handlers(self) -> None:
        """SIGTERM/SIGINT stop, SIGHUP reloads (flags only; the loop acts on them)."""
        signal.signal(signal.SIGTERM, self._on_stop)
        signal.signal(signal.SIGINT, self._on_stop)
        signal.signal(signal.SIGHUP, self._on_hup)

    def _on_stop(self, signum: int, frame: FrameType | None) -> None:
        self._stop = True

    def _on_hup(self, signum: int, frame: FrameType | None) -> None:
        self._reload = True

    def stop(self) -> None:
        """Ask the loop to end (thread-safe: a flag)."""
        self._stop = True

    # -- the loop ----------------------------------------------------------------------------

    def run(self, max_seconds: float | None = None) -> int:
        """Run until stopped; returns the exit status (0)."""
        # (see the comment below on when READY=1 is sent)
        start = time.monotonic()
        # READY once taps, state and configuration are loaded and the bus has been tried: a
        # missing interface is a state the daemon rides through (it keeps publishing as soon
        # as the bus is there, and says so in STATUS=), not a failed start that systemd would
        # retry into its start limit.
        self.bus.open()
        if self.events is not None:
            self.events.start()
        _freeze_long_lived_objects()
        self.notifier.ready(self._status_text())
        log.info("ready: %s (core: %s)", self._status_text(), core_build())
        try:
            while not self._stop:
                self._once()
                if self._reload:
                    self._reload = False
                    self._start_reload()
                if self._building is not None and self._building.done:
                    self._finish_reload()
                if max_seconds is not None and time.monotonic() - start > max_seconds:
                    break
        finally:
            self.notifier.stopping()
            self._save_state(force=True)
            if self.events is not None:
                self.events.stop()
            self.bus.close()
            log.info("stopped: %s", self._status_text())
            self.notifier.close()
        return 0

    def _once(self) -> None:
        proc = self.pipeline.processor
        now = self.clock()
        due = proc.next_due
        wait = MAX_WAIT_S if due is None else min(MAX_WAIT_S, max(0.0, due - now))
        msg = self.bus.recv(wait)
        # Drain what is queued, then serve the cyclic frames that are due by the clock — but
        # only up to a moment at which the queue was seen empty (``empty_at``: the clock read
        # just before a receive that returned nothing). A frame stamped before that moment was
        # queued before that receive, so it has been processed: the frames the clock adds are
        # then exactly those a replay of the same frames publishes, even when the loop runs
        # behind its input (a backlog after a stall, or a machine slower than the bus). While
        # frames are still queued, the clock says nothing: the frames' own timestamps publish
        # (:meth:`FrameProcessor.process`), as in replay, and ticking first would call them
        # stale. A pass ends after MAX_BATCH frames or MAX_BATCH_S, so the watchdog and
        # STATUS= are served during a long backlog too.
        empty_at: float | None = None
        drained = 0
        started = time.monotonic()
        while True:
            if msg is None:
                if empty_at is not None:
                    break
                empty_at = self.clock()
                msg = self.bus.recv(0.0)
                continue
            empty_at = None
            self.stats.frames += 1
            if self.stamp is not None:
                msg.timestamp = self.stamp(msg.timestamp)
            self._guarded(proc.process, msg)
            drained += 1
            if self._stop or drained >= MAX_BATCH or (
                drained % 8 == 0 and time.monotonic() - started >= MAX_BATCH_S
            ):
                break
            empty_at = self.clock()
            msg = self.bus.recv(0.0)
        if empty_at is not None:
            self._guarded(proc.tick, empty_at)
        mono = time.monotonic()
        interval = self.notifier.watchdog_interval_s
        if interval is not None and mono - self._last_watchdog >= interval and self.healthy:
            self.notifier.watchdog()
            self._last_watchdog = mono
        if mono - self._last_status >= STATUS_EVERY_S:
            self.notifier.status(self._status_text())
            self._last_status = mono
            if self.events is not None:
                self.events.flush()  # what the event process could not take at once
        if self._state_dirty:
            self._save_state()

    def _guarded(self, step: Callable[[Any], Any], arg: Any) -> None:
        """Run one processing step; nothing it raises may end the loop (counted, logged)."""
        if self._send_failures or self.bus.state is not BusState.OPEN:
            self._update_bus_fault()  # the frames step makes say so (cheap check first)
        try:
            frames = step(arg)
        except Exception:  # a defect, not bad input: keep publishing, let the watchdog judge
            self.stats.internal_errors += 1
            self.stats.consecutive_errors += 1
            if self.stats.internal_errors <= 10 or self.stats.internal_errors % 1000 == 0:
                log.exception("internal error #%d (continuing)", self.stats.internal_errors)
            return
        self.stats.consecutive_errors = 0
        if frames:
            for frame in frames:
                if self.bus.send(frame):
                    self.stats.published += 1
                    self._send_failures = 0
                elif self.bus.state is not BusState.CLOSED:  # closed: not running, not a fault
                    self._send_failures += 1
                if self.on_publish:
                    self.on_publish(frame)
            self._update_bus_fault()
        if self._event_backlog:
            self._submit_events()

    def _submit_events(self) -> None:
        """The live events this step made, formed and handed over after its frames went out:
        the frame never waits for them."""
        backlog, self._event_backlog = self._event_backlog, []
        if self.events is None:
            return
        for make in backlog:
            try:
                self.events.submit(make())
            except Exception:  # an event is never worth the loop
                self.stats.internal_errors += 1
                log.exception("internal error forming a live event (continuing)")

    def _update_bus_fault(self) -> None:
        """Tell the frame processor whether the bus itself is faulty: the interface is down or
        gone, or SEND_FAULT_AFTER frames in a row were not sent (a full transmit queue: nobody
        acknowledges). The frames that do get out then say FAULTY, and for ``fault_hold_s``
        after the fault ends (:meth:`FrameProcessor.set_external_fault`)."""
        bus = self.bus
        sending = self._send_failures < SEND_FAULT_AFTER
        faulty = not sending or bus.state in (BusState.DOWN, BusState.GONE)
        proc = self.pipeline.processor
        if faulty == proc.external_fault:
            return
        proc.set_external_fault(faulty, self.clock())
        if faulty:
            if not sending and bus.state is BusState.OPEN:  # down/gone: BusManager says so
                log.warning("%d frames in a row not sent on %s (transmit queue full?); the "
                            "frames that get out say FAULTY", self._send_failures, bus.channel)
        else:
            log.info("frames go out on %s again; they say FAULTY for %.1f s more",
                     bus.channel, self.config.can.fault_hold_s)

    @property
    def healthy(self) -> bool:
        """The loop is processing (not failing on every frame)."""
        return self.stats.consecutive_errors < UNHEALTHY_AFTER_ERRORS

    # -- state, reload, status ---------------------------------------------------------------

    def _save_state(self, force: bool = False) -> None:
        """Write the calibration: on the loop's own thread at exit (``force``), otherwise on a
        writer thread, so that encoding and fsync (≈ 120 ms for a full buffer in the TCG test
        VM, more on slow flash) never hold up the cyclic frames."""
        mono = time.monotonic()
        if not force and mono - self._last_save < STATE_SAVE_MIN_INTERVAL_S:
            return
        if not self._state_dirty and not force:
            return
        writer = self._writer
        if writer is not None and writer.is_alive():
            if not force:
                return  # the previous write is still going; this one follows on a later pass
            writer.join()
        path = self.pipeline.startup.state_path
        self._last_save = mono
        if not self._state_may_be_saved(path):
            return
        payload = self.pipeline.processor.estimator.calibration_payload()  # fresh lists: a copy
        self._state_dirty = False  # a maneuver calibrating from now on sets it again
        if force:
            self._write_state(path, payload)
        else:
            self._writer = threading.Thread(target=self._write_state, args=(path, payload),
                                            name="state-writer", daemon=True)
            self._writer.start()

    def _state_may_be_saved(self, path: Path) -> bool:
        """False while the state file start-up could not read still cannot be read (the save
        is skipped, retried like a failed one). Once it reads, its calibration is restored —
        the calibration of years beats the one learnt since this start from factory values —
        and nothing needs saving; once it is gone or set aside as corrupt, saving goes on."""
        held = self._state_held
        if held is None or held[0] != path:  # a reload may have named another file
            return True
        again = load_state(path, set_aside=True)
        if again.status in _HELD:
            self.stats.state_save_failures += 1
            self._state_dirty = True  # retried after STATE_SAVE_MIN_INTERVAL_S
            reason = _held_reason(again)
            if reason != self.stats.state_save_error:
                log.warning("calibration not saved: %s; that file is kept until it can be read "
                            "(or the daemon is started with --reset-state); retrying every %g s",
                            again.warning, STATE_SAVE_MIN_INTERVAL_S)
            self._state_held = (path, again)
            self.stats.state_save_error = reason
            self._last_status = -1e18
            return False
        self._state_held = None
        self.stats.state_save_error = None
        self._last_status = -1e18
        if again.status is LoadStatus.LOADED and again.payload is not None:
            estimator = self.pipeline.processor.estimator
            for warning in estimator.restore_calibration(again.payload):
                log.warning("%s", warning)
            self._state_dirty = False
            log.warning("%s: calibration state readable again: restored it (in place of the "
                        "calibration learnt since start-up from factory values)", path)
            return False
        log.info("%s: calibration state no longer unreadable (%s); saving there again", path,
                 again.status.value)
        return True

    def _write_state(self, path: Path, payload: dict[str, Any]) -> None:
        """One save. A failure (full disk, read-only directory, ...) never stops the loop: it
        is retried every STATE_SAVE_MIN_INTERVAL_S, logged once per reason (not per retry, and
        again after a recovery), and shown in STATUS= until a save succeeds; the next STATUS=
        goes out on the next pass instead of up to STATUS_EVERY_S later."""
        try:
            write_state(path, payload, replace_any=self.reset_state)
        except (RoadFrictionError, OSError) as exc:
            self.stats.state_save_failures += 1
            self._state_dirty = True  # retried after STATE_SAVE_MIN_INTERVAL_S
            reason = _save_failure_reason(exc)
            if reason != self.stats.state_save_error:
                log.warning("calibration not saved (%s); running on, retrying every %g s",
                            exc, STATE_SAVE_MIN_INTERVAL_S)
                self.stats.state_save_error = reason
                self._last_status = -1e18
        else:
            self.stats.state_saves += 1
            if self.stats.state_save_error is not None:
                log.info("calibration saved to %s again", path)
                self.stats.state_save_error = None
                self._last_status = -1e18

    def _start_reload(self) -> None:
        """SIGHUP: start building the new pipeline off the loop (one build at a time)."""
        if self._building is not None:
            self._reload_again = True
            return
        self.notifier.reloading()
        self._building = _ReloadBuild(self._build_for_reload)

    def _finish_reload(self) -> None:
        """The build has finished: swap the new pipeline in, or refuse the reload."""
        build, self._building = self._building, None
        assert build is not None
        self.stats.longest_reload_s = max(self.stats.longest_reload_s,
                                          time.monotonic() - build.started)
        if build.result is None:
            self.stats.reload_failures += 1
            _log_refusal(build.error)
        else:
            self._swap(*build.result)
        self.notifier.ready(self._status_text())
        if self._reload_again:
            self._reload_again = False
            self._start_reload()

    def _swap(self, config: Config, pipe: Pipeline) -> None:
        """Put a built pipeline in place of the running one, between two passes."""
        payload = self.pipeline.processor.estimator.calibration_payload()
        for warning in pipe.processor.estimator.restore_calibration(payload):
            log.warning("%s", warning)  # the calibration reached so far goes on
        # One sender to a receiver: counter, output grid, listeners and counts go on.
        pipe.processor.continue_from(self.pipeline.processor)
        bus_changed = config.can.bus != self.config.can.bus or (
            pipe.mapping.can_filters() != self.pipeline.mapping.can_filters())
        self.config, self.pipeline = config, pipe
        if bus_changed:
            self.bus.close()
            self.bus = self._make_bus(config, pipe)
            self.bus.open()
        self.stats.reloads += 1
        gc.collect()  # the build's and the old pipeline's cycles, before a freeze would keep
        # them for ever (~10 ms: only what was made since the last freeze is scanned)
        _freeze_long_lived_objects()
        log.info("configuration reloaded from %s", self.config_path)

    def _status_text(self) -> str:
        proc = self.pipeline.processor
        d = proc.decoder.stats
        verdict = proc.estimator.verdict(self.clock())
        dropped = sum(d.dropped.values()) + sum(d.invalid_values.values())
        q = proc.qualifier(self.clock()).name
        return (
            f"{self.bus.describe()}; frames {self.stats.frames}, accepted {d.accepted}, "
            f"dropped {dropped}; class {verdict.friction_class.name} ({q}); "
            f"k* {verdict.k_star:.1f} ({verdict.k_star_source}"
            + (f", {verdict.calibration_changes} tyre change"
               f"{'s' if verdict.calibration_changes > 1 else ''} detected"
               if verdict.calibration_changes else "")
            + "); "
            + ("implausible inputs (see log); " if verdict.implausible else "")
            + f"published {self.stats.published}, send drops {self.bus.stats.send_dropped}"
            + (f"; state NOT SAVED ({self.stats.state_save_error})"
               if self.stats.state_save_error is not None else "")
        )


def _log_refusal(error: BaseException | None) -> None:
    """One error line per reason a reload was refused; a defect (not a RoadFrictionError)
    with its traceback, since no check foresaw it."""
    prefix = "reload refused, keeping the running configuration"
    if isinstance(error, ConfigError):
        for line in error.problems:
            log.error("%s: %s", prefix, line)
    elif isinstance(error, RoadFrictionError):
        log.error("%s: %s", prefix, error)
    else:
        log.error("%s: internal error while building it (%s: %s)", prefix,
                  type(error).__name__, error, exc_info=error)


_HELD = (LoadStatus.UNREADABLE, LoadStatus.NOT_REGULAR)
"""What reading the state file found that forbids saving over it."""


def _held_reason(loaded: LoadResult) -> str:
    """STATUS= text for a state file kept from being saved over: ``unreadable: EACCES``,
    ``not a regular file``."""
    if loaded.status is LoadStatus.UNREADABLE:
        return f"unreadable: {loaded.reason}"
    return loaded.reason or loaded.status.value


def _save_failure_reason(exc: BaseException) -> str:
    """Short reason for STATUS=: why the target was refused (:class:`StateRefused`), else the
    errno name of the OSError behind a failed save (ENOSPC, EROFS, EACCES, ...), else the
    exception's class name."""
    if isinstance(exc, StateRefused):
        return exc.reason
    cause = exc if isinstance(exc, OSError) else exc.__cause__
    if isinstance(cause, OSError) and cause.errno is not None:
        return errno.errorcode.get(cause.errno, f"errno {cause.errno}")
    return type(exc).__name__


def _freeze_long_lived_objects() -> None:
    """Move everything alive now (modules, the DBC, the configuration, the pipeline) out of
    the cyclic garbage collector's reach. They live until the process ends, so collecting them
    only costs time: in full collections on the processing loop, and in the interpreter's
    final sweep at exit (in the TCG test VM that sweep took ~0.85 s of SIGTERM's 1 s budget;
    frozen, ~0.3 s)."""
    gc.freeze()
