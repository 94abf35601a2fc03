"""``roadfriction estimate SAMPLES.csv``: run the estimator over recorded wheel-speed samples.

Prints one line (or JSON object) per braking maneuver that produced a wheel estimate, then the
final verdict. The same start-up path as the daemon: cached taps, persisted calibration (only
read, unless ``--save-state``).

The state file (``--state``, else ``files.state_file`` of the configuration) is never renamed:
missing means factory values; unreadable, not a regular file or not a calibration state is an
error (65) and the file stays as it is. ``--save-state`` writes the calibration back to that
file; it is refused (73) when the file is one of the other inputs.

Exit status: 0; 66 when the file holds no sample (a header only, or every line skipped), with a
warning; 65 for a file that is not a sample CSV (the series of ``replay --series`` is named as
such); 73, 78 and 130 as for every command.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from service.cli.config_option import add_config_option, load_cli_config
from service.core.estimator import Verdict
from service.core.fusion import VehicleEstimate
from service.errors import EX_NOINPUT, InputDataError
from service.io.paths import OutputKind, PathGuard
from service.io.sample_csv import BadLines, open_samples, read_samples
from service.io.state_file import check_replaceable, write_state
from service.startup import build_estimator


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "estimate",
        help="run the estimator over a CSV of wheel-speed samples",
        description="Columns: t_s, fl_mps, fr_mps, rl_mps, rr_mps[, velocity_mps] "
        "(circumferential wheel speeds r*omega in m/s).",
    )
    p.add_argument("samples", type=Path, metavar="SAMPLES.csv",
                   help="wheel-speed samples: a header line, then one sample per line")
    add_config_option(p, "the configuration (vehicle, estimator, state file)")
    p.add_argument("--state", type=Path, metavar="FILE", help="calibration state file to use")
    p.add_argument(
        "--factory", action="store_true", help="ignore persisted calibration (factory k*)"
    )
    p.add_argument("--save-state", action="store_true", help="write calibration back at the end")
    p.add_argument("--json", action="store_true", help="JSON lines instead of text")
    p.set_defaults(func=run)


def _estimate_dict(e: VehicleEstimate) -> dict[str, Any]:
    return {
        "wheels": [w.upper() for w in e.wheels],
        "class": e.friction_class.name,
        "basis": e.basis,
        "mu_cut": e.mu_cut,
        "k": e.k,
        "k_star": e.k_star,
        "ratio": e.ratio,
        "demand": e.demand,
        "n_points": e.n_points,
        "plausible": e.plausible,
        "problem": e.problem,
        "t_start": e.t_start,
        "t_end": e.t_end,
    }


def _verdict_dict(v: Verdict) -> dict[str, Any]:
    return {
        "t": v.t_s,
        "class": v.friction_class.name,
        "k": v.estimate.k if v.estimate else None,
        "k_star": v.k_star,
        "k_star_source": v.k_star_source,
        "demand": v.demand,
        "mu_lower_bound": v.mu_lower_bound,
        "age_s": v.age_s,
        "calibration_fill": v.calibration_fill,
    }


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def run(args: argparse.Namespace) -> int:
    """Stream the samples through the estimator."""
    config, config_file, _ = load_cli_config(args)
    start = build_estimator(
        config, config_file, state_path=args.state, use_state=not args.factory
    )
    if args.save_state:
        guard = PathGuard()
        guard.input(args.samples, "samples")
        guard.input(config_file, "configuration")
        guard.input(start.state_path, "--state")
        guard.output(start.state_path, "--save-state", OutputKind.REPLACE, may_be="--state")
        check_replaceable(start.state_path)  # with --factory it was not read
    est = start.estimator
    bad = BadLines()
    n = 0
    with open_samples(args.samples) as fh:
        needs_velocity = not config.estimator.velocity.reference_wheels
        for row in read_samples(fh, str(args.samples), bad):
            if needs_velocity and row.velocity_mps is None:
                raise InputDataError(
                    f"{args.samples}: no velocity_mps column, and the configuration names "
                    "no velocity reference wheels (estimator.velocity.reference_wheels)"
                )
            n += 1
            events = est.update(row.t_s, row.wheels, row.velocity_mps)
            for e in events or ():
                if args.json:
                    print(json.dumps({"event": "maneuver", **_estimate_dict(e)}))
                else:
                    print(
                        f"t={e.t_start:9.3f}-{e.t_end:9.3f}s "
                        f"wheels={','.join(w.upper() for w in e.wheels) or '-'} "
                        f"{e.friction_class.name:<8} k={_fmt(e.k)} k*={e.k_star:.2f} "
                        f"ratio={_fmt(e.ratio, '.3f')} demand={e.demand:.3f} ({e.basis})"
                        + ("" if e.plausible else f" implausible: {e.problem}")
                    )
    for b in bad.kept:
        print(f"roadfriction: {args.samples}:{b.line}: skipped: {b.reason}", file=sys.stderr)
    if bad.count > len(bad.kept):
        print(f"roadfriction: … {bad.count - len(bad.kept):,} more skipped lines",
              file=sys.stderr)
    verdict = est.verdict()
    if args.json:
        print(json.dumps({"event": "verdict", "samples": n, "skipped": bad.count,
                          **_verdict_dict(verdict)}))
    else:
        print(
            f"verdict: {verdict.friction_class.name} k*={verdict.k_star:.2f} "
            f"({verdict.k_star_source}) samples={n} skipped={bad.count} "
            f"filter restarts={sum(est.restarts.values())}"
        )
    if args.save_state:
        write_state(start.state_path, est.calibration_payload())
    if n == 0:
        why = (f"all {bad.count:,} data lines were skipped" if bad.count
               else "a header and no data lines")
        print(f"roadfriction: warning: {args.samples}: no sample ({why}): nothing was estimated",
              file=sys.stderr)
        return EX_NOINPUT
    return 0
