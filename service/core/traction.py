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

The tier has its own reference k*_traction (a :class:`service.core.reference.TierReference`,
its scatter floor ``scatter_floor``). An acceleration proves no high µmax by itself (demands
are far below µcal), so the braking reference, which hard brakes prove, decides which
accelerations calibrate it: those whose k lies within ``calibration_band`` times the braking
k* of the driven wheels. On a dry road a tyre's slope at the traction µcut is at least its
slope at the braking µcut (the secant effect); on a lubricated road it is lower, so soapy
accelerations fall below the band, and wild fits above it. (A window after a HIGH brake,
``calibration_window_s``, is optional: on its own it let the accelerations after a block's
last hard brake calibrate, which the car made on the next road.) A REDUCED acceleration
never calibrates. Each driven wheel's ratio k/k*_traction is fused as the braking tiers are
(:mod:`service.core.fusion`); a fused ratio at or below ``reduced_ratio`` says REDUCED
(``basis`` "traction_ratio") if the fused k also lies below the braking reference itself —
on a dry road the slope at the traction µcut is at least the braking one, so a k above it is
a dry road's, and the two references must agree (one acceleration's k scatters 10-15 %, and
the traction reference is calibrated by accelerations alone); above ``high_ratio`` (off by
default) HIGH; otherwise no verdict. Until three accelerations have calibrated the traction
reference, the band's lower edge around the braking reference stands in for it (``basis``
"traction_provisional", REDUCED only): a drive that meets a lubricated road within its first
accelerations, or just after a change of tyre, is not silent there. The braking reference
stands in whether hard brakes have proven it yet or it is still the factory k*, as the
braking tiers themselves compare against it from the first brake on. The ground speed's
uncertainty gates the verdict as for a brake.

An acceleration begins as the brake before it ends, while the undriven wheels are not yet
trusted again: the observer's speed still carries the error it gathered through the brake,
and it is corrected at the first trusted measurement — a step that the differentiator reads as
an acceleration. Both would tilt the fit (a speed error e makes the slip err by about −e/v,
as large as the whole slip at µ 0.1, and the step makes µ jump). When the observer's bridge of
that brake spans the acceleration's start, the points are formed again when it ends, as a
brake's are (:class:`service.core.ground_speed.SpeedBridge`): each slip against v − e(t), e
the observer's running error, and each µ without the force m·D[e]/T the differentiator D made
of it.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace

from service.config import WHEELS, EstimatorConfig, ManeuverConfig, Wheel
from service.core.classifier import Basis, FrictionClass
from service.core.fusion import VehicleEstimate, fuse, plausibility_check, wheel_ratios
from service.core.ground_speed import SpeedBridge
from service.core.maneuver import EndReason, ManeuverResult, ManeuverTracker, refit
from service.core.reference import TierReference
from service.core.slip import slip_against, wheel_slip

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
        lag_samples: the differentiator's lag, samples (the points' instant is n − lag).
        taps: the differentiator's FIR taps (``w[0]`` the newest sample), to remove what it made
            of a bridged speed error from µ; ``None`` (another differentiator): slips only.
    """

    def __init__(self, config: EstimatorConfig, driven: tuple[int, ...], delay: int,
                 lag_samples: float = 0.0, taps: tuple[float, ...] | None = None) -> None:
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
            t.scatter_floor, cal.change_threshold, cal.change_drift, cal.memory_maneuvers,
        )
        self._min_speed = config.slip.min_speed_mps
        self._max_sigma_ratio = config.ground_speed.max_uncertainty_ratio
        self.count = 0
        """Accelerations finished so far (the reference's measure of use)."""
        self._records: list[ManeuverResult] = []
        self._demand = 0.0
        self._mu1 = self._mu2 = 0.0
        self._sigma = 0.0
        self._rls = rls
        self._period = config.sampling.period_s
        self._lag_s = lag_samples * self._period
        self._taps = taps
        self._mass = config.vehicle.mass_kg
        self._points: dict[float, tuple[float, float]] = {}
        """Ground speed, m/s, and road force, N, at each point instant of the acceleration."""
        self.bridged = 0
        """Accelerations whose points a brake's bridge formed again."""

    def reset(self) -> None:
        """The estimator restarted: drop what is in progress."""
        for tr, dl in zip(self.trackers, self.delays, strict=True):
            tr.abort()
            dl.clear()
        self._records.clear()
        self._points.clear()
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
            self._points[t_s] = (v, force_n)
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
        if self._records:
            return True
        if self._points:  # it ended with no fit: nothing to form again
            self._points.clear()
        return False

    def _spans_start(self, bridge: SpeedBridge) -> bool:
        """The bridge's stretch, or the differentiator's window after it, holds the start."""
        first = min(r.t_start for r in self._records)
        window = (len(self._taps) if self._taps is not None else 0) * self._period
        return bridge.t_from <= first <= bridge.t_to + window + self._lag_s

    def _force_error(self, bridge: SpeedBridge, t_s: float) -> float:
        """m·D[e]/T: the road force, N, the differentiator made of the observer's running
        speed error for the point at ``t_s`` (its newest sample then was t_s + lag)."""
        taps = self._taps
        if taps is None:
            return 0.0
        period = self._period
        newest = t_s + self._lag_s
        dv = 0.0
        for i, w in enumerate(taps):
            dv += w * bridge.running_error_at(newest - i * period)
        return self._mass * dv / period

    def _apply_bridge(self, bridge: SpeedBridge) -> None:
        """Form the acceleration's points again with the speed the bridge corrects, and redo
        the fits (the points are mirrored: (−µ, −s))."""
        points = self._points
        min_speed = self._min_speed
        records = []
        for r in self._records:
            if r.fit_points:
                mus: list[float] = []
                slips: list[float] = []
                for (m_mu, m_s), t in zip(r.fit_points, r.fit_times, strict=True):
                    mu, s = -m_mu, -m_s
                    pt = points.get(t)
                    if pt is not None:
                        v, force = pt
                        corrected = slip_against(s, v, v - bridge.running_error_at(t),
                                                 min_speed)
                        if corrected is not None:
                            s = corrected
                        if force > 0.0:
                            mu *= (force - self._force_error(bridge, t)) / force
                    mus.append(-mu)
                    slips.append(-s)
                r = refit(r, slips, self._rls, mus)
            records.append(r)
        self._records = records
        self.bridged += 1

    def finish(self, calibration_allowed: bool, bridge: SpeedBridge | None = None,
               k_brake: float | None = None) -> TractionOutcome:
        """The acceleration that just ended: fuse, classify, then let it calibrate.

        ``bridge``: the observer's latest bridge; when it spans the acceleration's start, the
        points are formed again with the speed it corrects first (module docstring).
        ``k_brake``: the braking reference k* of the driven wheels, µ per unit slip: the
        ``calibration_band`` around it decides which accelerations calibrate, a REDUCED must
        also lie below it, and it stands in for the traction reference until that has
        calibrated (module docstring). ``None``: every acceleration may calibrate, and no
        verdict before the traction reference's."""
        cfg = self.config
        t = cfg.traction
        band_low, band_high = t.calibration_band
        k_band = ((band_low * k_brake, band_high * k_brake) if k_brake is not None
                  else (0.0, math.inf))
        if bridge is not None and self._records and self._spans_start(bridge):
            self._apply_bridge(bridge)
        self._points.clear()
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
        problem = plausibility_check(list(results), (fused, None), cfg.classifier, "traction")
        speed_ok = fused is None or sigma <= self._max_sigma_ratio * self.mu_cut / (
            k_star * fused.ratio)
        ready = self.reference.reference.n_maneuvers >= MIN_CALIBRATION
        cls = FrictionClass.NOT_AVAILABLE
        basis = Basis.TRACTION_RATIO
        k = k_star * fused.ratio if fused is not None else None
        ratio = fused.ratio if fused is not None else None
        low = cfg.classifier.low_ratio
        unconfirmed = False
        if (problem is None and fused is not None and speed_ok and not ready
                and k_brake is not None):
            # Until three accelerations have calibrated it, the band's lower edge around the
            # braking reference (proven or factory) stands in (the lowest k a dry road's
            # acceleration has).
            k_star = band_low * k_brake
            ratio = k / k_star if k is not None else None
            basis = Basis.TRACTION_PROVISIONAL
            if ratio is not None and ratio <= t.reduced_ratio:
                cls = (FrictionClass.LOW if low is not None and ratio < low
                       else FrictionClass.REDUCED)
        elif problem is None and fused is not None and speed_ok and ready and ratio is not None:
            if ratio <= t.reduced_ratio:
                # Both references must agree: on a dry road the traction µcut's slope is at
                # least the braking one (the secant effect), so a k above the braking k* is a
                # dry road's whatever the traction reference, which accelerations alone
                # calibrate, says.
                if k_brake is None or (k is not None and k <= k_brake):
                    cls = (FrictionClass.LOW if low is not None and ratio < low
                           else FrictionClass.REDUCED)
                else:
                    unconfirmed = True
            elif t.high_ratio is not None and ratio > t.high_ratio:
                cls = FrictionClass.HIGH
        est = VehicleEstimate(
            friction_class=cls,
            basis=basis if cls is not FrictionClass.NOT_AVAILABLE else None,
            mu_cut=self.mu_cut if fused is not None else None,
            ratio=ratio, k=k,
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
        elif fused is not None and problem is None and not ready and cls is (
                FrictionClass.NOT_AVAILABLE):
            est = replace(est, withheld="traction reference not calibrated yet")
        elif unconfirmed and k_brake is not None:
            est = replace(est, withheld=f"below the traction reference but not below the "
                          f"braking one (k {k:.1f} > k* {k_brake:.1f}): not confirmed")
        admitted = (calibration_allowed and problem is None and fused is not None and speed_ok
                    and cls is not FrictionClass.REDUCED and cls is not FrictionClass.LOW
                    and not unconfirmed and not est.unstable_wheels
                    and k is not None and k_band[0] <= k <= k_band[1])
        before = self.reference.k_star
        if admitted and k is not None:
            self.reference.add(k, self.count, False)
        return TractionOutcome(est, results, refs, admitted, before, self.reference.k_star)
