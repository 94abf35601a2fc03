"""``roadfriction demo``: the daemon's real code path on a virtual bus, fed by the simulator.

No CAN hardware needed. The simulator drives a thesis-style program (dry brakes, then soapy
ones); its frames go onto python-can's in-process ``virtual`` bus in (accelerated) real time;
the daemon loop of ``roadfriction run`` — the same decoder, estimator, encoder and publishing
schedule — reads them and publishes ``RoadFriction`` frames, which a listener decodes with the
project DBC and shows live next to the simulator's truth.

``--speed N`` runs the drive N times faster than real time. The frames keep their simulated
timestamps (the virtual bus preserves them, as the kernel's receive timestamps are kept on
SocketCAN) and the daemon's clock follows the simulated car, so the estimator sees the
simulated time base however busy the machine is.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from service.errors import UsageError

CLASS_NAMES = {0: "NOT_AVAILABLE", 1: "HIGH", 2: "REDUCED", 3: "LOW", 4: "ERROR"}


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "demo",
        help="watch the daemon classify a simulated drive on a virtual CAN bus",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("--scenario", default="thesis", metavar="NAME")
    p.add_argument("--maneuvers", type=int, default=14, metavar="N")
    p.add_argument("--seed", type=int, default=1, metavar="S")
    p.add_argument("--speed", type=float, default=10.0, metavar="N",
                   help="times faster than real time (default 10)")
    p.add_argument("--config", "-c", type=Path, metavar="CFG",
                   help="default: config.yaml for front-left braking, "
                   "examples/four_wheel_braking.yaml for the mixed scenario")
    p.set_defaults(func=run)


def _default_config(brake_mode: str) -> Path:
    from service.sim.truth import REPLAY_CONFIGS

    here = Path(__file__).resolve().parents[2]  # a checkout: the repository root
    candidate = here / REPLAY_CONFIGS[brake_mode]
    if candidate.exists():
        return candidate
    raise UsageError(f"no {REPLAY_CONFIGS[brake_mode]} next to the package; pass --config")


def run(args: argparse.Namespace) -> int:
    """Simulate, feed, run the daemon loop, show."""
    import can
    import cantools

    from service.can.database import PROJECT_DBC
    from service.can.decoder import InputDecoder
    from service.config import BusConfig
    from service.daemon.loop import Daemon
    from service.daemon.notify import Notifier
    from service.io.config_file import load_config
    from service.sim.drive import Simulator
    from service.sim.scenario import ScenarioError, build_program

    if not 0.1 <= args.speed <= 100.0:
        raise UsageError(f"--speed must be between 0.1 and 100, not {args.speed:g}")
    try:
        program = build_program(args.scenario, args.maneuvers, args.seed)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    config_path = args.config or _default_config(program.brake_mode)
    frames: list[can.Message] = []
    sim = Simulator(program, args.seed)
    truth = sim.run(frames.append)
    speed = float(args.speed)
    channel = f"roadfriction-demo-{os.getpid()}"
    sim_t0 = float(frames[0].timestamp)
    wall0 = time.time() + 0.2
    progress: list[float] = [sim_t0 - 0.5]  # simulated time of the newest frame on the bus
    feeding = [True]
    decoder_box: list[InputDecoder] = []

    def sim_clock() -> float:
        # The simulated car's time, but never ahead of what the daemon has read while the car
        # is still sending: the two threads race, and a clock ahead of the queue would call
        # queued frames stale.
        if feeding[0] and decoder_box:
            last = decoder_box[0].last_t
            if last is not None:
                return min(progress[0], last + 0.02)
        return progress[0]


    output = cantools.database.load_file(str(PROJECT_DBC)).get_message_by_name("RoadFriction")
    state_dir = tempfile.TemporaryDirectory(prefix="roadfriction-demo-")
    # The daemon exactly as `roadfriction run` builds it, on the virtual bus instead of can0.
    base = load_config(config_path)
    config = base.model_copy(update={"can": base.can.model_copy(
        update={"bus": BusConfig(interface="virtual", channel=channel)})})
    daemon = Daemon(config_path, config=config,
                    state_path=Path(state_dir.name) / "calibration.json",
                    clock=sim_clock, notifier=Notifier({}))
    decoder_box.append(daemon.pipeline.processor.decoder)
    view = _LiveView(output, truth, sim_t0, sys.stdout)
    daemon.on_publish = view.on_frame
    daemon.pipeline.processor.estimator.on_vehicle = view.wrap(
        daemon.pipeline.processor.estimator.on_vehicle)

    feeder_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                         preserve_timestamps=True)

    def feed() -> None:
        try:
            for msg in frames:
                wait = wall0 + (msg.timestamp - sim_t0) / speed - time.time()
                if wait > 0.0005:
                    time.sleep(wait)
                feeder_bus.send(msg)
                progress[0] = msg.timestamp
            end = progress[0]
            feeding[0] = False
            for i in range(1, 11):  # one simulated second of silence: the frame says NO_DATA
                time.sleep(0.1 / speed)
                progress[0] = end + 0.1 * i
            time.sleep(0.2)
        finally:
            daemon.stop()

    print(f"demo: {len(truth)} simulated brakes ({program.name}, seed {args.seed}), "
          f"{frames[-1].timestamp - sim_t0:.0f} s of driving at {speed:g}x on a virtual bus; "
          f"config {config_path}")
    feeder = threading.Thread(target=feed, name="simulated-car", daemon=True)
    feeder.start()
    try:
        daemon.run()
    except KeyboardInterrupt:
        daemon.stop()
    finally:
        feeder_bus.shutdown()
        state_dir.cleanup()
    view.summary()
    return 0


class _LiveView:
    """Prints each maneuver's verdict beside the truth, and every change of the published
    class; a status line on a terminal."""

    def __init__(self, output: Any, truth: list[Any], t0: float, stream: Any) -> None:
        self.output = output
        self.truth = truth
        self.t0 = t0
        self.stream = stream
        self.tty = stream.isatty()
        self.last: tuple[str, str] | None = None
        self.results: list[tuple[Any, str]] = []

    def wrap(self, inner: Any) -> Any:
        def on_vehicle(record: Any) -> None:
            if inner is not None:
                inner(record)
            est = record.estimate
            cls = est.friction_class.name
            truth = next((t for t in self.truth if t.t_start - 0.5 <= est.t_start <= t.t_end),
                         None)
            k = f"{est.k:5.1f}" if est.k is not None else "  -  "
            told = ""
            if truth is not None:
                told = (f"truth: {truth.surface:5} µmax {truth.mu_max:.2f} "
                        f"k {truth.k_true.get('0.4', 0):.1f}")
            basis = est.basis or "-"
            self._line(f"t={est.t_end - self.t0:6.1f}s  brake: {cls:<13} k={k} "
                       f"k*={est.k_star:5.1f} demand {est.demand:.2f} ({basis})   {told}")
            if not est.plausible:
                self._line(f"           implausible: {est.problem}")
            if truth is not None:
                self.results.append((truth, cls))
        return on_vehicle

    def on_frame(self, frame: Any) -> None:
        d = self.output.decode(frame.data, decode_choices=False)
        cls = CLASS_NAMES.get(int(d["FrictionClass"]), "?")
        q = ("OK", "NO_DATA", "NOT_WITHIN_SPEC", "FAULTY")[int(d["FrictionQualifier"]) & 3]
        key = (cls, q)
        if key != self.last:
            self.last = key
            k = "-" if d["SlipSlope"] > 102 else f"{d['SlipSlope']:.1f}"
            ks = "-" if d["ReferenceSlope"] > 102 else f"{d['ReferenceSlope']:.1f}"
            dem = "-" if d["FrictionDemand"] > 2.54 else f"{d['FrictionDemand']:.2f}"
            self._line(f"t={frame.timestamp - self.t0:6.1f}s  RoadFriction: {cls:<13} "
                       f"qualifier {q:<15} k={k} k*={ks} demand={dem}")

    def _line(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()

    def summary(self) -> None:
        from service.scoring import is_wrong

        # Scored as replay --truth scores (service/scoring.py): no verdict is not an error.
        verdicts = [(t, c) for t, c in self.results if c != "NOT_AVAILABLE"]
        dangerous = sum(1 for t, c in verdicts if t.lubricated and c == "HIGH")
        wrong = sum(1 for t, c in verdicts if is_wrong(c.lower(), t.lubricated, t.mu_max))
        none = len(self.results) - len(verdicts)
        self._line(f"demo: {len(verdicts)} brakes classified ({none} without a verdict), "
                   f"{wrong} wrong, {dangerous} dangerous (a lubricated road called HIGH)")
