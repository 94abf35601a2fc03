"""Longitudinal wheel slip (thesis eq. 2.2 / 3.12)."""

from __future__ import annotations

import math


def wheel_slip(wheel_speed_mps: float, velocity_mps: float, min_speed_mps: float) -> float | None:
    """Slip s = (rω − v) / max(rω, v), dimensionless; negative when braking.

    Args:
        wheel_speed_mps: circumferential wheel speed rω, m/s (effective radius × angular speed).
        velocity_mps: the wheel centre's ground speed v, m/s, positive forward.
        min_speed_mps: below this the quotient is dominated by sensor resolution (and at
            standstill undefined), so ``None`` is returned.

    A locked wheel (rω = 0) gives −1; a wheel spinning on the spot (v = 0) gives +1.
    """
    if not (0.0 <= wheel_speed_mps < math.inf and 0.0 <= velocity_mps < math.inf):
        return None  # negative, NaN or infinite input
    denominator = wheel_speed_mps if wheel_speed_mps > velocity_mps else velocity_mps
    if denominator < min_speed_mps:
        return None
    return (wheel_speed_mps - velocity_mps) / denominator


def slip_against(slip: float, velocity_mps: float, new_velocity_mps: float,
                 min_speed_mps: float) -> float | None:
    """A slip formed against ``velocity_mps`` formed again against ``new_velocity_mps``: the
    wheel speed recovered from eq. 2.2 (rω = (1 + s)·v braking, v/(1 − s) driving), then
    :func:`wheel_slip` of it. How a bridge's speed correction reaches the points of a fit."""
    wheel = (1.0 + slip) * velocity_mps if slip <= 0.0 else velocity_mps / (1.0 - slip)
    return wheel_slip(wheel, new_velocity_mps, min_speed_mps)

