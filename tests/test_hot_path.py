"""The per-sample fast paths give exactly what the plain rules give (the observer's trust
table here; the estimator's skipped idle trackers and written-out slip at the end).

The ground-speed source decides which wheels to trust from a table built once from the rule
(:meth:`GroundSpeedSource._trusted_wheels`); here the rule as first written (list comprehensions
per sample, means of the filtered wheels) runs beside it on a drive with every case in it:
missing wheel values, brake and drive signals on, off and absent, time going backwards, and the
estimates must agree to the last bit. The benchmark's matrix must run (no time is asserted).
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from benchmark_module import load_benchmark

from conftest import taps_for
from service.config import BrakingConfig, EstimatorConfig, VehicleConfig, VelocityConfig
from service.core.estimator import FrictionEstimator, SampleTrace
from service.core.ground_speed import (
    AXLE_AGREEMENT,
    BRAKE_RELEASE_HOLD_S,
    GroundSpeedEstimate,
    GroundSpeedSource,
    make_ground_speed_source,
)
from service.core.slip import wheel_slip
from synthetic import crescendo


class ReferenceSource:
    """The wheel-trust rule evaluated per sample, as it was written before the table, on a
    source's observer and settings (beside the class, not a subclass: the compiled build's
    classes cannot be subclassed here, and this way both builds run the same test)."""

    def __init__(self, source: GroundSpeedSource) -> None:
        self.source = source
        self.settings = source.settings
        self.observer = source.observer
        self._braked = source._braked
        self._driven = source._driven
        self._untrusted_until = -math.inf
        self.last: GroundSpeedEstimate | None = None

    def on_accel(self, t_s: float, accel_mps2: float) -> None:
        self.source.on_accel(t_s, accel_mps2)

    def on_wheels(self, t_s, wheels_mps, braking, driving):  # type: ignore[no-untyped-def]
        s, obs = self.settings, self.observer
        if obs.started:
            obs.advance(t_s)
        accel = obs.acceleration() if obs.started else math.nan
        known = accel == accel
        braking = (known and accel < -s.brake_decel_mps2) if braking is None else braking
        driving = (known and accel > s.drive_accel_mps2) if driving is None else driving
        if braking:
            self._untrusted_until = t_s + BRAKE_RELEASE_HOLD_S
        braked_now = t_s < self._untrusted_until
        usable = [i for i in range(4) if wheels_mps[i] == wheels_mps[i]
                  and not (braked_now and i in self._braked)]
        undriven = [i for i in usable if i not in self._driven]
        trusted = undriven if undriven or driving else usable
        used = False
        if trusted:
            z = _reference_axle_mean(wheels_mps, trusted)
            if z is not None:
                noise = obs.settings.wheel_noise_mps / math.sqrt(len(trusted))
                a = obs.acceleration()
                z = z if a != a else z + a * s.wheel_lag_s
                used = obs.measure(t_s, z, noise)
        est = obs.estimate(t_s, used)
        self.last = est
        return est


def _reference_axle_mean(wheels: tuple[float, ...], idx: list[int]) -> float | None:
    front = [wheels[i] for i in idx if i < 2]
    rear = [wheels[i] for i in idx if i >= 2]
    if front and rear:
        vf = sum(front) / len(front)
        vr = sum(rear) / len(rear)
        rel, absolute = AXLE_AGREEMENT
        if abs(vf - vr) > rel * max(vf, vr) + absolute:
            return None
    return sum(wheels[i] for i in idx) / len(idx)


def _bits(est: GroundSpeedEstimate | None) -> tuple[object, ...] | None:
    """The estimate with every float as its bit pattern (NaN equal to NaN)."""
    if est is None:
        return None
    return tuple(struct.pack("<d", x) if isinstance(x, float) else x for x in est)


def _config(braked: list[str], drive: str) -> EstimatorConfig:
    shares = {w: 1.0 / len(braked) for w in braked}
    return EstimatorConfig(
        vehicle=VehicleConfig(drive=drive),
        braking=BrakingConfig(braked_wheels=braked, brake_share=shares),
        velocity=VelocityConfig(reference_wheels=[]),
    )


@pytest.mark.parametrize(("braked", "drive"), [
    (["fl", "fr", "rl", "rr"], "front"),
    (["fl", "fr", "rl", "rr"], "all"),
    (["fl"], "rear"),
    (["fl", "fr"], "front"),
])
def test_trust_table_equals_the_rule_per_sample(braked: list[str], drive: str) -> None:
    cfg = _config(braked, drive)
    fast = make_ground_speed_source(cfg)
    ref = ReferenceSource(make_ground_speed_source(cfg))
    rng = np.random.default_rng(7)
    t = 0.0
    v = 20.0
    used = 0
    for n in range(6000):
        t += 0.01 if n % 997 else -0.5  # now and then time goes back: both restart
        a = float(rng.normal(0.0, 2.0)) if n % 400 < 300 else -6.0
        v = max(0.0, v + a * 0.01)
        if n % 3 == 0:
            for src in (fast, ref):
                src.on_accel(t, a + 0.1)
        wheels = [v + float(rng.normal(0.0, 0.03)) for _ in range(4)]
        if n % 50 < 10:  # one axle slipping: the axles disagree
            wheels[0] -= 1.5
            wheels[1] -= 1.5
        for i in range(4):
            if rng.random() < 0.05:
                wheels[i] = math.nan
        w = (wheels[0], wheels[1], wheels[2], wheels[3])
        braking = (None, True, False)[n // 200 % 3]
        driving = (None, False, True)[n // 130 % 3]
        got = fast.on_wheels(t, w, braking, driving)
        want = ref.on_wheels(t, w, braking, driving)
        assert _bits(got) == _bits(want), (n, got, want)
        used += bool(got is not None and got.trusted)
    assert used > 300  # measurements were taken, not only predictions
    assert fast.observer.rejected == ref.observer.rejected


def test_trusted_wheels_cases() -> None:
    """Four braked wheels, front drive: the hold leaves nothing; cruising, the rear axle."""
    src = make_ground_speed_source(_config(["fl", "fr", "rl", "rr"], "front"))
    assert src._trusted_wheels(0b1111, True, False) == ()
    assert src._trusted_wheels(0b1111, False, False) == (2, 3)
    assert src._trusted_wheels(0b1011, False, False) == (3,)
    assert src._trusted_wheels(0b0011, False, False) == (0, 1)
    assert src._trusted_wheels(0b0011, False, True) == ()


def test_benchmark_matrix_runs() -> None:
    """Every row of the matrix is there with a ratio to the FIR floor (times not asserted)."""
    bench = load_benchmark("bench_core")
    taps = tuple(np.full(40, 0.0).tolist())
    rows = bench.bench_matrix(taps, 1)
    assert set(rows) == {"fir_only"} | {f"{n}_braked_{o}" for n in (1, 2, 4)
                                        for o in ("observer", "no_observer")}
    assert all(r["ratio_to_fir"] > 0.0 for k, r in rows.items() if k != "fir_only")


@pytest.mark.parametrize("how", ["deepcopy", "pickle", "copy"])
def test_fir_copies_keep_filtering(how: str) -> None:
    """The FIR's windows are views of its buffer: a deep copy or a pickled one must give what
    the original gives from the same point on (copies of the views would never see a write,
    the finite difference's noise gain read 0 then), and a shallow copy shares the state."""
    import copy
    import pickle

    from service.core.fir import StreamingFIR

    rng = np.random.default_rng(3)
    fir = StreamingFIR([0.5, 0.25, -0.75, 1.0], lag_samples=1.5)
    for x in rng.normal(size=7):
        fir.push(float(x))
    twin = {"deepcopy": copy.deepcopy, "copy": copy.copy,
            "pickle": lambda f: pickle.loads(pickle.dumps(f))}[how](fir)
    assert twin.lag_samples == 1.5 and twin.length == 4
    if how == "copy":
        return
    for x in rng.normal(size=9):
        assert twin.push(float(x)) == fir.push(float(x))
    twin.reset()
    fir.reset()
    outs = [(twin.push(float(x)), fir.push(float(x))) for x in rng.normal(size=6)]
    assert all(a == b for a, b in outs) and outs[-1][0] is not None


def _drive(cfg: EstimatorConfig, seed: int) -> list[tuple[float, tuple[float, ...], float]]:
    """Four brakes (crescendos of different depths), with noise; the ground speed from the
    rear wheels, their mean every other brake."""
    out = []
    t0 = 0.0
    for i, demand in enumerate((0.3, 0.5, 0.7, 0.2)):
        samples = list(crescendo(cfg, k=28.0 + 3 * i, peak_demand=demand, t_coast=2.0,
                                 noise_mps=0.01, t0=t0, seed=seed + i))
        out += [(t, w, 0.5 * (w[2] + w[3]) if i % 2 else w[2]) for t, w in samples]
        t0 = samples[-1][0] + cfg.sampling.period_s
    return out


@pytest.mark.parametrize("braked", [["fl"], ["fl", "fr"], ["fl", "fr", "rl", "rr"]])
def test_idle_trackers_skipped_without_a_trace_change_nothing(braked: list[str]) -> None:
    """Without a trace the estimator neither forms the slip of an idle wheel nor calls its
    tracker while no brake starts; with a trace it does both (the reference path). Every
    maneuver and vehicle record must be the same, and each traced slip must be eq. 2.2
    (``wheel_slip``) of the traced wheel speed and ground speed, bit for bit."""
    shares = {w: 1.0 / len(braked) for w in braked}
    cfg = EstimatorConfig(braking=BrakingConfig(braked_wheels=braked, brake_share=shares),
                          velocity=VelocityConfig(reference_wheels=[]))
    runs = []
    traces: list[SampleTrace] = []
    for traced in (False, True):
        est = FrictionEstimator(cfg, taps_for(cfg))
        records: list[object] = []
        est.on_maneuver.add(records.append)
        est.on_vehicle.add(records.append)
        if traced:
            est.trace = traces.append
        for t, w, v in _drive(cfg, 7):
            est.update(t, w, v, False, t, 0.0)
        runs.append(repr(records))
    assert runs[0] == runs[1]
    assert runs[0].count("VehicleRecord") == 4
    checked = 0
    for tr in traces:
        for slip, wheel in zip(tr.slip, tr.wheel_mps, strict=True):
            assert slip == wheel_slip(wheel, tr.velocity_mps, cfg.slip.min_speed_mps)
            checked += 1
    assert checked == len(traces) * len(braked) > 1000
