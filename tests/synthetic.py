"""Hand-checkable synthetic braking data for the core's tests (not the simulator).

A crescendo brake on the front-left wheel only (the thesis's setup): the friction demand
ramps linearly to ``peak_demand`` and back; the braked wheel's slip follows the straight line
s = µ/k + δ (so k is known exactly), the rear wheels roll freely at the vehicle's speed, and
the front-right wheel too. Normal forces use the quasi-static load transfer, exactly as the
estimator models them, so the only errors left are the differentiator's.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from service.config import EstimatorConfig

Sample = tuple[float, tuple[float, float, float, float]]


def crescendo(
    config: EstimatorConfig,
    *,
    k: float = 30.0,
    delta: float = 0.0,
    peak_demand: float = 0.5,
    v0: float = 25.0,
    t_coast: float = 2.0,
    t_ramp: float = 2.0,
    t_hold: float = 0.0,
    noise_mps: float = 0.0,
    t0: float = 0.0,
    seed: int = 0,
) -> Iterator[Sample]:
    """Samples (t, (fl, fr, rl, rr) in m/s) at the configured period.

    Coast for ``t_coast`` s, ramp µ_fl from 0 to −``peak_demand`` in ``t_ramp`` s, hold, ramp
    back, coast again. Drag and rolling resistance are included as the estimator models them.
    """
    rng = np.random.default_rng(seed)
    veh = config.vehicle
    dt = config.sampling.period_s
    h_over_l = veh.cg_height_m / veh.wheelbase_m
    n_static_fl = veh.static_load_n.fl
    total = 2 * t_coast + 2 * t_ramp + t_hold
    n = round(total / dt)
    v = v0
    for i in range(n):
        t = i * dt
        if t < t_coast:
            demand = 0.0
        elif t < t_coast + t_ramp:
            demand = peak_demand * (t - t_coast) / t_ramp
        elif t < t_coast + t_ramp + t_hold:
            demand = peak_demand
        elif t < t_coast + 2 * t_ramp + t_hold:
            demand = peak_demand * (1 - (t - t_coast - t_ramp - t_hold) / t_ramp)
        else:
            demand = 0.0
        mu = -demand
        # F_fl = µ·N_fl with N_fl = N_static − F·h/(2L) and F = F_fl (only braked wheel):
        force = mu * n_static_fl / (1 + mu * h_over_l / 2)
        slip = mu / k + delta if demand > 0 else delta
        wheels = (v * (1 + slip), v, v, v)
        noisy = tuple(float(w + noise_mps * rng.standard_normal()) for w in wheels)
        yield (t0 + t, (noisy[0], noisy[1], noisy[2], noisy[3]))
        accel = (force - veh.drag_coefficient_kg_per_m * v * v - veh.rolling_resistance_n) / (
            veh.mass_kg
        )
        v += accel * dt
