"""Streaming differentiators side by side (service.research.differentiators), PyNumDiff style.

Every method is run through the same streaming interface (``push`` per sample, ``lag_samples``,
``reset``) on analytic signals whose derivatives are known:

* ramps x = a + b·n: every method is exact (output b after its warm-up);
* quadratics x = a + b·n + c·n²/2 (constant acceleration): the output settles to
  b + c·(n − lag_samples), which pins each method's delay claim;
* a slow sine: amplitude ≈ 1 and phase delay ≈ lag_samples;
* white noise: the noise gain (output variance per unit input variance).

Methods: the two-tap difference (FD), Savitzky-Golay (SG), the least-squares slope (LS), the
OFD designed for (m, Δ2, σ², d) = (40, 2e-4, 0.04, 1), the dirty derivative and the
steady-state constant-velocity Kalman filter.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.signal import savgol_coeffs

from conftest import cached_design
from service.core.fir import StreamingDifferentiator, StreamingFIR
from service.research.differentiators import (
    DIRTY_MIN_LAG,
    KALMAN_MIN_LAG,
    MAX_LAG,
    DirtyDerivative,
    SteadyStateKalman,
    dirty_derivative_for_lag,
    finite_difference,
    fir_lag,
    kalman_for_lag,
    least_squares_slope,
    noise_gain,
    savitzky_golay,
    streaming_fir,
)

OFD_PARAMS = (40, 2e-4, 0.04, 1)


def _ofd_taps() -> np.ndarray:
    return np.array(cached_design(*OFD_PARAMS).taps)


# Each factory builds a fresh differentiator. The FIR lags are the modules' claims, given
# explicitly (d − ½ for FD and SG, the window centre for LS) so that the parabola test checks
# them; the OFD's is its DC delay fir_lag(taps) (its nominal d − ½ is not, see below).
METHODS: dict[str, Callable[[], StreamingDifferentiator]] = {
    "fd": lambda: streaming_fir(finite_difference(3, 1), 0.5),
    "fd_d3": lambda: streaming_fir(finite_difference(6, 3), 2.5),
    "sg2": lambda: streaming_fir(savitzky_golay(15, 3, 2), 2.5),
    "sg3": lambda: streaming_fir(savitzky_golay(21, 1, 3), 0.5),
    "least_squares": lambda: streaming_fir(least_squares_slope(11, 1), 5.0),
    "ofd": lambda: streaming_fir(_ofd_taps()),
    "dirty_fd": lambda: DirtyDerivative(0.0),
    "dirty_2": lambda: dirty_derivative_for_lag(2.0),
    "dirty_5": lambda: dirty_derivative_for_lag(5.0),
    "kalman_0.5": lambda: kalman_for_lag(0.5),
    "kalman_5": lambda: kalman_for_lag(5.0),
    "kalman_q": lambda: SteadyStateKalman(q=1e-3, r=0.04),
}
FIR_METHODS = {"fd", "fd_d3", "sg2", "sg3", "least_squares", "ofd"}
ALL = sorted(METHODS)


def _run(diff: StreamingDifferentiator, x: np.ndarray) -> np.ndarray:
    """Outputs for each sample, NaN while warming up."""
    out = np.empty(x.size)
    for i, xi in enumerate(x):
        y = diff.push(float(xi))
        out[i] = np.nan if y is None else y
    return out


def _warmup(y: np.ndarray) -> int:
    """Number of leading None (NaN) outputs; none may follow."""
    nan = np.isnan(y)
    first = int(np.argmin(nan)) if not nan.all() else y.size
    assert not nan[first:].any(), "a differentiator went back to warming up"
    return first


# ------------------------------------------------------------------------------ ramps


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize(("a", "b"), [(30.0, -0.01), (-5.0, 0.3), (0.0, 0.0)])
def test_every_method_is_exact_on_ramps(name: str, a: float, b: float) -> None:
    diff = METHODS[name]()
    n = np.arange(600, dtype=float)
    y = _run(diff, a + b * n)
    warm = _warmup(y)
    expected_warm = diff.length - 1 if isinstance(diff, StreamingFIR) else 1
    assert warm == expected_warm
    # Exact from the first output (the IIR filters initialise on the ramp through x₀, x₁).
    np.testing.assert_allclose(y[warm:], b, rtol=0, atol=1e-12 * (abs(a) + 600 * abs(b) + 1))


# -------------------------------------------------------------------------- parabolas

IIR_SETTLE = 1200  # samples; the slowest pole here (dirty_5, 0.82) has decayed to < 1e-100
QUADRATICS = [(0.0, 0.0, 1e-2), (30.0, -0.2, -1e-3), (-2.0, 0.05, 3e-4)]


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize(("a", "b", "c"), QUADRATICS)
def test_steady_state_on_a_parabola_is_the_derivative_lag_samples_ago(
    name: str, a: float, b: float, c: float
) -> None:
    diff = METHODS[name]()
    n = np.arange(1500, dtype=float)
    y = _run(diff, a + b * n + 0.5 * c * n * n)
    lag = diff.lag_samples
    fir = name in FIR_METHODS
    start = _warmup(y) if fir else IIR_SETTLE  # an FIR has no transient beyond its window
    truth = b + c * (n[start:] - lag)
    np.testing.assert_allclose(y[start:], truth, rtol=1e-9 if fir else 1e-6, atol=0)
    # The delay itself, recovered from the output, to a fraction of a microsample.
    recovered = n[start:] - (y[start:] - b) / c
    np.testing.assert_allclose(recovered, lag, rtol=0, atol=1e-7 if fir else 1e-6)


@pytest.mark.parametrize(
    ("taps", "lag"),
    [
        (finite_difference(8, 4), 3.5),
        (savitzky_golay(9, 2, 2), 1.5),
        (savitzky_golay(30, 7, 4), 6.5),
        (least_squares_slope(9, 1), 4.0),
        (least_squares_slope(9, 7), 4.0),  # the line's slope: the window centre, any delay
    ],
    ids=["fd", "sg2", "sg4", "ls_d1", "ls_d7"],
)
def test_fir_lag_closed_form(taps: np.ndarray, lag: float) -> None:
    assert fir_lag(taps) == pytest.approx(lag, abs=1e-9)
    assert streaming_fir(taps).lag_samples == pytest.approx(lag, abs=1e-9)


def test_ofd_dc_lag_exceeds_its_nominal_d_minus_half() -> None:
    """The OFD's d − ½ is the instant of its reference difference, not its DC delay.

    For this design (close to the least-squares slope over 40 samples) a constant
    acceleration is estimated as it was ≈ 17 samples ago. Any consumer aligning other
    signals to the OFD's estimate must use fir_lag(taps) (= OFDDesign.lag_samples), not d − ½.
    """
    design = cached_design(*OFD_PARAMS)
    dc = fir_lag(design.taps)
    assert design.target_lag_samples == 0.5
    assert design.lag_samples == pytest.approx(dc, abs=1e-12)
    assert 15.0 < dc < 19.5  # between the nominal 0.5 and the LS centre (m − 1)/2 = 19.5
    n = np.arange(200, dtype=float)
    y = _run(StreamingFIR(design.taps, design.target_lag_samples), 0.5 * 1e-2 * n * n)
    recovered = n[-1] - y[-1] / 1e-2
    assert recovered == pytest.approx(dc, abs=1e-7)
    assert abs(recovered - design.target_lag_samples) > 10.0


# ----------------------------------------------------------------------- equal delay

LAGS = [0.5, 2.0, 5.0, 10.0]


def _measured_lag(diff: StreamingDifferentiator, c: float = 1e-2) -> float:
    n = np.arange(1500, dtype=float)
    y = _run(diff, 0.5 * c * n * n)
    return float(n[-1] - y[-1] / c)


@pytest.mark.parametrize("lag", LAGS)
def test_dirty_derivative_for_lag_achieves_the_lag(lag: float) -> None:
    diff = dirty_derivative_for_lag(lag)
    assert diff.lag_samples == pytest.approx(lag, abs=1e-12)
    assert diff.tau == pytest.approx(lag - 0.5, abs=1e-12)
    assert diff.pole == pytest.approx(diff.tau / (1.0 + diff.tau), abs=1e-15)
    assert _measured_lag(diff) == pytest.approx(lag, abs=1e-6)


@pytest.mark.parametrize("lag", [0.3, *LAGS])
def test_kalman_for_lag_achieves_the_lag(lag: float) -> None:
    diff = kalman_for_lag(lag)
    assert diff.lag_samples == pytest.approx(lag, rel=1e-9)
    assert _measured_lag(diff) == pytest.approx(lag, abs=1e-6)


@pytest.mark.parametrize("lag", [0.3, 0.5, 2.0, 5.0, 10.0, 100.0, MAX_LAG])
def test_kalman_gains_match_the_closed_form(lag: float) -> None:
    """β = 2/(u² + u + ⅙), α = u·β with u = lag + ½ (from the Riccati fixed point)."""
    alpha, beta = kalman_for_lag(lag).gains
    u = lag + 0.5
    assert beta == pytest.approx(2.0 / (u * u + u + 1.0 / 6.0), rel=1e-8)
    assert alpha == pytest.approx(u * beta, rel=1e-8)
    assert alpha * alpha + alpha * beta - 2.0 * beta + beta * beta / 6.0 == pytest.approx(
        0.0, abs=1e-12
    )


@pytest.mark.parametrize(("q", "r"), [(1e-3, 0.04), (1.0, 1.0), (50.0, 2.0), (1e-6, 1.0)])
def test_kalman_gains_are_the_limit_of_the_riccati_recursion(q: float, r: float) -> None:
    """Independent of the DARE solver: iterate predict/update until the covariance settles."""
    f = np.array([[1.0, 1.0], [0.0, 1.0]])
    h = np.array([1.0, 0.0])
    qm = q * np.array([[1.0 / 3.0, 0.5], [0.5, 1.0]])
    p = np.eye(2) * 1e3
    for _ in range(200_000):
        gain = p @ h / (h @ p @ h + r)
        post = p - np.outer(gain, h @ p)
        new = f @ post @ f.T + qm
        if np.allclose(new, p, rtol=1e-14, atol=0):
            break
        p = new
    gain = p @ h / (h @ p @ h + r)
    np.testing.assert_allclose(SteadyStateKalman(q, r).gains, gain, rtol=1e-9)


def test_kalman_depends_on_q_over_r_only() -> None:
    unit = kalman_for_lag(5.0)
    scaled = kalman_for_lag(5.0, r=0.04)
    assert scaled.gains == pytest.approx(unit.gains, rel=1e-12)
    assert scaled.q == pytest.approx(0.04 * unit.q, rel=1e-12)
    assert scaled.r == 0.04


def test_kalman_lag_limits() -> None:
    """Delay → √3/6 as q/r → ∞ (α → 1, β → 3 − √3) and grows without bound as q/r → 0."""
    stiff = SteadyStateKalman(q=1e8, r=1.0)
    assert stiff.lag_samples == pytest.approx(KALMAN_MIN_LAG, abs=1e-3)
    assert stiff.gains[1] == pytest.approx(3.0 - math.sqrt(3.0), abs=1e-3)
    lags = [SteadyStateKalman(q, 1.0).lag_samples for q in (1e2, 1.0, 1e-2, 1e-4, 1e-8)]
    assert all(lo < hi for lo, hi in itertools.pairwise(lags))


@pytest.mark.parametrize(
    "lag", [DIRTY_MIN_LAG - 1e-9, 0.0, -1.0, MAX_LAG + 1e-6, math.nan, math.inf]
)
def test_dirty_derivative_for_lag_rejects_unreachable_lags(lag: float) -> None:
    with pytest.raises(ValueError, match="lag"):
        dirty_derivative_for_lag(lag)


@pytest.mark.parametrize(
    "lag", [KALMAN_MIN_LAG, 0.28, 0.0, -1.0, MAX_LAG + 1e-6, math.nan, -math.inf]
)
def test_kalman_for_lag_rejects_unreachable_lags(lag: float) -> None:
    with pytest.raises(ValueError, match="lag"):
        kalman_for_lag(lag)


@pytest.mark.parametrize("r", [0.0, -1.0, math.nan, math.inf])
def test_kalman_for_lag_rejects_bad_r(r: float) -> None:
    with pytest.raises(ValueError, match="r must"):
        kalman_for_lag(5.0, r=r)


def test_the_range_ends_are_reachable() -> None:
    assert dirty_derivative_for_lag(DIRTY_MIN_LAG).lag_samples == DIRTY_MIN_LAG
    assert dirty_derivative_for_lag(MAX_LAG).lag_samples == MAX_LAG
    assert kalman_for_lag(MAX_LAG).lag_samples == pytest.approx(MAX_LAG, rel=1e-9)
    assert kalman_for_lag(KALMAN_MIN_LAG + 1e-3).lag_samples == pytest.approx(
        KALMAN_MIN_LAG + 1e-3, rel=1e-9
    )


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: DirtyDerivative(-0.1), "tau"),
        (lambda: DirtyDerivative(math.nan), "tau"),
        (lambda: SteadyStateKalman(0.0), "q must"),
        (lambda: SteadyStateKalman(math.inf), "q must"),
        (lambda: SteadyStateKalman(1.0, 0.0), "r must"),
        (lambda: streaming_fir([1.0, math.nan]), "finite"),
        (lambda: streaming_fir([[1.0, -1.0]]), "one-dimensional"),
    ],
)
def test_constructors_reject_bad_parameters(make: Callable[[], object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make()


def test_dirty_derivative_with_tau_zero_is_the_finite_difference() -> None:
    x = np.random.default_rng(3).standard_normal(50)
    y = _run(DirtyDerivative(0.0), x)
    np.testing.assert_allclose(y[1:], np.diff(x), rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------- sines

OMEGA = 2.0 * math.pi / 500.0  # rad per sample: slow against every lag here (≤ 17 samples)


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("phase", [0.0, 1.0])
def test_slow_sine_has_unit_amplitude_and_the_claimed_delay(name: str, phase: float) -> None:
    diff = METHODS[name]()
    n = np.arange(3000, dtype=float)
    amplitude = 2.5
    y = _run(diff, amplitude * np.sin(OMEGA * n + phase))
    s = slice(IIR_SETTLE, None)
    # Fit y ≈ A·ω·cos(ω(n − D) + phase) = c₁·cos(ωn + phase) + c₂·sin(ωn + phase).
    basis = np.column_stack([np.cos(OMEGA * n[s] + phase), np.sin(OMEGA * n[s] + phase)])
    (c1, c2), *_ = np.linalg.lstsq(basis, y[s], rcond=None)
    gain = math.hypot(c1, c2) / (amplitude * OMEGA)
    delay = math.atan2(c2, c1) / OMEGA
    assert gain == pytest.approx(1.0, abs=0.02)
    # At low frequency the phase delay tends to the DC group delay.
    assert delay == pytest.approx(diff.lag_samples, abs=0.1)


# ----------------------------------------------------------------------- noise gains


def test_ofd_noise_gain_is_far_below_the_finite_difference() -> None:
    ofd = noise_gain(METHODS["ofd"]())
    fd = noise_gain(METHODS["fd"]())
    assert fd == pytest.approx(2.0, abs=1e-12)
    assert ofd < 1e-3 * fd


@pytest.mark.parametrize("name", sorted(FIR_METHODS))
def test_fir_noise_gain_is_the_sum_of_squared_taps(name: str) -> None:
    diff = METHODS[name]()
    assert isinstance(diff, StreamingFIR)
    impulse = np.zeros(2 * diff.length)
    impulse[diff.length - 1] = 1.0
    taps = _run(METHODS[name](), impulse)[diff.length - 1 :]
    assert noise_gain(diff) == pytest.approx(float(taps @ taps), rel=1e-12)


def _impulse_energy(diff: StreamingDifferentiator, n: int = 5000) -> float:
    x = np.zeros(n)
    x[2] = 1.0  # after the two-sample warm-up, which sees zeros: zero state
    y = _run(diff, x)[2:]
    return float(y @ y)


@pytest.mark.parametrize("name", [m for m in ALL if m not in FIR_METHODS])
def test_iir_noise_gain_closed_forms_match_the_impulse_response(name: str) -> None:
    assert noise_gain(METHODS[name]()) == pytest.approx(
        _impulse_energy(METHODS[name]()), rel=1e-10
    )


@pytest.mark.parametrize("tau", [0.0, 1.5, 4.5, 20.0])
def test_dirty_derivative_noise_gain_formula(tau: float) -> None:
    assert DirtyDerivative(tau).noise_gain == pytest.approx(
        2.0 / ((1.0 + tau) * (1.0 + 2.0 * tau)), rel=1e-15
    )
    assert _impulse_energy(DirtyDerivative(tau), 20_000) == pytest.approx(
        DirtyDerivative(tau).noise_gain, rel=1e-10
    )


class _Opaque:
    """Hides a differentiator's type so that noise_gain has to simulate."""

    def __init__(self, inner: StreamingDifferentiator) -> None:
        self.inner = inner

    @property
    def lag_samples(self) -> float:
        return self.inner.lag_samples

    def push(self, x: float) -> float | None:
        return self.inner.push(x)

    def reset(self) -> None:
        self.inner.reset()


@pytest.mark.parametrize("name", ["fd", "sg2", "ofd", "dirty_2", "kalman_5"])
def test_simulated_noise_gain_agrees_with_the_exact_one(name: str) -> None:
    exact = noise_gain(METHODS[name]())
    simulated = noise_gain(_Opaque(METHODS[name]()), n=40_000, seed=1)
    # Relative standard error ≈ √(2·Σρₖ²/n) ≲ 2 % for these outputs: 10 % is > 5 σ.
    assert simulated == pytest.approx(exact, rel=0.10)
    assert simulated != noise_gain(_Opaque(METHODS[name]()), n=40_000, seed=2)


def test_simulated_noise_gain_needs_enough_samples() -> None:
    with pytest.raises(ValueError, match="warm-up"):
        noise_gain(_Opaque(METHODS["ofd"]()), n=30)
    with pytest.raises(ValueError, match="at least"):
        noise_gain(_Opaque(METHODS["fd"]()), n=5)


@pytest.mark.parametrize("name", ["fd", "ofd", "dirty_2", "kalman_5"])
def test_noise_gain_leaves_the_differentiator_untouched(name: str) -> None:
    x = np.random.default_rng(5).standard_normal(300)
    probe, twin = METHODS[name](), METHODS[name]()
    _run(probe, x[:100])
    _run(twin, x[:100])
    noise_gain(probe)
    noise_gain(_Opaque(probe), n=500)
    np.testing.assert_array_equal(_run(probe, x[100:]), _run(twin, x[100:]))


def test_noise_gains_at_equal_delay() -> None:
    """The comparison reported with this change, lag 0.5 and lag 5 (where achievable)."""
    gains_05 = {
        "fd": noise_gain(streaming_fir(finite_difference(3, 1))),
        "dirty": noise_gain(dirty_derivative_for_lag(0.5)),
        "kalman": noise_gain(kalman_for_lag(0.5)),
    }
    assert gains_05["fd"] == pytest.approx(2.0)
    assert gains_05["dirty"] == pytest.approx(2.0)  # τ = 0 is the finite difference
    assert gains_05["kalman"] == pytest.approx(1.5, rel=1e-9)  # α = β = 12/13
    gains_5 = {
        "least_squares_11": noise_gain(streaming_fir(least_squares_slope(11))),
        "dirty": noise_gain(dirty_derivative_for_lag(5.0)),
        "kalman": noise_gain(kalman_for_lag(5.0)),
    }
    assert gains_5["least_squares_11"] == pytest.approx(12.0 / (11 * 120))
    assert gains_5["dirty"] == pytest.approx(2.0 / (5.5 * 10.0))
    assert gains_5["kalman"] < gains_5["least_squares_11"] < gains_5["dirty"]


# --------------------------------------------------------------------------------- reset


@pytest.mark.parametrize("name", ALL)
def test_reset_restores_the_initial_behaviour(name: str) -> None:
    rng = np.random.default_rng(11)
    first = 30.0 + np.cumsum(rng.normal(-0.01, 0.05, 200))
    second = -4.0 + np.cumsum(rng.normal(0.02, 0.05, 200))
    used = METHODS[name]()
    _run(used, first)
    used.reset()
    np.testing.assert_array_equal(_run(used, second), _run(METHODS[name](), second))
    # Also in the middle of a warm-up.
    used.reset()
    used.push(1e6)
    used.reset()
    np.testing.assert_array_equal(_run(used, second), _run(METHODS[name](), second))


# -------------------------------------------------------------- Savitzky-Golay vs scipy


@pytest.mark.parametrize(
    ("length", "delay", "polyorder"),
    [(5, 1, 2), (7, 3, 2), (11, 1, 3), (15, 7, 4), (21, 10, 2), (9, 8, 2)],
)
def test_savitzky_golay_matches_scipy_at_half_sample_positions(
    length: int, delay: int, polyorder: int
) -> None:
    """scipy's window is oldest-first, ours newest-first; n − delay + ½ is window position
    length − 1 − (delay − ½)."""
    ours = savitzky_golay(length, delay, polyorder)
    pos = length - 1 - (delay - 0.5)
    theirs = savgol_coeffs(length, polyorder, deriv=1, pos=pos, use="dot")[::-1]
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("length", "sample", "polyorder"),
    [(5, 0, 2), (7, 3, 2), (11, 2, 3), (15, 7, 4), (21, 20, 2)],
)
def test_savitzky_golay_matches_scipy_at_a_sample(length: int, sample: int, polyorder: int) -> None:
    """With delay = sample + ½ the evaluation point is the sample x_{n−sample} itself. The
    annotation says int; the formula evaluates anywhere, and this pins it to scipy's."""
    ours = savitzky_golay(length, sample + 0.5, polyorder)  # type: ignore[arg-type]
    pos = length - 1 - sample
    theirs = savgol_coeffs(length, polyorder, deriv=1, pos=pos, use="dot")[::-1]
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)
