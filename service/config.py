"""Validated configuration models (pydantic v2).

Every parameter of the estimator lives here with the thesis's value as its default (Uchanski 2001,
appendix A for the vehicle, chapter 5 for the estimator). Field names carry their units
(``mass_kg``, ``period_s``); unknown keys are rejected so that a typo never silently falls back
to a default. Loading a file is an adapter's job: see :mod:`service.io.config_file`.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

G_MPS2 = 9.81
"""Standard gravity, m/s² (static loads against mass)."""

Wheel = Literal["fl", "fr", "rl", "rr"]
WHEELS: tuple[Wheel, ...] = ("fl", "fr", "rl", "rr")
"""Wheel order used everywhere a four-tuple of per-wheel values appears."""

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Fraction = Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class PerWheel(_Model):
    """One value per wheel (front-left, front-right, rear-left, rear-right)."""

    fl: PositiveFloat
    fr: PositiveFloat
    rl: PositiveFloat
    rr: PositiveFloat

    def as_tuple(self) -> tuple[float, float, float, float]:
        """Values in :data:`WHEELS` order."""
        return (self.fl, self.fr, self.rl, self.rr)


class VehicleConfig(_Model):
    """Vehicle parameters; defaults are the thesis's test car (table A.1, A.2).

    Every value is bounded by what a road vehicle can be (a 100 kg micro car to a 60 t truck),
    and the values are checked against each other: the static loads add up to the weight and
    split between the axles as the centre of gravity says, the pitch inertia is the mass at a
    radius of gyration a vehicle can have, the centre of gravity is below the wheelbase's
    height. A value outside these is a unit or typing mistake, not a car.
    """

    mass_kg: Annotated[float, Field(gt=100, lt=60000, allow_inf_nan=False)] = 2000.0
    cg_to_front_axle_m: Annotated[float, Field(gt=0.1, lt=10, allow_inf_nan=False)] = 1.36
    cg_to_rear_axle_m: Annotated[float, Field(gt=0.1, lt=10, allow_inf_nan=False)] = 1.62
    cg_height_m: Annotated[float, Field(gt=0.05, lt=5, allow_inf_nan=False)] = 0.49
    pitch_inertia_kgm2: Annotated[float, Field(ge=5, le=1e6, allow_inf_nan=False)] = 2549.0
    """About the centre of gravity, kg·m² (a car 1500-4000; m·k² with k the radius of
    gyration, 0.3-4 m)."""
    rolling_resistance_n: Annotated[float, Field(ge=0, le=30000, allow_inf_nan=False)] = 172.0
    """Total, N: at most 5 % of the weight (tyres on a road: 0.5-3 %)."""
    drag_coefficient_kg_per_m: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 0.53
    """½·ρ·c_d·A, kg/m (a car 0.3-0.6, a truck up to about 5)."""
    static_load_n: PerWheel = PerWheel(fl=5297.0, fr=5396.0, rl=4416.0, rr=4513.0)
    effective_radius_m: PerWheel = PerWheel(fl=0.321, fr=0.321, rl=0.321, rr=0.321)
    drive: Literal["front", "rear", "all"] = "front"
    """Driven axle (the thesis's car: front-wheel drive). Between brakes the undriven axle
    rolls freely and gives the ground-speed observer its speed; an all-wheel-drive car has
    no such axle (see :class:`GroundSpeedConfig`)."""
    pitch_gradient_deg_per_g: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 1.0
    """Body pitch per g of longitudinal acceleration, degrees (passenger cars 0.5-2). It tilts
    a body-fixed accelerometer during a brake; the ground-speed observer removes it."""

    @property
    def wheelbase_m(self) -> float:
        """Distance between the axles, m."""
        return self.cg_to_front_axle_m + self.cg_to_rear_axle_m

    @model_validator(mode="after")
    def _radius_in_range(self) -> VehicleConfig:
        for wheel, r in zip(WHEELS, self.effective_radius_m.as_tuple(), strict=True):
            if not 0.1 <= r <= 1.0:
                raise ValueError(f"effective_radius_m.{wheel} = {r} m is outside [0.1, 1.0] m")
        return self

    @model_validator(mode="after")
    def _a_vehicle(self) -> VehicleConfig:
        weight = self.mass_kg * G_MPS2
        loads = self.static_load_n.as_tuple()
        total = sum(loads)
        if not 0.5 * weight <= total <= 1.5 * weight:
            raise ValueError(
                f"static_load_n adds up to {total:,.0f} N but mass_kg {self.mass_kg:g} weighs "
                f"{weight:,.0f} N: the four static loads are the car's weight (in N, not kg)")
        for wheel, load in zip(WHEELS, loads, strict=True):
            if load > 0.5 * total:
                raise ValueError(f"static_load_n.{wheel} = {load:g} N is more than half of the "
                                 f"car's {total:,.0f} N: no wheel carries half a car")
        front_share = (loads[0] + loads[1]) / total
        cg_share = self.cg_to_rear_axle_m / self.wheelbase_m
        if abs(front_share - cg_share) > 0.15:
            raise ValueError(
                f"static_load_n puts {front_share:.0%} of the weight on the front axle, but "
                f"the centre of gravity (cg_to_front_axle_m, cg_to_rear_axle_m) puts "
                f"{cg_share:.0%} there: one of them is wrong")
        if self.cg_height_m >= self.wheelbase_m:
            raise ValueError(f"cg_height_m {self.cg_height_m:g} m is not below the wheelbase "
                             f"{self.wheelbase_m:g} m: such a vehicle overturns when it brakes")
        gyration = math.sqrt(self.pitch_inertia_kgm2 / self.mass_kg)
        if not 0.3 <= gyration <= 4.0:
            raise ValueError(
                f"pitch_inertia_kgm2 {self.pitch_inertia_kgm2:g} kg·m² for mass_kg "
                f"{self.mass_kg:g} is a radius of gyration of {gyration:.3g} m; a vehicle's is "
                "0.3-4 m (a car about 1.1 m: 2000 kg, 2500 kg·m²)")
        if self.rolling_resistance_n > 0.05 * weight:
            raise ValueError(
                f"rolling_resistance_n {self.rolling_resistance_n:g} N is more than 5 % of the "
                f"car's weight ({weight:,.0f} N); tyres on a road roll at 0.5-3 %")
        return self


class SamplingConfig(_Model):
    """Nominal sample period of the wheel-speed stream and the limits of acceptable timing."""

    period_s: Annotated[float, Field(ge=0.001, le=0.1, allow_inf_nan=False)] = 0.01
    max_gap_s: Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)] = 0.05
    """A step longer than this (or a timestamp that does not increase) restarts every filter."""

    @model_validator(mode="after")
    def _gap_exceeds_period(self) -> SamplingConfig:
        if self.max_gap_s < 1.5 * self.period_s:
            raise ValueError("max_gap_s must be at least 1.5 x period_s")
        return self


class DifferentiatorConfig(_Model):
    """Optimal FIR Derivative of velocity (thesis section 4.5).

    ``second_difference_bound_mps`` and ``noise_variance_m2ps2`` are in the units of the sampled
    velocity signal (m/s and (m/s)²); defaults are the road-force design of section 4.7.
    """

    length: Annotated[int, Field(ge=3, le=400)] = 40
    second_difference_bound_mps: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 2e-4
    noise_variance_m2ps2: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 0.04
    delay_samples: Annotated[int, Field(ge=1)] = 1

    @model_validator(mode="after")
    def _delay_fits(self) -> DifferentiatorConfig:
        if self.delay_samples > self.length - 1:
            raise ValueError("delay_samples must be at most length - 1")
        return self


class VelocityConfig(_Model):
    """Where the vehicle's ground speed comes from.

    ``reference_wheels``: the mean of these wheels' circumferential speeds (the thesis's setup:
    rear wheels roll freely while only the front-left wheel brakes). Empty: a separate velocity
    input (radar, GNSS or the vehicle's speed observer) is used.
    """

    reference_wheels: list[Wheel] = ["rl", "rr"]
    wheel_speed_lag_s: Annotated[float, Field(ge=0, le=0.1, allow_inf_nan=False)] = 0.005
    """How long before its frame's timestamp a wheel-speed value was measured (a speed
    averaged over a 10 ms report period refers to its middle, 5 ms back). A separate ground
    speed is advanced to that instant; reference wheels share it and need no correction."""
    smoothing: bool = False
    """Smooth the ground speed at the points' instant with a quadratic least-squares fit over
    the samples around it (:mod:`service.core.smoothing`); off (default): linear
    interpolation. Off because the regression already averages the noise over the brake and
    the gain is mixed (``docs/results/production.md``, variant "speed smoothing on"): with it
    1.5 % / 1.8 % misclassified on the thesis / mixed programs against 2.0 % / 2.4 %, but
    11.3 % / 15.5 % on fourwheel / swap against 10.1 % / 13.4 %."""


class GroundSpeedConfig(_Model):
    """The ground-speed observer (:mod:`service.core.ground_speed`): the car's longitudinal
    accelerometer integrated through a brake, its offset learned between brakes from wheels
    that cannot be slipping much. Used when ``can.acceleration`` is mapped and
    ``estimator.velocity.reference_wheels`` is empty."""

    accel_noise_mps2: Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)] = 0.05
    """RMS noise of one accelerometer value, m/s²."""
    accel_period_s: Annotated[float, Field(ge=0.001, le=0.5, allow_inf_nan=False)] = 0.01
    """The accelerometer's sample period, s."""
    accel_latency_s: Annotated[float, Field(ge=0, le=0.5, allow_inf_nan=False)] = 0.025
    """How far the accelerometer's value lags the car (its filter, plus half a sample), s:
    the integrated speed is advanced by it (uncorrected, 20 ms at 0.4 g is 0.08 m/s, a third
    of the slip measured at µ 0.4 and 25 m/s)."""
    bias_walk_mps2_per_sqrt_s: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.005
    """How fast the offset (sensor drift and road grade together) may wander, m/s²/√s. Hilly
    roads need more (grade changes are offset changes to a body-fixed sensor)."""
    bias_rate_walk_mps3_per_sqrt_s: Annotated[
        float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.002
    """How fast the offset's trend may change, m/s³/√s: the trend carries a steadily changing
    grade through a brake (0: no trend, the offset is held through the brake)."""
    initial_bias_mps2: Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)] = 0.3
    """Standard deviation of the offset before anything was learned, m/s²."""
    wheel_noise_mps: Annotated[float, Field(gt=0, le=2, allow_inf_nan=False)] = 0.03
    """RMS noise of one wheel speed used as ground speed, m/s."""
    pitch_uncertainty: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.3
    """Fraction of ``vehicle.pitch_gradient_deg_per_g`` that is not known; its effect is
    added to the speed's uncertainty."""
    sensor_noise_mps: Annotated[float, Field(gt=0, le=2, allow_inf_nan=False)] = 0.03
    """RMS noise of ``can.velocity`` when it is an independent ground-speed sensor, m/s."""
    gnss_noise_mps: Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)] = 0.1
    """RMS noise of one ``can.gnss_speed`` value, m/s."""
    gnss_latency_s: Annotated[float, Field(ge=0, le=2, allow_inf_nan=False)] = 0.1
    """How long before its frame a GNSS speed was measured, s."""
    brake_decel_mps2: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 0.6
    """Without a mapped brake switch, a deceleration beyond this counts as braking (the wheels
    are then not trusted), m/s²."""
    drive_accel_mps2: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 0.4
    """Without a mapped pedal or drive torque, an acceleration beyond this counts as driving,
    m/s²."""
    pedal_threshold: Annotated[float, Field(ge=0, le=100, allow_inf_nan=False)] = 2.0
    """An accelerator pedal above this (the signal's unit, usually %) is driving."""
    torque_threshold_nm: Annotated[float, Field(ge=0, le=10000, allow_inf_nan=False)] = 30.0
    """A drive torque above this is driving, N·m."""
    max_uncertainty_ratio: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.5
    """A brake whose ground-speed uncertainty exceeds this fraction of the slip speed it
    measures at µcut (|µcut|/k·v) gives no verdict. Chosen on the production program's tuning
    drive (seed 1, 120 brakes): at 0.3 2 % misclassified with 55 % coverage, at 0.5 2.6 %
    with 68 %, at 0.8 3.8 % with 70 % and a first dangerous error."""


class BrakingConfig(_Model):
    """Which wheels brake and how the total braking force is shared among them."""

    braked_wheels: list[Wheel] = ["fl"]
    brake_share: dict[Wheel, Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]] = {
        "fl": 1.0
    }

    @model_validator(mode="after")
    def _shares_consistent(self) -> BrakingConfig:
        if not self.braked_wheels:
            raise ValueError("braked_wheels must name at least one wheel")
        if len(set(self.braked_wheels)) != len(self.braked_wheels):
            raise ValueError("braked_wheels lists a wheel twice")
        if set(self.brake_share) != set(self.braked_wheels):
            raise ValueError("brake_share must have exactly one entry per braked wheel")
        total = sum(self.brake_share.values())
        if abs(total - 1.0) > 1e-6:
            raise ValueError(f"brake_share values must add up to 1 (they add up to {total:g})")
        return self


class NormalForceConfig(_Model):
    """Normal-force model: quasi-static load transfer, or the pitch model of appendix B."""

    model: Literal["quasi_static", "pitch"] = "quasi_static"
    suspension_stiffness_n_per_m: Annotated[float, Field(ge=1000, le=2e6,
                                                         allow_inf_nan=False)] = 30000.0
    """Per-wheel spring rate c of eq. 5.1 (not given in the thesis; a mid-size car's value;
    cars 15-300 kN/m)."""
    suspension_damping_ns_per_m: Annotated[float, Field(ge=100, le=2e5,
                                                        allow_inf_nan=False)] = 3000.0
    """Per-wheel damper rate d of eq. 5.1 (not given in the thesis; a mid-size car's value)."""


class SlipConfig(_Model):
    """Slip computation (eq. 2.2): below ``min_speed_mps`` slip is undefined and not used."""

    min_speed_mps: Annotated[float, Field(gt=0.1, le=30, allow_inf_nan=False)] = 3.0


class RLSConfig(_Model):
    """Recursive least squares for s = θ1·µ + θ2 (k = 1/θ1, δ = θ2), section 2.2.3."""

    forgetting_factor: Annotated[float, Field(gt=0.9, le=1.0, allow_inf_nan=False)] = 1.0
    initial_covariance: Annotated[float, Field(ge=1, le=1e9, allow_inf_nan=False)] = 1e4
    min_points: Annotated[int, Field(ge=3, le=100_000)] = 10
    min_mu_span: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.1
    """The fitted points' µ must span at least this much before k is trusted."""


class ManeuverConfig(_Model):
    """Braking-maneuver segmentation and the friction demand at which k is read."""

    start_mu: Annotated[float, Field(gt=0, lt=0.5, allow_inf_nan=False)] = 0.05
    end_mu: Annotated[float, Field(gt=0, lt=0.5, allow_inf_nan=False)] = 0.03
    end_hold_s: Annotated[float, Field(ge=0, le=5, allow_inf_nan=False)] = 0.2
    max_duration_s: Annotated[float, Field(gt=0.5, le=120, allow_inf_nan=False)] = 20.0
    mu_cut: Annotated[float, Field(gt=0.05, lt=1.5, allow_inf_nan=False)] = 0.4
    light_mu_cut: Annotated[float, Field(gt=0.05, lt=1.5, allow_inf_nan=False)] | None = 0.25
    """Second, lower friction demand at which k is also read, so that light brakes (demand
    between this and ``mu_cut``) get a verdict against their own reference; ``null`` turns
    the light tier off."""
    max_slip: Annotated[float, Field(gt=0.01, lt=1, allow_inf_nan=False)] = 0.15
    """|slip| beyond this marks the wheel unstable (locking): later points are not fitted."""
    max_slip_rate_per_s: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] = 2.0
    """|d slip/dt| beyond this marks the wheel unstable (a wheel running away into lock)."""

    @model_validator(mode="after")
    def _hysteresis(self) -> ManeuverConfig:
        if self.end_mu > self.start_mu:
            raise ValueError("end_mu must not exceed start_mu")
        if self.mu_cut <= self.start_mu:
            raise ValueError("mu_cut must exceed start_mu")
        if self.light_mu_cut is not None and not self.start_mu < self.light_mu_cut < self.mu_cut:
            raise ValueError("light_mu_cut must lie between start_mu and mu_cut")
        return self


class TractionConfig(_Model):
    """Verdicts while driving: the slip slope of the driven wheels during an acceleration of a
    two-wheel-drive car, whose undriven axle gives the ground speed (the thesis's "future
    work"). The driven wheels carry the whole force F = m·a + drag + rolling resistance (eq.
    5.2), shared equally (an open differential); µ and slip are positive. Demands reach only
    0.1-0.3, so the tier has its own µcut and its own reference, calibrated from accelerations
    whose k the braking reference shows to be a dry road's. A traction verdict says REDUCED
    (or, with ``high_ratio``, HIGH) and fuses with the braking verdicts into the one
    published class (``basis`` "traction_ratio")."""

    enabled: bool = False
    """On: accelerations give verdicts too. Off by default, so that a configuration written
    for braking keeps publishing exactly what it did; ``examples/production_car.yaml`` turns
    it on. Not with reference wheels that are driven; on an all-wheel-drive car the ground
    speed's uncertainty decides (the observer has no free axle while driving)."""
    start_mu: Annotated[float, Field(gt=0, lt=0.5, allow_inf_nan=False)] = 0.07
    """An acceleration starts when the driven wheels' µ rises above this (above cruising's
    drag and rolling resistance, about 0.04-0.06)."""
    end_mu: Annotated[float, Field(gt=0, lt=0.5, allow_inf_nan=False)] = 0.05
    end_hold_s: Annotated[float, Field(ge=0, le=5, allow_inf_nan=False)] = 0.2
    max_duration_s: Annotated[float, Field(gt=0.5, le=120, allow_inf_nan=False)] = 20.0
    mu_cut: Annotated[float, Field(gt=0.05, lt=1.0, allow_inf_nan=False)] = 0.2
    """µ at which the traction slope is read. Chosen on the traction program's tuning drive
    (seed 1, 80 brakes): at 0.15 (the fit spans 0.07-0.15) 8 of 41 dry accelerations were
    called REDUCED, at 0.2 none, with 4 of 6 soapy blocks found within 3 accelerations."""
    min_mu_span: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.06
    """The fitted points' µ must span this much (the traction range is narrow)."""
    max_slip: Annotated[float, Field(gt=0.01, lt=1, allow_inf_nan=False)] = 0.15
    max_slip_rate_per_s: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] = 2.0
    reduced_ratio: Fraction = 0.85
    """k/k*_traction at or below this is REDUCED, if k is also below the braking reference k*
    of the driven wheels (the two references agree). Until three accelerations have
    calibrated k*_traction, k against the ``calibration_band``'s lower edge times the braking
    k* (proven by hard brakes or still the factory value; ``basis`` "traction_provisional")."""
    high_ratio: Annotated[float, Field(gt=0, lt=2, allow_inf_nan=False)] | None = None
    """Above this an acceleration says HIGH; ``null`` (default): it never promises HIGH (an
    acceleration proves no high µmax, and its fit spans a narrow µ range)."""
    calibration_band: tuple[PositiveFloat, PositiveFloat] = (0.95, 1.6)
    """An acceleration calibrates the traction reference only if its k lies within this band,
    as multiples of the braking reference k* of the driven wheels (the factory k* until
    brakes have calibrated it). The braking reference is proven by hard brakes; a tyre's
    slope at the traction tier's µcut is at least its slope at the braking µcut on a dry road
    (the secant effect lowers the slope as µ rises), and a lubricated road's is lower (softer
    at low slip): so the band keeps the accelerations on soapy road, which a window after a
    HIGH brake let in whenever the car drove onto the next block, and the wild fits out.
    Chosen on the development seeds 1-5 of the traction program."""
    calibration_window_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] | None = (
        None)
    """Also require that the acceleration ends within this long after a braking verdict found
    the road HIGH (and before any REDUCED verdict since); ``null`` (default): the band alone
    decides."""
    scatter_floor: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] = 0.10
    """The traction reference's smallest relative scatter. One acceleration's k scatters
    about 10-15 % (a narrow µ span, the observer's speed), against 3 % for a hard brake's:
    with the braking floor two high fits in a row read as a stiffer tyre and restarted it."""
    k_star_factory: Annotated[float, Field(gt=1, lt=1000, allow_inf_nan=False)] | None = None
    """The traction reference before calibration; ``null``: ``classifier.k_star_factory``."""

    @model_validator(mode="after")
    def _ordered(self) -> TractionConfig:
        if self.end_mu > self.start_mu:
            raise ValueError("end_mu must not exceed start_mu")
        if self.mu_cut <= self.start_mu:
            raise ValueError("mu_cut must exceed start_mu")
        if self.high_ratio is not None and self.high_ratio <= self.reduced_ratio:
            raise ValueError("high_ratio must be above reduced_ratio")
        low, high = self.calibration_band
        if not low < high:
            raise ValueError("calibration_band must be (low, high) with low < high")
        return self


class ClassifierConfig(_Model):
    """Relative-threshold classification (sections 5.5.2-5.5.3)."""

    k_star_factory: Annotated[float, Field(gt=1, lt=1000, allow_inf_nan=False)] = 30.0
    high_ratio: Fraction = 0.94
    low_ratio: Fraction | None = None
    """Optional LOW level: k_µcut / k* below this is LOW instead of REDUCED."""
    high_bound_mu: Annotated[float, Field(gt=0.1, lt=2, allow_inf_nan=False)] = 0.71
    """µmax that a HIGH verdict promises; a stable demand beyond it proves HIGH on its own."""
    max_age_s: Annotated[float, Field(gt=0, le=86400, allow_inf_nan=False)] = 600.0
    """An estimate older than this is no longer the road under the car (at most a day)."""
    light_high_ratio: Annotated[float, Field(gt=0, lt=2, allow_inf_nan=False)] | None = None
    """The light tier's HIGH line (k at ``maneuver.light_mu_cut`` over its own reference);
    ``null``: a light brake never says HIGH. Its fit spans half the µ range of a 0.4 fit, and
    with a ground-speed sensor's noise its ratio scatters ±15 % on dry road: on the simulated
    four-wheel drives a HIGH line let lubricated light brakes through."""
    light_reduced_ratio: Fraction = 0.85
    """The light tier's REDUCED line: a light brake whose ratio is at or below it is REDUCED
    (evidence of a slippery road); between the two lines it gives no verdict. Chosen on the
    four-wheel tuning drives (seeds 211-213): at 0.90 a tenth more of the dry light brakes
    were called REDUCED for two points more coverage."""
    outlier_tolerance: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.12
    """A wheel whose ratio k/k*ᵢ is further than this (in log, ≈ 12 %) from the wheels' weighted
    median is left out of the vehicle's ratio (a single wheel's outlier must not decide)."""
    max_plausible_mu: Annotated[float, Field(gt=0.5, le=3, allow_inf_nan=False)] = 1.3
    """A held friction demand beyond this is no road tyre's: the maneuver's inputs are wrong."""
    plausible_k: tuple[
        Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)],
        Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)],
    ] = (5.0, 100.0)
    """Range of slip slopes a passenger-car tyre can have (µ per unit slip)."""
    max_wheel_spread: Annotated[float, Field(gt=0, le=3, allow_inf_nan=False)] = 0.35
    """Trusted wheels whose ratios span more than this (in log, ≈ 42 %) disagree far beyond
    their scatter: the maneuver gives no verdict."""

    @model_validator(mode="after")
    def _ratios_ordered(self) -> ClassifierConfig:
        if self.low_ratio is not None and self.low_ratio >= self.high_ratio:
            raise ValueError("low_ratio must be below high_ratio")
        if self.light_high_ratio is not None and self.light_high_ratio <= self.light_reduced_ratio:
            raise ValueError("light_high_ratio must be above light_reduced_ratio")
        if self.plausible_k[0] >= self.plausible_k[1]:
            raise ValueError("plausible_k must be [low, high] with low < high")
        if not self.plausible_k[0] <= self.k_star_factory <= self.plausible_k[1]:
            raise ValueError(f"k_star_factory {self.k_star_factory:g} is outside plausible_k "
                             f"{list(self.plausible_k)}: the factory reference would be "
                             "called implausible")
        return self


class CalibrationConfig(_Model):
    """Self-calibration of k* from maneuvers that prove a high-friction road (section 5.5.3)."""

    mu_cal: Annotated[float, Field(gt=0.1, lt=2, allow_inf_nan=False)] = 0.6
    buffer_maneuvers: Annotated[int, Field(ge=1, le=1000)] = 20
    """Demand-proven maneuvers whose k the reference k* is formed from."""
    memory_maneuvers: Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)] | None = 20.0
    """Age (in brakes) at which a buffered brake's weight in k* has fallen to 1/e; ``null``:
    every buffered brake counts alike."""
    scatter_floor: Annotated[float, Field(gt=0, le=0.5, allow_inf_nan=False)] = 0.03
    """Smallest maneuver-to-maneuver scatter of log k assumed (the robust scale's floor)."""
    change_threshold: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 6.0
    """CUSUM alarm level, in scatters: a step in k on demand-proven brakes beyond it is a
    change of tyre, and the reference restarts from the new evidence."""
    change_drift: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 0.5
    """CUSUM allowance per brake, in scatters (steps smaller than this are not accumulated)."""
    offset_maneuvers: Annotated[int, Field(ge=1, le=10000)] = 20
    """Maneuvers over which each wheel's factor against the vehicle reference is averaged."""


class FilesConfig(_Model):
    """Where the adapters keep state. Relative paths are relative to the config file."""

    state_file: str = "/var/lib/roadfriction/calibration.json"
    tap_cache_dir: str = "/var/cache/roadfriction"


CanName = Annotated[str, Field(min_length=1, max_length=256)]
INPUT_CYCLE_S = (0.001, 10.0)
"""Cycle times a vehicle's input message can have, s (``GenMsgCycleTime`` is in ms)."""
OUTPUT_CYCLE_S = (0.01, 10.0)
"""Cycle times the published frame may have, s: at 10 ms it is 100 frames/s, about 3 % of a
500 kbit/s bus; faster, a catch-up after a stall floods the bus."""
SpeedUnitName = Literal["km/h", "m/s", "mph", "rad/s", "rpm"]
"""Speed units of wheel-speed and velocity signals (their spellings and conversions:
:mod:`service.can.units`)."""


class WheelSignalConfig(_Model):
    """The DBC signal carrying one wheel's speed.

    ``unit``: the signal's speed unit; default: the DBC's unit string (km/h, m/s, mph, rad/s,
    rpm and common spellings). Angular units are turned into rω with the wheel's effective
    radius.
    """

    message: CanName
    signal: CanName
    unit: SpeedUnitName | None = None


class QualifierSignalConfig(_Model):
    """A validity signal in the same message: the value is used only while the raw qualifier is
    one of ``ok_raw``."""

    signal: CanName
    ok_raw: list[Annotated[int, Field(ge=0, le=0xFFFFFFFF)]] = Field(default=[0], min_length=1)


class VelocitySignalConfig(_Model):
    """A separate ground-speed signal (used when ``estimator.velocity.reference_wheels`` is
    empty)."""

    message: CanName
    signal: CanName
    unit: SpeedUnitName | None = None
    qualifier: QualifierSignalConfig | None = None
    kind: Literal["ground", "wheel_based"] = "ground"
    """``ground``: an independent sensor (radar, optical, GNSS-aided); ``wheel_based``: the
    ABS unit's reference speed, computed from the wheel speeds, which slips with them during a
    brake and is no ground speed then (a car like that needs ``can.acceleration``)."""


class AccelerationSignalConfig(_Model):
    """The car's longitudinal accelerometer (the ESC's sensor cluster).

    The product's convention is forward positive (a brake is negative), in m/s²: ``sign: -1``
    for a signal that reads deceleration positive, ``unit: g`` for one in g, ``offset_mps2``
    subtracted after scaling (a known mounting offset; the observer learns the rest).
    """

    message: CanName
    signal: CanName
    unit: Literal["m/s^2", "g"] | None = None
    sign: Literal[1, -1] = 1
    offset_mps2: Annotated[float, Field(ge=-5, le=5, allow_inf_nan=False)] = 0.0
    valid_range: tuple[
        Annotated[float, Field(ge=-100, le=100, allow_inf_nan=False)],
        Annotated[float, Field(ge=-100, le=100, allow_inf_nan=False)],
    ] | None = None
    """Physical range of valid values in the signal's own unit and sign (default: the DBC's
    range). For DBCs whose range is wrong for the signal: the RAV4's ``ACCEL_X`` says
    [0, 65535] m/s², which would drop every negative reading."""

    @model_validator(mode="after")
    def _range_ordered(self) -> AccelerationSignalConfig:
        if self.valid_range is not None and not self.valid_range[0] < self.valid_range[1]:
            raise ValueError("valid_range must be [low, high] with low < high")
        return self


class DriveSignalsConfig(_Model):
    """Optional powertrain signals of one message: while the pedal is pressed or torque is
    delivered the driven wheels carry traction slip and are not a ground speed."""

    message: CanName
    accel_pedal: CanName | None = None
    drive_torque: CanName | None = None


class PositionSignalsConfig(_Model):
    """A GNSS position in one message of the vehicle's DBC: latitude and longitude in degrees
    (north and east positive, WGS-84; the DBC's factor and offset give degrees), and
    optionally the receiver's fix quality (0: no fix; a position is used only with a fix
    above 0). Each maneuver event carries the position at its middle."""

    message: CanName
    latitude: CanName
    longitude: CanName
    fix: CanName | None = None


class BrakeSignalsConfig(_Model):
    """Optional brake signals of one message. ABS activity makes the output qualifier
    NOT_WITHIN_SPEC (the method assumes ordinary, unmodulated braking)."""

    message: CanName
    switch: CanName | None = None
    pressure: CanName | None = None
    abs_active: CanName | None = None


class CounterConfig(_Model):
    """An alive counter: values 0 … modulus − 1, stepping by one per frame."""

    signal: CanName
    modulus: Annotated[int, Field(ge=2, le=1 << 16)] = 15
    max_delta: Annotated[int, Field(ge=1, le=1 << 15)] = 3

    @model_validator(mode="after")
    def _delta_below_modulus(self) -> CounterConfig:
        if self.max_delta >= self.modulus:
            raise ValueError(f"max_delta {self.max_delta} must be below modulus "
                             f"{self.modulus}: every step would pass the check")
        return self


class ChecksumConfig(_Model):
    """A checksum signal (one whole byte). ``data_id``: the E2E data ID; default: the message's
    ``E2EDataID`` attribute in the DBC."""

    signal: CanName
    algorithm: Literal["e2e_crc8_j1850", "toyota"]
    data_id: Annotated[int, Field(ge=0, le=0xFFFF)] | None = None


class MessageConfig(_Model):
    """Per-message timing and integrity of a mapped input message.

    ``cycle_time_s``: default the DBC's ``GenMsgCycleTime``; a message is fresh while younger
    than ``timeout_cycles`` cycles.
    """

    cycle_time_s: Annotated[float, Field(ge=INPUT_CYCLE_S[0], le=INPUT_CYCLE_S[1],
                                         allow_inf_nan=False)] | None = None
    """A vehicle's CAN messages repeat every 1 ms to 10 s."""
    timeout_cycles: Annotated[float, Field(ge=1, le=1000, allow_inf_nan=False)] = 10.0
    counter: CounterConfig | None = None
    checksum: ChecksumConfig | None = None


class OutputConfig(_Model):
    """The published frame. ``dbc``: default the project DBC shipped with the package."""

    dbc: str | None = None
    message: CanName = "RoadFriction"
    data_id: Annotated[int, Field(ge=0, le=0xFFFF)] | None = None
    cycle_time_s: Annotated[float, Field(ge=OUTPUT_CYCLE_S[0], le=OUTPUT_CYCLE_S[1],
                                         allow_inf_nan=False)] | None = None
    """The frame goes out every 10 ms to 10 s (a faster one only loads the bus: the estimate
    changes once per brake)."""


class BusConfig(_Model):
    """The python-can bus the daemon opens (``interface`` and ``channel`` as in python-can)."""

    interface: CanName = "socketcan"
    channel: CanName = "can0"


def _default_wheels() -> dict[Wheel, WheelSignalConfig]:
    return {
        w: WheelSignalConfig(message="WheelSpeeds", signal=f"WheelSpeed{w.upper()}")
        for w in WHEELS
    }


class CanConfig(_Model):
    """Role mapping: which frames of the vehicle's DBC feed the estimator, and the output.

    Defaults are the project DBC (``dbc/roadfriction.dbc``, shipped inside the package; ``dbc``
    unset means that file). Relative paths are relative to the config file.
    """

    dbc: str | None = None
    bus: BusConfig = BusConfig()
    wheels: dict[Wheel, WheelSignalConfig] = Field(default_factory=_default_wheels)
    velocity: VelocitySignalConfig | None = None
    acceleration: AccelerationSignalConfig | None = None
    gnss_speed: VelocitySignalConfig | None = None
    """A GNSS speed over ground (its ``kind`` is ignored: always independent)."""
    brake: BrakeSignalsConfig | None = None
    drive: DriveSignalsConfig | None = None
    position: PositionSignalsConfig | None = None
    """A GNSS position for the events (fleet maps); not used by the estimator."""
    messages: dict[CanName, MessageConfig] = {}
    output: OutputConfig = OutputConfig()
    fault_hold_s: Annotated[float, Field(ge=0.01, le=60, allow_inf_nan=False)] = 1.0
    """How long a bus error (error-passive, bus-off) keeps the qualifier FAULTY."""

    @model_validator(mode="after")
    def _all_wheels(self) -> CanConfig:
        missing = [w for w in WHEELS if w not in self.wheels]
        if missing:
            raise ValueError(f"wheels: no mapping for {', '.join(missing)} (all four are needed)")
        return self

    @model_validator(mode="after")
    def _one_role_per_signal(self) -> CanConfig:
        claimed: dict[tuple[str, str], str] = {}
        clashes: list[str] = []
        for field, message, signal in self._signal_roles():
            first = claimed.setdefault((message, signal), field)
            if first != field:
                clashes.append(f"{field} and {first} both name {message}.{signal}")
        if clashes:
            raise ValueError("; ".join(clashes) + ": each role needs its own signal (four "
                             "wheels on one signal are one wheel's speed four times)")
        return self

    def _signal_roles(self) -> list[tuple[str, str, str]]:
        """Every (field, message, signal) the mapping reads."""
        roles = [(f"can.wheels.{w}.signal", c.message, c.signal) for w, c in self.wheels.items()]
        for name, speed in (("velocity", self.velocity), ("gnss_speed", self.gnss_speed)):
            if speed is not None:
                roles.append((f"can.{name}.signal", speed.message, speed.signal))
                if speed.qualifier is not None:
                    roles.append((f"can.{name}.qualifier.signal", speed.message,
                                  speed.qualifier.signal))
        if self.acceleration is not None:
            roles.append(("can.acceleration.signal", self.acceleration.message,
                          self.acceleration.signal))
        for group, cfg, names in (("brake", self.brake, ("switch", "pressure", "abs_active")),
                                  ("drive", self.drive, ("accel_pedal", "drive_torque")),
                                  ("position", self.position, ("latitude", "longitude", "fix"))):
            if cfg is not None:
                roles += [(f"can.{group}.{n}", cfg.message, getattr(cfg, n)) for n in names
                          if getattr(cfg, n) is not None]
        for name, mcfg in self.messages.items():
            for part in ("counter", "checksum"):
                sub = getattr(mcfg, part)
                if sub is not None:
                    roles.append((f"can.messages.{name}.{part}.signal", name, sub.signal))
        return roles


class EstimatorConfig(_Model):
    """Everything the pure estimator core needs."""

    vehicle: VehicleConfig = VehicleConfig()
    sampling: SamplingConfig = SamplingConfig()
    differentiator: DifferentiatorConfig = DifferentiatorConfig()
    velocity: VelocityConfig = VelocityConfig()
    ground_speed: GroundSpeedConfig = GroundSpeedConfig()
    braking: BrakingConfig = BrakingConfig()
    normal_force: NormalForceConfig = NormalForceConfig()
    slip: SlipConfig = SlipConfig()
    rls: RLSConfig = RLSConfig()
    maneuver: ManeuverConfig = ManeuverConfig()
    traction: TractionConfig = TractionConfig()
    classifier: ClassifierConfig = ClassifierConfig()
    calibration: CalibrationConfig = CalibrationConfig()

    @model_validator(mode="after")
    def _cross_checks(self) -> EstimatorConfig:
        overlap = set(self.velocity.reference_wheels) & set(self.braking.braked_wheels)
        if overlap:
            raise ValueError(
                f"wheels {sorted(overlap)} cannot be both braked and velocity reference wheels"
            )
        if self.calibration.mu_cal < self.maneuver.mu_cut:
            raise ValueError("calibration.mu_cal must be at least maneuver.mu_cut")
        samples = self.maneuver.max_duration_s / self.sampling.period_s
        if self.rls.min_points > samples:
            raise ValueError(
                f"rls.min_points {self.rls.min_points} is more than the {samples:,.0f} samples "
                f"a maneuver of at most maneuver.max_duration_s {self.maneuver.max_duration_s:g}"
                f" s holds at sampling.period_s {self.sampling.period_s:g} s: k is never read")
        if self.normal_force.model == "pitch":
            _check_body_modes(self.vehicle, self.normal_force)
        return self


BODY_FREQUENCY_HZ = (0.3, 10.0)
"""Heave and pitch natural frequencies a vehicle body on its springs can have, Hz (cars
1-2 Hz, race cars up to 5)."""
MAX_BODY_DAMPING_RATIO = 3.0
"""Damping ratio of the body's heave beyond which the dampers are no car's (cars 0.2-0.7)."""


def _check_body_modes(vehicle: VehicleConfig, model: NormalForceConfig) -> None:
    """The pitch model's springs, dampers, mass and inertia must make a car body's motion:
    its integration is sub-stepped by the fastest mode, so a body that would ring at kHz (an
    inertia of 1e-300, say) makes every sample cost millions of steps. Within these bounds a
    sample of 0.1 s costs at most 150 sub-steps (``PitchLoadTransfer``; a random search over
    valid vehicles found 144)."""
    c, d = model.suspension_stiffness_n_per_m, model.suspension_damping_ns_per_m
    m, j = vehicle.mass_kg, vehicle.pitch_inertia_kgm2
    lf, lr = vehicle.cg_to_front_axle_m, vehicle.cg_to_rear_axle_m
    arm2 = lf * lf + lr * lr
    lo, hi = BODY_FREQUENCY_HZ
    # (mode, stiffness, damping, inertia): four corners in heave; two axles' pairs in pitch
    for name, k, damping, inertia in (("heave", 4 * c, 4 * d, m),
                                      ("pitch", 2 * c * arm2, 2 * d * arm2, j)):
        f = math.sqrt(k / inertia) / (2 * math.pi)
        if not lo <= f <= hi:
            raise ValueError(
                f"normal_force: the body's {name} frequency is {f:.3g} Hz with "
                f"suspension_stiffness_n_per_m {c:g}, mass_kg {m:g} and pitch_inertia_kgm2 "
                f"{j:g}; a vehicle body's is {lo:g}-{hi:g} Hz (cars 1-2 Hz)")
        zeta = damping / (2 * math.sqrt(k * inertia))
        if zeta > MAX_BODY_DAMPING_RATIO:
            raise ValueError(
                f"normal_force: suspension_damping_ns_per_m {d:g} gives the body's {name} a "
                f"damping ratio of {zeta:.3g} (with suspension_stiffness_n_per_m {c:g}, "
                f"mass_kg {m:g}, pitch_inertia_kgm2 {j:g}); a car's is 0.2-0.7 (at most "
                f"{MAX_BODY_DAMPING_RATIO:g} here)")


class MqttTlsConfig(_Model):
    """TLS to the broker: the CA that signed its certificate, and this vehicle's own
    certificate and key (mutual TLS: per-vehicle credentials). Relative paths are relative to
    the config file."""

    ca_file: str
    cert_file: str | None = None
    key_file: str | None = None

    @model_validator(mode="after")
    def _pair(self) -> MqttTlsConfig:
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("cert_file and key_file go together (a client certificate and "
                             "its key)")
        return self


VehicleName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]


class MqttConfig(_Model):
    """Live maneuver events to an MQTT broker (the ``fleet`` extra: paho-mqtt). The daemon
    puts each vehicle event (and each change of the published class) on a bounded queue on
    disk and a background thread publishes it, QoS 1, to ``topic``; an event leaves the queue
    when the broker has acknowledged it, so a broker outage or a restart loses none. The CAN
    loop never waits on the network."""

    broker: Annotated[str, Field(min_length=1, max_length=253)]
    """Host name or address of the broker."""
    port: Annotated[int, Field(ge=1, le=65535)] | None = None
    """Default 1883, or 8883 with ``tls``."""
    vehicle: VehicleName
    """This vehicle's name: the topic level and the events' ``vehicle``."""
    client_id: Annotated[str, Field(min_length=1, max_length=128)] | None = None
    """Default ``roadfriction-<vehicle>``."""
    topic: Annotated[str, Field(min_length=1, max_length=256)] = "roadfriction/{vehicle}/events"
    qos: Literal[0, 1, 2] = 1
    tls: MqttTlsConfig | None = None
    keepalive_s: Annotated[int, Field(ge=5, le=3600)] = 30
    queue_dir: str = "/var/lib/roadfriction/mqtt-queue"
    """Where events wait for the broker (one small file each)."""
    queue_max_events: Annotated[int, Field(ge=10, le=1_000_000)] = 10_000
    """At most this many wait; beyond, the oldest are dropped and counted. An event is about
    1 KB of JSON in a file of its own (a 4 KiB block on most file systems): at most about
    40 MiB at the default."""

    @model_validator(mode="after")
    def _topic(self) -> MqttConfig:
        if "+" in self.topic or "#" in self.topic:
            raise ValueError(f"topic {self.topic!r}: a topic to publish to has no wildcards")
        return self


class Config(_Model):
    """The whole ``config.yaml``."""

    schema_version: Literal[1] = 1
    estimator: EstimatorConfig = EstimatorConfig()
    can: CanConfig = CanConfig()
    files: FilesConfig = FilesConfig()
    mqtt: MqttConfig | None = None
    """Live events to an MQTT broker; ``null`` (default): none."""
