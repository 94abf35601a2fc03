"""Batch least-squares fit of the slip line s = µ/k + δ (thesis section 2.2.3)."""

from __future__ import annotations

import math
from collections.abc import Iterable

from service.core.rls import MIN_THETA1, SlopeEstimate, fit_trusted


def fit_slip_line(
    points: Iterable[tuple[float, float]], min_points: int = 10, min_mu_span: float = 0.1
) -> SlopeEstimate:
    """Fit s = θ1·µ + θ2 to (µ, s) points; k = 1/θ1.

    Same contract as :meth:`service.core.rls.RLSSlipSlope.estimate`: ``k`` is ``None`` when the
    slope is not positive (or µ does not vary at all), ``trusted`` needs ``min_points`` points
    spanning ``min_mu_span`` in µ.
    """
    n = 0
    sum_mu = sum_s = 0.0
    pts = list(points)
    for mu, s in pts:
        n += 1
        sum_mu += mu
        sum_s += s
    if n == 0:
        return SlopeEstimate(k=None, delta=0.0, n_points=0, mu_span=0.0, trusted=False)
    mean_mu = sum_mu / n
    mean_s = sum_s / n
    sxx = sxy = 0.0
    for mu, s in pts:  # centred sums: no cancellation when |mean µ| ≫ its spread
        dmu = mu - mean_mu
        sxx += dmu * dmu
        sxy += dmu * (s - mean_s)
    span = max(mu for mu, _ in pts) - min(mu for mu, _ in pts)
    # span == 0: every µ equal; sxx is then only rounding error and sxy/sxx meaningless.
    if sxx <= 0.0 or span == 0.0:
        return SlopeEstimate(k=None, delta=mean_s, n_points=n, mu_span=span, trusted=False)
    theta1 = sxy / sxx
    delta = mean_s - theta1 * mean_mu
    k = 1.0 / theta1 if theta1 > MIN_THETA1 else None
    trusted = fit_trusted(k, n, span, min_points, min_mu_span)
    rel_se = math.inf
    if k is not None and n > 2:
        rss = sum((s - theta1 * mu - delta) ** 2 for mu, s in pts)
        rel_se = math.sqrt(rss / (n - 2) / sxx) / theta1
    return SlopeEstimate(k=k, delta=delta, n_points=n, mu_span=span, trusted=trusted,
                         rel_se=rel_se)
