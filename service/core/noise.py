"""The Optimal FIR Derivative's two design inputs, measured from recorded driving.

The recipe of thesis section 4.5 needs the noise variance σ² of the samples and a bound Δ2 on
the second difference |f[n+1] − 2f[n] + f[n−1]| of the true signal, both at the estimator's
sample period T. This module estimates them from a velocity record; it reads no file (the
adapter :mod:`service.io.velocity_log` decodes the frames). Units: velocities in m/s, times in
s, σ² in (m/s)², Δ2 in m/s (per sample², at period T; Δ2/T² is a jerk in m/s³).

**Noise σ².** The second difference d2[k] = y[k+1] − 2y[k] + y[k−1] of a sequence y = f + e
with white noise e of variance s² is (true second difference) + (noise of variance 6s²); on
steady driving the true part is ~jerk·T² (≈ 2e-4 m/s at 2 m/s³), far below the noise, so
s² ≈ var(d2)/6. The variance is a MAD estimate, (1.4826·MAD)², so that manoeuvres, dropped
frames and spikes in the stretches used do not inflate it. d2 is taken on the velocity's own
samples (one per received value, as the sensor produced them, consecutive in time), not on the
resampled grid: linear interpolation onto a finer grid makes the grid samples correlated (with
a source at 2T every other grid d2 is exactly zero and var(d2)/6 reads s²/8).

**σ² on the estimator's grid.** The estimator resamples its input onto t0 + n·T by linear
interpolation; each grid value is a weighted sum of source values. The OFD is a smooth,
low-pass differentiator, so the noise that reaches its output is the low-frequency part of
the grid noise, whose level per grid sample is s²·ΣW_j²/N (W_j: total interpolation weight of
source value j over the N grid samples, :func:`grid_noise_factor`). That is the white-noise
variance the design should use: s² when the source comes at T, about 2s² when it comes at 2T
(each value is used twice), less than s² when the source is faster than T.

**Quantisation.** A signal of resolution q carries at least q²/12 of rounding noise (q²/(12·n)
for the mean of n independently rounded wheel speeds). When the MAD reads below that floor
(steady, mostly repeated values) the floor is used instead; :class:`NoiseEstimate` says which.

**Δ2.** The true signal's second difference is read from a low-pass version of the grid
velocity: a centred local quadratic fit (Savitzky-Golay) over ``window_s`` gives 2c, the fitted
second difference per sample² (:func:`quadratic_second_difference_taps`). Δ2 is a high quantile
(default 99.9 %) of its magnitude over all moving driving, braking included (the estimator
differentiates braking, where the jerk is largest). Sensitivity: a short window follows fast
brake onsets but lets noise through (its noise floor, :attr:`SecondDifferenceBound.noise_floor`,
is reported); a long window smooths the onsets away and reads low. ``design-filter --from-log``
prints the bound for 0.25, 0.5 and 1 s and for the 99 %, 99.9 % quantiles and the maximum.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

MAD_TO_SIGMA = 1.482602218505602
"""1/Φ⁻¹(¾): the MAD of a Gaussian times this is its standard deviation."""
D2_NOISE_GAIN = 6.0
"""Variance of the second difference of unit white noise: 1² + 2² + 1²."""
MAX_SPEED_MPS = 150.0
"""Speeds outside [0, 150) m/s are sensor faults (the estimator rejects them too)."""


# --------------------------------------------------------------------------------------------
# elementary estimators


def second_difference(x: npt.ArrayLike) -> FloatArray:
    """x[k+1] − 2x[k] + x[k−1] for k = 1 … len − 2 (same units as x)."""
    a = np.asarray(x, dtype=np.float64)
    if a.size < 3:
        return np.zeros(0)
    return np.asarray(a[2:] - 2.0 * a[1:-1] + a[:-2], dtype=np.float64)


def robust_variance(x: npt.ArrayLike) -> float:
    """(1.4826·MAD)², MAD about the median: the variance of Gaussian data, insensitive to up
    to half of the values being outliers. NaN for an empty input."""
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return math.nan
    mad = float(np.median(np.abs(a - np.median(a))))
    return (MAD_TO_SIGMA * mad) ** 2


def white_noise_variance(d2: npt.ArrayLike) -> float:
    """σ² of white noise whose second differences are ``d2``: robust variance / 6."""
    return robust_variance(d2) / D2_NOISE_GAIN


def quantisation_variance(resolution: float, averaged: int = 1) -> float:
    """Rounding noise of a signal of resolution q (signal units): q²/12, divided by ``averaged``
    for the mean of that many independently rounded signals. 0 for q = 0."""
    if not (math.isfinite(resolution) and resolution >= 0.0) or averaged < 1:
        raise ValueError(f"resolution must be >= 0 and averaged >= 1, got {resolution!r}, "
                         f"{averaged!r}")
    return resolution * resolution / (12.0 * averaged)


def quadratic_second_difference_taps(window: int) -> FloatArray:
    """Taps h (odd length ``window`` ≥ 5) with Σ h[i]·x[k+i−c] = 2·ĉ, the second difference per
    sample² of the least-squares parabola through the window centred on k (c = window // 2).

    Exact on any parabola; its white-noise gain is Σh² = 720/(N(N²−1)(N²−4)) for N = window.
    """
    if window < 5 or window % 2 == 0:
        raise ValueError(f"window must be an odd number of samples >= 5, got {window!r}")
    c = window // 2
    i = np.arange(window, dtype=np.float64) - c
    vander = np.vander(i, 3, increasing=True)
    return np.asarray(2.0 * np.linalg.pinv(vander)[2], dtype=np.float64)


# --------------------------------------------------------------------------------------------
# resampling as the estimator does it


@dataclass(frozen=True)
class Resampled:
    """One run of the estimator's uniform grid t0 + n·T.

    ``values[n]`` = (1 − frac[n])·v[left[n]] + frac[n]·v[right[n]]; ``left`` and ``right``
    index the sample arrays given to :func:`resample_uniform` (global indices, not per run).
    """

    t0: float
    values: FloatArray
    left: IntArray
    right: IntArray
    frac: FloatArray


def resample_uniform(
    t: npt.ArrayLike, v: npt.ArrayLike, period_s: float, max_gap_s: float
) -> list[Resampled]:
    """The estimator's resampling (``FrictionEstimator.update``): runs of samples with
    0 < dt ≤ ``max_gap_s`` and a valid value (finite, in [0, 150) m/s) each anchor a grid at
    their first sample and are linearly interpolated onto it up to their last sample. Equal
    timestamps keep the first sample (the estimator drops duplicates); a longer step, a step
    back or an invalid value ends the run."""
    ta = np.asarray(t, dtype=np.float64)
    va = np.asarray(v, dtype=np.float64)
    if ta.shape != va.shape or ta.ndim != 1:
        raise ValueError("t and v must be one-dimensional arrays of one length")
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"period_s must be > 0, got {period_s!r}")
    eps = 1e-3 * period_s
    valid = np.isfinite(ta) & np.isfinite(va) & (va >= 0.0) & (va < MAX_SPEED_MPS)
    runs: list[Resampled] = []
    keep: list[int] = []

    def close() -> None:
        if keep:
            runs.append(_resample_run(ta, va, np.asarray(keep, dtype=np.intp), period_s, eps))
        keep.clear()

    for i in range(ta.size):
        if not valid[i]:
            close()
            continue
        if keep:
            dt = ta[i] - ta[keep[-1]]
            if dt == 0.0:
                continue
            if not 0.0 < dt <= max_gap_s:
                close()
        keep.append(i)
    close()
    return runs


def _resample_run(t: FloatArray, v: FloatArray, idx: IntArray, period: float,
                  eps: float) -> Resampled:
    ts = t[idx]
    vs = v[idx]
    n = math.floor((ts[-1] - ts[0] + eps) / period) + 1
    tg = ts[0] + np.arange(n, dtype=np.float64) * period
    if ts.size == 1:
        return Resampled(float(ts[0]), vs[:1].copy(), idx[:1].copy(), idx[:1].copy(),
                         np.zeros(1))
    pos = np.clip(np.searchsorted(ts, tg, side="right") - 1, 0, ts.size - 2)
    frac = np.clip((tg - ts[pos]) / (ts[pos + 1] - ts[pos]), 0.0, 1.0)
    values = vs[pos] + frac * (vs[pos + 1] - vs[pos])
    return Resampled(float(ts[0]), values, idx[pos], idx[pos + 1], frac)


def grid_noise_factor(
    runs: Sequence[Resampled], source_of_sample: npt.ArrayLike, n_sources: int
) -> float:
    """ΣW_j²/N: white noise of variance s² on the source values becomes low-frequency noise of
    s²·(this factor) per grid sample.

    Args:
        runs: the grid (from :func:`resample_uniform` over the estimator's input samples).
        source_of_sample: for each input sample, the index of the source value it carries (the
            identity when every sample is a new value; a held velocity repeats its index).
        n_sources: number of source values.
    """
    src = np.asarray(source_of_sample, dtype=np.intp)
    weights = np.zeros(n_sources)
    count = 0
    for run in runs:
        np.add.at(weights, src[run.left], 1.0 - run.frac)
        np.add.at(weights, src[run.right], run.frac)
        count += run.left.size
    if count == 0:
        return math.nan
    return float(weights @ weights) / count


# --------------------------------------------------------------------------------------------
# steady windows and the two estimates


@dataclass(frozen=True)
class NoiseEstimate:
    """σ² measured on steady driving.

    Attributes:
        source_variance: s², white noise per source value, (m/s)² (after the quantisation
            floor).
        mad_variance: the MAD reading of var(d2)/6 before the floor, (m/s)².
        plain_variance: var(d2)/6 by the ordinary sample variance (outliers included), (m/s)².
        quantisation_variance: the rounding floor q²/(12·n), (m/s)².
        quantisation_limited: the floor was used (the MAD read below it).
        grid_factor: ΣW²/N of the resampling (:func:`grid_noise_factor`).
        sigma2: s²·grid_factor, the σ² for the design at the estimator's period, (m/s)².
        n_values: second differences used.
        windows: whole steady windows used.
        window_s: their length, s.
        lag1_correlation: correlation of consecutive d2 values (−2/3 for white noise).
    """

    source_variance: float
    mad_variance: float
    plain_variance: float
    quantisation_variance: float
    quantisation_limited: bool
    grid_factor: float
    sigma2: float
    n_values: int
    windows: int
    window_s: float
    lag1_correlation: float

    @property
    def seconds(self) -> float:
        """Steady driving used, s."""
        return self.windows * self.window_s


def steady_windows(t: npt.ArrayLike, usable: npt.ArrayLike, window_s: float,
                   max_gap_s: float, margin_s: float = 0.0) -> list[tuple[int, int]]:
    """Whole windows of ``window_s`` inside runs of consecutive usable samples.

    A run ends at an unusable sample or a step longer than ``max_gap_s`` (or not forward);
    ``margin_s`` is cut from both ends of each run (transients around a brake application);
    each run is then cut into as many whole windows as fit. Returns (first, last + 1) index
    pairs into the sample arrays.
    """
    ta = np.asarray(t, dtype=np.float64)
    ok = np.asarray(usable, dtype=np.bool_)
    out: list[tuple[int, int]] = []
    i = 0
    n = ta.size
    while i < n:
        if not ok[i]:
            i += 1
            continue
        j = i + 1
        while j < n and ok[j] and 0.0 < ta[j] - ta[j - 1] <= max_gap_s:
            j += 1
        lo = int(np.searchsorted(ta[i:j], ta[i] + margin_s, side="left")) + i
        t_end = ta[j - 1] - margin_s
        w_start = lo
        while w_start < j:
            t_stop = ta[w_start] + window_s
            if t_stop > t_end + 1e-9:
                break
            w_stop = int(np.searchsorted(ta[w_start:j], t_stop, side="left")) + w_start
            out.append((w_start, w_stop))
            w_start = w_stop
        i = j
    return out


def estimate_noise(
    t: npt.ArrayLike,
    y: npt.ArrayLike,
    usable: npt.ArrayLike,
    *,
    window_s: float,
    max_gap_s: float,
    resolution: float = 0.0,
    averaged: int = 1,
    grid_factor: float = 1.0,
    margin_s: float = 0.0,
) -> NoiseEstimate:
    """σ² from the second differences of the source values ``y`` (m/s) at times ``t`` (s)
    within steady windows (``usable``: moving, not braking; see :func:`steady_windows`).

    ``resolution`` (m/s) and ``averaged`` give the quantisation floor; ``grid_factor``
    converts the source's white noise to the estimator's grid (:func:`grid_noise_factor`).
    With no whole window the estimate is NaN and ``windows`` is 0.
    """
    ya = np.asarray(y, dtype=np.float64)
    wins = steady_windows(t, usable, window_s, max_gap_s, margin_s)
    parts = [second_difference(ya[a:b]) for a, b in wins]
    pairs = [p[1:] * p[:-1] for p in parts if p.size > 1]
    d2 = np.concatenate(parts) if parts else np.zeros(0)
    q_var = quantisation_variance(resolution, averaged)
    mad = white_noise_variance(d2)
    plain = float(np.var(d2)) / D2_NOISE_GAIN if d2.size else math.nan
    lag1 = math.nan
    if pairs and d2.size > 2:
        centred_var = float(np.mean(d2 * d2))
        if centred_var > 0.0:
            lag1 = float(np.mean(np.concatenate(pairs))) / centred_var
    limited = bool(d2.size) and not mad > q_var
    s2 = q_var if limited else mad
    return NoiseEstimate(
        source_variance=s2,
        mad_variance=mad,
        plain_variance=plain,
        quantisation_variance=q_var,
        quantisation_limited=limited,
        grid_factor=grid_factor,
        sigma2=s2 * grid_factor,
        n_values=int(d2.size),
        windows=len(wins),
        window_s=window_s,
        lag1_correlation=lag1,
    )


@dataclass(frozen=True)
class SecondDifferenceBound:
    """Δ2 read from the smoothed grid velocity.

    Attributes:
        d2: the chosen quantile of |fitted second difference|, m/s (per sample² at period T).
        quantile: that quantile, in (0, 1]; 1 is the maximum.
        maximum: the largest magnitude seen, m/s.
        window: the fit's length, samples (odd).
        noise_floor: standard deviation that white grid noise of variance σ² alone gives the
            fitted value, √(σ²·Σh²), m/s: a quantile near 3-4 times this is mostly noise.
        n_values: fitted values the quantile is taken over.
    """

    d2: float
    quantile: float
    maximum: float
    window: int
    noise_floor: float
    n_values: int


def second_difference_bound(
    runs: Sequence[Resampled],
    *,
    window: int,
    quantile: float = 0.999,
    sigma2: float = 0.0,
    min_speed_mps: float = 0.0,
) -> SecondDifferenceBound:
    """Δ2 as the ``quantile`` of |2ĉ| of a centred quadratic fit over ``window`` grid samples
    (:func:`quadratic_second_difference_taps`), over every fit lying inside one grid run whose
    centre is above ``min_speed_mps``. NaN when no run is as long as the window."""
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile must be in (0, 1], got {quantile!r}")
    h = quadratic_second_difference_taps(window)
    c = window // 2
    fitted: list[FloatArray] = []
    for run in runs:
        x = run.values
        if x.size < window:
            continue
        # np.convolve flips its kernel; h is symmetric, so this is Σ h[i]·x[k+i−c].
        f = np.convolve(x, h[::-1], mode="valid")
        centre = x[c : c + f.size]
        fitted.append(np.abs(f[centre > min_speed_mps]))
    values = np.concatenate(fitted) if fitted else np.zeros(0)
    floor = math.sqrt(max(sigma2, 0.0) * float(h @ h))
    if values.size == 0:
        return SecondDifferenceBound(math.nan, quantile, math.nan, window, floor, 0)
    return SecondDifferenceBound(
        d2=float(np.quantile(values, quantile)),
        quantile=quantile,
        maximum=float(values.max()),
        window=window,
        noise_floor=floor,
        n_values=int(values.size),
    )


def window_samples(window_s: float, period_s: float) -> int:
    """The odd number of grid samples (≥ 5) nearest to ``window_s``."""
    n = round(window_s / period_s)
    n = max(n, 5)
    return n if n % 2 == 1 else n + 1
