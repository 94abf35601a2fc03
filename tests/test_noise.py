"""service.core.noise: the σ² and Δ2 estimators on synthetic signals of known noise and shape."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.core.noise import (
    estimate_noise,
    grid_noise_factor,
    quadratic_second_difference_taps,
    quantisation_variance,
    resample_uniform,
    robust_variance,
    second_difference,
    second_difference_bound,
    steady_windows,
    white_noise_variance,
    window_samples,
)

T = 0.01
N = 20000


def _true_velocity(kind: str, t: np.ndarray) -> tuple[np.ndarray, float]:
    """A true velocity (m/s) and the largest |second difference| at period T (m/s)."""
    if kind == "quadratic":  # constant jerk 0.005 m/s³: 35 m/s down to 10 and back in 200 s
        jerk = 0.005
        return 10.0 + 0.5 * jerk * (t - 100.0) ** 2, jerk * T * T
    if kind == "sine":  # ±2 m/s at 0.25 Hz around 20 m/s: second difference 2A(1 - cos ωT)
        a, w = 2.0, 2.0 * math.pi * 0.25
        return 20.0 + a * np.sin(w * t), 2.0 * a * (1.0 - math.cos(w * T))
    return np.full_like(t, 15.0), 0.0


def test_robust_variance_ignores_outliers() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(0.0, 0.1, N)
    x[::50] += rng.choice([-5.0, 5.0], N // 50)  # 2 % gross outliers
    assert robust_variance(x) == pytest.approx(0.01, rel=0.1)
    assert np.var(x) > 10 * 0.01
    assert math.isnan(robust_variance([]))


@pytest.mark.parametrize("sigma2", [1e-5, 2e-4, 9e-4, 0.04])
@pytest.mark.parametrize("kind", ["constant", "quadratic", "sine"])
def test_white_noise_variance_recovers_sigma2(sigma2: float, kind: str) -> None:
    """Within 8 % (the MAD variance of 20,000 values has a relative standard error ≈ 2.5 %)."""
    t = np.arange(N) * T
    f, _ = _true_velocity(kind, t)
    y = f + np.random.default_rng(2).normal(0.0, math.sqrt(sigma2), N)
    assert white_noise_variance(second_difference(y)) == pytest.approx(sigma2, rel=0.08)


def test_estimate_noise_uses_steady_windows_only() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(N) * T
    y = 20.0 + rng.normal(0.0, 0.02, N)
    usable = np.ones(N, dtype=bool)
    usable[5000:8000] = False  # "braking": a big disturbance that must not count
    y[5000:8000] += np.cumsum(rng.normal(0.0, 0.3, 3000))
    est = estimate_noise(t, y, usable, window_s=1.0, max_gap_s=0.05)
    assert est.sigma2 == pytest.approx(4e-4, rel=0.08)
    assert est.windows == 49 + 119  # whole 1 s windows before and after the excluded stretch
    assert est.seconds == pytest.approx(168.0)
    assert est.lag1_correlation == pytest.approx(-2.0 / 3.0, abs=0.03)
    assert not est.quantisation_limited


def test_quantisation_floor() -> None:
    q = 0.01 / 3.6
    t = np.arange(N) * T
    y = np.round((15.0 + np.random.default_rng(4).normal(0.0, 1e-4, N)) / q) * q  # all one value
    est = estimate_noise(t, y, np.ones(N, dtype=bool), window_s=1.0, max_gap_s=0.05,
                         resolution=q, averaged=2)
    assert est.quantisation_limited
    assert est.sigma2 == pytest.approx(q * q / 24.0)
    assert quantisation_variance(q) == pytest.approx(q * q / 12.0)
    with pytest.raises(ValueError):
        quantisation_variance(-1.0)


def test_steady_windows_split_at_gaps_and_unusable_samples() -> None:
    t = np.concatenate([np.arange(350) * T, 10.0 + np.arange(250) * T])  # a 6.5 s gap
    usable = np.ones(t.size, dtype=bool)
    usable[100] = False
    wins = steady_windows(t, usable, 1.0, 0.05)
    # [0, 100) spans 0.99 s: no whole window; [101, 350) and [350, 600) hold two each.
    assert wins == [(101, 201), (201, 301), (350, 450), (450, 550)]


def test_quadratic_taps_are_exact_on_parabolas() -> None:
    for window in (5, 25, 51):
        h = quadratic_second_difference_taps(window)
        k = np.arange(window, dtype=float) - window // 2
        assert h @ (3.0 + 0.2 * k - 0.007 * k * k) == pytest.approx(-0.014)
        n = window
        assert h @ h == pytest.approx(720.0 / (n * (n * n - 1) * (n * n - 4)))
    with pytest.raises(ValueError):
        quadratic_second_difference_taps(4)
    assert window_samples(0.5, 0.01) == 51 and window_samples(0.5, 0.012) == 43


@pytest.mark.parametrize(("kind", "sigma2"), [
    ("quadratic", 0.0), ("sine", 0.0), ("sine", 1e-6), ("sine", 1e-5),
])
def test_second_difference_bound_recovers_the_true_bound(kind: str, sigma2: float) -> None:
    """The maximum of the 0.5 s fit is within 5 % of the true largest second difference (the
    fit's noise floor √(σ²Σh²) ≈ 4.6e-6 at σ² = 1e-5 against a bound of 2e-4 for the sine;
    the parabola's 5e-7 is checked without noise)."""
    t = np.arange(N) * T
    f, true_d2 = _true_velocity(kind, t)
    y = f + np.random.default_rng(5).normal(0.0, math.sqrt(sigma2), N)
    runs = resample_uniform(t, y, T, 0.05)
    b = second_difference_bound(runs, window=51, quantile=1.0, sigma2=sigma2)
    assert b.d2 == pytest.approx(true_d2, rel=0.05)
    assert b.maximum == b.d2 and b.n_values == N - 50
    if sigma2:
        assert b.noise_floor == pytest.approx(math.sqrt(sigma2 * 720 / (51 * 2600 * 2597)))
    q = second_difference_bound(runs, window=51, quantile=0.999, sigma2=sigma2)
    assert q.d2 <= b.d2 * 1.0001


def test_second_difference_bound_without_long_runs_is_nan() -> None:
    runs = resample_uniform(np.arange(20) * T, np.full(20, 10.0), T, 0.05)
    assert math.isnan(second_difference_bound(runs, window=51).d2)


def test_resample_uniform_follows_the_estimator() -> None:
    rng = np.random.default_rng(6)
    t = np.cumsum(rng.uniform(0.005, 0.015, 400))
    t = np.insert(t, 200, t[199])  # a duplicate: dropped
    t[300:] += 1.0  # a gap: a new run anchored at its first sample
    v = 20.0 + 0.1 * t
    v[350] = math.nan  # an invalid value ends a run as well
    runs = resample_uniform(t, v, T, 0.05)
    assert [r.t0 for r in runs] == [t[0], t[300], t[351]]
    first = runs[0]
    grid = first.t0 + np.arange(first.values.size) * T
    assert grid[-1] <= t[299] + 1e-5 and grid[-1] + T > t[299]
    assert np.allclose(first.values, 20.0 + 0.1 * grid)


@pytest.mark.parametrize(("ratio", "expected"), [(1, 1.0), (2, 2.0), (3, 3.0)])
def test_grid_noise_factor(ratio: int, expected: float) -> None:
    """A source every ``ratio`` samples, held in between: each value is used ``ratio`` times,
    and white noise through a smooth differentiator has ≈ factor·s²·‖w‖² variance."""
    n = 30000
    rng = np.random.default_rng(7)
    t = np.arange(n) * T + rng.uniform(-1e-4, 1e-4, n)
    t[0] = 0.0
    source = np.arange(n) // ratio
    s = 20.0 + rng.normal(0.0, 1.0, source[-1] + 1)  # speeds, m/s: unit noise variance
    runs = resample_uniform(t, s[source], T, 0.05)
    factor = grid_noise_factor(runs, source, s.size)
    assert factor == pytest.approx(expected, rel=0.03)
    w = np.zeros(40)  # a slope over 40 samples: the kind of filter the OFD is
    w[:20], w[20:] = 1.0, -1.0
    w /= 400.0
    out = np.convolve(runs[0].values, w, mode="valid")
    assert np.var(out) == pytest.approx(factor * (w @ w), rel=0.1)
