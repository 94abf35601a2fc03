"""Tests of the Optimal FIR Derivative (service.core.ofd), the comparison differentiators
(service.research.differentiators) and the streaming FIR (service.core.fir).

Conventions used throughout (those of the modules): taps ``w`` apply to
``[x_n, x_{n-1}, ..., x_{n-m+1}]`` (tap i multiplies the sample i steps old, at time -i), give
the derivative *per sample* at the instant n - d + 1/2, and must satisfy

    sum_i w_i = 0          (exact on constants)
    sum_i i * w_i = -1     (exact on unit ramps: x_{n-i} = -i gives w.x = 1).

cvxpy solves are expensive relative to everything else, so every design goes through the
memoised :func:`_design`; identical designs are solved once per test session.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import savgol_coeffs

from service.core.fir import StreamingFIR
from service.core.ofd import OFDDesign, design_ofd, worst_case_mse, worst_case_mse_lower_bound
from service.errors import FilterDesignError
from service.research.differentiators import (
    finite_difference,
    least_squares_slope,
    savitzky_golay,
)

# Hypothesis: the first design of a session pays the ~1 s cvxpy import, so no deadline.
FAST = settings(max_examples=40, deadline=None)


@functools.cache
def _design(length: int, d2: float, sigma2: float, delay: int = 1) -> OFDDesign:
    return design_ofd(length, d2, sigma2, delay)


def _taps(length: int, d2: float, sigma2: float, delay: int = 1) -> np.ndarray:
    return np.array(_design(length, d2, sigma2, delay).taps)


def _moments(w: np.ndarray) -> tuple[float, float]:
    """(sum w_i, sum i * w_i), computed independently of the module's matrices."""
    return float(np.sum(w)), float(np.arange(w.size) @ w)


def _ramp_exact_basis(length: int) -> np.ndarray:
    """Orthonormal basis (columns) of {v : sum v = 0, sum i*v_i = 0}: the directions along
    which a ramp-exact filter can move and stay ramp-exact."""
    a = np.vstack([np.ones(length), np.arange(length, dtype=float)])
    _, _, vt = np.linalg.svd(a)
    return vt[2:].T


# A spread of designs: short and long, noise-dominated and bias-dominated, several delays.
DESIGN_GRID = [
    (3, 0.1, 0.01, 1),
    (3, 0.1, 0.01, 2),
    (5, 0.0, 0.1, 1),
    (5, 0.01, 0.1, 4),
    (8, 1.0, 1e-3, 1),
    (8, 1e-3, 1.0, 2),
    (12, 0.05, 0.05, 3),
    (20, 0.2, 0.08, 1),
    (25, 1e-4, 1e-2, 5),
    (40, 0.001, 0.33, 1),
    (40, 0.0, 0.37, 1),
]


# ---------------------------------------------------------------------------------------------
# 1. Exactness on constants and ramps
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("length", "d2", "sigma2", "delay"), DESIGN_GRID)
def test_design_is_exact_on_constants_and_ramps(length, d2, sigma2, delay):
    design = _design(length, d2, sigma2, delay)
    w = np.array(design.taps)
    assert w.shape == (length,)
    assert np.all(np.isfinite(w))
    total, first_moment = _moments(w)
    assert abs(total) < 1e-12
    assert abs(first_moment + 1.0) < 1e-12
    # The reported residuals describe the same two conditions (sign convention aside).
    assert abs(abs(design.residual_sum) - abs(total)) < 1e-12
    assert abs(design.residual_ramp - (first_moment + 1.0)) < 1e-12
    # The metadata echoes the inputs.
    assert (design.length, design.d2, design.sigma2, design.delay) == (
        length,
        d2,
        sigma2,
        delay,
    )
    assert design.target_lag_samples == delay - 0.5
    # The effective lag: on a constant-jerk ramp the output is the derivative at n − lag.
    n = np.arange(w.size)
    c = 1e-3
    x = 0.5 * c * (100.0 - n) ** 2  # x at sample index 100 − i
    assert float(w @ x) == pytest.approx(c * (100.0 - design.lag_samples), rel=1e-9)
    assert math.isclose(design.worst_case_mse, worst_case_mse(w, d2, sigma2, delay))


@FAST
@given(
    params=st.sampled_from(DESIGN_GRID),
    offset=st.floats(-100.0, 100.0),
    slope=st.floats(-100.0, 100.0),
    n0=st.integers(0, 500),
)
def test_design_output_on_any_ramp_is_its_slope(params, offset, slope, n0):
    w = _taps(*params)
    n = n0 + np.arange(w.size)[::-1]  # sample indices of [x_n, x_{n-1}, ...]
    x = offset + slope * n
    y = float(w @ x)
    # Rounding in the samples themselves limits how exact the result can be.
    scale = abs(offset) + abs(slope) * (n0 + w.size)
    assert math.isclose(y, slope, rel_tol=1e-9, abs_tol=1e-13 * scale + 1e-300)  # denormals


@pytest.mark.parametrize(
    "taps_fn",
    [
        finite_difference,
        least_squares_slope,
        functools.partial(savitzky_golay, polyorder=2),
        functools.partial(savitzky_golay, polyorder=3),
    ],
    ids=["finite_difference", "least_squares", "savgol2", "savgol3"],
)
@pytest.mark.parametrize(("length", "delay"), [(5, 1), (8, 3), (13, 2), (30, 7)])
def test_comparison_filters_are_ramp_exact(taps_fn, length, delay):
    w = taps_fn(length, delay)
    total, first_moment = _moments(w)
    assert abs(total) < 1e-12
    assert abs(first_moment + 1.0) < 1e-12


# ---------------------------------------------------------------------------------------------
# 2. Δ2 = 0 is the least-squares slope
# ---------------------------------------------------------------------------------------------

LS_CASES = [(3, 1), (4, 2), (7, 1), (7, 6), (16, 3), (40, 1), (41, 20)]


@pytest.mark.parametrize(("length", "delay"), LS_CASES)
@pytest.mark.parametrize("sigma2", [0.01, 0.37, 5.0])
def test_zero_d2_gives_least_squares_slope(length, delay, sigma2):
    w = _taps(length, 0.0, sigma2, delay)
    np.testing.assert_allclose(w, least_squares_slope(length, delay), rtol=0, atol=1e-9)
    # Closed form of the least-squares slope in this convention (sample i sits at time -i).
    i = np.arange(length, dtype=float)
    closed = -(i - i.mean()) / np.sum((i - i.mean()) ** 2)
    np.testing.assert_allclose(w, closed, rtol=0, atol=1e-9)


@FAST
@given(
    case=st.sampled_from(LS_CASES),
    seed=st.integers(0, 2**32 - 1),
    amplitude=st.floats(1e-3, 1e3),
)
def test_zero_d2_matches_polyfit_slope_on_random_data(case, seed, amplitude):
    length, delay = case
    w = _taps(length, 0.0, 0.37, delay)
    x = amplitude * np.random.default_rng(seed).standard_normal(length)  # [x_n, x_{n-1}, ...]
    times = -np.arange(length, dtype=float)
    slope = np.polyfit(times, x, 1)[0]
    assert math.isclose(float(w @ x), slope, rel_tol=1e-7, abs_tol=1e-9 * amplitude)
    assert math.isclose(
        float(least_squares_slope(length, delay) @ x),
        slope,
        rel_tol=1e-9,
        abs_tol=1e-12 * amplitude,
    )


# ---------------------------------------------------------------------------------------------
# 3. The thesis's example designs (figures 4.8-4.10)
# ---------------------------------------------------------------------------------------------


def test_thesis_fig_4_8_is_linear_antisymmetric_and_decreasing():
    w = _taps(40, 0.0, 0.37)
    i = np.arange(40, dtype=float)
    slope, intercept = np.polyfit(i, w, 1)
    assert slope < 0
    assert np.max(np.abs(w - (intercept + slope * i))) < 1e-9 * np.max(np.abs(w))
    np.testing.assert_allclose(w, -w[::-1], rtol=0, atol=1e-10)
    assert np.all(np.diff(w) < 0)
    # The outermost samples carry the most weight.
    assert np.argmax(np.abs(w)) in (0, 39)
    assert math.isclose(abs(w[0]), np.max(np.abs(w)), rel_tol=1e-9)


def test_thesis_fig_4_9_decays_smoothly_from_the_newest_sample():
    w = _taps(40, 0.001, 0.33)
    assert w[0] > 0
    assert np.argmax(np.abs(w)) == 0  # largest tap at the newest sample
    # One pronounced zero crossing: among taps that are not small (> 5 % of the first tap)
    # the sign changes exactly once, from + to -.  (The exact optimum also has a tiny positive
    # tail at the far end, < 5 % of w0; see test below.)
    big = w[np.abs(w) > 0.05 * w[0]]
    assert np.count_nonzero(np.diff(np.sign(big))) == 1
    assert big[0] > 0 > big[-1]
    # Smooth: monotone down to a single negative lobe, then monotone back towards zero, with
    # second differences small compared with the first tap.
    k = int(np.argmin(w))
    assert 5 < k < 35
    assert np.all(np.diff(w[: k + 1]) < 0)
    assert np.all(np.diff(w[k:]) > 0)
    assert np.max(np.abs(np.diff(w, 2))) < 0.02 * w[0]
    # Small at the far end.
    assert np.max(np.abs(w[-4:])) < 0.1 * w[0]
    # Not the least-squares slope (Δ2 > 0 moves weight towards the newest samples) and a larger
    # noise gain than it, as the trade-off requires.
    ls = least_squares_slope(40)
    assert w[0] > 1.5 * ls[0]
    assert w @ w > ls @ ls


def test_thesis_fig_4_10_is_concentrated_on_the_first_taps():
    w = _taps(20, 0.2, 0.08)
    energy = w**2
    assert np.sum(energy[:5]) > 0.95 * np.sum(energy)
    assert np.max(np.abs(w[5:])) < 1e-3 * np.max(np.abs(w))
    assert np.argmax(np.abs(w)) == 0
    # Little noise attenuation: the noise gain is far above the 20-tap least-squares filter's.
    ls = least_squares_slope(20)
    assert w @ w > 10 * (ls @ ls)


# ---------------------------------------------------------------------------------------------
# 4. Optimality of J
# ---------------------------------------------------------------------------------------------

OTHERS = {
    "finite_difference": finite_difference,
    "least_squares": least_squares_slope,
    "savgol2": functools.partial(savitzky_golay, polyorder=2),
    "savgol3": functools.partial(savitzky_golay, polyorder=3),
}


@pytest.mark.parametrize("length", [6, 15])
@pytest.mark.parametrize("delay", [1, 2, 3])
@pytest.mark.parametrize("d2", [0.0, 1e-3, 0.05, 1.0])
@pytest.mark.parametrize("sigma2", [1e-3, 0.1, 1.0])
def test_ofd_worst_case_mse_beats_other_differentiators(length, delay, d2, sigma2):
    design = _design(length, d2, sigma2, delay)
    j_ofd = worst_case_mse(design.taps, d2, sigma2, delay)
    for name, fn in OTHERS.items():
        j_other = worst_case_mse(fn(length, delay), d2, sigma2, delay)
        assert j_ofd <= j_other * (1 + 1e-9), (name, j_ofd, j_other)


@FAST
@given(
    params=st.sampled_from(DESIGN_GRID),
    seed=st.integers(0, 2**32 - 1),
    size=st.sampled_from([1e-6, 1e-3, 1e-1, 10.0]),
)
def test_ofd_is_a_minimum_among_ramp_exact_filters(params, seed, size):
    """Moving the taps in any direction that keeps them ramp-exact cannot lower J."""
    length, d2, sigma2, delay = params
    w = _taps(*params)
    basis = _ramp_exact_basis(length)
    if basis.shape[1] == 0:  # pragma: no cover - every grid length is >= 3
        return
    direction = basis @ np.random.default_rng(seed).standard_normal(basis.shape[1])
    direction *= size / np.linalg.norm(direction)
    other = w + direction
    assert abs(np.sum(other)) < 1e-9 and abs(np.arange(length) @ other + 1) < 1e-9
    j_ofd = worst_case_mse(w, d2, sigma2, delay)
    # 1e-7, not 1e-9: the interior-point solver stops within its gap tolerance (the 40-tap
    # fig 4.9 design sits ~1e-8 relative above the true optimum; a 1e-6 step can find that).
    assert j_ofd <= worst_case_mse(other, d2, sigma2, delay) * (1 + 1e-7)


# The certified lower bound on the optimum (what a stored design is checked against on load).


@pytest.mark.parametrize("params", [*DESIGN_GRID, (40, 2e-4, 0.04, 1), (100, 1e-4, 0.1, 2)])
def test_lower_bound_certifies_each_design_as_optimal(params):
    """The bound read off a solved design meets its worst-case MSE: without a solver, numpy
    proves the taps optimal to about 1e-8 (the solver's own tolerance)."""
    _, d2, sigma2, delay = params
    design = _design(*params)
    bound = worst_case_mse_lower_bound(design.taps, d2, sigma2, delay)
    assert bound <= design.worst_case_mse * (1 + 1e-12)
    assert design.worst_case_mse - bound <= 1e-7 * design.worst_case_mse, (
        design.worst_case_mse, bound)


@FAST
@given(
    params=st.sampled_from(DESIGN_GRID),
    seed=st.integers(0, 2**32 - 1),
    size=st.sampled_from([1e-6, 1e-3, 1e-1, 10.0]),
)
def test_lower_bound_from_any_taps_never_exceeds_the_optimum(params, seed, size):
    """Weak duality: whatever ramp-exact taps the dual point is read from, the bound is at most
    the optimum (here: the design's J, itself within ~1e-8 of it)."""
    length, d2, sigma2, delay = params
    basis = _ramp_exact_basis(length)
    direction = basis @ np.random.default_rng(seed).standard_normal(basis.shape[1])
    other = _taps(*params) + direction * (size / np.linalg.norm(direction))
    bound = worst_case_mse_lower_bound(other, d2, sigma2, delay)
    assert bound <= _design(*params).worst_case_mse * (1 + 1e-7)


@pytest.mark.parametrize("d2", [0.0, 0.1, 0.7, 3.0])
@pytest.mark.parametrize("sigma2", [0.01, 0.25, 2.0])
def test_lower_bound_is_the_closed_form_optimum_m3(d2, sigma2):
    s = 3 * sigma2 / (d2**2 + 6 * sigma2)
    optimum = [1 - s, 2 * s - 1, -s]
    j_expected = d2**2 * s**2 + sigma2 * (6 * s**2 - 6 * s + 2)
    assert math.isclose(worst_case_mse_lower_bound(optimum, d2, sigma2, 1), j_expected,
                        rel_tol=1e-12)


@pytest.mark.parametrize("name", sorted(OTHERS))
def test_lower_bound_exposes_a_filter_that_is_not_the_optimum(name):
    """The comparison differentiators are exact on ramps too: only the bound tells that they
    are not the minimax design (J well above what they certify)."""
    length, d2, sigma2, delay = 40, 0.001, 0.33, 1
    taps = OTHERS[name](length, delay)
    j = worst_case_mse(taps, d2, sigma2, delay)
    bound = worst_case_mse_lower_bound(taps, d2, sigma2, delay)
    assert bound <= _design(length, d2, sigma2, delay).worst_case_mse * (1 + 1e-9)
    assert j - bound > 0.05 * j, (name, j, bound)


# ---------------------------------------------------------------------------------------------
# 5. worst_case_mse by hand (m = 3, d = 1)
# ---------------------------------------------------------------------------------------------
#
# Window [x_n, x_{n-1}, x_{n-2}] = [f_0, f_1, f_2] (+ noise); c = [1, -1, 0].
# Ramp-exact filters: w = c - s*[1, -2, 1] for a scalar s (the only direction with
# sum = 0 and sum i*v_i = 0 for m = 3).  The error against the ideal difference is
#   (c - w).f = s*(f_0 - 2 f_1 + f_2) = s * (second difference),  so  worst bias = |s|*Δ2,
# and the noise gain is |w|^2 = (1-s)^2 + (2s-1)^2 + s^2 = 6s^2 - 6s + 2.  Hence
#   J(s) = Δ2^2 s^2 + σ²(6s^2 - 6s + 2).
#
#  * finite difference, s = 0, w = [1, -1, 0]:      J = 0 + σ²(1 + 1)        = 2σ²
#  * least-squares slope, s = 1/2, w = [1/2, 0, -1/2]:
#        bias = Δ2/2, |w|^2 = 1/4 + 0 + 1/4 = 1/2:  J = Δ2²/4 + σ²/2
#  * 2nd-order backward difference, s = -1/2, w = [3/2, -2, 1/2]:
#        bias = Δ2/2, |w|^2 = 9/4 + 4 + 1/4 = 13/2: J = Δ2²/4 + 13σ²/2
#  * the OFD: dJ/ds = 2Δ2² s + σ²(12 s - 6) = 0  =>  s* = 3σ² / (Δ2² + 6σ²).


@pytest.mark.parametrize("d2", [0.0, 0.1, 0.7, 3.0])
@pytest.mark.parametrize("sigma2", [0.01, 0.25, 2.0])
def test_worst_case_mse_hand_worked_m3(d2, sigma2):
    fd = [1.0, -1.0, 0.0]
    ls = [0.5, 0.0, -0.5]
    backward = [1.5, -2.0, 0.5]
    assert math.isclose(worst_case_mse(fd, d2, sigma2, 1), 2 * sigma2, rel_tol=1e-12)
    assert math.isclose(worst_case_mse(ls, d2, sigma2, 1), d2**2 / 4 + sigma2 / 2, rel_tol=1e-12)
    assert math.isclose(
        worst_case_mse(backward, d2, sigma2, 1), d2**2 / 4 + 13 * sigma2 / 2, rel_tol=1e-12
    )
    # The library's own finite difference and least-squares filters are these taps.
    np.testing.assert_allclose(finite_difference(3, 1), fd, atol=1e-15)
    np.testing.assert_allclose(least_squares_slope(3, 1), ls, atol=1e-12)


@pytest.mark.parametrize("d2", [0.0, 0.1, 0.7, 3.0])
@pytest.mark.parametrize("sigma2", [0.01, 0.25, 2.0])
def test_design_m3_matches_closed_form(d2, sigma2):
    s = 3 * sigma2 / (d2**2 + 6 * sigma2)
    expected = np.array([1 - s, 2 * s - 1, -s])
    j_expected = d2**2 * s**2 + sigma2 * (6 * s**2 - 6 * s + 2)
    design = _design(3, d2, sigma2, 1)
    np.testing.assert_allclose(design.taps, expected, rtol=0, atol=1e-6)
    assert math.isclose(design.worst_case_mse, j_expected, rel_tol=1e-8)


def test_worst_case_mse_is_attained_by_an_admissible_signal():
    """J's bias term is the worst case: the sign pattern of the bias weights, used as the
    second differences of a signal, realises it exactly (and no random admissible signal
    exceeds it)."""
    length, d2, sigma2, delay = 12, 0.05, 0.05, 3
    w = _taps(length, d2, sigma2, delay)
    c = finite_difference(length, delay)
    bias_bound = math.sqrt(worst_case_mse(w, d2, sigma2, delay) - sigma2 * (w @ w))

    def window_from_second_differences(h: np.ndarray) -> np.ndarray:
        # f_0 = 0, f_1 - f_0 = 0, then (f_k - f_{k-1}) - (f_{k-1} - f_{k-2}) = h_k.
        first = np.concatenate([[0.0, 0.0], np.cumsum(h)])
        return np.cumsum(first)

    rng = np.random.default_rng(1)
    worst_seen = 0.0
    for _ in range(200):
        f = window_from_second_differences(d2 * rng.choice([-1.0, 1.0], size=length - 2))
        worst_seen = max(worst_seen, abs((c - w) @ f))
    assert worst_seen <= bias_bound * (1 + 1e-9)
    # Exhaustive search is too big for m = 12; take the best sign for each second difference
    # directly: the error (c - w).f is linear in h, so its gradient gives the optimal signs.
    grad = np.array(
        [(c - w) @ window_from_second_differences(np.eye(length - 2)[k]) for k in range(length - 2)]
    )
    f_worst = window_from_second_differences(d2 * np.sign(grad))
    assert math.isclose(abs((c - w) @ f_worst), bias_bound, rel_tol=1e-9)


# ---------------------------------------------------------------------------------------------
# 6. Savitzky-Golay against scipy
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("length", "delay"), [(5, 1), (6, 2), (9, 4), (11, 1), (20, 19)])
def test_savgol_order2_matches_scipy_average_of_adjacent_positions(length, delay):
    # scipy's use='dot' coefficients apply to the window in time order (oldest first), so the
    # newest sample x_n is position m-1 and x_{n-d+1}, x_{n-d} are positions m-d, m-d-1.  For a
    # quadratic fit the derivative is linear in time, so the value at the midpoint equals the
    # mean of the values at the two adjacent integer positions.
    p = length - delay - 1
    lo = savgol_coeffs(length, 2, deriv=1, pos=p, use="dot")
    hi = savgol_coeffs(length, 2, deriv=1, pos=p + 1, use="dot")
    expected = (0.5 * (lo + hi))[::-1]  # to newest-first order
    np.testing.assert_allclose(savitzky_golay(length, delay, 2), expected, rtol=0, atol=1e-10)


@pytest.mark.parametrize("polyorder", [1, 2, 3, 4])
@pytest.mark.parametrize(("length", "delay"), [(7, 1), (9, 3), (12, 6)])
def test_savgol_any_order_matches_scipy_taylor_shift(length, delay, polyorder):
    # For the fitted polynomial P, P'(p + 1/2) = sum_k (1/2)^(k-1)/(k-1)! P^(k)(p), exactly.
    p = length - delay - 1
    expected = np.zeros(length)
    for k in range(1, polyorder + 1):
        coeffs = savgol_coeffs(length, polyorder, deriv=k, pos=p, use="dot")
        expected += 0.5 ** (k - 1) / math.factorial(k - 1) * coeffs
    np.testing.assert_allclose(
        savitzky_golay(length, delay, polyorder), expected[::-1], rtol=0, atol=1e-9
    )


@pytest.mark.parametrize("polyorder", [2, 3])
def test_savgol_is_exact_on_polynomials_of_its_order(polyorder):
    length, delay = 10, 3
    w = savitzky_golay(length, delay, polyorder)
    rng = np.random.default_rng(7)
    coeffs = rng.standard_normal(polyorder + 1)
    poly = np.polynomial.Polynomial(coeffs)
    times = -np.arange(length, dtype=float)  # sample i at time -i
    t0 = -(delay - 0.5)
    assert math.isclose(w @ poly(times), poly.deriv()(t0), rel_tol=1e-9, abs_tol=1e-12)


def test_savgol_rejects_bad_polyorder():
    with pytest.raises(ValueError):
        savitzky_golay(5, 1, polyorder=0)
    with pytest.raises(ValueError):
        savitzky_golay(5, 1, polyorder=5)


# ---------------------------------------------------------------------------------------------
# 7. Noisy analytic signals with known derivatives
# ---------------------------------------------------------------------------------------------

H = 0.01  # sample period, s
T_END = 4.0


def _sin_case():
    amp, omega = 1.0, np.pi
    return (
        lambda t: amp * np.sin(omega * t),
        lambda t: amp * omega * np.cos(omega * t),
        4 * amp * np.sin(omega * H / 2) ** 2,  # max |second difference| of a sampled sinusoid
    )


def _quadratic_case():
    a = 0.5
    return (lambda t: a * t**2 - t + 2, lambda t: 2 * a * t - 1, 2 * a * H**2)


def _exp_case():
    lam = 1.0
    t_last_interior = T_END - 2 * H
    return (
        lambda t: np.exp(lam * t),
        lambda t: lam * np.exp(lam * t),
        # f_{k+1} - 2 f_k + f_{k-1} = exp(lam t_k) * 4 sinh^2(lam h / 2), largest at the end.
        np.exp(lam * t_last_interior) * 4 * np.sinh(lam * H / 2) ** 2,
    )


def _two_tone_case():
    return (
        lambda t: 2 * np.sin(3 * t) + np.cos(1.3 * t),
        lambda t: 6 * np.cos(3 * t) - 1.3 * np.sin(1.3 * t),
        # |second difference| <= sum of each tone's bound.
        2 * 4 * np.sin(3 * H / 2) ** 2 + 4 * np.sin(1.3 * H / 2) ** 2,
    )


SIGNALS = {
    "sin": _sin_case,
    "quadratic": _quadratic_case,
    "exp": _exp_case,
    "two_tone": _two_tone_case,
}


def _apply(taps: np.ndarray, x: np.ndarray) -> np.ndarray:
    """y[k] = taps . [x_n, x_{n-1}, ...] for n = k + m - 1 (full windows only)."""
    return np.convolve(x, taps, mode="valid")


@pytest.mark.parametrize("name", list(SIGNALS))
@pytest.mark.parametrize("sigma", [0.003, 0.03])
@pytest.mark.parametrize("delay", [1, 3])
def test_ofd_on_noisy_analytic_signals(name, sigma, delay):
    f, df, d2 = SIGNALS[name]()
    t = np.arange(0.0, T_END, H)
    clean = f(t)
    assert np.max(np.abs(np.diff(clean, 2))) <= d2 * (1 + 1e-9)  # the bound really holds
    length = 30
    design = _design(length, float(d2), sigma**2, delay)
    w = np.array(design.taps)
    j = design.worst_case_mse

    rng = np.random.default_rng(12345)
    noisy = clean + sigma * rng.standard_normal(t.size)
    n = np.arange(length - 1, t.size)
    truth = H * df((n - delay + 0.5) * H)  # per-sample derivative at the filter's instant

    rms_ofd = np.sqrt(np.mean((_apply(w, noisy) - truth) ** 2))
    fd = finite_difference(length, delay)
    rms_fd = np.sqrt(np.mean((_apply(fd, noisy) - truth) ** 2))
    assert rms_ofd <= 1.25 * math.sqrt(j)
    assert rms_ofd < 0.75 * rms_fd

    # Deterministic part: on the clean signal the deviation from the ideal difference never
    # exceeds the worst-case bias bound that J is built from.
    bias_bound = math.sqrt(max(j - sigma**2 * (w @ w), 0.0))
    deviation = np.abs(_apply(w, clean) - _apply(fd, clean))
    assert np.max(deviation) <= bias_bound * (1 + 1e-6) + 1e-15
    # Noise part: the output noise variance is sigma^2 |w|^2.
    noise_out = _apply(w, noisy - clean)
    assert math.isclose(np.var(noise_out), sigma**2 * (w @ w), rel_tol=0.2)


# ---------------------------------------------------------------------------------------------
# 8. StreamingFIR
# ---------------------------------------------------------------------------------------------

taps_strategy = st.lists(st.floats(-10, 10), min_size=1, max_size=12)
signal_strategy = st.lists(st.floats(-1e3, 1e3), min_size=0, max_size=80)


def _reference(taps: list[float], x: list[float]) -> list[float | None]:
    m = len(taps)
    if len(x) < m:
        return [None] * len(x)
    full = np.convolve(np.asarray(x, dtype=float), np.asarray(taps, dtype=float), mode="valid")
    return [None] * (m - 1) + [float(v) for v in full]


def _assert_outputs_close(got, expected, taps, x):
    assert len(got) == len(expected)
    scale = (np.sum(np.abs(taps)) * (np.max(np.abs(x)) if len(x) else 0.0)) or 1.0
    for g, e in zip(got, expected, strict=True):
        if e is None:
            assert g is None
        else:
            assert g is not None
            assert abs(g - e) <= 1e-12 * scale


@FAST
@given(taps=taps_strategy, x=signal_strategy)
def test_streaming_fir_matches_convolution(taps, x):
    fir = StreamingFIR(taps)
    assert fir.length == len(taps)
    got = []
    for k, v in enumerate(x):
        got.append(fir.push(v))
        assert fir.ready == (k + 1 >= len(taps))
    _assert_outputs_close(got, _reference(taps, x), taps, x)


@FAST
@given(taps=taps_strategy, before=signal_strategy, after=signal_strategy)
def test_streaming_fir_reset_restarts_the_window(taps, before, after):
    fir = StreamingFIR(taps)
    for v in before:
        fir.push(v)
    fir.reset()
    assert not fir.ready
    got = [fir.push(v) for v in after]
    _assert_outputs_close(got, _reference(taps, after), taps, after)


def test_streaming_fir_wraps_the_ring_many_times():
    rng = np.random.default_rng(3)
    taps = rng.standard_normal(7)
    x = rng.standard_normal(5000)
    fir = StreamingFIR(list(taps))
    got = [fir.push(float(v)) for v in x]
    assert got[:6] == [None] * 6
    np.testing.assert_allclose(
        np.array(got[6:], dtype=float), np.convolve(x, taps, mode="valid"), rtol=1e-12, atol=1e-12
    )


def test_streaming_fir_with_an_ofd_reproduces_the_slope_of_a_ramp():
    w = _taps(12, 0.05, 0.05, 3)
    fir = StreamingFIR(list(w))
    outputs = [fir.push(3.0 - 0.25 * k) for k in range(100)]
    assert all(o is None for o in outputs[:11])
    np.testing.assert_allclose(np.array(outputs[11:], dtype=float), -0.25, rtol=1e-9)


def test_streaming_fir_needs_a_tap():
    with pytest.raises(ValueError):
        StreamingFIR([])


# ---------------------------------------------------------------------------------------------
# 9. Input validation and JSON round-trip
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("length", "d2", "sigma2", "delay"),
    [
        (2, 0.1, 0.1, 1),
        (0, 0.1, 0.1, 1),
        (-5, 0.1, 0.1, 1),
        (4.5, 0.1, 0.1, 1),
        (5, 0.1, 0.1, 0),
        (5, 0.1, 0.1, 5),
        (5, 0.1, 0.1, -1),
        (5, 0.1, 0.1, 1.5),
        (5, -1e-9, 0.1, 1),
        (5, float("nan"), 0.1, 1),
        (5, float("inf"), 0.1, 1),
        (5, 0.1, 0.0, 1),
        (5, 0.1, -0.1, 1),
        (5, 0.1, float("nan"), 1),
        (5, 0.1, float("inf"), 1),
    ],
)
def test_design_rejects_invalid_inputs(length, d2, sigma2, delay):
    with pytest.raises(FilterDesignError):
        design_ofd(length, d2, sigma2, delay)


@pytest.mark.parametrize(("length", "delay"), [(5.0, 1), (5, 1.0)])
def test_design_rejects_float_length_and_delay(length, delay):
    # 5.0 is not silently truncated: a typed error, never a TypeError from numpy.
    with pytest.raises(FilterDesignError, match="must be an integer"):
        design_ofd(length, 0.1, 0.1, delay)


def test_design_accepts_the_boundary_inputs():
    # d2 = 0, delay = 1 and delay = m - 1, the smallest length.
    for params in [(3, 0.0, 0.1, 1), (3, 0.1, 0.1, 2), (6, 0.0, 1e-3, 5)]:
        w = _taps(*params)
        total, first_moment = _moments(w)
        assert abs(total) < 1e-12 and abs(first_moment + 1) < 1e-12


def test_filter_design_error_is_a_data_error():
    assert FilterDesignError("x").exit_code == 65


@pytest.mark.parametrize("params", [(3, 0.1, 0.01, 1), (20, 0.2, 0.08, 1), (25, 1e-4, 1e-2, 5)])
def test_json_round_trip(params):
    design = _design(*params)
    data = design.to_json_dict()
    assert isinstance(data["taps"], list) and len(data["taps"]) == design.length
    text = json.dumps(data)
    restored = OFDDesign.from_json_dict(json.loads(text))
    assert restored == design
    assert restored.taps == design.taps
    assert isinstance(restored.taps, tuple)


@pytest.mark.parametrize(
    "bad_taps",
    [
        lambda taps: taps[:-1],
        lambda taps: [*taps, 0.0],
        lambda taps: [],
        lambda taps: [float("nan"), *taps[1:]],
        lambda taps: [*taps[:-1], float("inf")],
        lambda taps: [*taps[:-1], "nan"],
    ],
    ids=["short", "long", "empty", "nan", "inf", "nan-string"],
)
def test_json_rejects_bad_taps(bad_taps):
    data = _design(8, 1.0, 1e-3, 1).to_json_dict()
    data["taps"] = bad_taps(list(data["taps"]))
    with pytest.raises(ValueError):
        OFDDesign.from_json_dict(data)


def test_json_rejects_missing_fields():
    data = _design(8, 1.0, 1e-3, 1).to_json_dict()
    del data["taps"]
    with pytest.raises(KeyError):
        OFDDesign.from_json_dict(data)
    data = _design(8, 1.0, 1e-3, 1).to_json_dict()
    del data["delay"]
    with pytest.raises(TypeError):
        OFDDesign.from_json_dict(data)


# ---------------------------------------------------------------------------------------------
# 10. A long design
# ---------------------------------------------------------------------------------------------


def test_hundred_tap_design_solves():
    design = _design(100, 1e-4, 0.1, 2)
    w = np.array(design.taps)
    assert w.shape == (100,) and np.all(np.isfinite(w))
    assert abs(design.residual_sum) < 1e-9
    assert abs(design.residual_ramp) < 1e-9
    total, first_moment = _moments(w)
    assert abs(total) < 1e-9 and abs(first_moment + 1) < 1e-9
    assert design.worst_case_mse <= worst_case_mse(least_squares_slope(100, 2), 1e-4, 0.1, 2) * (
        1 + 1e-9
    )
    assert design.worst_case_mse <= worst_case_mse(savitzky_golay(100, 2, 2), 1e-4, 0.1, 2) * (
        1 + 1e-9
    )
