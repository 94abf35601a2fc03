"""Named driving programs (``roadfriction simulate --scenario NAME``), deterministic per seed.

- ``thesis``: the thesis's test program (section 5.3): 18 dry and 10 soapy crescendo brakes,
  front-left wheel only, rear wheels rolling freely as the velocity reference. With
  ``--maneuvers N`` the program keeps its proportions in blocks of 9 dry and 5 soapy brakes.
- ``mixed``: blocks of dry road and of reduced-friction road (soapy, which is lubricated, or
  wet, which is not), demands 0.25-0.8, four-wheel braking, an independent ground-speed sensor
  for the velocity.
- ``drift``: dry road only while the tire's slope falls from about 30 to 15 over the drive
  (pressure loss, wear; figure 5.8), to exercise the self-calibration of k*.
- ``fourwheel``: a production car: four-wheel braking with a front bias drawn per drive
  (front share 0.30-0.38 per wheel), rear tyres 5-15 % softer than the fronts, an independent
  ground-speed sensor; blocks of dry, wet and soapy road; demands 0.2-0.85 and speeds
  12-32 m/s, so that many brakes are light.
- ``swap``: the same car; after 40 % of the drive its tyres are swapped for a set 30 % softer
  (winter tyres), dry and soapy blocks on both sets.
- ``production``: the ``fourwheel`` car as it comes from the factory: no independent speed
  sensor (``VehicleSpeed`` carries the ABS unit's mean wheel speed, which slips with the
  wheels), a longitudinal accelerometer with offset, noise, grade and pitch in it, a GNSS speed
  at 10 Hz, 100 ms late, accelerator pedal and drive torque, front-wheel drive, a hilly road.
- ``traction``: the production car on dry and soapy blocks, every brake preceded by an
  acceleration back to speed on its road (so the acceleration after a block's last brake is
  on the next block: the car drives onto it); light brakes on soapy road, so that the
  accelerations carry the evidence there (verdicts while driving, ``estimator.traction``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from service.errors import UsageError
from service.sim.program import BrakeManeuver, DrivingStyle, Program
from service.sim.surface import SURFACES, TireDrift, sample_surface

FRONT_LEFT_SHARE = (1.0, 0.0, 0.0, 0.0)
FOUR_WHEEL_SHARE = (0.35, 0.35, 0.15, 0.15)


class ScenarioError(UsageError):
    """An unknown scenario or impossible parameter (exit 2, as any usage error)."""


def _maneuver(
    index: int, surface: str, demand: float, rng: np.random.Generator, stiffness_factor: float = 1.0
) -> BrakeManeuver:
    sample = sample_surface(SURFACES[surface], rng, stiffness_factor)
    return BrakeManeuver(
        index=index,
        surface=sample,
        peak_demand=demand,
        ramp_s=float(rng.uniform(2.5, 4.0)),
        hold_s=float(rng.uniform(0.3, 0.8)),
        release_s=0.6,
        v_start_mps=float(rng.uniform(20.0, 30.0)),
        cruise_s=float(rng.uniform(1.5, 3.0)),
    )


def thesis(n: int | None, rng: np.random.Generator) -> Program:
    """18 dry + 10 soapy brakes (or ``n`` in blocks of 9 dry / 5 soapy), front-left only."""
    surfaces: list[str] = []
    if n is None:
        surfaces = ["dry"] * 18 + ["soapy"] * 10
    else:
        while len(surfaces) < n:
            surfaces += ["dry"] * 9 + ["soapy"] * 5
        surfaces = surfaces[:n]
    maneuvers = []
    for i, surface in enumerate(surfaces):
        # Dry brakes reach 0.45-0.75 (a third of them prove the road at |µ| ≥ 0.6, calibrating
        # k*); soapy ones 0.42-0.6, some beyond that surface's µmax (ABS).
        demand = rng.uniform(0.45, 0.75) if surface == "dry" else rng.uniform(0.42, 0.6)
        maneuvers.append(_maneuver(i, surface, float(demand), rng))
    return Program("thesis", tuple(maneuvers), "front_left", FRONT_LEFT_SHARE, False)


def mixed(n: int | None, rng: np.random.Generator) -> Program:
    """Blocks of 4-8 brakes on dry and on soapy or wet road, four-wheel braking."""
    count = 60 if n is None else n
    maneuvers: list[BrakeManeuver] = []
    dry = True
    while len(maneuvers) < count:
        block = int(rng.integers(4, 9))
        for _ in range(min(block, count - len(maneuvers))):
            surface = "dry" if dry else str(rng.choice(["soapy", "wet"]))
            demand = float(rng.uniform(0.25, 0.8))
            maneuvers.append(_maneuver(len(maneuvers), surface, demand, rng))
        dry = not dry
    return Program("mixed", tuple(maneuvers), "four_wheel", FOUR_WHEEL_SHARE, True)


def drift(n: int | None, rng: np.random.Generator) -> Program:
    """Dry road while the tire slope falls to half over the drive (figure 5.8)."""
    count = 100 if n is None else n
    wear = TireDrift(count, 0.5)
    maneuvers = [
        _maneuver(i, "dry", float(rng.uniform(0.45, 0.75)), rng, wear.factor(i))
        for i in range(count)
    ]
    return Program("drift", tuple(maneuvers), "front_left", FRONT_LEFT_SHARE, False)


def _production_maneuver(
    index: int, surface: str, rng: np.random.Generator, stiffness_factor: float = 1.0
) -> BrakeManeuver:
    """A brake of everyday driving: demand 0.2-0.85, speed 12-32 m/s, ramps of 1.5-4 s."""
    sample = sample_surface(SURFACES[surface], rng, stiffness_factor)
    return BrakeManeuver(
        index=index,
        surface=sample,
        peak_demand=float(rng.uniform(0.2, 0.85)),
        ramp_s=float(rng.uniform(1.5, 4.0)),
        hold_s=float(rng.uniform(0.3, 1.0)),
        release_s=0.6,
        v_start_mps=float(rng.uniform(12.0, 32.0)),
        cruise_s=float(rng.uniform(1.5, 3.0)),
    )


def _production_car(rng: np.random.Generator) -> tuple[tuple[float, float, float, float],
                                                        tuple[float, float, float, float]]:
    """Brake shares (front bias drawn per drive) and per-wheel tyre factors (rears softer)."""
    front = float(rng.uniform(0.30, 0.38))
    rear = 0.5 - front
    rear_tyre = float(rng.uniform(0.85, 0.95))
    return (front, front, rear, rear), (1.0, 1.0, rear_tyre, rear_tyre)


def _blocks(count: int, rng: np.random.Generator, slippery: tuple[str, ...],
            factor: Callable[[int], float]) -> list[BrakeManeuver]:
    maneuvers: list[BrakeManeuver] = []
    dry = True
    while len(maneuvers) < count:
        block = int(rng.integers(5, 11)) if dry else int(rng.integers(3, 7))
        for _ in range(min(block, count - len(maneuvers))):
            surface = "dry" if dry else str(rng.choice(list(slippery)))
            i = len(maneuvers)
            maneuvers.append(_production_maneuver(i, surface, rng, factor(i)))
        dry = not dry
    return maneuvers


def fourwheel(n: int | None, rng: np.random.Generator) -> Program:
    """A production car: four braked wheels, front-biased shares, softer rear tyres."""
    count = 60 if n is None else n
    shares, tyres = _production_car(rng)
    maneuvers = _blocks(count, rng, ("wet", "soapy", "soapy"), lambda i: 1.0)
    return Program("fourwheel", tuple(maneuvers), "four_wheel", shares, True,
                   wheel_stiffness=tyres)


PRODUCTION_STYLE = DrivingStyle(traction_ramp_s=1.0)
"""Everyday driving: the pedal is applied over a second."""


def production(n: int | None, rng: np.random.Generator) -> Program:
    """A production car with no independent speed sensor: four braked wheels, front-wheel
    drive, the ABS unit's wheel-based reference speed on ``VehicleSpeed``, the accelerometer,
    the powertrain and a GNSS speed on the bus, a hilly road."""
    count = 60 if n is None else n
    shares, tyres = _production_car(rng)
    maneuvers = _blocks(count, rng, ("wet", "soapy", "soapy"), lambda i: 1.0)
    return Program("production", tuple(maneuvers), "four_wheel", shares, False,
                   style=PRODUCTION_STYLE, wheel_stiffness=tyres, drive="front",
                   abs_reference_speed=True, motion_sensors=True, hilly=True)


def traction(n: int | None, rng: np.random.Generator) -> Program:
    """The production car (front-wheel drive, no speed sensor) driving blocks of dry and soapy
    road: every brake is preceded by an acceleration back to speed on its road (traction
    µ 0.12-0.30), so the acceleration after a block's last brake is already on the next block
    (the car drives onto it; the truth file gives each acceleration's road). On dry road a
    third of the brakes are hard (0.65-0.85: they prove it HIGH and calibrate the
    references), the rest light; on soapy road every brake is light (0.15-0.35), so that the
    accelerations carry most of the evidence there."""
    count = 80 if n is None else n
    shares, tyres = _production_car(rng)
    maneuvers: list[BrakeManeuver] = []
    dry = True
    while len(maneuvers) < count:
        block = int(rng.integers(6, 12)) if dry else int(rng.integers(5, 9))
        for _ in range(min(block, count - len(maneuvers))):
            i = len(maneuvers)
            surface = "dry" if dry else "soapy"
            m = _production_maneuver(i, surface, rng)
            hard = dry and rng.uniform() < 1.0 / 3.0
            demand = float(rng.uniform(0.65, 0.85) if hard else rng.uniform(0.15, 0.35))
            maneuvers.append(replace(m, peak_demand=demand,
                                     traction_mu=float(rng.uniform(0.12, 0.30)),
                                     v_start_mps=float(rng.uniform(15.0, 28.0))))
        dry = not dry
    return Program("traction", tuple(maneuvers), "four_wheel", shares, False,
                   style=PRODUCTION_STYLE, wheel_stiffness=tyres, drive="front",
                   abs_reference_speed=True, motion_sensors=True, hilly=True)


SWAP_AT = 0.4
"""Fraction of the ``swap`` drive after which the tyres change."""
SWAP_FACTOR = 0.7


def swap(n: int | None, rng: np.random.Generator) -> Program:
    """The production car; its tyres are changed for a 30 % softer set at 40 % of the drive."""
    count = 100 if n is None else n
    shares, tyres = _production_car(rng)
    at = round(SWAP_AT * count)
    maneuvers = _blocks(count, rng, ("soapy",), lambda i: SWAP_FACTOR if i >= at else 1.0)
    maneuvers = [replace(m, tyre_set=1) if m.index >= at else m for m in maneuvers]
    return Program("swap", tuple(maneuvers), "four_wheel", shares, True, wheel_stiffness=tyres)


SCENARIOS: dict[str, Callable[[int | None, np.random.Generator], Program]] = {
    "thesis": thesis,
    "mixed": mixed,
    "drift": drift,
    "fourwheel": fourwheel,
    "swap": swap,
    "production": production,
    "traction": traction,
}

MAX_MANEUVERS = 100_000


def build_program(name: str, maneuvers: int | None, seed: int) -> Program:
    """The program of scenario ``name``.

    Raises:
        ScenarioError: unknown name, a maneuver count outside 1..100000, or a negative seed
            (numpy's generators take none).
    """
    if seed < 0:
        raise ScenarioError(f"--seed must be a whole number >= 0, not {seed}")
    factory = SCENARIOS.get(name)
    if factory is None:
        raise ScenarioError(
            f"unknown scenario {name!r} (choose from {', '.join(sorted(SCENARIOS))})"
        )
    if maneuvers is not None and not 1 <= maneuvers <= MAX_MANEUVERS:
        raise ScenarioError(f"--maneuvers must be between 1 and {MAX_MANEUVERS}, not {maneuvers}")
    return factory(maneuvers, np.random.default_rng(seed))
