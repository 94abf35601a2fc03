"""The ground-speed observer (service.core.ground_speed) on signals with a known answer, its
wheel-trust rule, and the production car end to end through the one frame path."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from service.config import EstimatorConfig
from service.core.ground_speed import (
    G,
    GroundSpeedObserver,
    GroundSpeedSource,
    ObserverSettings,
    SourceSettings,
    make_ground_speed_source,
)

REPO = Path(__file__).resolve().parents[1]
NO_LAG = ObserverSettings(accel_latency_s=0.0)
"""The test signals' accelerometer has no lag."""


def run_brake(settings: ObserverSettings, *, bias: float, decel: float, lag_s: float = 0.0,
              kappa: float = 0.0, cruise_s: float = 20.0, brake_s: float = 3.0,
              seed: int = 1) -> tuple[GroundSpeedObserver, list[tuple[float, float, float, float]]]:
    """Cruise at 25 m/s with trusted wheel speeds (noise 0.03 m/s), then brake at ``decel``
    with no measurement: (observer, [(t, true v, estimated v, its σ)] during the brake)."""
    rng = np.random.default_rng(seed)
    obs = GroundSpeedObserver(settings)
    dt = 0.01
    v = 25.0
    a_hist: list[float] = []
    out = []
    n_cruise = round(cruise_s / dt)
    for i in range(n_cruise + round(brake_s / dt)):
        t = i * dt
        a = 0.0 if i < n_cruise else -decel
        a_hist.append(a)
        j = max(0, len(a_hist) - 1 - round(lag_s / dt))  # a lagging sensor
        a_seen = a_hist[j]
        reading = (1.0 + G * kappa) * a_seen + bias + 0.03 * rng.standard_normal()
        obs.on_accel(t, reading)
        if i < n_cruise:
            obs.measure(t, v + 0.03 * rng.standard_normal(), 0.03)
        else:
            obs.advance(t)
            est = obs.estimate(t)
            assert est is not None
            out.append((t, v, est.v_mps, est.sigma_mps))
        v += a * dt
    return obs, out


def test_offset_is_learned_between_brakes_and_carries_the_speed_through_one() -> None:
    obs, out = run_brake(NO_LAG, bias=0.15, decel=4.0)
    est = obs.estimate(out[-1][0])
    assert est is not None
    assert est.bias_mps2 == pytest.approx(0.15, abs=0.01)
    worst = max(abs(vt - ve) for _, vt, ve, _ in out)
    assert worst < 0.05  # 3 s of a 0.4 g brake on the accelerometer alone


def test_an_unlearned_offset_is_a_speed_error_that_grows_with_time() -> None:
    # No cruise: the offset was never observed, so 0.15 m/s² accumulates unchecked.
    obs, out = run_brake(NO_LAG, bias=0.15, decel=4.0, cruise_s=0.01)
    assert abs(out[-1][1] - out[-1][2]) > 0.3
    assert not obs.bias_learned


def test_accelerometer_lag_is_compensated() -> None:
    lag = 0.03
    _, lagged = run_brake(ObserverSettings(accel_latency_s=0.0), bias=0.0, decel=4.0,
                          lag_s=lag)
    _, fixed = run_brake(ObserverSettings(accel_latency_s=lag), bias=0.0, decel=4.0, lag_s=lag)
    # Uncompensated, the speed is a·lag (0.12 m/s) high through the brake.
    assert lagged[-1][2] - lagged[-1][1] == pytest.approx(4.0 * lag, abs=0.03)
    assert abs(fixed[-1][2] - fixed[-1][1]) < 0.03


def test_pitch_scale_is_removed_and_its_uncertainty_reported() -> None:
    kappa = math.radians(1.0) / G  # 1°/g
    raw, raw_out = run_brake(NO_LAG, bias=0.0, decel=4.0, kappa=kappa)
    fixed, fixed_out = run_brake(
        ObserverSettings(accel_latency_s=0.0, pitch_gradient_rad_per_mps2=kappa), bias=0.0,
        decel=4.0, kappa=kappa)
    raw_err = raw_out[-1][2] - raw_out[-1][1]
    assert raw_err < -0.15  # the tilted sensor over-reads the deceleration by 1.7 %
    assert abs(fixed_out[-1][2] - fixed_out[-1][1]) < 0.03
    est_raw = raw.estimate(raw_out[-1][0])
    est_fixed = fixed.estimate(fixed_out[-1][0])
    assert est_raw is not None and est_fixed is not None
    assert est_fixed.sigma_mps > est_raw.sigma_mps  # 30 % of the pitch model is unknown


def test_uncertainty_grows_without_measurements_and_shrinks_with_them() -> None:
    obs, out = run_brake(NO_LAG, bias=0.0, decel=2.0)
    last = obs.estimate(out[-1][0])
    assert last is not None
    assert out[-1][3] > 2 * out[0][3]
    t = out[-1][0] + 0.01
    for i in range(100):
        obs.on_accel(t + 0.01 * i, 0.0)
        obs.measure(t + 0.01 * i, out[-1][1], 0.03)
    again = obs.estimate(t + 1.0)
    assert again is not None and again.sigma_mps < last.sigma_mps


def test_a_slipping_wheel_is_rejected_by_the_gate() -> None:
    obs, out = run_brake(NO_LAG, bias=0.0, decel=0.0, brake_s=0.1)
    t, v, _, _ = out[-1]
    assert not obs.measure(t + 0.01, v + 2.0, 0.03)  # 2 m/s off: a spinning wheel
    assert obs.rejected == 1
    assert obs.measure(t + 0.02, v, 0.03)


def test_time_going_backwards_restarts() -> None:
    obs, out = run_brake(NO_LAG, bias=0.1, decel=1.0, brake_s=0.2)
    obs.on_accel(out[0][0] - 100.0, 0.0)
    assert not obs.started and obs.estimate(0.0) is None


def _source() -> GroundSpeedSource:
    return GroundSpeedSource(NO_LAG, SourceSettings(braked=(0, 1, 2, 3),
                                                                driven=(0, 1)))


def test_braked_wheels_are_not_trusted_while_the_brake_is_on() -> None:
    src = _source()
    t = 0.0
    for i in range(200):  # cruise: rear wheels say 20 m/s
        t = 0.01 * i
        src.on_accel(t, 0.0)
        est = src.on_wheels(t, (20.1, 20.1, 20.0, 20.0), braking=False, driving=True)
    assert est is not None and est.trusted and est.v_mps == pytest.approx(20.0, abs=0.01)
    # Braking: the wheels read 1 m/s slow (slip); the observer keeps the integrated 20 m/s.
    for i in range(1, 50):
        t2 = t + 0.01 * i
        src.on_accel(t2, 0.0)
        est = src.on_wheels(t2, (19.0, 19.0, 19.0, 19.0), braking=True, driving=False)
        assert est is not None and not est.trusted
    assert est is not None and est.v_mps == pytest.approx(20.0, abs=0.02)


def test_driven_wheels_are_not_used_while_an_undriven_one_is() -> None:
    src = _source()
    for i in range(200):
        t = 0.01 * i
        src.on_accel(t, 0.0)
        est = src.on_wheels(t, (21.0, 21.0, 20.0, 20.0), braking=False, driving=None)
    assert est is not None and est.v_mps == pytest.approx(20.0, abs=0.01)


def test_without_a_brake_signal_a_deceleration_is_braking() -> None:
    src = _source()
    t = 0.0
    for i in range(300):
        t = 0.01 * i
        src.on_accel(t, 0.0)
        src.on_wheels(t, (20.0, 20.0, 20.0, 20.0), braking=None, driving=None)
    v = 20.0
    for i in range(1, 100):
        t2 = t + 0.01 * i
        v -= 3.0 * 0.01
        src.on_accel(t2, -3.0)
        est = src.on_wheels(t2, (v - 0.5,) * 4, braking=None, driving=None)
    assert est is not None and not est.trusted
    assert est.v_mps == pytest.approx(v, abs=0.05)


def test_the_configuration_reaches_the_observer() -> None:
    cfg = EstimatorConfig.model_validate({
        "vehicle": {"drive": "rear", "pitch_gradient_deg_per_g": 2.0},
        "velocity": {"reference_wheels": []},
        "braking": {"braked_wheels": ["fl", "fr", "rl", "rr"],
                    "brake_share": {"fl": 0.35, "fr": 0.35, "rl": 0.15, "rr": 0.15}},
        "ground_speed": {"accel_latency_s": 0.04},
    })
    src = make_ground_speed_source(cfg)
    assert src.settings.driven == (2, 3)
    assert src.settings.braked == (0, 1, 2, 3)
    assert src.observer.settings.accel_latency_s == 0.04
    assert src.observer.settings.pitch_gradient_rad_per_mps2 == pytest.approx(
        math.radians(2.0) / G)
