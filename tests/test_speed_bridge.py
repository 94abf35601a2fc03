"""The bridge of a brake (service.core.ground_speed.SpeedBridge): the speed error the observer
carried through a brake, read when the wheels are trusted again, and the estimator's fit formed
again with the corrected speed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import taps_for
from service.config import BrakingConfig, EstimatorConfig, VelocityConfig
from service.core.estimator import BRIDGE_WAIT_S, FrictionEstimator, VehicleRecord
from service.core.ground_speed import (
    BRAKE_RELEASE_HOLD_S,
    BRIDGE_SETTLE_S,
    GroundSpeedSource,
    ObserverSettings,
    SourceSettings,
    SpeedBridge,
)
from synthetic import crescendo


def test_error_grows_linearly_through_the_stretch() -> None:
    b = SpeedBridge(10.0, 14.0, -0.2, 0.01)
    assert b.error_at(9.0) == 0.0 and b.error_at(10.0) == 0.0
    assert b.error_at(12.0) == pytest.approx(-0.1)
    assert b.error_at(14.0) == -0.2 and b.error_at(20.0) == -0.2


@pytest.mark.parametrize("offset_step", [0.04, -0.03, 0.0])
def test_bridge_reads_the_error_an_offset_change_left(offset_step: float) -> None:
    """Cruise with trusted wheels, brake 4 s on all four wheels while the accelerometer's
    offset changes by ``offset_step`` (a grade the filter cannot see), then roll freely: the
    bridge's error is the integrated offset change (a higher offset reads as less
    deceleration: the speed carried is too high), within a centimetre per second."""
    rng = np.random.default_rng(3)
    source = GroundSpeedSource(ObserverSettings(accel_latency_s=0.0),
                               SourceSettings(braked=(0, 1, 2, 3), driven=(0, 1), wheel_lag_s=0.0))
    dt, v, bias = 0.01, 20.0, 0.1
    t_brake, brake_s = 20.0, 4.0
    est_at_release = None
    for i in range(round((t_brake + brake_s + 3.0) / dt)):
        t = i * dt
        braking = t_brake <= t < t_brake + brake_s
        a = -3.0 if braking else 0.0
        step = offset_step if t >= t_brake else 0.0
        source.on_accel(t, a + bias + step + rng.normal(0.0, 0.03))
        wheel = v * (0.97 if braking else 1.0)  # braked wheels slip: never a measurement
        source.on_wheels(t, (wheel + rng.normal(0.0, 0.03),) * 4, braking, False)
        if braking:
            est_at_release = source.last
        v += a * dt
    bridge = source.bridge
    assert bridge is not None and est_at_release is not None
    assert bridge.t_from == pytest.approx(t_brake, abs=0.02)
    assert bridge.t_to == pytest.approx(t_brake + brake_s + BRAKE_RELEASE_HOLD_S, abs=0.02)
    expected = offset_step * (bridge.t_to - t_brake)
    assert bridge.error_mps == pytest.approx(expected, abs=0.01)
    assert bridge.sigma_mps < 0.02
    assert BRIDGE_SETTLE_S > 0.0


def _one_wheel_on_the_observer() -> EstimatorConfig:
    return EstimatorConfig(
        braking=BrakingConfig(braked_wheels=["fl"], brake_share={"fl": 1.0}),
        velocity=VelocityConfig(reference_wheels=[]),
    )


def _k_of_the_brake(drift_mps: float, bridge: bool) -> float:
    """k at µcut of one crescendo brake whose ground speed drifts linearly to ``drift_mps``
    through it (an observer's offset error), with or without the bridge of that drift."""
    cfg = _one_wheel_on_the_observer()
    est = FrictionEstimator(cfg, taps_for(cfg))
    records: list[VehicleRecord] = []
    est.on_vehicle.add(records.append)
    samples = list(crescendo(cfg, k=30.0, peak_demand=0.6, t_coast=3.0, noise_mps=0.002,
                             seed=4))
    t_from, t_to = 3.0, 7.0  # the ramp and the release: the stretch the observer bridged
    b = SpeedBridge(t_from, t_to, drift_mps, 0.004)
    if bridge:
        est.speed_bridge = b
    for t, w in samples:
        v = 0.5 * (w[2] + w[3]) + b.error_at(t)
        est.update(t, w, v, False, t, 0.02)
    assert len(records) == 1
    # the event says what was corrected
    assert records[0].estimate.speed_error_mps == (drift_mps if bridge else None)
    k = records[0].wheels[0].k_cut
    assert k is not None and k.k is not None
    return k.k


def test_a_bridged_brake_gives_the_slope_of_the_true_speed() -> None:
    true_k = _k_of_the_brake(0.0, bridge=False)
    drifted = _k_of_the_brake(-0.15, bridge=False)
    bridged = _k_of_the_brake(-0.15, bridge=True)
    assert abs(drifted / true_k - 1.0) > 0.05  # the drift alone tilts the line
    assert bridged == pytest.approx(true_k, rel=0.01)


def test_without_a_bridge_the_brake_goes_out_after_the_wait() -> None:
    """No bridge came: the maneuver is fused as it was, BRIDGE_WAIT_S after its end."""
    cfg = _one_wheel_on_the_observer()
    est = FrictionEstimator(cfg, taps_for(cfg))
    records: list[tuple[float, VehicleRecord]] = []
    now = [0.0]
    est.on_vehicle.add(lambda r: records.append((now[0], r)))
    for t, w in crescendo(cfg, k=30.0, peak_demand=0.6, t_coast=3.0, seed=4):
        now[0] = t
        est.update(t, w, 0.5 * (w[2] + w[3]), False, t, 0.02)
    assert len(records) == 1 and est.bridged == 0
    t_out, rec = records[0]
    assert math.isclose(t_out - rec.estimate.t_end, BRIDGE_WAIT_S, abs_tol=0.5)
