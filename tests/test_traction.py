"""Verdicts while driving (service/core/traction.py): the bridge of the brake before an
acceleration, and the band around the braking reference that decides what calibrates. The
acceleration begins while the observer's speed still carries the brake's error and is
corrected (a step) at the first trusted measurement: its points are formed again with the
corrected speed, slips and µ, as a brake's slips are."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from conftest import taps_for
from service.config import (
    BrakingConfig,
    EstimatorConfig,
    TractionConfig,
    VehicleConfig,
    VelocityConfig,
)
from service.core.estimator import FrictionEstimator, VehicleRecord
from service.core.fir import StreamingFIR
from service.core.ground_speed import SpeedBridge
from service.core.road_force import RoadForce
from service.core.slip import slip_against, wheel_slip

K_TRUE = 30.0
T_FROM, T_TO = 0.5, 3.6
"""The brake's stretch the observer bridged: the acceleration (from 3.0 s) begins inside it."""


def _config(**traction: object) -> EstimatorConfig:
    return EstimatorConfig(
        vehicle=VehicleConfig(drive="front"),
        braking=BrakingConfig(braked_wheels=["rl"], brake_share={"rl": 1.0}),
        velocity=VelocityConfig(reference_wheels=[]),
        traction=TractionConfig(enabled=True, **traction),
    )


def _acceleration(cfg: EstimatorConfig, k_true: float = K_TRUE
                  ) -> Iterator[tuple[float, tuple[float, ...], float]]:
    """(t, wheels, true speed): cruise, then the driven front wheels ramp the acceleration to
    1.2 m/s² over 2 s, hold 1 s and ramp back; slip s = µ/k on each, µ = (F/2)/N (the
    quasi-static load the estimator assumes)."""
    veh = cfg.vehicle
    dt = cfg.sampling.period_s
    force = RoadForce(veh)
    h_over_l = veh.cg_height_m / veh.wheelbase_m
    v = 20.0
    for i in range(round(9.0 / dt)):
        t = i * dt
        tau = t - 3.0
        a = 0.0
        if 0.0 <= tau < 2.0:
            a = 1.2 * tau / 2.0
        elif 2.0 <= tau < 3.0:
            a = 1.2
        elif 3.0 <= tau < 5.0:
            a = 1.2 * (5.0 - tau) / 2.0
        f = force(a, v) if a > 0.0 else 0.0
        loads = (veh.static_load_n.fl - f * h_over_l / 2, veh.static_load_n.fr - f * h_over_l / 2)
        front = tuple(v / (1.0 - (f / 2 / n) / k_true) for n in loads)
        yield t, (front[0], front[1], v, v), v
        v += (a - (veh.drag_coefficient_kg_per_m * v * v + veh.rolling_resistance_n)
              / veh.mass_kg * (a > 0.0)) * dt


def _k_of_the_acceleration(error_mps: float, bridge: bool,
                           cfg: EstimatorConfig | None = None) -> tuple[float, FrictionEstimator]:
    cfg = cfg or _config()
    est = FrictionEstimator(cfg, taps_for(cfg))
    records: list[VehicleRecord] = []
    est.on_vehicle.add(records.append)
    b = SpeedBridge(T_FROM, T_TO, error_mps, 0.004)
    if bridge:
        est.speed_bridge = b
    for t, w, v in _acceleration(cfg):
        est.update(t, w, v + b.running_error_at(t), False, t, 0.02)
    [rec] = [r for r in records if r.estimate.phase == "traction"]
    ks = [r.k_cut.k for r in rec.wheels if r.k_cut is not None and r.k_cut.k is not None]
    assert len(ks) == 2
    assert est.traction is not None and est.traction.bridged == int(bridge)
    return sum(ks) / len(ks), est


def test_a_bridged_acceleration_gives_the_slope_of_the_true_speed() -> None:
    true_k = _k_of_the_acceleration(0.0, bridge=False)[0]
    assert true_k == pytest.approx(K_TRUE, rel=0.1)  # the synthetic drive is what it says
    drifted = _k_of_the_acceleration(-0.1, bridge=False)[0]
    bridged = _k_of_the_acceleration(-0.1, bridge=True)[0]
    assert abs(drifted / true_k - 1.0) > 0.1  # the error and its correction tilt the line
    assert bridged == pytest.approx(true_k, rel=0.025)
    # the other sign: a speed carried too high (less slip read, then a step down)
    assert _k_of_the_acceleration(0.1, bridge=True)[0] == pytest.approx(true_k, rel=0.025)


def test_no_error_no_change() -> None:
    assert _k_of_the_acceleration(0.0, bridge=True)[0] == pytest.approx(
        _k_of_the_acceleration(0.0, bridge=False)[0], rel=1e-12)


@pytest.mark.parametrize(("band", "calibrates"), [
    ((0.8, 1.6), True),    # k ≈ 28 against the braking factory k* 30: a dry road's
    ((1.2, 1.6), False),   # below the band: what a soapy acceleration looks like
    ((0.5, 0.8), False),   # above it: a wild fit
])
def test_only_an_acceleration_within_the_band_around_the_braking_reference_calibrates(
        band: tuple[float, float], calibrates: bool) -> None:
    k, est = _k_of_the_acceleration(0.0, bridge=False, cfg=_config(calibration_band=band))
    assert est.traction is not None
    k_brake = est.reference.k_star
    assert (band[0] * k_brake <= k <= band[1] * k_brake) is calibrates
    assert est.traction.reference.reference.n_maneuvers == int(calibrates)


def test_the_window_after_a_high_brake_is_optional() -> None:
    # With a window and no HIGH brake before it, the same acceleration does not calibrate.
    _, est = _k_of_the_acceleration(0.0, bridge=False, cfg=_config(calibration_window_s=120.0))
    assert est.traction is not None and est.traction.reference.reference.n_maneuvers == 0


@pytest.mark.parametrize("band", [(1.0, 1.0), (1.6, 0.95)])
def test_a_band_must_be_low_then_high(band: tuple[float, float]) -> None:
    with pytest.raises(ValueError, match="calibration_band"):
        TractionConfig(calibration_band=band)


def test_running_error_steps_to_zero_at_the_first_trusted_measurement() -> None:
    b = SpeedBridge(1.0, 3.0, -0.2, 0.01)
    assert b.running_error_at(0.5) == 0.0
    assert b.running_error_at(2.0) == pytest.approx(-0.1)
    assert b.running_error_at(3.0) == 0.0 and b.running_error_at(9.0) == 0.0
    assert b.error_at(9.0) == -0.2  # the smoothed view: the speed carried was off by this


@pytest.mark.parametrize("slip", [-0.3, -0.02, 0.0, 0.02, 0.3])
def test_slip_against_recovers_the_wheel_speed(slip: float) -> None:
    v = 20.0
    wheel = (1.0 + slip) * v if slip <= 0.0 else v / (1.0 - slip)
    assert wheel_slip(wheel, v, 3.0) == pytest.approx(slip, abs=1e-12)
    assert slip_against(slip, v, 19.5, 3.0) == pytest.approx(wheel_slip(wheel, 19.5, 3.0))


def test_fir_taps_are_given_newest_first() -> None:
    fir = StreamingFIR([0.5, -0.5], lag_samples=0.5)
    assert fir.taps == (0.5, -0.5)
    fir.push(1.0)
    assert fir.push(3.0) == pytest.approx(0.5 * 3.0 - 0.5 * 1.0)


def _verdict_of(k_true: float, brakes_proven: bool, traction_k_star: float | None = None
                ) -> VehicleRecord:
    """The traction record of one acceleration on a tyre of slope ``k_true``; the braking
    reference at 30 (proven by a hard brake, or the factory's), and the traction reference
    calibrated at ``traction_k_star`` by three accelerations (``None``: not calibrated)."""
    cfg = _config()
    est = FrictionEstimator(cfg, taps_for(cfg))
    assert est.traction is not None
    if brakes_proven:
        est.reference.add(30.0, 0, certain=True)
    if traction_k_star is not None:
        for i in range(3):
            est.traction.reference.add(traction_k_star, i)
    records: list[VehicleRecord] = []
    est.on_vehicle.add(records.append)
    for t, w, v in _acceleration(cfg, k_true):
        est.update(t, w, v, False, t, 0.02)
    [rec] = [r for r in records if r.estimate.phase == "traction"]
    return rec


@pytest.mark.parametrize(("k_true", "proven", "verdict", "withheld"), [
    (20.0, True, "reduced", None),      # 0.67 of the braking k*: below 0.85 × 0.95
    (26.0, True, "not_available", "traction reference not calibrated yet"),  # 0.87: not so
    (20.0, False, "reduced", None),     # the factory k* (30) stands in before any hard brake
    (26.0, False, "not_available", "traction reference not calibrated yet"),
])
def test_the_braking_reference_stands_in_until_the_traction_one_calibrates(
        k_true: float, proven: bool, verdict: str, withheld: str | None) -> None:
    est = _verdict_of(k_true, proven).estimate
    assert est.friction_class.name.lower() == verdict and est.withheld == withheld
    assert est.k is not None and est.ratio is not None
    # The ratio is against the reference that stood in, and says so.
    assert est.k_star == pytest.approx(0.95 * 30.0)
    assert est.ratio == pytest.approx(est.k / est.k_star)
    if verdict == "reduced":
        assert est.basis == "traction_provisional"


@pytest.mark.parametrize(("k_true", "verdict"), [
    (25.0, "reduced"),        # 0.63 of k*_traction 40 and below the braking k* 30
    (32.0, "not_available"),  # 0.80 of k*_traction, but above the braking k*: not confirmed
    (38.0, "not_available"),  # 0.95: no verdict
])
def test_a_traction_reduced_needs_a_slope_below_the_braking_reference_too(
        k_true: float, verdict: str) -> None:
    rec = _verdict_of(k_true, True, traction_k_star=40.0)
    est = rec.estimate
    assert est.k_star == pytest.approx(40.0) and est.ratio is not None
    assert est.friction_class.name.lower() == verdict
    if verdict == "reduced":
        assert est.basis == "traction_ratio"
    elif est.ratio <= 0.85:
        assert est.withheld is not None and "not below the braking one" in est.withheld
        assert not rec.calibration_admitted  # a fit below the REDUCED line never calibrates
