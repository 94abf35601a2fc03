"""Verdicts while driving: the slip slope of the driven wheels during an acceleration.

During an acceleration of a two-wheel-drive car the driven wheels carry the whole road force
F = m·a + drag + rolling resistance (eq. 5.2) — the same force the estimator forms for braking,
now positive — and the undriven axle rolls freely, so the ground speed is as good as the
thesis's (its two free rear wheels, or the observer following them). The thesis's method then
applies unchanged with the signs turned: each driven wheel's µ = F/n / Nᵢ (an open differential
shares the torque equally between the n driven wheels) and slip s = (rω − v)/v > 0, fitted by
the same segmentation and RLS (:class:`service.core.maneuver.ManeuverTracker`, fed −µ and −s so
that an acceleration looks like a brake to it) and read at the traction tier's own µcut
(``estimator.traction.mu_cut``, 0.2 by default: everyday accelerations reach 0.1-0.3).

The tier has its own reference k*_traction (a :class:`service.core.reference.TierReference`),
calibrated from accelerations made within ``calibration_window_s`` after a braking verdict
found the road HIGH (an acceleration proves no high µmax by itself: demands are far below
µcal). Until three have calibrated it, accelerations give no verdict. Each driven wheel's
ratio k/k*_traction is fused as the braking tiers are (:mod:`service.core.fusion`); a fused
ratio at or below ``reduced_ratio`` says REDUCED (``basis`` "traction_ratio"), above
``high_ratio`` (off by default) HIGH, otherwise no verdict. The ground speed's uncertainty
gates the verdict as for a brake.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace

from service.config import WHEELS, EstimatorConfig, ManeuverConfig, Wheel
from service.core.classifier import Basis, FrictionClass
from service.core.fusion import VehicleEstimate, fuse, plausibility_check, wheel_ratios
from service.core.maneuver import EndReason, ManeuverResult, ManeuverTracker
from service.core.reference import TierReference
from service.core.slip import wheel_slip

MIN_CALIBRATION = 3
"""Calibrating accelerations before the traction tier gives verdicts."""


@dataclass(frozen=True)
class TractionOutcome:
    """One finished acceleration: the estimate, its wheels' results and the calibration."""

    estimate: VehicleEstimate
    results: tuple[ManeuverResult, ...]
    k_refs: dict[Wheel, float]
    admitted: bool
    k_star_before: float
    k_star_after: float


class TractionEstimator:
    """The driven wheels' trackers, the traction reference and its verdicts.

    Args:
        config: the estimator configuration (``traction`` and the shared sections).
        driven: indices (fl, fr, rl, rr = 0..3) of the driven wheels.
        delay: length of the estimator's delay line (its differentiator lag, whole samples + 1).
    """

    def __init__(self, config: EstimatorConfig, driven: tuple[int, ...], delay: int) -> None:
        t = config.traction
        self.config = config
        self.mu_cut = t.mu_cut
        mcfg = ManeuverConfig(
            start_mu=t.start_mu, end_mu=t.end_mu, end_hold_s=t.end_hold_s,
            max_duration_s=t.max_duration_s, mu_cut=t.mu_cut, light_mu_cut=None,
            max_slip=t.max_slip, max_slip_rate_per_s=t.max_slip_rate_per_s,
        )
        rls = config.rls.model_copy(update={"min_mu_span": t.min_mu_span})
        self.indices = driven
        self.wheels: tuple[Wheel, ...] = tuple(WHEELS[i] for i in driven)
        self.trackers = [ManeuverTracker(w, mcfg, rls) for w in self.wheels]
        self.delays: list[deque[float]] = [deque(maxlen=delay + 1) for _ in driven]
        self._share = 1.0 / len(driven)
        cal = config.calibration
        self.reference = TierReference(
            cal.buffer_maneuvers, t.k_star_factory or config.classifier.k_star_factory,
            cal.scatter_floor, cal.change_threshold, cal.change_drift, cal.memory_maneuvers,
        )
        self._min_speed = config.slip.min_speed_mps
        self._max_sigma_ratio = config.ground_speed.max_uncertainty_ratio
        self.count = 0
        """Accelerations finished so far (the reference's measure of use)."""
        self._records: list[ManeuverResult] = []
        self._demand = 0.0
        self._mu1 = self._mu2 = 0.0
        self._sigma = 0.0

    def reset(self) -> None:
        """The estimator restarted: drop what is in progress."""
        for tr, dl in zip(self.trackers, self.delays, strict=True):
            tr.abort()
            dl.clear()
        self._records.clear()
        self._demand = 0.0
        self._mu1 = self._mu2 = 0.0
        self._sigma = 0.0

    def push(self, speeds: Sequence[float]) -> None:
        """The driven wheels' speeds of one grid sample (into the delay lines)."""
        for dl, w in zip(self.delays, speeds, strict=True):
            dl.append(w)

    @property
    def active(self) -> bool:
        """An acceleration is in progress."""
        return any(tr.active for tr in self.trackers)

    def step(self, t_s: float, v: float, frac: float, force_n: float,
             loads: tuple[float, float, float, float], sigma_rel: float) -> bool:
        """One grid sample at the points' instant ``t_s``; returns whether an acceleration
        has just ended (then :meth:`finish` gives it)."""
        share = self._share
        for tr, dl, idx in zip(self.trackers, self.delays, self.indices, strict=True):
            wd = frac * dl[0] + (1.0 - frac) * dl[1]
            slip = wheel_slip(wd, v, self._min_speed)
            mu = share * force_n / loads[idx]
            # Mirrored: an acceleration (µ, s > 0) is segmented and fitted as a brake.
            result = tr.end(EndReason.LOW_SPEED) if slip is None else tr.update(t_s, -mu, -slip)
            if result is not None:
                self._records.append(result)
        if self.active:
            total = 0.0
            for idx in self.indices:
                total += loads[idx]
            mu_total = force_n / total
            if self._demand < self.mu_cut and sigma_rel > self._sigma:
                self._sigma = sigma_rel
            held = min(mu_total, self._mu1, self._mu2)
            self._mu2, self._mu1 = self._mu1, mu_total
            if held > self._demand and not any(tr.unstable for tr in self.trackers):
                self._demand = held
            return False
        return bool(self._records)

    def finish(self, calibration_allowed: bool) -> TractionOutcome:
        """The acceleration that just ended: fuse, classify, then let it calibrate."""
        cfg = self.config
        t = cfg.traction
        by_wheel: dict[Wheel, ManeuverResult] = {}
        for r in self._records:
            old = by_wheel.get(r.wheel)
            if old is None or r.n_points > old.n_points:
                by_wheel[r.wheel] = r
        results = tuple(by_wheel.values())
        demand, sigma = self._demand, self._sigma
        self._records = []
        self._demand = 0.0
        self._mu1 = self._mu2 = 0.0
        self._sigma = 0.0
        self.count += 1
        k_star = self.reference.k_star_at(self.count)
        refs = {r.wheel: k_star for r in results}
        stable = [r for r in results if not r.unstable]
        n_points = {r.wheel: (r.k_cut.n_points if r.k_cut is not None else 0) for r in results}
        fused = fuse(wheel_ratios({r.wheel: r.k_cut for r in stable}, refs),
                     cfg.classifier.outlier_tolerance, n_points)
        problem = plausibility_check(list(results), (fused, None), cfg.classifier)
        speed_ok = fused is None or sigma <= self._max_sigma_ratio * self.mu_cut / (
            k_star * fused.ratio)
        ready = self.reference.reference.n_maneuvers >= MIN_CALIBRATION
        cls = FrictionClass.NOT_AVAILABLE
        if problem is None and fused is not None and speed_ok and ready:
            if fused.ratio <= t.reduced_ratio:
                low = cfg.classifier.low_ratio
                cls = (FrictionClass.LOW if low is not None and fused.ratio < low
                       else FrictionClass.REDUCED)
            elif t.high_ratio is not None and fused.ratio > t.high_ratio:
                cls = FrictionClass.HIGH
        est = VehicleEstimate(
            friction_class=cls,
            basis=Basis.TRACTION_RATIO if cls is not FrictionClass.NOT_AVAILABLE else None,
            mu_cut=self.mu_cut if fused is not None else None,
            ratio=fused.ratio if fused is not None else None,
            k=k_star * fused.ratio if fused is not None else None,
            k_star=k_star, demand=demand,
            wheels=fused.used if fused is not None else (),
            outliers=fused.outliers if fused is not None else (),
            plausible=problem is None, problem=problem[1] if problem else None,
            problem_kind=problem[0] if problem else None,
            unstable_wheels=tuple(r.wheel for r in results if r.unstable),
            n_points=fused.n_points if fused is not None else 0,
            t_start=min((r.t_start for r in results), default=math.nan),
            t_end=max((r.t_end for r in results), default=math.nan),
            phase="traction",
        )
        if not speed_ok and problem is None:
            est = replace(est, withheld=f"ground speed uncertain: {100.0 * sigma:.2f} % of the "
                          f"speed, too much for the slip at µ {self.mu_cut}")
        elif fused is not None and problem is None and not ready:
            est = replace(est, withheld="traction reference not calibrated yet")
        admitted = (calibration_allowed and problem is None and fused is not None and speed_ok
                    and cls is not FrictionClass.REDUCED and cls is not FrictionClass.LOW
                    and not est.unstable_wheels)
        before = self.reference.k_star
        if admitted and fused is not None:
            self.reference.add(k_star * fused.ratio, self.count, False)
        return TractionOutcome(est, results, refs, admitted, before, self.reference.k_star)
