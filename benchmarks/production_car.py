"""The estimator on the programs a production car lives through, scored against the truth.

    .venv/bin/python benchmarks/production_car.py [--maneuvers 200] [--seed 101]
                                                  [--programs thesis,mixed,fourwheel,drift,swap]
                                                  [--variants] [--out docs/results]

Simulates each program (``roadfriction simulate``'s programs, in memory), replays its frames
through the daemon's path exactly as ``replay`` does (``reproduce_thesis.run_pipeline``), scores
the vehicle events with :mod:`service.scoring` (what ``replay --truth`` prints) and writes
``OUT/production.md``. ``--variants`` also runs the alternatives the design was chosen against
(light tier off, change detector off, ground-speed smoothing off, a single calibration brake
deciding k*) on the same frames. The seeds of the page (101, 102, ...) are not the seeds of the
tests (``tests/test_production_car.py``), so the page's figures are not ones tuned on.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
for p in (REPO, REPO / "benchmarks"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import can  # noqa: E402
import numpy as np  # noqa: E402
import reproduce_thesis as rt  # noqa: E402

from service.config import Config  # noqa: E402
from service.io.config_file import load_config  # noqa: E402
from service.scoring import AFTER_CHANGE, COVERAGE_DEMAND, Score, score  # noqa: E402
from service.sim.drive import SimulationConfig, Simulator  # noqa: E402
from service.sim.program import Program  # noqa: E402
from service.sim.scenario import build_program  # noqa: E402
from service.sim.sensors import GroundSpeedSensorConfig  # noqa: E402
from service.sim.truth import replay_config  # noqa: E402

PROGRAMS = ("thesis", "mixed", "fourwheel", "drift", "swap", "production")
LIMITS = {"thesis": 0.05, "mixed": 0.05, "fourwheel": 0.05, "drift": 0.10, "swap": 0.10,
          "production": 0.10}
"""Misclassification targets per program; every program: 0 dangerous, coverage ≥ 90 %."""
COVERAGE_TARGET = 0.90
COVERAGE_TARGETS = {"production": 0.70}
"""Programs whose coverage target is not ``COVERAGE_TARGET``."""
COVERAGE_FROM = {"production": 0.3}
"""Programs whose coverage target counts the brakes from another true demand than the
table's ``COVERAGE_DEMAND`` (the no-free-wheel issue's target: brakes reaching 0.3)."""
AFTER_CHANGE_TARGET = 5
DESIGN = """## How the vehicle verdict is formed, and why

- **Fusion** (`service/core/fusion.py`): per µcut tier, each braked wheel's ratio k/k*ᵢ
  against its own reference, weighted by its fit's precision (relative standard error from
  the RLS residuals and covariance, with a 2 % floor for the error all wheels share); a wheel
  further than 12 % from the median is left out. Against the alternatives (table of
  variants): the earlier rule, the most cautious wheel's own verdict, misclassifies about
  twice as many four-wheel brakes; leaving no wheel out changes nothing measurable here,
  because no simulated wheel fails on its own (its purpose is a faulty wheel-speed sensor or
  tone ring, which the simulator does not inject: it is kept for that).
- **Demand** is |F| / ΣNᵢ over the braked wheels: never more than the most utilised wheel's
  |µ|, whatever the brake shares, so a wrong share cannot prove a soapy road high.
- **Reference** (`service/core/reference.py`): one value per demand-proven brake, winsorised
  mean (one brake moves k* by at most 2.5 scatters / n), a Theil–Sen drift line for a wearing
  tyre, a change of tyre confirmed by two outlying proven brakes (a softer one by a brake
  above the HIGH bound, because µcal 0.6 lies inside a soapy road's µmax range). Each wheel
  has a factor against the front axle, learned on any road.
- **Light tier**: k at |µ| = 0.25 against its own reference, calibrated from the same proven
  brakes; it says REDUCED at or below 0.85 and never HIGH by default (with a HIGH line at
  0.94 lubricated light brakes were called HIGH on the four-wheel drives).
- **Ground speed**: a held ground-speed value is advanced by a·age to the wheel speeds'
  instant (this removed a −7 % bias of k on four-wheel brakes). Smoothing it by a local
  quadratic fit at the points' instant is available but off: it added bias and no precision
  (row "speed smoothing on" below).
"""
TARGETS = {
    "thesis": "≤ 5 %, 0 dangerous, coverage ≥ 90 %",
    "mixed": "≤ 5 %, 0 dangerous, coverage ≥ 90 %",
    "fourwheel": "≤ 5 %, 0 dangerous, coverage ≥ 90 %",
    "drift": "≤ 10 %, 0 dangerous, coverage ≥ 90 %",
    "swap": "≤ 10 %, ≤ 5 wrong after the change, 0 dangerous, coverage ≥ 90 %",
    "production": "≤ 10 %, 0 dangerous, coverage ≥ 70 %",
}
VARIANTS: dict[str, tuple[str, dict[str, dict[str, Any]]]] = {
    "light tier off": ("brakes below µcut 0.4 get no verdict",
                       {"maneuver": {"light_mu_cut": None}}),
    "change detector off": ("no CUSUM restart", {"calibration": {"change_threshold": 100.0}}),
    "speed smoothing on": ("ground speed fitted by a local quadratic, not interpolated",
                           {"velocity": {"smoothing": True}}),
    "k* from 1 brake": ("buffer of one proven brake: k* stays the mean of the factory value "
                        "and the last proven brake (the factory value counts below three), "
                        "no drift line, no light tier",
                        {"calibration": {"buffer_maneuvers": 1}}),
    "no outlier rejection": ("every wheel in the weighted mean",
                             {"classifier": {"outlier_tolerance": 1.0}}),
}


def pct(x: float | None) -> str:
    """A share as a percentage."""
    return "–" if x is None else f"{100.0 * x:.1f} %"


def simulate_quiet(program: Program, seed: int) -> rt.Drive:
    """Like ``reproduce_thesis.simulate`` with a ground-speed sensor that has no noise."""
    cfg = SimulationConfig(ground_sensor=GroundSpeedSensorConfig(noise_rms_mps=0.0))
    frames: list[can.Message] = []
    sim = Simulator(program, seed, cfg)
    truth = sim.run(frames.append)
    return rt.Drive(program, seed, frames, truth, np.zeros((0, 3)), sim.sim_time_s, 0.0, cfg)


def run_program(name: str, n: int, seed: int, variants: bool, quiet: bool = False
                ) -> tuple[dict[str, Score], float, float]:
    """Simulate ``name`` and score the default estimator (and the variants)."""
    program = build_program(name, n, seed)
    t0 = time.perf_counter()
    drive = simulate_quiet(program, seed) if quiet else rt.simulate(program, seed)
    sim_s = time.perf_counter() - t0
    cfg_path = Path(replay_config(program))
    base = load_config(REPO / cfg_path)
    truth = [m.to_json() for m in drive.truth]
    scores: dict[str, Score] = {}
    t1 = time.perf_counter()
    configs: list[tuple[str, Config]] = [("default", base)]
    if variants:
        configs += [(k, rt.derive(base, **v[1])) for k, v in VARIANTS.items()]
    for key, cfg in configs:
        run = rt.run_pipeline(drive, cfg, cfg_path)
        scores[key] = score(truth, run.vehicle_events)
        if key == "default" and variants:
            scores[MOST_CAUTIOUS] = score(truth, most_cautious(run.events, run.vehicle_events))
    return scores, sim_s, time.perf_counter() - t1


MOST_CAUTIOUS = "most cautious wheel"
CAUTION = {"not_available": 0, "high": 1, "reduced": 2, "low": 3}


def most_cautious(wheel_events: Sequence[dict[str, Any]],
                  vehicle_events: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The earlier rule on the same run: each vehicle maneuver gets the most cautious class of
    its wheels' own verdicts (each wheel against its own reference k*ᵢ)."""
    out = []
    for v in vehicle_events:
        mine = [e for e in wheel_events
                if v["t_start"] - 1e-6 <= e["t_start"] and e["t_end"] <= v["t_end"] + 1e-6]
        cls = max((str(e["friction_class"]) for e in mine), key=lambda c: CAUTION.get(c, 0),
                  default="not_available")
        out.append({**v, "friction_class": cls})
    return out


def shortfalls(name: str, s: Score) -> list[str]:
    """Each target of ``name`` as met, or missed by how much."""
    out = []
    rate = s.error_rate
    limit = LIMITS[name]
    if rate is not None and rate > limit:
        out.append(f"misclassified {pct(rate)}, target missed by {100 * (rate - limit):.1f} "
                   "points")
    else:
        out.append(f"misclassified {pct(rate)} (target ≤ {100 * limit:.0f} %) met")
    out.append(f"{s.dangerous} dangerous" + (" (target 0 met)" if s.dangerous == 0
                                             else ", target 0 MISSED"))
    # A program's target may count the brakes from another demand (production: its issue's
    # "brakes reaching 0.3"); the table's column is always from COVERAGE_DEMAND.
    from_demand = COVERAGE_FROM.get(name, COVERAGE_DEMAND)
    cov = s.coverage_from(from_demand)
    target = COVERAGE_TARGETS.get(name, COVERAGE_TARGET)
    what = f"coverage of the brakes reaching {from_demand:g} {pct(cov)}"
    if cov is not None and cov < target:
        out.append(f"{what}, target missed by {100 * (target - cov):.1f} points")
    else:
        out.append(f"{what} (target ≥ {100 * target:.0f} %) met")
    for n in s.wrong_after_change():
        out.append(f"{n} wrong in the {AFTER_CHANGE} brakes after the change"
                   + (" (target ≤ 5 met)" if n <= AFTER_CHANGE_TARGET else
                      f", target missed by {n - AFTER_CHANGE_TARGET}"))
    return out


def row(name: str, s: Score) -> str:
    """One table row."""
    after = s.wrong_after_change()
    return (f"| {name} | {s.n} | {s.classified} | {s.wrong} ({pct(s.error_rate)}) | "
            f"{s.dangerous} | {pct(s.coverage)} | {', '.join(map(str, after)) or '–'} |")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--maneuvers", type=int, default=200)
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--programs", default=",".join(PROGRAMS))
    ap.add_argument("--variants", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="write OUT/production.md")
    ap.add_argument("--jobs", type=int, default=1, help="programs simulated in parallel")
    args = ap.parse_args(argv)
    names = [p for p in args.programs.split(",") if p]
    lines = [
        "# The production car: four braked wheels, a tyre that changes, light brakes",
        "",
        "Generated by `.venv/bin/python benchmarks/production_car.py "
        f"--maneuvers {args.maneuvers} --seed {args.seed}"
        f"{' --variants' if args.variants else ''} --out docs/results` (seed s + i for the "
        "i-th program; the tests use other seeds). Each program is simulated "
        "(`roadfriction simulate --scenario NAME`), replayed through the daemon's frame path "
        "with the configuration its truth file names, and scored with `service/scoring.py`, "
        "the same scoring `roadfriction replay LOG --truth TRUTH.json` prints. The last row "
        "replays the fourwheel drive once more with a ground-speed sensor without noise "
        "(0.03 m/s RMS otherwise): the difference is the sensor's share of the errors.",
        "",
        "Definitions: *misclassified* = HIGH on a lubricated road (*dangerous*) or REDUCED/LOW "
        "on a high-friction road, µmax ≥ 0.9 (wet, µmax 0.72-0.90, keeps the HIGH promise but "
        "is not clearly high, so both are accepted there), over "
        f"the brakes with a verdict; *coverage* = brakes whose true demand reached "
        f"{COVERAGE_DEMAND} that got a verdict; *after change* = wrong verdicts in the "
        f"{AFTER_CHANGE} brakes after a change of tyre.",
        "",
        "## Results",
        "",
        "| program | brakes | with a verdict | misclassified | dangerous | coverage | "
        "wrong after change |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    all_scores: dict[str, dict[str, Score]] = {}
    timing = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(run_program, name, args.maneuvers, args.seed + i, args.variants)
                   for i, name in enumerate(names)]
        results = [f.result() for f in futures]
    for i, (name, (scores, sim_s, est_s)) in enumerate(zip(names, results, strict=True)):
        seed = args.seed + i
        all_scores[name] = scores
        timing.append((name, seed, sim_s, est_s))
        lines.append(row(f"{name} (seed {seed})", scores["default"]))
        print(row(f"{name} (seed {seed})", scores["default"]), flush=True)
    quiet_score: Score | None = None
    if "fourwheel" in names:
        seed = args.seed + names.index("fourwheel")
        quiet, _, _ = run_program("fourwheel", args.maneuvers, seed, False, quiet=True)
        quiet_score = quiet["default"]
        label = f"fourwheel (seed {seed}), ground speed without noise"
        lines.append(row(label, quiet_score))
        print(row(label, quiet_score), flush=True)
    lines += ["", "Targets: " + "; ".join(f"{k}: {v}" for k, v in TARGETS.items()
                                         if k in names) + ".", ""]
    lines += ["### Against the targets", ""]
    for name, scores in all_scores.items():
        lines.append(f"- {name}: " + "; ".join(shortfalls(name, scores["default"])) + ".")
    if quiet_score is not None:
        lines += ["", (
            "The four-wheel programs take their ground speed from a sensor with 0.03 m/s of "
            "noise (a radar or GNSS-Doppler speed). Slip divides a difference of speeds by the "
            "speed, so that noise enters every wheel's slip alike and no fusion across wheels "
            "can average it out: it is a 3-4 % error of k per brake at 25 m/s and more at low "
            "speed, against a 6 % margin between a dry road's k and the 94 % line. The same "
            "fourwheel drive with a noiseless sensor is misclassified "
            f"{pct(quiet_score.error_rate)} ({quiet_score.dangerous} dangerous): most of the "
            "remaining gap is the sensor's. "
            "The next step is the ground speed from the car's own accelerometer and wheels "
            "(docs/roadmap.md)."
        )]
    lines += ["", DESIGN]
    lines += ["## Verdicts by basis (tier)", "",
              "| program | ratio at 0.4: verdicts / wrong | light ratio at 0.25 | demand proof | "
              "friction limit |", "| --- | --- | --- | --- | --- |"]
    for name, scores in all_scores.items():
        bb = scores["default"].by_basis()

        def cell(key: str, bb: dict[str, tuple[int, int, int]] = bb) -> str:
            v = bb.get(key)
            return "–" if v is None else f"{v[0]} / {v[1]} ({v[2]} dangerous)"

        lines.append(f"| {name} | {cell('ratio')} | {cell('light_ratio')} | {cell('demand')} | "
                     f"{cell('limit')} |")
    lines += ["", "## Confusion matrices", ""]
    for name, scores in all_scores.items():
        conf = scores["default"].confusion()
        lines += [f"**{name}**", "", "| surface | high | reduced | low | not available |",
                  "| --- | --- | --- | --- | --- |"]
        for surface, counts in sorted(conf.items()):
            lines.append(f"| {surface} | {counts['high']} | {counts['reduced']} | "
                         f"{counts['low']} | {counts['not_available']} |")
        lines.append("")
    if args.variants:
        lines += ["## The choices against their alternatives", "",
                  "Same frames, one setting changed (misclassified / dangerous / coverage):", "",
                  "| variant | what | " + " | ".join(all_scores) + " |",
                  "| --- | --- | " + " | ".join("---" for _ in all_scores) + " |"]
        for key in ["default", MOST_CAUTIOUS, *VARIANTS]:
            what = ("as shipped" if key == "default" else
                    "the earlier rule: the most cautious wheel's own verdict decides"
                    if key == MOST_CAUTIOUS else VARIANTS[key][0])
            cells = []
            for scores in all_scores.values():
                s = scores[key]
                cells.append(f"{pct(s.error_rate)} / {s.dangerous} / {pct(s.coverage)}")
            lines.append(f"| {key} | {what} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Machine and timing", "",
              f"{platform.python_version()} on {platform.machine()}; wall-clock time per "
              "program (simulation; every estimator pass):", ""]
    for name, seed, sim_s, est_s in timing:
        lines.append(f"- {name} (seed {seed}): {sim_s:.1f} s simulated, {est_s:.1f} s replayed")
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "production.md").write_text(text, encoding="utf-8")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
