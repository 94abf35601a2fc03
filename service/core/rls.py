"""Recursive least squares for the slip-slope line s = θ1·µ + θ2 (thesis section 2.2.3).

k = 1/θ1 is the slope of µ against slip (µ per unit slip, ≈ 20-40 on a passenger-car tyre) and
δ = θ2 the slip offset (mostly static radius error, section 3.3). Written out for two parameters
in plain floats: a per-sample update costs a few dozen float operations and no allocation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import isfinite

MIN_THETA1 = 1e-6
"""|θ1| below this (k above 10⁶) is no physical tyre: k is reported as unavailable."""


MAX_PLAUSIBLE_K = 200.0
"""A slip slope above this (µ per unit slip) is no tyre's: such a fit is never trusted (it comes
from a maneuver with almost no slip signal, e.g. a restart in the middle of a ramp)."""


def fit_trusted(k: float | None, n_points: int, mu_span: float, min_points: int,
                min_mu_span: float) -> bool:
    """The one rule for trusting a slip-slope fit (RLS and batch alike): a physical slope
    backed by enough points over a wide enough µ span (section 2.2.3: low excitation)."""
    return (k is not None and k <= MAX_PLAUSIBLE_K and n_points >= min_points
            and mu_span >= min_mu_span)


@dataclass(frozen=True)
class SlopeEstimate:
    """The tracker's state at one moment.

    ``k`` is ``None`` when θ1 is not a positive, non-vanishing slope; ``trusted`` is False when
    too few points or too small a µ span back the fit (low excitation, section 2.2.3).
    """

    k: float | None
    delta: float
    n_points: int
    mu_span: float
    trusted: bool
    rel_se: float = math.inf
    """Standard error of k relative to k, from the fit's residuals (``inf`` below three
    points or without a slope): var(θ1) = σ̂²·P₁₁ with σ̂² = RSS/(n − 2), and
    se(k)/k = se(θ1)/θ1. Used to weight wheels against each other."""


class RLSSlipSlope:
    """Exponentially weighted RLS with covariance kept symmetric positive definite.

    Args:
        forgetting_factor: λ in (0, 1]; 1 reproduces batch least squares on all points.
        initial_covariance: P₀ = p₀·I; large means "no prior".
        min_points, min_mu_span: excitation needed before the slope is trusted.
    """

    __slots__ = (
        "_inv_lam", "_lam", "_min_points", "_min_span", "_mu_max", "_mu_min", "_n", "_p0",
        "_p0_twice", "_p11", "_p12", "_p22", "_rss", "_t1", "_t2",
    )

    def __init__(
        self,
        forgetting_factor: float = 1.0,
        initial_covariance: float = 1e4,
        min_points: int = 10,
        min_mu_span: float = 0.1,
    ) -> None:
        if not 0.0 < forgetting_factor <= 1.0:
            raise ValueError("forgetting_factor must be in (0, 1]")
        if not initial_covariance > 0.0:
            raise ValueError("initial_covariance must be > 0")
        self._lam = forgetting_factor
        self._inv_lam = 1.0 / forgetting_factor
        self._p0 = initial_covariance
        self._p0_twice = 2 * initial_covariance
        self._min_points = min_points
        self._min_span = min_mu_span
        self.reset()

    def reset(self) -> None:
        """Start a new fit: θ = 0, P = P₀·I."""
        self._t1 = 0.0
        self._t2 = 0.0
        self._p11 = self._p0
        self._p12 = 0.0
        self._p22 = self._p0
        self._n = 0
        self._rss = 0.0
        self._mu_min = math.inf
        self._mu_max = -math.inf

    @property
    def n_points(self) -> int:
        """Points fitted since the last reset."""
        return self._n

    def update(self, mu: float, slip: float) -> None:
        """Add one (µ, s) point. Non-finite points are ignored."""
        if not (isfinite(mu) and isfinite(slip)):
            return
        p11, p12, p22 = self._p11, self._p12, self._p22
        lam = self._lam
        # Gain g = P·φ / (λ + φᵀPφ), φ = [µ, 1].
        pf1 = p11 * mu + p12
        pf2 = p12 * mu + p22
        denom = lam + mu * pf1 + pf2
        g1 = pf1 / denom
        g2 = pf2 / denom
        err = slip - (self._t1 * mu + self._t2)
        self._t1 += g1 * err
        self._t2 += g2 * err
        # Residual sum of squares, updated from the a-priori error (exact for λ = 1).
        self._rss = self._rss * lam + err * err * lam / denom
        # P ← (P − g·φᵀP)/λ written on the symmetric entries only, so P stays symmetric.
        inv_lam = self._inv_lam
        p11 = (p11 - g1 * pf1) * inv_lam
        p12 = (p12 - g1 * pf2) * inv_lam
        p22 = (p22 - g2 * pf2) * inv_lam
        # Guard positive definiteness against round-off (and wind-up with λ < 1 and no
        # excitation): restart the covariance if it loses definiteness or grows past P₀.
        if p11 <= 0.0 or p22 <= 0.0 or p11 * p22 - p12 * p12 <= 0.0 or p11 + p22 > self._p0_twice:
            p11, p12, p22 = self._p0, 0.0, self._p0
        self._p11, self._p12, self._p22 = p11, p12, p22
        self._n += 1
        if mu < self._mu_min:
            self._mu_min = mu
        if mu > self._mu_max:
            self._mu_max = mu

    @property
    def theta(self) -> tuple[float, float]:
        """(θ1, θ2): slip per unit µ, slip offset."""
        return (self._t1, self._t2)

    @property
    def covariance(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """P as a 2x2 nested tuple."""
        return ((self._p11, self._p12), (self._p12, self._p22))

    def estimate(self) -> SlopeEstimate:
        """Current k, δ and whether the excitation supports trusting k."""
        span = self._mu_max - self._mu_min if self._n else 0.0
        k = 1.0 / self._t1 if self._t1 > MIN_THETA1 else None
        trusted = fit_trusted(k, self._n, span, self._min_points, self._min_span)
        rel_se = math.inf
        if k is not None and self._n > 2:
            rel_se = math.sqrt(max(self._rss, 0.0) / (self._n - 2) * self._p11) / self._t1
        return SlopeEstimate(k=k, delta=self._t2, n_points=self._n, mu_span=span,
                             trusted=trusted, rel_se=rel_se)
