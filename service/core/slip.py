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
