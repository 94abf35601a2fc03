"""Smoothing of the sampled ground speed at the instant the (µ, s) points refer to.

Slip divides a small difference of two speeds by the speed, so the noise of the velocity
sample enters every slip point undamped: 0.03 m/s of ground-speed noise at 25 m/s is a slip
noise of 0.0012, about 10 % of the slip at µ = 0.4 and, over one brake's ramp, a 3-4 % error of
k common to every braked wheel (no fusion across wheels can average it out). The true speed is
smooth (its second difference is the differentiator's Δ2 bound, thesis section 4.5), and the
points are formed L ≈ 17 samples in the past (the differentiator's lag), so samples on both
sides of that instant are available: a least-squares polynomial through the window around it
removes most of the noise and, for a quadratic, no signal that changes like a brake does.

Measured, it does not pay where it was meant to: the slope's error comes from the noise's
low-frequency content over the brake, which a 0.36 s smoother leaves in place, while its bias
at the ramp's corners stays. On the four-wheel programs with a ground-speed sensor it raised
misclassification (fourwheel 10.1 % → 11.3 %, swap 13.4 % → 15.5 %; it helped a little on the
thesis and mixed programs), so it is off by default (``estimator.velocity.smoothing``).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt


def local_poly_taps(length: int, at: float, order: int = 2) -> npt.NDArray[np.float64]:
    """Taps h with Σ hᵢ·x[n−i] = the least-squares polynomial of degree ``order`` through the
    newest ``length`` samples, evaluated ``at`` samples before the newest (h[0] multiplies the
    newest sample, as for the differentiator's taps). Exact for polynomials up to ``order``.

    Raises:
        ValueError: fewer samples than the polynomial has coefficients, or ``at`` outside the
            window.
    """
    if order < 0 or length < order + 1:
        raise ValueError(f"a degree-{order} fit needs at least {order + 1} samples")
    if not (math.isfinite(at) and 0.0 <= at <= length - 1):
        raise ValueError(f"evaluation point {at} is outside the {length}-sample window")
    # Centre the abscissa for conditioning: i − c, c the window's middle.
    c = 0.5 * (length - 1)
    x = np.arange(length, dtype=np.float64) - c
    vander = np.vander(x, order + 1, increasing=True)
    basis = np.array([(at - c) ** p for p in range(order + 1)])
    # h = V (VᵀV)⁻¹ b: the fit's coefficients are (VᵀV)⁻¹Vᵀx, evaluated at `at`.
    h: npt.NDArray[np.float64] = vander @ np.linalg.solve(vander.T @ vander, basis)
    return h

