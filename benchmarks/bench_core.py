"""Speed of the estimator core, against floors measured in the same run.

    .venv/bin/python benchmarks/bench_core.py [--repeats 7] [--json]

Per-sample cost of ``FrictionEstimator.update`` (four wheels, OFD length 40) for one and two
braked wheels, on a synthetic drive of crescendo brakes; floors: a bare Python loop passing the
same arguments to a no-op, and the 40-tap streaming FIR alone. Then the matrix of one, two and
four braked wheels with the ground-speed observer on (no reference wheel: the observer's speed,
as the frame processor feeds it) and off (reference wheels rl, rr; with four braked wheels a
separate ground speed), timed interleaved with the FIR floor so that machine load hits them
alike. Then the time of a 100-tap OFD design (the convex solve, cvxpy already imported).
Medians over repeats; ratios to the floor. Targets: ≤ 10 µs per sample and ≤ 3× the FIR alone
(four braked wheels, observer on); 100-tap design < 0.5 s.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from service.config import BrakingConfig, EstimatorConfig, VelocityConfig
from service.core.estimator import FrictionEstimator
from service.core.fir import StreamingFIR
from service.core.ofd import design_ofd
from synthetic import crescendo


def _samples(cfg: EstimatorConfig, n_maneuvers: int) -> list[tuple[float, tuple[float, ...]]]:
    out: list[tuple[float, tuple[float, ...]]] = []
    t0 = 0.0
    for i in range(n_maneuvers):
        chunk = list(crescendo(cfg, k=30 - (i % 2) * 10, noise_mps=0.003, t0=t0, seed=i))
        out.extend(chunk)
        t0 = chunk[-1][0] + cfg.sampling.period_s
    return out


def _median_per_sample(fn, n: int, repeats: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) / n)
    return statistics.median(times)


def bench_update(cfg: EstimatorConfig, taps: tuple[float, ...], repeats: int) -> dict[str, float]:
    samples = _samples(cfg, 6)
    n = len(samples)

    def run_estimator() -> None:
        est = FrictionEstimator(cfg, taps)
        update = est.update
        for t, w in samples:
            update(t, w)

    def noop(t: float, w: tuple[float, ...], v: float | None = None) -> None:
        return None

    def run_floor() -> None:
        for t, w in samples:
            noop(t, w)

    def run_fir() -> None:
        fir = StreamingFIR(taps)
        push = fir.push
        for _t, w in samples:
            push(w[2])

    est_s = _median_per_sample(run_estimator, n, repeats)
    floor_s = _median_per_sample(run_floor, n, repeats)
    fir_s = _median_per_sample(run_fir, n, repeats)
    return {
        "samples": n,
        "update_us": est_s * 1e6,
        "loop_floor_us": floor_s * 1e6,
        "fir_only_us": fir_s * 1e6,
        "ratio_to_fir": est_s / fir_s,
        "samples_per_s": 1.0 / est_s,
    }


def bench_observer(cfg: EstimatorConfig, taps: tuple[float, ...], repeats: int
                   ) -> dict[str, float]:
    """Four braked wheels, no reference wheel: per sample one accelerometer value and one wheel
    sample through the ground-speed observer, then the estimator (as the frame processor
    calls them)."""
    from service.core.ground_speed import make_ground_speed_source

    samples = _samples(EstimatorConfig(), 6)
    n = len(samples)
    period = cfg.sampling.period_s
    accel = [0.0]
    for (_, a), (_, b) in itertools.pairwise(samples):
        accel.append(((b[2] + b[3]) - (a[2] + a[3])) / (2.0 * period))

    def run() -> None:
        est = FrictionEstimator(cfg, taps)
        source = make_ground_speed_source(cfg)
        update = est.update
        for (t, w), a in zip(samples, accel, strict=True):
            source.on_accel(t, a)
            g = source.on_wheels(t, w, False, None)  # type: ignore[arg-type]
            if g is None:
                update(t, w)
            else:
                update(t, w, g.v_mps, False, t, g.sigma_mps)

    per = _median_per_sample(run, n, repeats)
    return {"samples": n, "update_us": per * 1e6, "samples_per_s": 1.0 / per}


SHARES = {
    1: {"fl": 1.0},
    2: {"fl": 0.5, "fr": 0.5},
    4: {"fl": 0.35, "fr": 0.35, "rl": 0.15, "rr": 0.15},
}
"""Brake shares of the matrix's one, two and four braked wheels."""


def _matrix_config(base: EstimatorConfig, n_braked: int, observer: bool) -> EstimatorConfig:
    shares = SHARES[n_braked]
    refs: list[str] = [] if observer or n_braked == 4 else ["rl", "rr"]
    return base.model_copy(update={
        "braking": BrakingConfig(braked_wheels=list(shares), brake_share=shares),
        "velocity": VelocityConfig(reference_wheels=refs),
    })


def _accelerometer(samples: list[tuple[float, tuple[float, ...]]], period: float,
                   half: int = 5) -> list[float]:
    """An accelerometer for the synthetic drive: the free rear wheels' mean differentiated
    over ±``half`` samples (about 0.03 m/s² of noise, an ESC sensor's order), so that the
    observer infers braking only during the brakes and measures between them."""
    v = [0.5 * (w[2] + w[3]) for _, w in samples]
    out = []
    for i in range(len(v)):
        lo, hi = max(0, i - half), min(len(v) - 1, i + half)
        out.append((v[hi] - v[lo]) / ((hi - lo) * period) if hi > lo else 0.0)
    return out


def bench_matrix(taps: tuple[float, ...], repeats: int) -> dict[str, dict[str, float]]:
    """One, two and four braked wheels, observer on and off, interleaved with the FIR floor.

    With the observer, braking is inferred from its acceleration (no brake signal), as on a
    car whose brake switch is not mapped: between brakes the trusted wheels are measured."""
    from service.core.ground_speed import make_ground_speed_source

    base = EstimatorConfig()
    samples = _samples(base, 6)
    n = len(samples)
    accel = _accelerometer(samples, base.sampling.period_s)

    def with_observer(cfg: EstimatorConfig) -> Callable[[], None]:
        def run() -> None:
            est = FrictionEstimator(cfg, taps)
            source = make_ground_speed_source(cfg)
            update = est.update
            on_accel = source.on_accel
            on_wheels = source.on_wheels
            for (t, w), a in zip(samples, accel, strict=True):
                on_accel(t, a)
                g = on_wheels(t, w, None, None)  # type: ignore[arg-type]
                if g is None:
                    update(t, w)
                else:
                    update(t, w, g.v_mps, False, t, g.sigma_mps)
        return run

    def without_observer(cfg: EstimatorConfig) -> Callable[[], None]:
        separate = not cfg.velocity.reference_wheels

        def run() -> None:
            est = FrictionEstimator(cfg, taps)
            update = est.update
            if separate:  # a ground-speed sensor: the undisturbed rear wheels' mean
                for t, w in samples:
                    update(t, w, 0.5 * (w[2] + w[3]))
            else:
                for t, w in samples:
                    update(t, w)
        return run

    def fir() -> None:
        f = StreamingFIR(taps)
        push = f.push
        for _t, w in samples:
            push(w[2])

    fns: dict[str, Callable[[], None]] = {"fir_only": fir}
    for nb in (1, 2, 4):
        fns[f"{nb}_braked_observer"] = with_observer(_matrix_config(base, nb, True))
        fns[f"{nb}_braked_no_observer"] = without_observer(_matrix_config(base, nb, False))
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - start) / n)
    fir_s = statistics.median(times["fir_only"])
    out: dict[str, dict[str, float]] = {"fir_only": {"us": fir_s * 1e6, "samples": n}}
    for name, ts in times.items():
        if name != "fir_only":
            med = statistics.median(ts)
            out[name] = {"us": med * 1e6, "ratio_to_fir": med / fir_s, "samples": n}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--no-design", action="store_true",
                        help="skip the 100-tap design timing (per-sample rows only)")
    args = parser.parse_args()

    results: dict[str, object] = {}
    base = EstimatorConfig()
    design = design_ofd(40, 2e-4, 0.04)  # also imports cvxpy before the timed designs
    results["one_braked_wheel"] = bench_update(base, design.taps, args.repeats)
    two = base.model_copy(
        update={
            "braking": BrakingConfig(
                braked_wheels=["fl", "fr"], brake_share={"fl": 0.5, "fr": 0.5}
            ),
            "velocity": VelocityConfig(reference_wheels=["rl", "rr"]),
        }
    )
    results["two_braked_wheels"] = bench_update(two, design.taps, args.repeats)
    four = base.model_copy(update={
        "braking": BrakingConfig(braked_wheels=["fl", "fr", "rl", "rr"],
                                 brake_share={"fl": 0.35, "fr": 0.35, "rl": 0.15, "rr": 0.15}),
        "velocity": VelocityConfig(reference_wheels=[]),
    })
    results["four_wheels_observer"] = bench_observer(four, design.taps, args.repeats)
    results["matrix"] = bench_matrix(design.taps, args.repeats)
    if not args.no_design:
        design_times = [design_ofd(100, 2e-4, 0.04).solve_time_s for _ in range(args.repeats)]
        wall = []
        for _ in range(3):
            start = time.perf_counter()
            design_ofd(100, 2e-4, 0.04)
            wall.append(time.perf_counter() - start)
        results["design_100_taps"] = {
            "solve_median_s": statistics.median(design_times),
            "call_median_s": statistics.median(wall),
        }
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    for name in ("one_braked_wheel", "two_braked_wheels"):
        r = results[name]
        assert isinstance(r, dict)
        print(
            f"{name:18s}: {r['update_us']:6.2f} us/sample median "
            f"({r['samples_per_s']:,.0f} samples/s; {r['samples']} samples); floors: bare loop "
            f"{r['loop_floor_us']:.2f} us, 40-tap FIR alone {r['fir_only_us']:.2f} us "
            f"(ratio {r['ratio_to_fir']:.1f}x)"
        )
    r = results["four_wheels_observer"]
    assert isinstance(r, dict)
    print(f"four_wheels_observer: {r['update_us']:6.2f} us/sample median (observer + estimator, "
          f"{r['samples']} samples)")
    m = results["matrix"]
    assert isinstance(m, dict)
    print(f"matrix (interleaved; 40-tap FIR alone {m['fir_only']['us']:.2f} us/sample):")
    for name, row in m.items():
        if name != "fir_only":
            print(f"  {name:22s}: {row['us']:6.2f} us/sample median "
                  f"({row['ratio_to_fir']:.1f}x the FIR)")
    if args.no_design:
        return 0
    d = results["design_100_taps"]
    assert isinstance(d, dict)
    print(
        f"design 100 taps    : solve {d['solve_median_s'] * 1e3:.1f} ms median, whole call "
        f"{d['call_median_s'] * 1e3:.1f} ms median (cvxpy imported)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
