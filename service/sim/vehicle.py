"""Longitudinal vehicle dynamics of the simulator: forces, load transfer, wheel kinematics.

Independent of the estimator's own physics on purpose (the estimator must not see, or share the
errors of, the truth it is checked against). The defaults are the thesis's test car (appendix A,
tables A.1-A.2).

Sign conventions: x points forward; a braking tire force is negative, as are braking slip and
µ. Slip s = (rω − v)/v (eq. 2.2), so the wheel turns at ω = v·(1 + s)/r.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G = 9.81


@dataclass(frozen=True)
class VehicleParams:
    """The simulated car. Wheel order fl, fr, rl, rr throughout."""

    mass_kg: float = 2000.0
    cg_to_front_axle_m: float = 1.36
    cg_to_rear_axle_m: float = 1.62
    cg_height_m: float = 0.49
    rolling_resistance_n: float = 172.0   # total, split over the wheels by static load
    drag_coefficient_kg_per_m: float = 0.53
    static_load_n: tuple[float, float, float, float] = (5297.0, 5396.0, 4416.0, 4513.0)
    radius_m: tuple[float, float, float, float] = (0.321, 0.321, 0.321, 0.321)
    pitch_frequency_hz: float = 1.4      # load transfer follows its quasi-static value through
    pitch_damping_ratio: float = 0.5     # a second-order lag (body pitch, appendix B)

    @property
    def wheelbase_m(self) -> float:
        """Distance between the axles, m."""
        return self.cg_to_front_axle_m + self.cg_to_rear_axle_m


@dataclass
class LoadTransfer:
    """Longitudinal load transfer ΔN = m·a·h/L (front gains under braking), reaching its
    quasi-static value through a damped second-order lag like the body's pitch motion."""

    params: VehicleParams
    quasi_static: bool = False
    transfer_n: float = 0.0
    rate_n_per_s: float = 0.0

    def step(self, accel_mps2: float, dt: float) -> tuple[float, float, float, float]:
        """Advance by ``dt`` with the car accelerating at ``accel_mps2``; the wheel loads, N."""
        p = self.params
        target = -p.mass_kg * accel_mps2 * p.cg_height_m / p.wheelbase_m  # > 0 when braking
        if self.quasi_static:
            self.transfer_n = target
        else:
            wn = 2.0 * math.pi * p.pitch_frequency_hz
            acc = wn * wn * (target - self.transfer_n) - 2.0 * p.pitch_damping_ratio * wn * (
                self.rate_n_per_s
            )
            self.rate_n_per_s += acc * dt  # semi-implicit Euler: stable at ms steps
            self.transfer_n += self.rate_n_per_s * dt
        half = 0.5 * self.transfer_n
        n = p.static_load_n
        return (n[0] + half, n[1] + half, n[2] - half, n[3] - half)


def resistance_n(p: VehicleParams, v_mps: float, grade: float = 0.0) -> float:
    """Drag, rolling resistance and grade (positive uphill) opposing the motion, N (> 0)."""
    rolling = p.rolling_resistance_n if v_mps > 0.0 else 0.0
    return p.drag_coefficient_kg_per_m * v_mps * v_mps + rolling + p.mass_kg * G * math.sin(grade)


def wheel_omega(v_mps: float, slip: float, radius_m: float) -> float:
    """Angular speed of a wheel at ``slip`` (eq. 2.2 solved for ω), rad/s."""
    return max(0.0, v_mps * (1.0 + slip) / radius_m)
