"""Other FIR differentiators, built to the OFD's convention for side-by-side comparison.

Every function has one signature, ``(length, delay, ...) -> taps``: taps ``w`` apply to
``[xₙ, xₙ₋₁, …, xₙ₋ₘ₊₁]``, give the derivative per sample at the instant n − delay + ½, and are
exact on ramps, so :func:`service.core.ofd.worst_case_mse` compares them fairly.

The second half holds streaming differentiators for comparisons "at equal delay", all
following :class:`service.core.fir.StreamingDifferentiator` and built from parameters:
:func:`streaming_fir` (any taps), :class:`DirtyDerivative` (low-pass then difference) and
:class:`SteadyStateKalman` (constant-velocity model), with :func:`dirty_derivative_for_lag` and
:func:`kalman_for_lag` tuning the two IIR filters to a requested delay, and :func:`noise_gain`.
Their ``lag_samples`` is the DC group delay: for a constant acceleration x = c·n²/2 the output
settles to c·(n − lag). For FIR taps that is :func:`fir_lag`, which differs from the nominal
n − delay + ½ above for the least-squares slope and, in general, for the OFD.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import numpy.typing as npt

from service.core.fir import StreamingDifferentiator, StreamingFIR
from service.core.fir import fir_lag as fir_lag  # its home is fir.py; re-exported for callers
from service.core.ofd import FloatArray, ideal_difference


def finite_difference(length: int, delay: int = 1) -> FloatArray:
    """The two-tap difference xₙ₋d₊₁ − xₙ₋d, zero-padded to ``length`` taps."""
    return ideal_difference(length, delay)


def least_squares_slope(length: int, delay: int = 1) -> FloatArray:
    """Slope of the least-squares line through all ``length`` samples (the OFD with Δ2 = 0).

    A line's slope is the same at every instant, so ``delay`` does not change the taps; on a
    parabola the slope is the derivative at the window's centre, so the DC delay
    (:func:`fir_lag`) is (length − 1)/2 whatever ``delay`` is.
    """
    return savitzky_golay(length, delay, polyorder=1)


def savitzky_golay(length: int, delay: int = 1, polyorder: int = 2) -> FloatArray:
    """Causal Savitzky-Golay derivative: fit a degree-``polyorder`` polynomial to the window by
    least squares and differentiate it at n − delay + ½.

    Sample i of the window (xₙ₋ᵢ) sits at time −i; the evaluation point is −(delay − ½).
    """
    if not 1 <= polyorder < length:
        raise ValueError(f"polyorder must be in [1, length-1], got {polyorder}")
    times = -np.arange(length, dtype=np.float64)
    t0 = -(delay - 0.5)
    vander = np.vander(times - t0, polyorder + 1, increasing=True)  # centred at t0
    # Derivative at t0 of Σ a_k (t − t0)^k is a_1: the second row of the pseudo-inverse.
    return np.asarray(np.linalg.pinv(vander)[1], dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Streaming differentiators
#
# Each is built from its parameters and follows service.core.fir.StreamingDifferentiator:
# ``push(x)`` returns the derivative per sample (None while warming up) and ``lag_samples`` is
# its DC group delay, the instant the estimate refers to: for a constant acceleration
# x = c·n²/2 the output settles to c·(n − lag_samples). A ramp is reproduced exactly.
# --------------------------------------------------------------------------------------------

MAX_LAG = 1000.0
"""Largest delay the ``*_for_lag`` tuners accept, samples (the estimator's limit too)."""

KALMAN_MIN_LAG = math.sqrt(3.0) / 6.0
"""Infimum of the steady-state Kalman filter's delay (q/r → ∞), ≈ 0.2887 samples."""

DIRTY_MIN_LAG = 0.5
"""Delay of the dirty derivative with τ = 0, which is then the two-tap difference."""


def streaming_fir(taps: npt.ArrayLike, lag: float | None = None) -> StreamingFIR:
    """:class:`StreamingFIR` for ``taps``; ``lag`` defaults to their DC delay :func:`fir_lag`."""
    w = np.asarray(taps, dtype=np.float64)
    if w.ndim != 1 or not np.all(np.isfinite(w)):
        raise ValueError("taps must be a one-dimensional sequence of finite numbers")
    return StreamingFIR(w.tolist(), fir_lag(w) if lag is None else float(lag))


class DirtyDerivative:
    """First-order low-pass then difference: the "dirty derivative" s/(τs + 1), per sample.

    Discretised by backward Euler, s → 1 − z⁻¹ (unit period)::

        yₙ = (τ·yₙ₋₁ + xₙ)/(1 + τ)        (pole p = τ/(1 + τ))
        outₙ = yₙ − yₙ₋₁ = (xₙ − yₙ₋₁)/(1 + τ)

    Lag: the low-pass's impulse response (1 − p)·pᵏ has mean delay p/(1 − p) = τ, so on
    x = c·n²/2 its output is a parabola with linear term −c·τ·n, and the difference of that
    parabola is c·(n − ½ − τ): ``lag_samples`` = τ + ½ exactly (with this discretisation τ is
    the low-pass's DC delay; an exact discretisation, p = e^(−1/τ), would give 1/(e^(1/τ) − 1)).

    Warm-up: the first sample returns None. The second initialises the low-pass to the steady
    state of the ramp through the two samples, y = x₁ − τ·(x₁ − x₀), and returns x₁ − x₀, so
    there is no start-up transient from zero (a signal near 30 m/s starts without a spike) and
    ramps are exact from the first output; anything else settles as pⁿ.

    Noise gain (Σ hₖ² of h = (1 − p)(1 − z⁻¹)/(1 − p·z⁻¹)): 2/((1 + τ)(1 + 2τ)).
    """

    __slots__ = ("_count", "_gain", "_tau", "_x0", "_y")

    def __init__(self, tau: float) -> None:
        if not (math.isfinite(tau) and tau >= 0.0):
            raise ValueError(f"tau must be a finite number >= 0 samples, got {tau!r}")
        self._tau = float(tau)
        self._gain = 1.0 / (1.0 + self._tau)
        self._x0 = 0.0
        self._y = 0.0
        self._count = 0

    @property
    def tau(self) -> float:
        """Low-pass time constant, samples."""
        return self._tau

    @property
    def pole(self) -> float:
        """Low-pass pole p = τ/(1 + τ), in [0, 1)."""
        return self._tau * self._gain

    @property
    def lag_samples(self) -> float:
        """DC group delay τ + ½, samples."""
        return self._tau + 0.5

    @property
    def noise_gain(self) -> float:
        """Output variance per unit white input variance, 2/((1 + τ)(1 + 2τ))."""
        return 2.0 / ((1.0 + self._tau) * (1.0 + 2.0 * self._tau))

    def reset(self) -> None:
        """Forget all samples: the next push starts a new warm-up."""
        self._count = 0

    def push(self, x: float) -> float | None:
        """Add sample xₙ; return the derivative per sample, None for the first sample."""
        if self._count >= 2:
            out = self._gain * (x - self._y)
            self._y += out
            return out
        if self._count == 0:
            self._x0 = x
            self._count = 1
            return None
        slope = x - self._x0
        self._y = x - self._tau * slope
        self._count = 2
        return slope


class SteadyStateKalman:
    """Constant-velocity Kalman filter at steady state; outputs the velocity estimate.

    Model (unit period): state [position = x, velocity = its derivative per sample],
    F = [[1, 1], [0, 1]], measurement H = [1, 0] with noise variance ``r``, and continuous white
    acceleration of intensity ``q`` (signal units² per sample³), Q = q·[[⅓, ½], [½, 1]]. The
    prior covariance solves the discrete algebraic Riccati equation (once, in ``__init__``)
    and gives fixed gains K = [α, β]; each push is then the α-β filter::

        predicted = pos + vel;  e = xₙ − predicted;  pos = predicted + α·e;  vel += β·e

    Lag: on x = c·n²/2 the estimation error ε = truth − estimate obeys ε = (I − KH)(F·ε + g)
    with g = c·[½, 1], whose fixed point is ε_pos = c(1 − α)/β, ε_vel = c(α/β − ½). The
    velocity estimate is therefore c·(n − lag) with ``lag_samples`` = α/β − ½.

    Gains: the steady-state equations reduce to q/r = β²/(1 − α) and α² + αβ − 2β + β²/6 = 0,
    so with u = lag + ½: β = 2/(u² + u + ⅙), α = u·β, q/r = 4/((u² + ⅙)² − u²). The delay
    decreases from ∞ (q/r → 0) to √3/6 ≈ 0.289 (q/r → ∞, α → 1, β → 3 − √3).

    Warm-up: the first sample returns None; the second sets position x₁ and velocity x₁ − x₀
    (two-point initialisation) and returns x₁ − x₀, so ramps are exact from the first output.
    """

    __slots__ = ("_alpha", "_beta", "_count", "_noise_gain", "_pos", "_q", "_r", "_vel")

    def __init__(self, q: float, r: float = 1.0) -> None:
        if not (math.isfinite(q) and q > 0.0):
            raise ValueError(f"q must be a finite number > 0, got {q!r}")
        if not (math.isfinite(r) and r > 0.0):
            raise ValueError(f"r must be a finite number > 0, got {r!r}")
        from scipy.linalg import solve_discrete_are  # deferred: only this class needs scipy

        self._q = float(q)
        self._r = float(r)
        ratio = self._q / self._r  # the gains depend on q/r only: solve with r = 1
        f = np.array([[1.0, 1.0], [0.0, 1.0]])
        h_t = np.array([[1.0], [0.0]])
        qm = ratio * np.array([[1.0 / 3.0, 0.5], [0.5, 1.0]])
        # The filter DARE is the control DARE of the dual system (Fᵀ, Hᵀ).
        prior = np.asarray(solve_discrete_are(f.T, h_t, qm, np.array([[1.0]])), dtype=np.float64)
        innovation_var = prior[0, 0] + 1.0
        self._alpha = float(prior[0, 0] / innovation_var)
        self._beta = float(prior[1, 0] / innovation_var)
        if not (0.0 < self._alpha < 1.0 and self._beta > 0.0):
            raise ValueError(f"q/r = {ratio!r} is outside what the Riccati solver resolves")
        self._noise_gain = _kalman_noise_gain(self._alpha, self._beta)
        self._pos = 0.0
        self._vel = 0.0
        self._count = 0

    @property
    def q(self) -> float:
        """Process noise intensity (white acceleration)."""
        return self._q

    @property
    def r(self) -> float:
        """Measurement noise variance per sample."""
        return self._r

    @property
    def gains(self) -> tuple[float, float]:
        """Steady-state Kalman gains (α, β) for position and velocity."""
        return self._alpha, self._beta

    @property
    def lag_samples(self) -> float:
        """DC group delay α/β − ½, samples."""
        return self._alpha / self._beta - 0.5

    @property
    def noise_gain(self) -> float:
        """Output variance per unit white input variance (Σ hₖ², from a Lyapunov equation)."""
        return self._noise_gain

    def reset(self) -> None:
        """Forget all samples: the next push starts a new warm-up."""
        self._count = 0

    def push(self, x: float) -> float | None:
        """Add sample xₙ; return the velocity estimate per sample, None for the first sample."""
        if self._count >= 2:
            predicted = self._pos + self._vel
            e = x - predicted
            self._pos = predicted + self._alpha * e
            self._vel += self._beta * e
            return self._vel
        if self._count == 0:
            self._pos = x
            self._count = 1
            return None
        self._vel = x - self._pos
        self._pos = x
        self._count = 2
        return self._vel


def _kalman_noise_gain(alpha: float, beta: float) -> float:
    """Σ hₖ² for the velocity output: e₂ᵀXe₂ with X = A·X·Aᵀ + K·Kᵀ, A = (I − KH)F."""
    a = np.array([[1.0 - alpha, 1.0 - alpha], [-beta, 1.0 - beta]])
    k = np.array([alpha, beta])
    # vec(X) = (I − A⊗A)⁻¹ vec(KKᵀ) (row-major vec, consistent on both sides).
    x = np.linalg.solve(np.eye(4) - np.kron(a, a), np.outer(k, k).ravel())
    return float(x[3])


def dirty_derivative_for_lag(lag: float) -> DirtyDerivative:
    """The dirty derivative whose delay is ``lag``: τ = lag − ½.

    Achievable: ½ ≤ lag ≤ :data:`MAX_LAG` (lag = ½ is the two-tap difference).

    Raises:
        ValueError: for a lag outside that range or not a finite number.
    """
    if not (math.isfinite(lag) and DIRTY_MIN_LAG <= lag <= MAX_LAG):
        raise ValueError(
            f"a dirty derivative's lag must be in [{DIRTY_MIN_LAG}, {MAX_LAG}] samples, "
            f"got {lag!r}"
        )
    return DirtyDerivative(lag - 0.5)


def kalman_for_lag(lag: float, r: float = 1.0) -> SteadyStateKalman:
    """The steady-state constant-velocity Kalman filter whose delay is ``lag``.

    With u = lag + ½, q = r·4/((u² + ⅙)² − u²) (see :class:`SteadyStateKalman`); ``r`` only
    scales q, the gains and hence the filter do not depend on it.

    Achievable: √3/6 (≈ 0.2887) < lag ≤ :data:`MAX_LAG`.

    Raises:
        ValueError: for a lag outside that range or not a finite number, or r ≤ 0.
    """
    if not (math.isfinite(lag) and KALMAN_MIN_LAG < lag <= MAX_LAG):
        raise ValueError(
            f"a steady-state Kalman filter's lag must be in (√3/6 ≈ {KALMAN_MIN_LAG:.4f}, "
            f"{MAX_LAG}] samples, got {lag!r}"
        )
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"r must be a finite number > 0, got {r!r}")
    u = lag + 0.5
    u2 = u * u
    q = r * 4.0 / ((u2 + 1.0 / 6.0) ** 2 - u2)
    kf = SteadyStateKalman(q, r)
    if not math.isclose(kf.lag_samples, lag, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(  # pragma: no cover - only if the Riccati solver is inaccurate
            f"lag {lag!r} is not resolved numerically (got {kf.lag_samples!r})"
        )
    return kf


def noise_gain(diff: StreamingDifferentiator, n: int = 4000, seed: int = 0) -> float:
    """Output variance per unit variance of white input noise (per-sample units).

    Exact for the linear differentiators of this module: Σwᵢ² for a :class:`StreamingFIR`
    (taps read back as its impulse response) and the closed forms of :class:`DirtyDerivative`
    and :class:`SteadyStateKalman`; ``n`` and ``seed`` are then unused. Any other
    differentiator is simulated: ``n`` samples of unit white Gaussian noise drawn with
    ``seed``, the first outputs (warm-up and a tenth of ``n`` for transients) discarded, the
    sample variance of the rest returned (relative standard error ≥ √(2/(0.9·n)), ≈ 2.4 % at
    n = 4000, more for coloured outputs).

    ``diff`` is not modified: the work is done on a deep copy.
    """
    if isinstance(diff, DirtyDerivative | SteadyStateKalman):
        return diff.noise_gain
    work = copy.deepcopy(diff)
    work.reset()
    if isinstance(work, StreamingFIR):
        w = _fir_impulse_response(work)
        return float(w @ w)
    if n < 20:
        raise ValueError(f"n must be at least 20 samples, got {n!r}")
    noise = np.random.default_rng(seed).standard_normal(n)
    outputs = [y for y in (work.push(float(v)) for v in noise) if y is not None]
    settled = np.asarray(outputs[n // 10 :], dtype=np.float64)
    if settled.size < 2:
        raise ValueError(f"{n} samples do not get past the differentiator's warm-up")
    return float(np.var(settled, ddof=1))


def _fir_impulse_response(fir: StreamingFIR) -> FloatArray:
    """The taps of a freshly reset ``fir`` (it is left holding the impulse response)."""
    m = fir.length
    for _ in range(m - 1):
        fir.push(0.0)
    out = [fir.push(1.0 if i == 0 else 0.0) for i in range(m)]
    return np.array([0.0 if y is None else y for y in out], dtype=np.float64)
