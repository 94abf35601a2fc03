"""Other FIR differentiators, built to the OFD's convention for side-by-side comparison.

Every function has one signature, ``(length, delay, ...) -> taps``: taps ``w`` apply to
``[xₙ, xₙ₋₁, …, xₙ₋ₘ₊₁]``, give the derivative per sample at the instant n − delay + ½, and are
exact on ramps, so :func:`service.core.ofd.worst_case_mse` compares them fairly.
"""

from __future__ import annotations

import numpy as np

from service.core.ofd import FloatArray, ideal_difference


def finite_difference(length: int, delay: int = 1) -> FloatArray:
    """The two-tap difference xₙ₋d₊₁ − xₙ₋d, zero-padded to ``length`` taps."""
    return ideal_difference(length, delay)


def least_squares_slope(length: int, delay: int = 1) -> FloatArray:
    """Slope of the least-squares line through all ``length`` samples (the OFD with Δ2 = 0).

    A line's slope is the same at every instant, so ``delay`` does not change the taps.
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
