"""``roadfriction replay --manifest FLEET.csv --out DATASET``: a fleet's archive.

Each vehicle's logs are replayed in time order in one task (its calibration carries across its
logs), vehicles in parallel: local processes (``--jobs N``, default the CPUs) or an existing
Dask cluster (``--scheduler tcp://HOST:8786``). Each vehicle's events are written to its
partition of the Parquet dataset as it finishes, with its summary; a vehicle whose log is bad
gets its error in its summary and the others go on.

Exit status: 0; 1 when some vehicle stopped on an error (each named on stderr, the others
written); 65 for a malformed manifest, 66 when it names a log or configuration that does not
exist (before anything is replayed); 69 when the scheduler cannot be reached; 73 when the
dataset cannot be written; 2 for usage errors (a missing ``--out``, the fleet extra not
installed).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from service.cli.progress import Progress
from service.errors import UsageError
from service.extras import require_extra
from service.fleet.archive import VehicleResult, run_archive
from service.fleet.manifest import read_manifest
from service.io.events_parquet import write_vehicle
from service.io.paths import prepare_output_directory


def run_archive_command(args: argparse.Namespace) -> int:
    """Replay the manifest's vehicles into the dataset ``args.out``."""
    if args.out is None:
        raise UsageError("--manifest needs --out DATASET (the events dataset directory)")
    prepare_output_directory(args.out, "--out")
    if args.scheduler is not None and args.jobs is not None:
        raise UsageError("--jobs is for local processes; a --scheduler has its own workers")
    vehicles = read_manifest(args.manifest)
    write_vehicle_check()
    jobs = args.jobs or os.cpu_count() or 1
    total_logs = sum(len(v.logs) for v in vehicles)
    progress = Progress("archive", unit="logs", stream=sys.stderr)
    if args.no_progress:
        progress.enabled = False
    state = {"logs": 0, "frames": 0, "vehicles": 0}

    def finished(result: VehicleResult) -> None:
        write_vehicle(args.out, result.vehicle, result.events, result.summary)
        state["vehicles"] += 1
        state["logs"] += len(result.summary.get("logs", []))
        state["frames"] += int(result.summary.get("frames", 0))
        progress.update(state["logs"], f"of {total_logs}; vehicles {state['vehicles']}/"
                        f"{len(vehicles)}, {state['frames']:,} frames")

    try:
        results = run_archive(vehicles, jobs=jobs, scheduler=args.scheduler,
                              on_result=finished)
    finally:
        progress.close()
    failed = [r for r in results if r.error is not None]
    for r in failed:
        print(f"roadfriction: vehicle {r.vehicle}: {r.error}", file=sys.stderr)
    summary: dict[str, Any] = {
        "vehicles": len(results), "failed": [r.vehicle for r in failed],
        "logs": sum(len(r.summary.get("logs", [])) for r in results),
        "frames": sum(int(r.summary.get("frames", 0)) for r in results),
        "events": sum(len(r.events) for r in results),
        "maneuvers": sum(int(r.summary.get("maneuvers", 0)) for r in results),
        "dataset": str(args.out),
        "per_vehicle": {r.vehicle: r.summary for r in results},
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"replayed {summary['vehicles']} vehicle(s), {summary['logs']} log(s), "
              f"{summary['frames']:,} frames: {summary['maneuvers']:,} maneuvers, "
              f"{summary['events']:,} events -> {args.out}")
        for r in results:
            s = r.summary
            state_text = "ERROR" if r.error else "ok"
            print(f"  {r.vehicle}: {state_text}, {len(s.get('logs', []))} log(s), "
                  f"{int(s.get('frames', 0)):,} frames, {int(s.get('maneuvers', 0))} "
                  f"maneuvers, {s.get('elapsed_s', 0):.1f} s")
    return 1 if failed else 0


def write_vehicle_check() -> None:
    """The fleet extra is there (pyarrow): said before any vehicle is replayed."""
    require_extra("--manifest", "pyarrow")
