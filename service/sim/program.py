"""Driving programs of the simulator: crescendo braking maneuvers and the driving between them.

A crescendo brake (thesis section 5.3's test program) raises the friction demand of the braked
wheels linearly over a few seconds to a target, holds it, and releases. Between maneuvers the
front-wheel-drive car accelerates back to its cruising speed and cruises, so that speed is
continuous over the whole drive.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from service.sim.surface import SurfaceSample

BrakeMode = Literal["front_left", "four_wheel"]
DriveLayout = Literal["front", "rear", "all"]


@dataclass(frozen=True)
class BrakeManeuver:
    """One crescendo brake.

    Attributes:
        surface: the road under the car during this maneuver (µmax, stiffness).
        peak_demand: target friction demand |µ| of the most utilised braked wheel.
        ramp_s, hold_s, release_s: the demand profile's phases, s.
        v_start_mps: the speed the car cruises at before braking.
        cruise_s: cruising time before the brake starts (after reaching ``v_start_mps``).
    """

    index: int
    surface: SurfaceSample
    peak_demand: float
    ramp_s: float = 3.0
    hold_s: float = 0.5
    release_s: float = 0.6
    v_start_mps: float = 25.0
    cruise_s: float = 2.0
    tyre_set: int = 0
    """Which set of tyres the car is on (a change of tyre starts a new set)."""
    traction_mu: float | None = None
    """Friction the driven wheels use to accelerate back to ``v_start_mps`` before this brake
    (on this brake's road); ``None``: the program's :class:`DrivingStyle` value."""

    @property
    def duration_s(self) -> float:
        """Brake-on time, s."""
        return self.ramp_s + self.hold_s + self.release_s

    def demand(self, tau: float) -> float:
        """Demanded |µ| at ``tau`` seconds after the brake starts (0 outside the maneuver)."""
        if tau < 0.0:
            return 0.0
        if tau < self.ramp_s:
            return self.peak_demand * tau / self.ramp_s
        tau -= self.ramp_s
        if tau < self.hold_s:
            return self.peak_demand
        tau -= self.hold_s
        if tau < self.release_s:
            return self.peak_demand * (1.0 - tau / self.release_s)
        return 0.0


@dataclass(frozen=True)
class DrivingStyle:
    """How the car drives between maneuvers."""

    traction_mu: float = 0.15        # front-wheel friction used to accelerate back to speed
    traction_ramp_s: float = 0.0
    """Time over which the driver applies the traction (0: at once, as the thesis's programs
    always did; a production driver's pedal takes about a second)."""
    min_speed_after_brake_mps: float = 8.0   # a brake ends early (released) below this speed


@dataclass(frozen=True)
class Program:
    """A whole drive: the maneuvers in order and how they are braked."""

    name: str
    maneuvers: tuple[BrakeManeuver, ...]
    brake_mode: BrakeMode
    brake_share: tuple[float, float, float, float]
    ground_speed_sensor: bool
    style: DrivingStyle = DrivingStyle()
    wheel_stiffness: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    drive: DriveLayout = "front"
    """Driven axle(s): traction between brakes goes through these wheels."""
    abs_reference_speed: bool = False
    """``VehicleSpeed`` carries the ABS unit's reference speed, the mean of the four reported
    wheel speeds (it slips with them), instead of an independent sensor's value."""
    motion_sensors: bool = False
    """The bus also carries ``VehicleAccel`` (10 ms), ``Powertrain`` (20 ms) and ``GnssSpeed``
    (100 ms): :mod:`service.sim.motion_sensors`."""
    hilly: bool = False
    """The road has grade (:class:`service.sim.motion_sensors.GradeProfile`)."""
    """Per-wheel factor on the tyre's stiffness (fl, fr, rl, rr): different tyres or
    pressures front and rear. The truth's k is that of the front-left tyre."""
