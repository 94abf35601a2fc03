"""Recursive and batch least squares for the slip line s = θ1·µ + θ2 (k = 1/θ1, δ = θ2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.core.regression import fit_slip_line
from service.core.rls import RLSSlipSlope


def _line(k: float, delta: float, mus: np.ndarray) -> np.ndarray:
    return mus / k + delta


# ------------------------------------------------------------------ λ = 1 ≡ batch LS


@settings(max_examples=60, deadline=None)
@given(
    k=st.floats(min_value=10.0, max_value=80.0),
    delta=st.floats(min_value=-0.02, max_value=0.02),
    n=st.integers(min_value=10, max_value=200),
    seed=st.integers(min_value=0, max_value=2**32 - 1),
)
def test_rls_lambda_one_equals_batch_fit(k: float, delta: float, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    mus = rng.uniform(-0.6, -0.05, n)
    mus[0], mus[1] = -0.6, -0.05  # guarantee the span
    slips = _line(k, delta, mus) + rng.normal(0.0, 5e-4, n)

    p0 = 1e4
    rls = RLSSlipSlope(forgetting_factor=1.0, initial_covariance=p0, min_points=10)
    for mu, s in zip(mus, slips, strict=True):
        rls.update(float(mu), float(s))

    # Exactly: RLS with λ = 1, θ₀ = 0, P₀ = p0·I is ridge regression with weight 1/p0.
    x = np.column_stack([mus, np.ones(n)])
    ridge = np.linalg.solve(x.T @ x + np.eye(2) / p0, x.T @ slips)
    assert rls.theta == pytest.approx(tuple(ridge), rel=1e-7, abs=1e-10)

    # And with p0 = 1e4 that prior is negligible: RLS ≈ batch least squares.
    slope, offset = np.polyfit(mus, slips, 1)
    batch = fit_slip_line(zip(mus.tolist(), slips.tolist(), strict=True))
    assert batch.k == pytest.approx(1.0 / slope, rel=1e-9)
    assert batch.delta == pytest.approx(offset, rel=1e-9, abs=1e-12)

    est = rls.estimate()
    assert est.k is not None and batch.k is not None
    assert est.k == pytest.approx(batch.k, rel=5e-3)
    assert est.delta == pytest.approx(batch.delta, abs=1e-4)
    assert est.n_points == batch.n_points == n
    assert est.mu_span == pytest.approx(batch.mu_span) == pytest.approx(0.55)
    assert est.trusted and batch.trusted
    # the fit recovers the true line within the noise
    assert est.k == pytest.approx(k, rel=0.25)


def test_rls_noise_free_line_recovers_k_and_delta() -> None:
    mus = np.linspace(-0.05, -0.5, 100)
    rls = RLSSlipSlope()
    for mu, s in zip(mus, _line(25.0, -0.004, mus), strict=True):
        rls.update(float(mu), float(s))
    est = rls.estimate()
    assert est.k == pytest.approx(25.0, rel=1e-3)
    assert est.delta == pytest.approx(-0.004, abs=1e-5)


def test_rls_reset() -> None:
    rls = RLSSlipSlope(initial_covariance=500.0)
    for mu in (-0.1, -0.2, -0.3):
        rls.update(mu, mu / 30)
    assert rls.n_points == 3
    rls.reset()
    assert rls.theta == (0.0, 0.0)
    assert rls.covariance == ((500.0, 0.0), (0.0, 500.0))
    assert rls.n_points == 0
    est = rls.estimate()
    assert est.k is None and not est.trusted and est.mu_span == 0.0


def test_rls_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError):
        RLSSlipSlope(forgetting_factor=0.0)
    with pytest.raises(ValueError):
        RLSSlipSlope(forgetting_factor=1.01)
    with pytest.raises(ValueError):
        RLSSlipSlope(initial_covariance=0.0)


# ---------------------------------------------------------------- covariance health


def _assert_spd(rls: RLSSlipSlope, p0: float) -> None:
    (p11, p12), (p21, p22) = rls.covariance
    assert p12 == p21
    assert p11 > 0.0 and p22 > 0.0
    assert p11 * p22 - p12 * p12 > 0.0
    assert p11 + p22 <= 2 * p0 * (1 + 1e-12)
    assert math.isfinite(p11) and math.isfinite(p12) and math.isfinite(p22)


def test_covariance_spd_without_excitation_and_forgetting() -> None:
    # 10⁵ updates at constant µ with λ = 0.98: the unexcited direction of P winds up by 1/λ
    # per step and must be kept bounded and positive definite.
    p0 = 1e4
    rls = RLSSlipSlope(forgetting_factor=0.98, initial_covariance=p0)
    for i in range(100_000):
        rls.update(-0.3, -0.012)
        if i % 7 == 0 or i > 99_990:
            _assert_spd(rls, p0)
    t1, t2 = rls.theta
    assert math.isfinite(t1) and math.isfinite(t2)
    # the one thing the data pin down: the prediction at µ = −0.3
    assert t1 * -0.3 + t2 == pytest.approx(-0.012, abs=1e-9)
    est = rls.estimate()
    assert est.mu_span == 0.0
    assert est.n_points == 100_000
    assert not est.trusted


def test_covariance_spd_with_excitation_and_forgetting() -> None:
    p0 = 1e4
    rng = np.random.default_rng(1)
    rls = RLSSlipSlope(forgetting_factor=0.98, initial_covariance=p0)
    mus = rng.uniform(-0.5, 0.0, 20_000)
    for mu in mus:
        rls.update(float(mu), float(mu) / 30 + 0.001)
    _assert_spd(rls, p0)
    assert rls.estimate().k == pytest.approx(30.0, rel=1e-6)


# ------------------------------------------------------------- k availability


def test_negative_slope_gives_no_k() -> None:
    rls = RLSSlipSlope()
    for mu in np.linspace(-0.05, -0.5, 50):
        rls.update(float(mu), -float(mu) / 30)  # slip grows as µ falls: θ1 = −1/30
    est = rls.estimate()
    assert rls.theta[0] < 0.0
    assert est.k is None
    assert not est.trusted
    batch = fit_slip_line([(float(mu), -float(mu) / 30) for mu in np.linspace(-0.05, -0.5, 50)])
    assert batch.k is None and not batch.trusted


def test_tiny_slope_gives_no_k() -> None:
    # θ1 = 1e-8 < MIN_THETA1 (k would be 10⁸): no physical tyre.
    mus = np.linspace(-0.05, -0.5, 50)
    pts = [(float(mu), 1e-8 * float(mu) - 0.01) for mu in mus]
    rls = RLSSlipSlope()
    for mu, s in pts:
        rls.update(mu, s)
    assert abs(rls.theta[0]) < 1e-6
    assert rls.estimate().k is None
    assert fit_slip_line(pts).k is None


def test_constant_mu_is_never_trusted() -> None:
    rls = RLSSlipSlope(min_points=10, min_mu_span=0.1)
    for _ in range(1000):
        rls.update(-0.4, -0.015)
    est = rls.estimate()
    assert est.mu_span == 0.0
    assert not est.trusted


# --------------------------------------------------------------- trusted flag


def _fed(mus: np.ndarray, min_points: int = 10, min_mu_span: float = 0.1) -> RLSSlipSlope:
    rls = RLSSlipSlope(min_points=min_points, min_mu_span=min_mu_span)
    for mu in mus:
        rls.update(float(mu), float(mu) / 30)
    return rls


def test_trusted_needs_min_points() -> None:
    wide = np.linspace(-0.05, -0.5, 10)
    assert not _fed(wide[:9]).estimate().trusted  # 9 < 10 points
    est = _fed(wide).estimate()
    assert est.trusted and est.n_points == 10
    assert _fed(wide[:5], min_points=5).estimate().trusted
    assert not _fed(wide[:5], min_points=6).estimate().trusted


def test_trusted_needs_min_mu_span() -> None:
    narrow = np.linspace(-0.30, -0.39, 40)  # span 0.09 < 0.1
    est = _fed(narrow).estimate()
    assert est.k is not None
    assert est.mu_span == pytest.approx(0.09)
    assert not est.trusted
    assert _fed(narrow, min_mu_span=0.08).estimate().trusted
    wider = np.linspace(-0.30, -0.42, 40)  # span 0.12
    assert _fed(wider).estimate().trusted


def test_non_finite_points_are_ignored() -> None:
    rls = RLSSlipSlope()
    for mu in np.linspace(-0.05, -0.5, 20):
        rls.update(float(mu), float(mu) / 30)
    before = (rls.theta, rls.covariance, rls.estimate())
    for mu, s in [
        (math.nan, -0.01),
        (-0.2, math.nan),
        (math.inf, -0.01),
        (-math.inf, -0.01),  # must not widen the µ span either
        (-0.2, math.inf),
        (-0.2, -math.inf),
        (math.nan, math.nan),
    ]:
        rls.update(mu, s)
    assert (rls.theta, rls.covariance, rls.estimate()) == before
    assert rls.n_points == 20


# -------------------------------------------------------------------- forgetting


def test_forgetting_tracks_slope_change_faster() -> None:
    rng = np.random.default_rng(7)
    first = rng.uniform(-0.5, -0.05, 200)
    second = rng.uniform(-0.5, -0.05, 200)
    fixed = RLSSlipSlope(forgetting_factor=1.0)
    forgetting = RLSSlipSlope(forgetting_factor=0.95)
    for mu in first:
        fixed.update(float(mu), float(mu) / 30)
        forgetting.update(float(mu), float(mu) / 30)
    assert fixed.estimate().k == pytest.approx(30.0, rel=1e-3)
    assert forgetting.estimate().k == pytest.approx(30.0, rel=1e-3)
    for mu in second:
        fixed.update(float(mu), float(mu) / 20)
        forgetting.update(float(mu), float(mu) / 20)
    k_fixed = fixed.estimate().k
    k_forget = forgetting.estimate().k
    assert k_fixed is not None and k_forget is not None
    assert abs(k_forget - 20.0) < abs(k_fixed - 20.0)
    assert 21.0 < k_fixed < 29.0  # λ = 1 averages both halves
    assert k_forget == pytest.approx(20.0, rel=1e-3)  # 0.95²⁰⁰ ≈ 4e-5 weight left on k = 30


# ------------------------------------------------------------------ fit_slip_line


def test_fit_slip_line_three_points_by_hand() -> None:
    # (µ, s) = (0, 0), (−0.1, −0.004), (−0.2, −0.010)
    # mean µ = −0.1, mean s = −0.014/3
    # Sxx = 0.1² + 0 + 0.1² = 0.02
    # Sxy = 0.1·(0.014/3) + 0 + (−0.1)·(−0.010 + 0.014/3) = 0.0014/3 + 0.0016/3 = 0.001
    # θ1 = 0.001/0.02 = 0.05 → k = 20; δ = −0.014/3 + 0.05·0.1 = 0.001/3
    pts = [(0.0, 0.0), (-0.1, -0.004), (-0.2, -0.010)]
    est = fit_slip_line(pts, min_points=3, min_mu_span=0.1)
    assert est.k == pytest.approx(20.0, rel=1e-12)
    assert est.delta == pytest.approx(0.001 / 3, rel=1e-9)
    assert est.n_points == 3
    assert est.mu_span == pytest.approx(0.2)
    assert est.trusted
    assert not fit_slip_line(pts).trusted  # default min_points = 10
    assert not fit_slip_line(pts, min_points=3, min_mu_span=0.25).trusted


def test_fit_slip_line_accepts_a_generator() -> None:
    est = fit_slip_line((-0.05 * i, -0.05 * i / 40) for i in range(12))
    assert est.k == pytest.approx(40.0, rel=1e-9)
    assert est.n_points == 12


def test_fit_slip_line_empty() -> None:
    est = fit_slip_line([])
    assert est.k is None
    assert est.n_points == 0
    assert est.mu_span == 0.0
    assert not est.trusted


def test_fit_slip_line_all_equal_mu_exact() -> None:
    # −0.5 and −0.02 are exact in binary: the mean is exact, Sxx = 0.
    est = fit_slip_line([(-0.5, -0.02)] * 10, min_points=1, min_mu_span=0.0)
    assert est.k is None
    assert est.delta == pytest.approx(-0.02)
    assert est.mu_span == 0.0
    assert not est.trusted


def test_fit_slip_line_all_equal_mu_inexact() -> None:
    # The mean of ten copies of -0.3 is not exactly -0.3: Sxx is round-off, not a spread.
    est = fit_slip_line([(-0.3, -0.01)] * 10, min_points=1, min_mu_span=0.0)
    assert est.k is None
    assert not est.trusted
