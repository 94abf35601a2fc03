"""``roadfriction simulate --scenario NAME --out DRIVE.log``: a simulated drive as a CAN log.

Writes the frames of a simulated car (project DBC: ``WheelSpeeds``, ``BrakeStatus`` and, for
four-wheel braking, ``VehicleSpeed``) in the python-can format of the output's suffix, and with
``--truth`` the truth of every maneuver (JSON). Deterministic for a given seed. Replay the log
with the configuration the summary names (``config.yaml`` for front-left braking).

Exit status: 0; 2 for an unknown scenario or an impossible parameter (a negative seed
included); 73 when an output cannot be created or written (a directory, a missing directory, a
full disk), or ``--out`` and ``--truth`` are the same file, or one is a block device or socket
(:mod:`service.io.paths`); 130 when interrupted (Ctrl-C). Outputs are checked before the
simulation starts. A log or truth file left incomplete by an interrupt or a write error is
removed (one line says so): a partial log would read as a shorter, complete drive.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

from service.cli.progress import Progress
from service.errors import OutputError, UsageError
from service.io.can_log import open_log_writer
from service.io.output_stream import GuardedOutput, PartialOutputs, open_text_output
from service.io.paths import PathGuard

# service.sim.scenario.SCENARIOS, imported lazily
SCENARIO_NAMES = ("drift", "fleet", "fourwheel", "mixed", "production", "swap", "thesis",
                  "traction")
MAX_VEHICLES = 10_000


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "simulate",
        help="simulate braking on roads of known friction and write it as a CAN log",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("--scenario", required=True, metavar="NAME",
                   help=f"one of: {', '.join(SCENARIO_NAMES)}")
    p.add_argument("--maneuvers", type=int, metavar="N", help="number of brakes (default: the "
                   "scenario's own: thesis 28, mixed 60, fourwheel 60, drift 100, swap 100)")
    p.add_argument("--seed", type=int, default=1, metavar="S",
                   help="seed of the random surfaces, demands and sensor noise, >= 0 "
                   "(default 1; the same seed gives the same log)")
    p.add_argument("--out", type=Path, required=True, metavar="DRIVE.log",
                   help="the CAN log to write (format from the suffix: .log, .asc, .blf, ...); "
                   "with --scenario fleet, the directory to write the fleet into")
    p.add_argument("--vehicles", type=int, metavar="N",
                   help="--scenario fleet: the number of cars (default 20); --maneuvers is "
                   "then each car's brakes (default 40)")
    p.add_argument("--truth", type=Path, metavar="TRUTH.json",
                   help="also write the truth of every maneuver (for replay --truth)")
    p.add_argument("--tire", choices=("brush", "magic_formula"), default="brush",
                   help="tyre model of the simulated car (default brush)")
    p.add_argument("--no-progress", action="store_true",
                   help="never draw the progress line on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Simulate and write."""
    if args.scenario == "fleet":
        return run_fleet(args)
    if args.vehicles is not None:
        raise UsageError("--vehicles is for --scenario fleet")
    from service.sim.drive import SimulationConfig, Simulator
    from service.sim.scenario import build_program
    from service.sim.truth import truth_document, truth_text

    program = build_program(args.scenario, args.maneuvers, args.seed)  # ScenarioError: exit 2
    guard = PathGuard()
    guard.output(args.out, "--out")
    guard.output(args.truth, "--truth")
    config = SimulationConfig(tire_model=args.tire)
    sim = Simulator(program, args.seed, config)
    progress = Progress("simulate", unit="maneuvers", stream=sys.stderr)
    if args.no_progress:
        progress.enabled = False
    frames = 0
    start = time.perf_counter()
    partial = PartialOutputs()
    try:
        with GuardedOutput(open_log_writer(args.out), f"--out {args.out}") as writer:
            partial.add(args.out, "--out")

            def on_frame(msg: Any) -> None:
                nonlocal frames
                frames += 1
                writer.on_message_received(msg)

            try:
                truth = sim.run(on_frame, progress=lambda n, total: progress.update(
                    n, f"of {total}"))
            finally:
                progress.close()
        partial.finished()
        if args.truth is not None:
            document = truth_document(program, args.seed, truth, config.t0, sim.sim_time_s,
                                      sim.accelerations)
            with open_text_output(args.truth, "--truth") as fh:
                partial.add(args.truth, "--truth")
                fh.write(truth_text(document))
    except KeyboardInterrupt:
        for name in partial.remove():
            print(f"roadfriction: interrupted: removed the partial {name}", file=sys.stderr)
        raise
    except OutputError:
        for name in partial.remove():
            print(f"roadfriction: removed the incomplete {name}", file=sys.stderr)
        raise
    wall = time.perf_counter() - start
    doc_cfg = truth_document(program, args.seed, [], config.t0, 0.0)["replay_config"]
    print(f"simulated {len(truth)} maneuvers ({program.name}, seed {args.seed}): "
          f"{sim.sim_time_s:.1f} s of driving, {frames:,} frames in {wall:.2f} s "
          f"({sim.sim_time_s / wall:.0f}x real time) -> {args.out}")
    print(f"  replay: roadfriction replay {args.out} --config {doc_cfg}")
    return 0


def run_fleet(args: argparse.Namespace) -> int:
    """``--scenario fleet``: N cars over one road network (:mod:`service.sim.fleet`)."""
    from service.sim.fleet import simulate_fleet

    vehicles = 20 if args.vehicles is None else args.vehicles
    brakes = 40 if args.maneuvers is None else args.maneuvers
    if not 1 <= vehicles <= MAX_VEHICLES:
        raise UsageError(f"--vehicles must be between 1 and {MAX_VEHICLES}, not {vehicles}")
    if not 1 <= brakes <= 10_000:
        raise UsageError(f"--maneuvers must be between 1 and 10000 per car, not {brakes}")
    if args.seed < 0:
        raise UsageError(f"--seed must be a whole number >= 0, not {args.seed}")
    if args.truth is not None:
        raise UsageError("--scenario fleet writes each car's truth into --out; no --truth")
    if args.out.exists() and not args.out.is_dir():
        raise OutputError(f"--out {args.out}: exists and is not a directory")
    if args.out.is_dir() and any(args.out.iterdir()):
        raise OutputError(f"--out {args.out}: not empty (a fleet is written into a new or "
                          "empty directory)")
    progress = Progress("simulate", unit="cars", stream=sys.stderr)
    if args.no_progress:
        progress.enabled = False
    start = time.perf_counter()
    try:
        summary = simulate_fleet(args.out, vehicles, brakes, args.seed,
                                 on_car=lambda n, total: progress.update(n, f"of {total}"),
                                 jobs=min(os.cpu_count() or 1, vehicles))
    except OSError as exc:
        raise OutputError(f"--out {args.out}: {exc.strerror or exc}") from None
    finally:
        progress.close()
    wall = time.perf_counter() - start
    slippery = sum(1 for s in summary.network.segments if s.surface != "dry")
    print(f"simulated a fleet of {vehicles} cars, {summary.brakes} brakes, "
          f"{summary.simulated_s:.0f} s of driving, {summary.frames:,} frames in {wall:.1f} s "
          f"-> {args.out}")
    print(f"  road network: {len(summary.network.segments)} segments, {slippery} slippery "
          f"(network.json)")
    print(f"  replay: roadfriction replay --manifest {summary.manifest} --out EVENTS")
    return 0
