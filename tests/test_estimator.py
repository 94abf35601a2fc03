"""The whole per-sample pipeline on hand-checkable synthetic brakes (tests/synthetic.py)."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import taps_for
from service.config import (
    BrakingConfig,
    CalibrationConfig,
    ClassifierConfig,
    DifferentiatorConfig,
    EstimatorConfig,
    NormalForceConfig,
    VelocityConfig,
)
from service.core.classifier import FrictionClass
from service.core.estimator import FrictionEstimator
from synthetic import crescendo


def run(est: FrictionEstimator, samples, velocity=None):  # type: ignore[no-untyped-def]
    events = []
    for t, w in samples:
        out = est.update(t, w, velocity)
        if out:
            events.extend(out)
    return events


def make(cfg: EstimatorConfig) -> FrictionEstimator:
    return FrictionEstimator(cfg, taps_for(cfg))


@pytest.mark.parametrize("k_true", [20.0, 30.0, 45.0])
def test_recovers_slip_slope_of_a_noise_free_brake(k_true: float) -> None:
    cfg = EstimatorConfig()
    est = make(cfg)
    events = run(est, crescendo(cfg, k=k_true, peak_demand=0.5))
    assert len(events) == 1
    (e,) = events
    assert e.k is not None
    # Only the differentiator's residual error on a ramp-then-corner signal remains.
    assert e.k == pytest.approx(k_true, rel=0.02)
    assert e.demand == pytest.approx(0.5, abs=0.03)
    expected = FrictionClass.HIGH if k_true / 30.0 > 0.94 else FrictionClass.REDUCED
    assert e.friction_class is expected


@pytest.mark.parametrize("delay", [1, 3, 8])
def test_time_alignment_holds_for_every_delay(delay: int) -> None:
    # Slip and velocity are delayed to n - d + 1/2 to meet the OFD's estimate; a mismatch would
    # bias k by the slip's change over the misalignment.
    cfg = EstimatorConfig(differentiator=DifferentiatorConfig(delay_samples=delay))
    events = run(make(cfg), crescendo(cfg, k=30.0, peak_demand=0.5))
    assert len(events) == 1 and events[0].k == pytest.approx(30.0, rel=0.02)


def test_noisy_wheel_speeds_still_separate_surfaces() -> None:
    cfg = EstimatorConfig()
    est = make(cfg)
    dry = run(est, crescendo(cfg, k=30.0, peak_demand=0.5, noise_mps=0.003, seed=1))
    slippery = run(
        est, crescendo(cfg, k=20.0, peak_demand=0.5, noise_mps=0.003, seed=2, t0=100.0)
    )
    assert [e.friction_class for e in dry] == [FrictionClass.HIGH]
    assert [e.friction_class for e in slippery] == [FrictionClass.REDUCED]


def test_gap_in_timestamps_restarts_filters_and_drops_the_maneuver() -> None:
    cfg = EstimatorConfig()
    est = make(cfg)
    samples = list(crescendo(cfg, k=30.0, peak_demand=0.5))
    mid = len(samples) // 2  # inside the brake
    shifted = samples[:mid] + [(t + 1.0, w) for t, w in samples[mid:]]
    events = run(est, shifted)
    assert est.restarts.get("gap") == 1
    # The maneuver in progress was dropped; whatever follows the gap is a fresh, partial one.
    assert all(e.t_start > samples[mid][0] for e in events)


def test_backwards_and_duplicate_timestamps_never_raise() -> None:
    cfg = EstimatorConfig()
    est = make(cfg)
    samples = list(crescendo(cfg, k=30.0, peak_demand=0.5))
    seq = [*samples[:300], samples[299], samples[250], *samples[300:]]
    run(est, seq)
    assert est.restarts.get("backwards") == 1
    assert est.resampling.get("duplicate") == 1
    assert est.restarts.get("gap") == 1  # 250 -> 300 is a 0.5 s step


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1.0, 1e6])
def test_bad_wheel_speed_restarts_instead_of_propagating(bad: float) -> None:
    cfg = EstimatorConfig()
    est = make(cfg)
    samples = list(crescendo(cfg, k=30.0, peak_demand=0.5))
    t, w = samples[100]
    samples[100] = (t, (bad, w[1], w[2], w[3]))
    samples[101] = (samples[101][0], (w[0], w[1], bad, w[3]))  # a reference wheel too
    run(est, samples)
    assert est.restarts.get("bad_wheel_speed", 0) + est.restarts.get("bad_velocity", 0) == 2
    v = est.verdict()
    assert all(math.isfinite(x) for x in (v.k_star, v.demand, v.mu_lower_bound))


def test_self_calibration_follows_a_softer_tyre_and_ignores_slippery_roads() -> None:
    cfg = EstimatorConfig(calibration=CalibrationConfig(mu_cal=0.6, buffer_maneuvers=3))
    est = make(cfg)
    t0 = 0.0
    # Slippery-road brakes (k=18) never reach µcal: they must not enter the buffer.
    for i in range(3):
        run(est, crescendo(cfg, k=18.0, peak_demand=0.5, t0=t0, seed=i))
        t0 += 100.0
    assert est.reference.reference.source == "factory"
    assert est.verdict().friction_class is FrictionClass.REDUCED
    # A tyre whose dry slope dropped to 22 proves the road by reaching |µ| ≥ 0.6.
    for i in range(3):
        run(est, crescendo(cfg, k=22.0, peak_demand=0.68, t0=t0, seed=10 + i))
        t0 += 100.0
    ref = est.reference.reference
    assert ref.source == "adaptive"
    assert ref.k_star == pytest.approx(22.0, rel=0.03)
    # Ordinary brakes on that dry road are now HIGH, relative to the adapted k*.
    events = run(est, crescendo(cfg, k=22.0, peak_demand=0.45, t0=t0, seed=99))
    assert [e.friction_class for e in events] == [FrictionClass.HIGH]
    assert events[0].basis == "ratio"


def test_demand_beyond_high_bound_proves_high_by_itself() -> None:
    cfg = EstimatorConfig()
    events = run(make(cfg), crescendo(cfg, k=15.0, peak_demand=0.8))
    assert [(e.friction_class, e.basis) for e in events] == [(FrictionClass.HIGH, "demand")]


def test_estimate_ages_out_to_not_available() -> None:
    cfg = EstimatorConfig(classifier=ClassifierConfig(max_age_s=30.0))
    est = make(cfg)
    (e,) = run(est, crescendo(cfg, k=30.0, peak_demand=0.5))
    assert est.verdict(e.t_end + 29.0).friction_class is FrictionClass.HIGH
    late = est.verdict(e.t_end + 31.0)
    assert late.friction_class is FrictionClass.NOT_AVAILABLE
    assert late.estimate is None and late.age_s is None and late.mu_lower_bound == 0.0


def test_no_data_gives_not_available() -> None:
    est = make(EstimatorConfig())
    v = est.verdict()
    assert v.friction_class is FrictionClass.NOT_AVAILABLE and not v.inputs_ok
    assert v.k_star == 30.0 and v.k_star_source == "factory"


def test_calibration_round_trips_through_payload() -> None:
    cfg = EstimatorConfig()
    a = make(cfg)
    run(a, crescendo(cfg, k=24.0, peak_demand=0.7))
    payload = a.calibration_payload()
    b = make(cfg)
    assert b.restore_calibration(payload) == []
    assert b.reference.reference == a.reference.reference
    assert b.light_reference.reference == a.light_reference.reference
    # A payload without a format is format 1 (per-wheel point buffers): migrated.
    assert b.restore_calibration({}) == [
        "calibration state of format 1 held no usable maneuver; starting from the factory k*"
    ]
    warnings = b.restore_calibration({"fl": {"maneuvers": [[["x", 0.0]]]}})
    assert any("malformed" in w for w in warnings)
    assert b.restore_calibration({"calibration_format": 99}) == [
        "calibration format 99 is not 2; starting from the factory k*"
    ]


def test_same_samples_same_events() -> None:
    cfg = EstimatorConfig()
    samples = list(crescendo(cfg, k=25.0, peak_demand=0.55, noise_mps=0.004, seed=7))
    assert run(make(cfg), samples) == run(make(cfg), samples)


def test_four_wheel_braking_with_separate_velocity_and_pitch_model() -> None:
    cfg = EstimatorConfig(
        braking=BrakingConfig(
            braked_wheels=["fl", "fr", "rl", "rr"],
            brake_share={"fl": 0.35, "fr": 0.35, "rl": 0.15, "rr": 0.15},
        ),
        velocity=VelocityConfig(reference_wheels=[]),
        normal_force=NormalForceConfig(model="pitch"),
    )
    est = make(cfg)
    # Feed a coast at constant speed: no maneuver, nothing raised, velocity input required.
    for i in range(200):
        assert est.update(i * 0.01, (20.0, 20.0, 20.0, 20.0), 20.0) is None
    assert est.verdict().inputs_ok
    est.update(2.0, (20.0, 20.0, 20.0, 20.0), None)
    assert est.restarts.get("missing_velocity") == 1


def test_taps_length_must_match_config() -> None:
    with pytest.raises(ValueError, match="expected 40 taps"):
        FrictionEstimator(EstimatorConfig(), (1.0, -1.0, 0.0))


_speeds = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.floats(0.0, 60.0)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-1e3, 1e3) | st.just(math.nan),
            st.tuples(_speeds, _speeds, _speeds, _speeds),
        ),
        min_size=1,
        max_size=120,
    )
)
def test_arbitrary_samples_never_raise_and_verdict_stays_finite(samples) -> None:  # type: ignore[no-untyped-def]
    cfg = EstimatorConfig()
    est = make(cfg)
    # Prefix a valid warm-up so the arbitrary part also reaches the warmed-up code path.
    warm = [(-2000.0 + i * 0.01, (20.0, 20.0, 20.0, 20.0)) for i in range(60)]
    for t, w in warm + [(t - 900.0, w) for t, w in samples]:
        est.update(t, w)
    v = est.verdict()
    assert v.friction_class in FrictionClass
    for x in (v.k_star, v.demand, v.mu_lower_bound, v.calibration_fill):
        assert math.isfinite(x)


def test_one_corrupt_sample_while_cruising_proves_nothing() -> None:
    cfg = EstimatorConfig()
    est = make(cfg)
    cruise = [(i * 0.01, (20.0, 20.0, 20.0, 20.0)) for i in range(300)]
    cruise[150] = (cruise[150][0], (20.0, 20.0, 15.0, 15.0))  # reference wheels glitch
    cruise[220] = (cruise[220][0], (40.0, 40.0, 40.0, 40.0))  # all wheels glitch
    events = run(est, cruise)
    assert events == []
    assert est.verdict().friction_class is FrictionClass.NOT_AVAILABLE
    assert est.restarts.get("implausible_velocity_step", 0) >= 2


def test_dropped_frames_are_interpolated_not_misscaled() -> None:
    cfg = EstimatorConfig()
    full = list(crescendo(cfg, k=30.0, peak_demand=0.5))
    dropped = [s for i, s in enumerate(full) if i % 5 != 4]  # every 5th frame lost
    (ref,) = run(make(cfg), full)
    est = make(cfg)
    (e,) = run(est, dropped)
    assert est.resampling.get("interpolated", 0) > 100
    assert e.demand == pytest.approx(ref.demand, abs=0.01)
    assert e.k == pytest.approx(30.0, rel=0.03)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_noise_at_the_configured_level_does_not_fake_instability(seed: int) -> None:
    # σ = 0.2 m/s per wheel sample is the thesis's measured σ² = 0.04 (section 4.7).
    cfg = EstimatorConfig()
    events = run(make(cfg), crescendo(cfg, k=30.0, peak_demand=0.5, noise_mps=0.2, seed=seed))
    assert all(e.basis != "limit" for e in events)


@pytest.mark.parametrize("pattern", ["uniform_jitter", "bursts"])
def test_frame_timing_jitter_is_resampled_not_misscaled(pattern: str) -> None:
    # Real buses deliver wheel-speed frames with jitter (the RAV4's 12 ms frames arrive from
    # 5 to 20 ms apart). Samples taken at jittered instants must give the same k and demand
    # as uniform ones: the estimator resamples onto its uniform grid.
    import random

    cfg = EstimatorConfig()
    full = list(crescendo(cfg, k=30.0, peak_demand=0.5))
    (ref,) = run(make(cfg), full)
    period = cfg.sampling.period_s
    rng = random.Random(7)
    jittered = []
    for i in range(1, len(full) - 1):
        # "bursts": pairs of frames 2 ms apart, then a long gap
        burst = -0.4 if i % 2 else 0.4
        offset = rng.uniform(-0.45, 0.45) if pattern == "uniform_jitter" else burst
        j = i + offset
        lo = math.floor(j)
        frac = j - lo
        (t0, w0), (t1, w1) = full[lo], full[lo + 1]
        jittered.append((t0 + frac * (t1 - t0),
                         tuple(a + frac * (b - a) for a, b in zip(w0, w1, strict=True))))
    assert min(b[0] - a[0] for a, b in itertools.pairwise(jittered)) < 0.5 * period
    est = make(cfg)
    (e,) = run(est, jittered)
    assert "implausible_velocity_step" not in est.restarts
    assert e.k == pytest.approx(ref.k, rel=0.02)
    assert e.demand == pytest.approx(ref.demand, abs=0.01)


def test_abs_activity_marks_the_maneuver_unstable_and_keeps_it_out_of_calibration() -> None:
    # A brake that reached 0.65 would prove a high-friction road (µcal 0.6) and calibrate k*;
    # with ABS modulating it is at the friction limit instead: unstable, never calibrating.
    from service.core.estimator import VehicleRecord

    cfg = EstimatorConfig()
    samples = list(crescendo(cfg, k=30.0, peak_demand=0.65))
    for abs_from in (None, 3.8):  # ABS from 90 % of the 2 s ramp (2 s coast first)
        est = make(cfg)
        records: list[VehicleRecord] = []
        est.on_vehicle.add(records.append)
        for t, w in samples:
            est.update(t, w, None, abs_from is not None and t >= abs_from)
        (rec,) = records
        if abs_from is None:
            assert rec.calibration_admitted and not rec.estimate.unstable_wheels
        else:
            assert rec.estimate.unstable_wheels == ("fl",) and not rec.calibration_admitted
            assert rec.estimate.basis == "limit"
            assert est.verdict().calibration_fill == 0.0


def test_an_implausibly_steep_fit_is_never_trusted() -> None:
    from service.core.regression import fit_slip_line
    from service.core.rls import MAX_PLAUSIBLE_K

    # slip barely moves while µ spans 0.3: k ≈ 3000, a fit from no slip signal
    points = [(-0.01 * i, -0.0001 * i / 30.0 - 0.001) for i in range(1, 31)]
    fit = fit_slip_line(points, 10, 0.1)
    assert fit.k is not None and fit.k > MAX_PLAUSIBLE_K and not fit.trusted


def test_lag_samples_is_the_differentiators_group_delay() -> None:
    """What the reproduction page reports as the alignment: the FIR's true group delay
    (−½·Σ i²·wᵢ, about 17 samples for the default design), not its nominal ½ sample."""
    from service.core.fir import fir_lag

    cfg = EstimatorConfig()
    taps = taps_for(cfg)
    est = FrictionEstimator(cfg, taps)
    assert est.lag_samples == pytest.approx(fir_lag(taps), abs=1e-12)
    assert 10.0 < est.lag_samples < 25.0
