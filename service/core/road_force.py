"""Road force from differentiated velocity (thesis eq. 4.1 / 5.2) and its split to the wheels."""

from __future__ import annotations

from service.config import WHEELS, BrakingConfig, VehicleConfig


def total_road_force(accel_mps2: float, velocity_mps: float, vehicle: VehicleConfig) -> float:
    """Sum of the tyres' longitudinal road forces Σ Fξ, N (negative when braking).

    Newton's second law, eq. 5.2: m·v̇ = −F_d − F_r + Σ Fξ, so Σ Fξ = m·a + c_d·v² + F_r, with
    aerodynamic drag F_d = c_d·v² and total rolling resistance F_r (both oppose forward motion).
    """
    return (
        vehicle.mass_kg * accel_mps2
        + vehicle.drag_coefficient_kg_per_m * velocity_mps * velocity_mps
        + vehicle.rolling_resistance_n
    )


def brake_shares(braking: BrakingConfig) -> tuple[float, float, float, float]:
    """Each wheel's share of the total braking force, in :data:`WHEELS` order (unbraked: 0).

    Valid while the brake torque proportioning is known and ABS is inactive, which holds at the
    low friction demands where the estimator works (section 5.1).
    """
    shares = [0.0, 0.0, 0.0, 0.0]
    for wheel, share in braking.brake_share.items():
        shares[WHEELS.index(wheel)] = share
    return (shares[0], shares[1], shares[2], shares[3])
