"""``roadfriction demo``: the daemon's real code path on a virtual bus, fed by the simulator.

No CAN hardware needed. The simulator drives a thesis-style program (dry brakes, then soapy
ones); its frames go onto python-can's in-process ``virtual`` bus in (accelerated) real time;
the daemon loop of ``roadfriction run`` — the same decoder, estimator, encoder and publishing
schedule — reads them and publishes ``RoadFriction`` frames, which a listener decodes with the
project DBC and shows live next to the simulator's truth.

``--speed N`` runs the drive N times faster than real time. The frames keep their simulated
timestamps (the virtual bus preserves them, as the kernel's receive timestamps are kept on
SocketCAN) and the daemon's clock follows the simulated car, so the estimator sees the
simulated time base however busy the machine is: until the daemon has read every frame sent,
the clock stays within 20 ms of the newest frame it has read, so a machine too slow for
``--speed`` delays the view instead of calling queued frames stale (which published NO_DATA
frames stamped at the end of the drive between the frames of its middle).

The live view is :mod:`service.cli.live_view`; the daemon's own ``ready``/``stopped`` log
lines are left out (``-v`` shows them): they state the estimator's verdict, which under NO_DATA
is not the class the last frame shown carries. The score at the end is ``replay --truth``'s.

Exit status: 0; 66 when the configuration maps none of the simulated car's frames (nothing
was estimated: a warning says so); 2 for a bad option; 78 for a bad configuration; 130 when
interrupted (Ctrl-C: the simulated car is stopped and joined, nothing more is printed).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service.cli.config_option import missing_default
from service.cli.live_view import LiveView
from service.errors import NoInputError, UsageError

CLOCK_LEAD_S = 0.02
"""How far the daemon's clock may run ahead of the newest frame it has read while frames it
has not read are on the bus."""
SILENCE_S = 1.0
"""Simulated silence after the drive: the last frame says NO_DATA."""


def add_subparser(sub: Any) -> None:
    """Register the command."""
    from service.cli.simulate import SCENARIO_NAMES

    p = sub.add_parser(
        "demo",
        help="watch the daemon classify a simulated drive on a virtual CAN bus",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("--scenario", default="thesis", metavar="NAME",
                   help=f"the simulated program, one of: {', '.join(SCENARIO_NAMES)} "
                   "(default thesis: nine dry brakes, then five on a soapy road)")
    p.add_argument("--maneuvers", type=int, default=14, metavar="N",
                   help="number of brakes (default 14)")
    p.add_argument("--seed", type=int, default=1, metavar="S",
                   help="seed of the simulated drive, >= 0 (default 1)")
    p.add_argument("--speed", type=float, default=10.0, metavar="N",
                   help="times faster than real time, 0.1 to 100 (default 10)")
    p.add_argument("--config", "-c", type=Path, metavar="CFG",
                   help="the daemon's configuration (default: config.yaml for front-left "
                   "braking, examples/four_wheel_braking.yaml for the mixed scenario)")
    p.set_defaults(func=run)


def _default_config(brake_mode: str) -> Path:
    from service.sim.truth import REPLAY_CONFIGS

    here = Path(__file__).resolve().parents[2]  # a checkout: the repository root
    candidate = here / REPLAY_CONFIGS[brake_mode]
    if candidate.exists():
        return candidate
    raise missing_default(Path(REPLAY_CONFIGS[brake_mode]))


class _Feeder:
    """The simulated car: sends the frames onto the virtual bus in (accelerated) real time
    from a thread, and keeps the clock the daemon reads (see the module docstring)."""

    def __init__(self, frames: list[Any], bus: Any, speed: float) -> None:
        self.frames = frames
        self.bus = bus
        self.speed = speed
        self.mapped: set[tuple[int, bool]] = set()
        """IDs the daemon's filters let through (set once the daemon is built)."""
        self.t0 = float(frames[0].timestamp)
        self.progress = self.t0 - 0.5
        """Simulated time of the newest frame on the bus (then of the silence after)."""
        self.sent = 0
        """Frames sent that the daemon's filters let through (mapped IDs)."""
        self.read = 0
        self.last_read: float | None = None
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self._feed, name="simulated-car", daemon=True)
        self.on_end: Callable[[], None] | None = None
        """Called when the feeding ends (the daemon's ``stop``)."""

    def stamp(self, t: float) -> float:
        """``Daemon.stamp``: called with every frame the daemon reads."""
        self.read += 1
        self.last_read = t
        return t

    def clock(self) -> float:
        """The daemon's clock: the car's time, but while frames the daemon has not read are
        on the bus, no more than :data:`CLOCK_LEAD_S` ahead of the newest it has read."""
        if self.read < self.sent and self.last_read is not None:
            return min(self.progress, self.last_read + CLOCK_LEAD_S)
        return self.progress

    def _feed(self) -> None:
        wall0 = time.monotonic() + 0.2
        try:
            for msg in self.frames:
                wait = wall0 + (msg.timestamp - self.t0) / self.speed - time.monotonic()
                if wait > 0.0005 and self.stopping.wait(wait):
                    return
                if self.stopping.is_set():
                    return
                self.bus.send(msg)
                if (msg.arbitration_id, msg.is_extended_id) in self.mapped:
                    self.sent += 1
                self.progress = msg.timestamp
            while self.read < self.sent:  # the daemon catches up before the silence
                if self.stopping.wait(0.01):
                    return
            end = self.progress
            steps = round(SILENCE_S / 0.1)
            for i in range(1, steps + 1):
                if self.stopping.wait(0.1 / self.speed):
                    return
                self.progress = end + 0.1 * i
            self.stopping.wait(0.2)
        finally:
            if self.on_end is not None:
                self.on_end()

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        """Stop sending and wait for the thread (before the bus is shut down under it)."""
        self.stopping.set()
        self.thread.join()


def run(args: argparse.Namespace) -> int:
    """Simulate, feed, run the daemon loop, show."""
    import can
    import cantools

    from service.can.database import PROJECT_DBC
    from service.cli.no_input import nothing_estimated
    from service.config import BusConfig
    from service.daemon.loop import Daemon
    from service.daemon.notify import Notifier
    from service.io.config_file import load_config
    from service.sim.drive import Simulator
    from service.sim.scenario import build_program

    if not 0.1 <= args.speed <= 100.0:
        raise UsageError(f"--speed must be between 0.1 and 100, not {args.speed:g}")
    program = build_program(args.scenario, args.maneuvers, args.seed)  # ScenarioError: exit 2
    config_path = args.config or _default_config(program.brake_mode)
    base = load_config(config_path)
    frames: list[can.Message] = []
    sim = Simulator(program, args.seed)
    truth = sim.run(frames.append)
    speed = float(args.speed)
    channel = f"roadfriction-demo-{os.getpid()}"
    output = cantools.database.load_file(str(PROJECT_DBC)).get_message_by_name("RoadFriction")
    loop_log = logging.getLogger("service.daemon.loop")
    loop_level = loop_log.level
    if not getattr(args, "verbose", False):  # ready/stopped: the journal's lines (docstring)
        loop_log.setLevel(logging.WARNING)
    feeder_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                         preserve_timestamps=True)
    feeder = _Feeder(frames, feeder_bus, speed)
    try:
        with tempfile.TemporaryDirectory(prefix="roadfriction-demo-") as state_dir:
            # The daemon exactly as `roadfriction run` builds it, on the virtual bus, not can0.
            config = base.model_copy(update={"can": base.can.model_copy(
                update={"bus": BusConfig(interface="virtual", channel=channel)})})
            daemon = Daemon(config_path, config=config,
                            state_path=Path(state_dir) / "calibration.json",
                            clock=feeder.clock, stamp=feeder.stamp, notifier=Notifier({}))
            processor = daemon.pipeline.processor
            feeder.mapped = set(processor.mapped_ids)
            feeder.on_end = daemon.stop
            view = LiveView(output, feeder.t0, sys.stdout, truth=[m.to_json() for m in truth],
                            clock=lambda: feeder.last_read, qualifier=processor.qualifier)
            daemon.on_publish.add(view.on_frame)
            processor.estimator.on_vehicle.add(view.on_vehicle)  # after the daemon's own
            print(f"demo: {len(truth)} simulated brakes ({program.name}, seed {args.seed}), "
                  f"{frames[-1].timestamp - feeder.t0:.0f} s of driving at {speed:g}x on a "
                  f"virtual bus; config {config_path}")
            feeder.start()
            try:
                daemon.run()
            finally:  # Ctrl-C included: the car stops before its bus goes
                feeder.stop()
    finally:
        feeder_bus.shutdown()
        loop_log.setLevel(loop_level)
    view.summary()
    nothing = nothing_estimated(len(frames), processor.decoder.stats, daemon.pipeline.mapping,
                                Path(config_path), args.config is not None)
    if nothing is not None:
        raise NoInputError(f"the simulated car's frames: {nothing}")
    return 0
