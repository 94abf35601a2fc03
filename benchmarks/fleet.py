"""Fleet scale: archive replay throughput on 1 and 2 workers, and the map of a simulated fleet.

    .venv/bin/python benchmarks/fleet.py [--vehicles 20] [--brakes 8] [--map-vehicles 50]
                                         [--map-brakes 30] [--seed 7] [--out docs/results]

1. *Throughput*: a fleet of ``--vehicles`` cars (``roadfriction simulate --scenario fleet``) is
   replayed as an archive (``replay --manifest``) on one local worker process and on two,
   alternated twice; frames per second of wall time (medians), and the events of the two runs
   compared (identical, by event id and content).
2. *The map*: a fleet of ``--map-vehicles`` cars is replayed on two workers and mapped
   (``roadfriction map``, H3 resolution 9). Each cell with at least 3 verdicts is judged against
   the truth: the surfaces of the simulated brakes whose true middle lies in it (the cell is
   slippery when most of them were lubricated). Targets: ≥ 90 % of the slippery cells flagged,
   ≤ 5 % of the dry cells flagged.

Writes ``OUT/fleet.md`` and ``OUT/fleet_map.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from service.cli import main as cli  # noqa: E402
from service.fleet.road_map import aggregate  # noqa: E402
from service.io.events_parquet import read_events  # noqa: E402

MIN_OBS = 3


def _replay(manifest: Path, out: Path, jobs: int) -> float:
    if out.exists():
        shutil.rmtree(out)
    t0 = time.perf_counter()
    rc = cli(["replay", "--manifest", str(manifest), "--out", str(out), "--jobs", str(jobs),
              "--no-progress"])
    assert rc == 0, rc
    return time.perf_counter() - t0


def _frames(dataset: Path) -> int:
    total = 0
    for p in dataset.glob("vehicle=*/_summary.json"):
        total += int(json.loads(p.read_text())["frames"])
    return total


def _events(dataset: Path) -> dict[str, dict[str, object]]:
    return {str(e["event_id"]): e for e in read_events(dataset)}


def _truth_cells(fleet: Path, resolution: int) -> dict[str, list[bool]]:
    import h3

    cells: dict[str, list[bool]] = {}
    for p in sorted(fleet.glob("*.truth.json")):
        for m in json.loads(p.read_text())["maneuvers"]:
            key = h3.latlng_to_cell(m["lat_deg"], m["lon_deg"], resolution)
            cells.setdefault(key, []).append(bool(m["lubricated"]))
    return cells


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--brakes", type=int, default=8)
    ap.add_argument("--map-vehicles", type=int, default=50)
    ap.add_argument("--map-brakes", type=int, default=30)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="fleet-bench-"))
    lines: list[str] = []
    try:
        # 1. throughput
        fleet = work / "fleet"
        t0 = time.perf_counter()
        assert cli(["simulate", "--scenario", "fleet", "--vehicles", str(args.vehicles),
                    "--maneuvers", str(args.brakes), "--seed", str(args.seed), "--out",
                    str(fleet), "--no-progress"]) == 0
        sim_s = time.perf_counter() - t0
        times: dict[int, list[float]] = {1: [], 2: []}
        for _ in range(2):
            for jobs in (1, 2):
                times[jobs].append(_replay(fleet / "fleet.csv", work / f"ev{jobs}", jobs))
        frames = _frames(work / "ev1")
        same = _events(work / "ev1") == _events(work / "ev2")
        n_events = len(_events(work / "ev1"))
        rate = {j: frames / statistics.median(ts) for j, ts in times.items()}
        speedup = rate[2] / rate[1]
        # 2. the map
        big = work / "big"
        t0 = time.perf_counter()
        assert cli(["simulate", "--scenario", "fleet", "--vehicles", str(args.map_vehicles),
                    "--maneuvers", str(args.map_brakes), "--seed", str(args.seed + 1),
                    "--out", str(big), "--no-progress"]) == 0
        big_sim_s = time.perf_counter() - t0
        big_replay_s = _replay(big / "fleet.csv", work / "big-ev", 2)
        map_dir = work / "map"
        assert cli(["map", str(work / "big-ev"), "--out", str(map_dir), "--min-observations",
                    str(MIN_OBS)]) == 0
        events = read_events(work / "big-ev")
        cells = aggregate(events, 9)
        truth = _truth_cells(big, 9)
        judged = {"slippery": [0, 0], "dry": [0, 0]}  # [cells, flagged]
        for key, c in cells.items():
            if c.status(min_observations=MIN_OBS) == "unconfirmed" or key not in truth:
                continue
            lub = truth[key]
            kind = "slippery" if sum(lub) * 2 > len(lub) else "dry"
            judged[kind][0] += 1
            judged[kind][1] += c.status(min_observations=MIN_OBS) == "slippery"
        vehicle_events = [e for e in events if e["kind"] == "vehicle"]
        with_verdict = sum(1 for e in vehicle_events
                           if e["friction_class"] in ("high", "reduced", "low"))
        positioned = sum(1 for e in vehicle_events if e.get("position"))
        unconfirmed = sum(1 for c in cells.values()
                          if c.status(min_observations=MIN_OBS) == "unconfirmed")
        slip_rate = judged["slippery"][1] / judged["slippery"][0] if judged["slippery"][0] else 0
        dry_rate = judged["dry"][1] / judged["dry"][0] if judged["dry"][0] else 0
        cmd = (f"`.venv/bin/python benchmarks/fleet.py --vehicles {args.vehicles} "
               f"--brakes {args.brakes} --map-vehicles {args.map_vehicles} "
               f"--map-brakes {args.map_brakes} --seed {args.seed} --out docs/results`")
        lines = [
            "# Fleet scale: archive replay and the road-friction map",
            "",
            f"Generated by {cmd} on {os.cpu_count()} cores (Python "
            f"{platform.python_version()}, {platform.machine()}); the fleets are "
            "`roadfriction simulate --scenario fleet` (the thesis car's frames and a 10 Hz "
            "`GnssPosition`, cars of ±20 % mass, ±8 % tyre stiffness and their own drivers, "
            "driving random routes over a 3.2 × 3.2 km street grid with slippery patches).",
            "",
            "## Archive replay: one worker against two",
            "",
            f"{args.vehicles} vehicles, {args.brakes} brakes each, {frames:,} frames "
            f"(simulated in {sim_s:.0f} s). `roadfriction replay --manifest fleet.csv --out "
            "DATASET --jobs N`, each run from the command's start to its end (process pool "
            "start-up and the Parquet writes included), alternated 1, 2, 1, 2:",
            "",
            "| workers | wall time, s (runs) | frames/s (median) |",
            "| --- | --- | --- |",
            *(f"| {j} | {', '.join(f'{t:.2f}' for t in times[j])} | {rate[j]:,.0f} |"
              for j in (1, 2)),
            "",
            f"Two workers: **{speedup:.2f}×** one worker's throughput (target ≥ 1.8×: "
            f"{'met' if speedup >= 1.8 else 'MISSED'}). The events of the two runs are "
            f"{'identical' if same else 'NOT identical'} ({n_events} events, compared by id "
            "and content); `tests/test_fleet.py` checks the same against sequential `replay` "
            "runs and on a `distributed.LocalCluster` of worker processes, one of them killed "
            "mid-archive.",
            "",
            "## The map of a simulated fleet",
            "",
            f"{args.map_vehicles} vehicles, {args.map_brakes} brakes each (simulated in "
            f"{big_sim_s:.0f} s, replayed on two workers in {big_replay_s:.0f} s): "
            f"{len(vehicle_events)} maneuvers, {positioned} with a position, {with_verdict} "
            f"with a verdict; `roadfriction map DATASET --out DIR --min-observations {MIN_OBS}` "
            f"(H3 resolution 9, cells of about 0.1 km²) gives {len(cells)} cells, "
            f"{unconfirmed} of them unconfirmed (fewer than {MIN_OBS} verdicts).",
            "",
            "Each confirmed cell is judged against the truth: the simulated brakes whose true "
            "middle lies in it (slippery when most were on a lubricated road).",
            "",
            "| truth | confirmed cells | flagged slippery | share |",
            "| --- | --- | --- | --- |",
            f"| slippery | {judged['slippery'][0]} | {judged['slippery'][1]} | "
            f"{100 * slip_rate:.1f} % (target ≥ 90 %: "
            f"{'met' if slip_rate >= 0.9 else 'MISSED'}) |",
            f"| dry | {judged['dry'][0]} | {judged['dry'][1]} | {100 * dry_rate:.1f} % "
            f"(target ≤ 5 %: {'met' if dry_rate <= 0.05 else 'MISSED'}) |",
            "",
            "![the map: H3 cells coloured by status over the verdicts](fleet_map.png)",
            "",
            "## Live events",
            "",
            "The broker outages (60 s on the host, the daemon itself on vcan in the test VM), "
            "the SIGKILL and restart, the queue's disk use and the cost on the car (frame path "
            "and vcan latency with MQTT on and off) are measured apart: "
            "[fleet_live.md](fleet_live.md).",
            "",
        ]
        page = "\n".join(lines)
        print(page)
        if args.out is not None:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "fleet.md").write_text(page)
            shutil.copy(map_dir / "map.png", args.out / "fleet_map.png")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
