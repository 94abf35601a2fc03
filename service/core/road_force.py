"""Road force from differentiated velocity (thesis eq. 4.1 / 5.2) and its split to the wheels."""

from __future__ import annotations

from service.config import WHEELS, BrakingConfig, VehicleConfig


class RoadForce:
    """Sum of the tyres' longitudinal road forces Σ Fξ, N (negative when braking), from the
    car's acceleration (m/s², negative when braking) and speed (m/s).

    Newton's second law, eq. 5.2: m·v̇ = −F_d − F_r + Σ Fξ, so Σ Fξ = m·a + c_d·v² + F_r, with
    aerodynamic drag F_d = c_d·v² and total rolling resistance F_r (both oppose forward motion).
    The estimator calls it on every sample (the parameters are read once here).
    """

    __slots__ = ("_drag", "_mass", "_rolling")

    def __init__(self, vehicle: VehicleConfig) -> None:
        self._mass = vehicle.mass_kg
        self._drag = vehicle.drag_coefficient_kg_per_m
        self._rolling = vehicle.rolling_resistance_n

    def __call__(self, accel_mps2: float, velocity_mps: float) -> float:
        return self._mass * accel_mps2 + self._drag * velocity_mps * velocity_mps + self._rolling


def brake_shares(braking: BrakingConfig) -> tuple[float, float, float, float]:
    """Each wheel's share of the total braking force, in :data:`WHEELS` order (unbraked: 0).

    Valid while the brake torque proportioning is known and ABS is inactive, which holds at the
    low friction demands where the estimator works (section 5.1).
    """
    shares = [0.0, 0.0, 0.0, 0.0]
    for wheel, share in braking.brake_share.items():
        shares[WHEELS.index(wheel)] = share
    return (shares[0], shares[1], shares[2], shares[3])
