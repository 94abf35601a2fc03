"""Road force, eq. 5.2, and brake shares (service/core/road_force.py).

Expected values are worked out by hand from the thesis defaults (appendix A):
m = 2000 kg, l_f = 1.36 m, l_r = 1.62 m (L = 2.98 m), h = 0.49 m, c_d = 0.53 kg/m,
F_r = 172 N, static loads fl/fr/rl/rr = 5297/5396/4416/4513 N (sum 19622 N).
"""

from __future__ import annotations

import pytest

from service.config import BrakingConfig, VehicleConfig
from service.core.road_force import RoadForce, brake_shares

VEH = VehicleConfig()


# ------------------------------------------------------------------- road force, eq. 5.2


def test_total_road_force_by_hand() -> None:
    # Σ Fξ = m·a + c_d·v² + F_r = 2000·(−3) + 0.53·20² + 172
    #      = −6000 + 0.53·400 + 172 = −6000 + 212 + 172 = −5616 N
    assert RoadForce(VEH)(-3.0, 20.0) == pytest.approx(-5616.0, abs=1e-9)


def test_total_road_force_coasting_is_drag_plus_rolling() -> None:
    # Zero road force means the car decelerates by drag and rolling resistance alone:
    # a = −(0.53·25² + 172)/2000 = −(331.25 + 172)/2000 = −0.251625 m/s²
    assert RoadForce(VEH)(-0.251625, 25.0) == pytest.approx(0.0, abs=1e-9)
    # At standstill only rolling resistance and inertia: 2000·1 + 0 + 172 = 2172 N
    assert RoadForce(VEH)(1.0, 0.0) == pytest.approx(2172.0, abs=1e-9)


def test_total_road_force_uses_vehicle_parameters() -> None:
    veh = VehicleConfig(mass_kg=1500.0, drag_coefficient_kg_per_m=0.4, rolling_resistance_n=100.0)
    # 1500·(−2) + 0.4·10² + 100 = −3000 + 40 + 100 = −2860 N
    assert RoadForce(veh)(-2.0, 10.0) == pytest.approx(-2860.0, abs=1e-9)


# ------------------------------------------------------------------------- brake shares


def test_brake_shares_default_front_left_only() -> None:
    assert brake_shares(BrakingConfig()) == (1.0, 0.0, 0.0, 0.0)


def test_brake_shares_follow_wheels_order() -> None:
    cfg = BrakingConfig(
        braked_wheels=["rr", "fl", "fr", "rl"],
        brake_share={"rr": 0.15, "fl": 0.35, "fr": 0.35, "rl": 0.15},
    )
    assert brake_shares(cfg) == (0.35, 0.35, 0.15, 0.15)
    cfg2 = BrakingConfig(braked_wheels=["rl", "fr"], brake_share={"rl": 0.4, "fr": 0.6})
    assert brake_shares(cfg2) == (0.0, 0.6, 0.4, 0.0)
    assert sum(brake_shares(cfg2)) == pytest.approx(1.0)
