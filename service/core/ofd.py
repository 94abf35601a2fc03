"""The Optimal FIR Derivative (Uchanski 2001, sections 4.4-4.5).

A length-m FIR filter ``w`` estimates the derivative of a sampled signal ``f`` from noisy samples
``x = f + noise`` as ``wᵀ[xₙ, xₙ₋₁, …, xₙ₋ₘ₊₁]`` (per sample; divide by the sample period for
physical units). Its target is the "ideal" two-tap difference ``c`` (c[d−1] = 1, c[d] = −1),
the derivative at n − d + ½; the minimax solution smooths across its window, so for a slowly
changing derivative its estimate refers to an instant further back, its group delay
``OFDDesign.lag_samples`` (the estimator aligns slip to that instant).

Knowing only that ``|second difference of f| ≤ Δ2`` and that the noise is white with variance
σ², the worst-case mean squared error of ``w`` is (problem 4.11)

    J(w) = ‖T2ᵀ T1ᵀ (c − w)‖₁² + σ² ‖w‖₂²,

subject to w being exact on constants and ramps (A(c − w) = 0). The OFD is the minimiser,
found by convex optimisation (recipe of section 4.5, steps 4-6).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
import numpy.typing as npt

from service.core.fir import fir_lag
from service.errors import FilterDesignError

FloatArray = npt.NDArray[np.float64]

SOLVER = "CLARABEL"
MAX_LENGTH = 1000
"""The design builds m x m matrices; beyond this it is memory, not a differentiator."""


def ideal_difference(length: int, delay: int) -> FloatArray:
    """The vector ``c`` of the recipe: c[delay−1] = 1, c[delay] = −1, zeros elsewhere."""
    _check_length_delay(length, delay)
    c = np.zeros(length)
    c[delay - 1] = 1.0
    c[delay] = -1.0
    return c


def lower_sum_matrix(length: int) -> FloatArray:
    """``L``: L[i, j] = 1 for 1 ≤ j ≤ i, else 0 (row 0 and column 0 are zero)."""
    lower = np.tril(np.ones((length, length)))
    lower[0, :] = 0.0
    lower[:, 0] = 0.0
    return lower


def bias_matrix(length: int, d2: float) -> FloatArray:
    """``T2ᵀ T1ᵀ`` with T1 = −L and T2 = Δ2·L: maps the error taps c − w to the bias weights."""
    lower = lower_sum_matrix(length)
    t1 = -lower
    t2 = d2 * lower
    return np.asarray(t2.T @ t1.T, dtype=np.float64)


def exactness_matrix(length: int) -> FloatArray:
    """``A = [1ᵀ; (T1·1)ᵀ]``: A(c − w) = 0 makes w exact on constants and ramps."""
    ones = np.ones(length)
    return np.vstack([ones, -lower_sum_matrix(length) @ ones])


def worst_case_mse(taps: npt.ArrayLike, d2: float, sigma2: float, delay: int = 1) -> float:
    """J(w) of problem 4.11 for any taps ``w`` of the same convention (per-sample units²).

    Only meaningful for filters that are exact on ramps (otherwise the true worst case is
    unbounded); :func:`exactness_residual` tells how far a filter is from that.
    """
    w = np.asarray(taps, dtype=np.float64)
    c = ideal_difference(w.size, delay)
    bias = float(np.sum(np.abs(bias_matrix(w.size, d2) @ (c - w))))
    return bias * bias + sigma2 * float(w @ w)


def exactness_residual(taps: npt.ArrayLike, delay: int = 1) -> tuple[float, float]:
    """A(c − w) = (−Σw, Σ i·wᵢ + 1): both zero for a filter exact on constants and ramps."""
    w = np.asarray(taps, dtype=np.float64)
    residual = exactness_matrix(w.size) @ (ideal_difference(w.size, delay) - w)
    return float(residual[0]), float(residual[1])


def worst_case_mse_lower_bound(
    taps: npt.ArrayLike, d2: float, sigma2: float, delay: int = 1
) -> float:
    """A lower bound on the optimum J* of problem 4.11, certified by weak duality and tight
    (to rounding) when ``taps`` are that optimum: ``worst_case_mse(taps, …)`` minus this bound
    is how far ``taps`` can be from optimal, checked with numpy alone (no solver).

    Why it bounds: for any vector y, ‖u‖₁² ≥ 2yᵀu − ‖y‖∞², so for every filter exact on ramps
    J ≥ D(y) = min over A(c − w) = 0 of [2yᵀT2ᵀT1ᵀ(c − w) + σ²‖w‖²] − ‖y‖∞², a quadratic
    minimised in closed form. The dual point y is read off ``taps``: at the optimum y is the
    subgradient multiplier of the stationarity condition T1·T2·y + Aᵀμ = σ²w, which the
    difference structure of T1·T2 = −Δ2·L² inverts exactly (two first differences); and,
    where the bias weights u are clearly non-zero, y = ‖u‖₁·sign(u). The larger of the two
    bounds is returned (both are valid for any taps; each is the tighter in part of the range
    of designs). −inf where neither is finite (for example a Δ2 so small that y overflows).
    """
    w = np.asarray(taps, dtype=np.float64)
    length = w.size
    c = ideal_difference(length, delay)
    bias = bias_matrix(length, d2)
    a = exactness_matrix(length)
    u = bias @ (c - w)
    norm_u = float(np.sum(np.abs(u)))
    y = np.zeros(length)
    with np.errstate(all="ignore"):
        if d2 > 0:
            # Rows i ≥ 1 of the stationarity condition: −Δ2·(L²y)ᵢ + μ₀ − μ₁·i = σ²wᵢ, and row 0
            # gives μ₀ = σ²w₀. L restricted to indices ≥ 1 is a lower triangle of ones, whose
            # inverse is the first difference. μ₁ moves y₁ alone, which enters no bias weight
            # (u₁ is the ramp residual, 0): y₁ = 0 keeps ‖y‖∞ least.
            r = sigma2 * (w[0] - w[1:]) / d2
            y[1:] = np.diff(np.diff(r, prepend=0.0), prepend=0.0)
            y[1] = 0.0
        signed = np.clip(y, -norm_u, norm_u)
        clear = np.abs(u) > 1e-3 * float(np.max(np.abs(u))) if norm_u > 0 else np.zeros(
            length, dtype=bool)
        signed[clear] = norm_u * np.sign(u[clear])
        bounds = [_dual_value(point, c, bias, a, sigma2) for point in (y, signed)]
    finite = [b for b in bounds if math.isfinite(b)]
    return max(finite) if finite else -math.inf


def _dual_value(
    y: FloatArray, c: FloatArray, bias: FloatArray, a: FloatArray, sigma2: float
) -> float:
    """D(y) of :func:`worst_case_mse_lower_bound`, in the error taps e = c − w: the minimum of
    2gᵀe + σ²‖c − e‖² (g = biasᵀy) over Ae = 0 is at the projection of c − g/σ² onto the null
    space of A."""
    g = bias.T @ y
    e0 = c - g / sigma2
    e = e0 - a.T @ np.linalg.solve(a @ a.T, a @ e0)
    return float(2.0 * (g @ e) + sigma2 * np.sum((c - e) ** 2) - np.max(np.abs(y)) ** 2)


@dataclass(frozen=True)
class OFDDesign:
    """A designed filter with the inputs that determine it and its figures of merit."""

    length: int
    d2: float
    sigma2: float
    delay: int
    taps: tuple[float, ...]
    worst_case_mse: float
    residual_sum: float
    residual_ramp: float
    solve_time_s: float
    solver: str
    solver_version: str

    @property
    def target_lag_samples(self) -> float:
        """The design target: the ideal difference's instant, d − ½ samples back."""
        return self.delay - 0.5

    @property
    def lag_samples(self) -> float:
        """The instant the estimate of a slowly changing derivative refers to: the filter's
        low-frequency group delay −½·Σ i²·wᵢ, in samples before the newest one. The minimax
        design trades bias for noise, so it differs from d − ½ (≈ 17.1 for the default design: the
        filter smooths across its window, and its lag moves towards the window's middle)."""
        return fir_lag(self.taps)

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``taps`` as a list)."""
        out = asdict(self)
        out["taps"] = list(self.taps)
        return out

    @classmethod
    def from_json_dict(cls, data: dict[str, Any]) -> OFDDesign:
        """Inverse of :meth:`to_json_dict`; raises ``KeyError``/``TypeError``/``ValueError``."""
        fields = {**data, "taps": tuple(float(t) for t in data["taps"])}
        design = cls(**fields)
        if len(design.taps) != design.length or not all(np.isfinite(design.taps)):
            raise ValueError("taps do not match the design's length or are not finite")
        return design


def solver_version() -> str:
    """cvxpy and solver versions, recorded with every design (which solver made it). Not part
    of the tap cache key: a stored design is checked against its problem instead
    (:func:`worst_case_mse_lower_bound`), so that it serves any installed solver."""
    parts = []
    for dist in ("cvxpy", SOLVER.lower()):
        try:
            parts.append(f"{dist}-{version(dist)}")
        except PackageNotFoundError:
            parts.append(f"{dist}-unknown")
    return "+".join(parts)


def design_ofd(length: int, d2: float, sigma2: float, delay: int = 1) -> OFDDesign:
    """Design the Optimal FIR Derivative (recipe of section 4.5).

    Args:
        length: number of taps m (≥ 3).
        d2: bound Δ2 on |second difference| of the sampled signal, signal units (≥ 0).
        sigma2: noise variance σ² of the samples, signal units² (> 0).
        delay: d ≥ 1; the estimate refers to sample n − d + ½. d = 1 is the thesis's choice;
            a larger d trades lag for lower noise gain.

    Raises:
        FilterDesignError: for inputs outside the ranges above or a solver failure.
    """
    _check_length_delay(length, delay)
    if not (np.isfinite(d2) and d2 >= 0):
        raise FilterDesignError(f"d2 must be a finite number >= 0, got {d2!r}")
    if not (np.isfinite(sigma2) and sigma2 > 0):
        raise FilterDesignError(f"sigma2 must be a finite number > 0, got {sigma2!r}")

    import cvxpy as cp  # deferred: ~1 s import, needed only when a design is not cached

    c = ideal_difference(length, delay)
    bias = bias_matrix(length, d2)
    # Scaled by 1/σ² the objective is ‖w‖² + bias²/σ², whose optimum is ~1/m rather than J
    # (often 1e-5 or less); with gap tolerances tightened to 1e-10 the designs agree with a
    # tight reference solve to ~1e-9 relative (measured up to m = 400).
    scale = 1.0 / sigma2
    w_hat = cp.Variable(length)
    objective = cp.square(cp.norm1(bias @ w_hat)) + sigma2 * cp.sum_squares(c - w_hat)
    problem = cp.Problem(
        cp.Minimize(scale * objective), [exactness_matrix(length) @ w_hat == 0]
    )
    start = time.perf_counter()
    try:
        problem.solve(solver=SOLVER, tol_gap_abs=1e-10, tol_gap_rel=1e-10)
    except cp.error.SolverError:
        try:  # the tight tolerances can stall on extreme inputs: retry with the defaults
            problem.solve(solver=SOLVER)
        except cp.error.SolverError as exc:  # pragma: no cover - solver-internal failure
            raise FilterDesignError(f"solver {SOLVER} failed: {exc}") from exc
    elapsed = time.perf_counter() - start
    if problem.status not in ("optimal", "optimal_inaccurate") or w_hat.value is None:
        raise FilterDesignError(f"solver {SOLVER} returned status {problem.status!r}")
    taps = c - np.asarray(w_hat.value, dtype=np.float64)
    # Project onto the exactness constraints exactly (removes the solver's ~1e-9 residual).
    a = exactness_matrix(length)
    taps = taps + a.T @ np.linalg.solve(a @ a.T, a @ (c - taps))
    res_sum, res_ramp = exactness_residual(taps, delay)
    return OFDDesign(
        length=length,
        d2=float(d2),
        sigma2=float(sigma2),
        delay=delay,
        taps=tuple(float(t) for t in taps),
        worst_case_mse=worst_case_mse(taps, d2, sigma2, delay),
        residual_sum=res_sum,
        residual_ramp=res_ramp,
        solve_time_s=elapsed,
        solver=SOLVER,
        solver_version=solver_version(),
    )


def _check_length_delay(length: int, delay: int) -> None:
    # bool is an int subclass but no length; floats such as 5.0 are rejected, not truncated.
    if not isinstance(length, int) or isinstance(length, bool) or not 3 <= length <= MAX_LENGTH:
        raise FilterDesignError(f"length must be an integer in [3, {MAX_LENGTH}], got {length!r}")
    if not isinstance(delay, int) or isinstance(delay, bool) or not 1 <= delay <= length - 1:
        raise FilterDesignError(f"delay must be an integer in [1, length-1], got {delay!r}")
