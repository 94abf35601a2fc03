"""A plain driver of the per-sample core for a native profiler (``perf``), no timing of its own.

    perf record -o perf.data .venv/bin/python benchmarks/profile_core.py --repeats 200
    perf report -i perf.data --no-children --sort dso      # then --sort symbol

Runs ``bench_core.py``'s matrix drive with four braked wheels and the ground-speed observer
(4,800 samples) ``--repeats`` times, with the shipped taps (``service/data/taps.json``, so that
no convex solve enters the profile). With ``PYTHONPATH`` at a compiled copy of the tree it
profiles the compiled build (``docs/results/speed.md``, "Where the compiled build's time
goes").
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import bench_core

from service.config import EstimatorConfig
from service.core.estimator import FrictionEstimator
from service.core.ground_speed import make_ground_speed_source


def shipped_taps() -> tuple[float, ...]:
    """The taps shipped with the package (the default 40-tap design)."""
    import service

    path = Path(service.__file__).parent / "data" / "taps.json"
    designs = json.loads(path.read_text())["designs"]
    return tuple(next(iter(designs.values()))["taps"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    taps = shipped_taps()
    base = EstimatorConfig()
    samples = bench_core._samples(base, 6)
    accel = bench_core._accelerometer(samples, base.sampling.period_s)
    cfg = bench_core._matrix_config(base, 4, True)
    for _ in range(args.repeats):
        est = FrictionEstimator(cfg, taps)
        source = make_ground_speed_source(cfg)
        for (t, w), a in zip(samples, accel, strict=True):
            source.on_accel(t, a)
            g = source.on_wheels(t, w, None, None)  # type: ignore[arg-type]
            if g is None:
                est.update(t, w)
            else:
                est.update(t, w, g.v_mps, False, t, g.sigma_mps)
    print(f"{args.repeats} x {len(samples)} samples")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
