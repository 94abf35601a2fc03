"""Normal force per wheel: static load plus longitudinal load transfer.

Two models, both driven by the total road force Σ Fξ (N, negative when braking):

* :class:`QuasiStaticLoadTransfer` — the axle load shift in equilibrium, ΔN_front = −F·h/L,
  shared equally by the two wheels of an axle (−m·a·h/L when drag and rolling resistance are
  neglected).
* :class:`PitchLoadTransfer` — the spring-damper pitch/heave model of appendix B (eq. B.5,
  eq. 5.1), integrated at the sample instants; its steady state equals the quasi-static shift.
"""

from __future__ import annotations

import math
from typing import Protocol

from service.config import NormalForceConfig, VehicleConfig


class LoadTransferModel(Protocol):
    """Common interface: one update per sample, normal forces in ``WHEELS`` order, N."""

    def update(self, total_force_n: float, dt_s: float) -> tuple[float, float, float, float]: ...

    def reset(self) -> None: ...


class QuasiStaticLoadTransfer:
    """Equilibrium load transfer; no state, so ``dt_s`` is ignored."""

    __slots__ = ("_gain", "_static")

    def __init__(self, vehicle: VehicleConfig) -> None:
        self._static = vehicle.static_load_n.as_tuple()
        # Per wheel: half of the axle's shift h/L per newton of road force.
        self._gain = 0.5 * vehicle.cg_height_m / vehicle.wheelbase_m

    def reset(self) -> None:
        """Nothing to forget."""

    def update(self, total_force_n: float, dt_s: float) -> tuple[float, float, float, float]:
        """Normal forces for road force ``total_force_n`` (braking, F < 0, loads the front)."""
        shift = -total_force_n * self._gain
        fl, fr, rl, rr = self._static
        return (fl + shift, fr + shift, rl - shift, rr - shift)


class PitchLoadTransfer:
    """Pitch and heave of the sprung mass on four spring-damper corners (appendix B).

    States: heave z (m, up positive) and pitch φ (rad, nose-down positive), both deviations
    from static equilibrium. Suspension compression is −z + l_f·φ at the front and −z − l_r·φ
    at the rear; each axle's two corners push with 2(c·x + d·ẋ). The braking force acts at
    the ground, h below the centre of gravity, so its pitching moment is −F·h (eq. B.5):

        m ż̈ = N_f + N_r,        J φ̈ = −F·h − N_f·l_f + N_r·l_r

    and each wheel's normal force is its static load plus half its axle's spring-damper force
    (eq. 5.1; wheel mass dynamics neglected, as in the thesis). Integrated with semi-implicit
    Euler, sub-stepped so that each step stays well inside the stability limit of the stiffest
    mode.
    """

    __slots__ = (
        "_c", "_d", "_h", "_j", "_lf", "_lr", "_m", "_max_step", "_phi", "_phi_dot",
        "_static", "_z", "_z_dot",
    )

    def __init__(self, vehicle: VehicleConfig, model: NormalForceConfig) -> None:
        self._static = vehicle.static_load_n.as_tuple()
        self._m = vehicle.mass_kg
        self._j = vehicle.pitch_inertia_kgm2
        self._h = vehicle.cg_height_m
        self._lf = vehicle.cg_to_front_axle_m
        self._lr = vehicle.cg_to_rear_axle_m
        self._c = model.suspension_stiffness_n_per_m
        self._d = model.suspension_damping_ns_per_m
        # Fastest mode: ω² ≲ 4c·max(1/m, l²/J); damping adds 4d·max(...). Keep ω·Δt ≤ 0.2.
        stiff = 4 * self._c * max(1 / self._m, max(self._lf, self._lr) ** 2 / self._j)
        damp = 4 * self._d * max(1 / self._m, max(self._lf, self._lr) ** 2 / self._j)
        self._max_step = min(0.2 / math.sqrt(stiff), 0.5 / damp)
        self.reset()

    def reset(self) -> None:
        """Return to static equilibrium."""
        self._z = 0.0
        self._z_dot = 0.0
        self._phi = 0.0
        self._phi_dot = 0.0

    def _axle_forces(self) -> tuple[float, float]:
        x_f = -self._z + self._lf * self._phi
        x_r = -self._z - self._lr * self._phi
        v_f = -self._z_dot + self._lf * self._phi_dot
        v_r = -self._z_dot - self._lr * self._phi_dot
        return (2 * (self._c * x_f + self._d * v_f), 2 * (self._c * x_r + self._d * v_r))

    def update(self, total_force_n: float, dt_s: float) -> tuple[float, float, float, float]:
        """Advance by ``dt_s`` with road force ``total_force_n`` held; return normal forces."""
        steps = max(1, math.ceil(dt_s / self._max_step))
        step = dt_s / steps
        for _ in range(steps):
            n_f, n_r = self._axle_forces()
            z_acc = (n_f + n_r) / self._m
            phi_acc = (-total_force_n * self._h - n_f * self._lf + n_r * self._lr) / self._j
            self._z_dot += z_acc * step
            self._phi_dot += phi_acc * step
            self._z += self._z_dot * step
            self._phi += self._phi_dot * step
        n_f, n_r = self._axle_forces()
        fl, fr, rl, rr = self._static
        return (fl + 0.5 * n_f, fr + 0.5 * n_f, rl + 0.5 * n_r, rr + 0.5 * n_r)


def make_load_transfer(vehicle: VehicleConfig, model: NormalForceConfig) -> LoadTransferModel:
    """The configured normal-force model."""
    if model.model == "pitch":
        return PitchLoadTransfer(vehicle, model)
    return QuasiStaticLoadTransfer(vehicle)
