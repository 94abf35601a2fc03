"""One vehicle estimate per braking maneuver, fused from every braked wheel's evidence.

The thesis brakes one wheel; a production car brakes four, and taking the most cautious wheel
(the earlier rule) lets the noisiest wheel decide: on simulated four-wheel drives about half of
the dry brakes were called REDUCED that way. Here, per µcut tier (the main µcut, then the light
tier), each wheel i with a trusted fit gives a ratio rᵢ = kᵢ / k*ᵢ against its own reference
(k*ᵢ = k*·e^{bᵢ}, :mod:`service.core.reference`). The vehicle ratio is

    log R = Σ wᵢ·log rᵢ / Σ wᵢ over the wheels within ``outlier_tolerance`` of the median of
    log rᵢ (all wheels when no majority is within it),   wᵢ = 1 / (seᵢ² + FLOOR²), no wheel
    above half the weight,

seᵢ the fit's relative standard error (residuals and covariance of the RLS fit, which grows
with fewer points and a smaller µ span). The median makes one wheel's outlier unable to decide;
the floor keeps a wheel with a very tight fit from outweighing the others, because the largest
errors (ground-speed noise, load model) are common to all wheels and no weighting removes them.
The alternatives measured against it (most cautious wheel, plain mean, front axle only) are in
``docs/results/production.md``.

Order of the rules (a maneuver gets the first that applies):

1. implausible inputs (demand beyond tyres, k outside the physical range, wheels disagreeing
   far beyond their scatter): no verdict, ``plausible`` False, a named likely cause;
2. a stable vehicle demand beyond the HIGH bound proves HIGH (``basis`` "demand");
3. ABS reported, or at least two wheels (one on a one-wheel car) unstable below the HIGH bound:
   REDUCED (``basis`` "limit": the friction limit was found there);
4. the fused ratio at the main µcut (``basis`` "ratio");
5. the fused ratio at the light µcut against its own reference (``basis`` "light_ratio"):
   REDUCED at or below ``light_reduced_ratio``; HIGH only above ``light_high_ratio`` when one
   is configured (by default a light brake never promises HIGH); no verdict in between;
6. otherwise no verdict.

The vehicle demand is the braking force over the braked wheels' load, |F| / Σ Nᵢ, held for three
samples while every wheel is stable (the estimator tracks it). It never exceeds the most
utilised wheel's |µ|, whatever the brake shares are, so a wrong share cannot make a soapy road
"proven" high (with the per-wheel µ, a front share configured 0.35 where the car has 0.30
reads a 0.62 demand as 0.72). On the thesis's one-wheel car it is that wheel's |µ|.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from service.config import ClassifierConfig, Wheel
from service.core.classifier import Basis, FrictionClass
from service.core.maneuver import ManeuverResult
from service.core.rls import SlopeEstimate

MAX_SHARE = 0.5
"""Largest share of the weight one wheel may carry in the vehicle's mean (with others)."""
FLOOR = 0.02
"""Relative error common to all wheels of one maneuver (ground speed, load model): the floor of
every wheel's weight."""


@dataclass(frozen=True)
class WheelRatio:
    """One wheel's evidence at one tier: k, its reference k*ᵢ, log(k / k*ᵢ) and its weight."""

    wheel: Wheel
    k: float
    k_ref: float
    log_ratio: float
    weight: float


@dataclass(frozen=True)
class FusedRatio:
    """The vehicle ratio at one tier and which wheels formed it."""

    ratio: float
    used: tuple[Wheel, ...]
    outliers: tuple[Wheel, ...]
    spread: float
    """max − min of log rᵢ over the used wheels (every wheel when no majority agrees)."""
    n_points: int


@dataclass(frozen=True)
class VehicleEstimate:
    """The vehicle's verdict from one braking maneuver.

    Attributes:
        friction_class: the class (NOT_AVAILABLE when the maneuver supports none).
        basis: "demand", "limit", "ratio", "light_ratio" or ``None`` (no verdict).
        mu_cut: the tier the ratio was read at (``None`` for demand/limit/no verdict).
        ratio: the fused k / k* at that tier (``None`` without a ratio).
        k: k of the tier on the vehicle scale, k*·ratio (µ per unit slip), else ``None``.
        k_star: the vehicle reference of that tier (of the main tier without a ratio).
        demand: vehicle friction demand (|µ|, ≥ 0), see the module docstring.
        wheels, outliers: the wheels whose ratios were used / left out as outliers.
        plausible: False when the inputs cannot be right (``problem`` says why,
            ``problem_kind`` is "demand", "slope" or "spread").
        unstable_wheels: the wheels that became unstable.
        n_points: points behind the ratio (sum over the used wheels).
        t_start, t_end: first and last point of the maneuver over all wheels, s.
        withheld: why a ratio verdict was withheld, if it was.
    """

    friction_class: FrictionClass
    basis: Basis | None
    mu_cut: float | None
    ratio: float | None
    k: float | None
    k_star: float
    demand: float
    wheels: tuple[Wheel, ...]
    outliers: tuple[Wheel, ...]
    plausible: bool
    problem: str | None
    problem_kind: str | None
    unstable_wheels: tuple[Wheel, ...]
    n_points: int
    t_start: float
    t_end: float
    withheld: str | None = None
    """Why a ratio verdict was withheld although the fit exists (the ground speed was not
    known well enough for the slip it measured), else ``None``."""
    phase: str = "braking"
    """"braking", or "traction" for an acceleration (:mod:`service.core.traction`)."""
    speed_error_mps: float | None = None
    """On the ground-speed observer: the speed error the brake's bridge found at its end and
    the slips were corrected for, m/s (positive: the observer's speed was too high); ``None``
    without an observer or when no bridge came (:class:`service.core.ground_speed.SpeedBridge`)."""


def wheel_ratios(
    fits: Mapping[Wheel, SlopeEstimate | None], k_refs: Mapping[Wheel, float]
) -> list[WheelRatio]:
    """The trusted wheels' ratios k / k*ᵢ and weights (wheels without a trusted fit omitted)."""
    out = []
    for wheel, fit in fits.items():
        if fit is None or not fit.trusted or fit.k is None:
            continue
        ref = k_refs[wheel]
        se = fit.rel_se if math.isfinite(fit.rel_se) else 1.0
        out.append(
            WheelRatio(wheel, fit.k, ref, math.log(fit.k / ref), 1.0 / (se * se + FLOOR * FLOOR))
        )
    return out


def _median(items: Sequence[WheelRatio]) -> float:
    xs = sorted(r.log_ratio for r in items)
    mid = len(xs) // 2
    return xs[mid] if len(xs) % 2 else 0.5 * (xs[mid - 1] + xs[mid])


def fuse(ratios: Sequence[WheelRatio], tolerance: float, n_points: Mapping[Wheel, int]
         ) -> FusedRatio | None:
    """The weighted mean of log rᵢ over the wheels within ``tolerance`` of their median
    (``None`` without any wheel). The median is unweighted, so that one wheel with a very tight
    fit cannot make itself the centre and the others outliers; in the mean no wheel carries
    more than ``MAX_SHARE`` of the weight when others are present."""
    if not ratios:
        return None
    median = _median(ratios)
    used = [r for r in ratios if abs(r.log_ratio - median) <= tolerance]
    if 2 * len(used) <= len(ratios):
        # No majority agrees (two axles apart, say): nothing marks one wheel as the outlier.
        used = list(ratios)
    outliers = tuple(r.wheel for r in ratios if r not in used)
    weights = [r.weight for r in used]
    if len(used) > 1:
        # Cap each wheel's share: w ≤ MAX_SHARE/(1 − MAX_SHARE) × (sum of the others).
        total0 = sum(weights)
        limit = MAX_SHARE / (1.0 - MAX_SHARE)
        weights = [min(w, limit * (total0 - w)) for w in weights]
    total = sum(weights)
    log_r = sum(w * r.log_ratio for w, r in zip(weights, used, strict=True)) / total
    spread = max(r.log_ratio for r in used) - min(r.log_ratio for r in used)
    return FusedRatio(
        math.exp(log_r), tuple(r.wheel for r in used), outliers, spread,
        sum(n_points.get(r.wheel, 0) for r in used),
    )


DEMAND_PROBLEM = "demand"
SLOPE_PROBLEM = "slope"
SPREAD_PROBLEM = "spread"


def plausibility_problem(
    results: Sequence[ManeuverResult],
    tiers: Sequence[FusedRatio | None],
    cfg: ClassifierConfig,
) -> str | None:
    """Why the maneuver's inputs cannot be right, or ``None``. The message names the likely
    cause (one configuration field or mapping to check)."""
    found = plausibility_check(results, tiers, cfg)
    return None if found is None else found[1]


def plausibility_check(
    results: Sequence[ManeuverResult],
    tiers: Sequence[FusedRatio | None],
    cfg: ClassifierConfig,
    phase: str = "braking",
) -> tuple[str, str] | None:
    """(kind, message) of the first implausibility found (kind ``"demand"``, ``"slope"`` or
    ``"spread"``), or ``None``. ``tiers`` are the fused tiers, deepest (main) first: the
    spread is judged on the first one present. ``phase``: ``"braking"`` (the braked wheels
    and their brake shares) or ``"traction"`` (the driven wheels, sharing the drive force
    equally): the message names the wheels and the settings that apply."""
    traction = phase == "traction"
    top = max((r.demand for r in results), default=0.0)
    if top > cfg.max_plausible_mu:
        return DEMAND_PROBLEM, (
            f"friction demand {top:.2f} is beyond what tyres can give (> {cfg.max_plausible_mu}):"
            + (" check estimator.vehicle.mass_kg and vehicle.drive" if traction else
               " check estimator.vehicle.mass_kg, braking.brake_share and braking.braked_wheels")
        )
    lo, hi = cfg.plausible_k
    # The deepest tier each wheel reached judges it: a light fit spans half the µ range and
    # scatters accordingly, so it is used only where the wheel has no fit at µcut.
    for r in results:
        fit = r.k_cut if r.k_cut is not None else r.k_light
        if fit is not None and fit.k is not None and fit.n_points >= 10 and (
            fit.mu_span >= 0.1 and not lo <= fit.k <= hi
        ):
            return SLOPE_PROBLEM, (
                f"slip slope k = {fit.k:.1f} of wheel {r.wheel.upper()} is outside the "
                f"physical range [{lo:g}, {hi:g}]: check the velocity source (reference "
                "wheels that are braked?), vehicle.effective_radius_m and the wheel mapping"
            )
    fused = next((f for f in tiers if f is not None), None)
    # One wheel's outlier is left out of the ratio; wheels spread beyond anything their
    # scatter and the axles' differences explain mean the inputs do not fit the car.
    if fused is not None and fused.spread > cfg.max_wheel_spread:
        return SPREAD_PROBLEM, (
            f"{'driven' if traction else 'braked'} wheels disagree by "
            f"{100.0 * (math.exp(fused.spread) - 1.0):.0f} % in k: check the wheel mapping "
            f"(can.wheels), {'vehicle.drive' if traction else 'braking.brake_share'} and "
            "vehicle.static_load_n"
        )
    return None


def classify_vehicle(
    results: Sequence[ManeuverResult],
    demand: float,
    main: FusedRatio | None,
    light: FusedRatio | None,
    k_star: float,
    k_star_light: float,
    mu_cut: float,
    light_mu_cut: float | None,
    abs_reported: bool,
    cfg: ClassifierConfig,
    use_main: bool = True,
    use_light: bool = True,
) -> VehicleEstimate:
    """Apply the rules of the module docstring to one maneuver's wheel results.

    ``use_main``/``use_light`` withhold a tier's ratio verdict (its reference is in doubt or
    not calibrated yet) while its evidence still counts for the plausibility check."""
    t_start = min(r.t_start for r in results)
    t_end = max(r.t_end for r in results)
    unstable = tuple(r.wheel for r in results if r.unstable)

    def make(cls: FrictionClass, basis: Basis | None, fused: FusedRatio | None = None,
             cut: float | None = None, ref: float = k_star,
             problem: tuple[str, str] | None = None) -> VehicleEstimate:
        ratio = fused.ratio if fused is not None else None
        return VehicleEstimate(
            friction_class=cls, basis=basis, mu_cut=cut, ratio=ratio,
            k=ref * ratio if ratio is not None else None, k_star=ref, demand=demand,
            wheels=fused.used if fused is not None else (),
            outliers=fused.outliers if fused is not None else (),
            plausible=problem is None, problem=problem[1] if problem else None,
            problem_kind=problem[0] if problem else None, unstable_wheels=unstable,
            n_points=fused.n_points if fused is not None else 0, t_start=t_start, t_end=t_end,
        )

    problem = plausibility_check(results, (main, light), cfg)
    if problem is not None:
        return make(FrictionClass.NOT_AVAILABLE, None, problem=problem)
    if demand >= cfg.high_bound_mu:
        return make(FrictionClass.HIGH, Basis.DEMAND)
    if abs_reported or len(unstable) >= min(2, len(results)):
        return make(FrictionClass.REDUCED, Basis.LIMIT)
    if main is not None and use_main:
        return make(_by_ratio(main.ratio, cfg.high_ratio, cfg.low_ratio), Basis.RATIO, main, mu_cut)
    if light is not None and light_mu_cut is not None and use_light:
        high = cfg.light_high_ratio
        if high is not None and light.ratio > high:
            return make(FrictionClass.HIGH, Basis.LIGHT_RATIO, light, light_mu_cut, k_star_light)
        if light.ratio <= cfg.light_reduced_ratio:
            cls = _by_ratio(light.ratio, 1.0, cfg.low_ratio)
            return make(cls, Basis.LIGHT_RATIO, light, light_mu_cut, k_star_light)
    return make(FrictionClass.NOT_AVAILABLE, None)


def _by_ratio(ratio: float, high: float, low: float | None) -> FrictionClass:
    if ratio > high:
        return FrictionClass.HIGH
    if low is not None and ratio < low:
        return FrictionClass.LOW
    return FrictionClass.REDUCED
