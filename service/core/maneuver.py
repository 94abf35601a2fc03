"""Braking-maneuver segmentation and the slip slope at friction demand µcut (section 2.2.3).

One :class:`ManeuverTracker` per braked wheel receives that wheel's time-aligned (µ, s) points.
A maneuver starts when µ falls below −``start_mu`` and ends once µ has stayed above −``end_mu``
for ``end_hold_s`` (or after ``max_duration_s``, or when speed becomes too low for slip). Its
points up to and including the first with |µ| ≥ µcut feed a fresh RLS fit; the fit at that
moment is k_µcut. The friction demand is the largest |µ| reached while the wheel was stable.
The wheel is unstable (locking, ABS-like cycling) once |s| exceeds ``max_slip`` or slip runs
away faster than ``max_slip_rate_per_s``; nothing after that enters the fit or the demand.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from enum import StrEnum

from service.config import ManeuverConfig, RLSConfig, Wheel
from service.core.rls import RLSSlipSlope, SlopeEstimate

RATE_WINDOW = 10
"""Points over which the slip run-away rate is measured (0.1 s at 100 Hz)."""


class EndReason(StrEnum):
    """Why a maneuver ended."""

    RELEASED = "released"
    TIMEOUT = "timeout"
    LOW_SPEED = "low_speed"


@dataclass(frozen=True)
class ManeuverResult:
    """One finished braking maneuver of one wheel.

    Attributes:
        demand: largest |µ| reached while the wheel was stable (≥ 0).
        k_cut: the fit at the first point with |µ| ≥ µcut, or ``None`` if µcut was not reached
            while stable.
        k_light: the same fit at the light tier's lower µcut (``maneuver.light_mu_cut``), or
            ``None`` (tier off, or not reached while stable).
        cut_points: the (µ, s) points of that fit (µ and s negative), for self-calibration.
        fit_points, fit_times: every (µ, s) point the fit took (up to µcut, or to the end when
            µcut was not reached) and its timestamp, s: a ground speed corrected after the
            brake re-forms their slips (:func:`refit`).
        light_points: how many of them the light tier's fit had taken (0: not reached).
        unstable: the wheel left its stable range (lock or ABS-like cycling) during the maneuver.
        t_start, t_end: timestamps of its first and last point, s.
    """

    wheel: Wheel
    t_start: float
    t_end: float
    demand: float
    k_cut: SlopeEstimate | None
    cut_points: tuple[tuple[float, float], ...]
    k_light: SlopeEstimate | None
    unstable: bool
    n_points: int
    end_reason: EndReason
    fit_times: tuple[float, ...] = ()
    fit_points: tuple[tuple[float, float], ...] = ()
    light_points: int = 0


class ManeuverTracker:
    """Segments one wheel's (t, µ, s) stream into braking maneuvers."""

    __slots__ = (
        "_cut_reached", "_demand", "_end_hold", "_end_mu", "_history", "_k_cut",
        "_k_light", "_last_t", "_light_cut", "_max_duration", "_max_rate", "_max_slip", "_mcfg",
        "_mu1", "_mu2", "_mu_cut", "_n", "_points", "_released_since", "_rls", "_start_mu",
        "_t_start", "_times", "active", "unstable", "wheel",
    )

    def __init__(self, wheel: Wheel, maneuver: ManeuverConfig, rls: RLSConfig) -> None:
        self.wheel = wheel
        self._mcfg = maneuver
        # The thresholds, read per point (the configuration is frozen): negated where the
        # comparison is with a braking µ or slip (negation is exact).
        self._start_mu = -maneuver.start_mu
        self._end_mu = -maneuver.end_mu
        self._end_hold = maneuver.end_hold_s
        self._max_slip = -maneuver.max_slip
        self._max_rate = maneuver.max_slip_rate_per_s
        self._mu_cut = maneuver.mu_cut
        self._max_duration = maneuver.max_duration_s
        # A light tier at or beyond µcut would never be read first: off then.
        light = maneuver.light_mu_cut
        self._light_cut = light if light is not None and light < maneuver.mu_cut else math.inf
        self._rls = RLSSlipSlope(
            rls.forgetting_factor, rls.initial_covariance, rls.min_points, rls.min_mu_span
        )
        self.active = False
        """A maneuver is in progress (read-only outside: set by :meth:`update`/:meth:`end`)."""
        self.unstable = False
        """The maneuver in progress has become unstable (read-only outside)."""
        self._clear()

    def _clear(self) -> None:
        self.active = False
        self._cut_reached = False
        self.unstable = False
        self._demand = 0.0
        self._k_cut: SlopeEstimate | None = None
        self._k_light: SlopeEstimate | None = None
        self._points: list[tuple[float, float]] = []
        self._times: list[float] = []
        self._n = 0
        self._t_start = 0.0
        self._last_t = 0.0
        # Slip over the last RATE_WINDOW points: the run-away test compares across the window,
        # because consecutive slips differ by sensor noise alone (≈ 0.01 at the thesis's σ²).
        self._history: deque[tuple[float, float]] = deque(maxlen=RATE_WINDOW)
        # |µ| of the two previous points: demand counts only |µ| held for three points in a
        # row, so that one corrupt sample cannot "prove" a high friction coefficient.
        self._mu1 = 0.0
        self._mu2 = 0.0
        self._released_since: float | None = None

    @property
    def start_threshold(self) -> float:
        """A point with µ at or below this (negative) starts a maneuver (−``start_mu``)."""
        return self._start_mu

    @property
    def demand(self) -> float:
        """Friction demand of the maneuver in progress so far (0 when idle)."""
        return self._demand

    def live_estimate(self) -> SlopeEstimate:
        """The fit of the maneuver in progress (or of the last one), for display."""
        return self._rls.estimate()

    def abort(self) -> None:
        """Drop the maneuver in progress (its inputs became unreliable)."""
        self._clear()

    def mark_unstable(self) -> None:
        """The brake system reports ABS modulating: the wheel is at its friction limit, so the
        maneuver in progress is unstable from here on (nothing more is fitted, its demand no
        longer grows, and it cannot calibrate k*)."""
        if self.active:
            self.unstable = True

    def end(self, reason: EndReason) -> ManeuverResult | None:
        """End the maneuver in progress, if any, and return it."""
        if not self.active:
            return None
        result = ManeuverResult(
            wheel=self.wheel,
            t_start=self._t_start,
            t_end=self._last_t,
            demand=self._demand,
            k_cut=self._k_cut,
            cut_points=tuple(self._points) if self._cut_reached else (),
            k_light=self._k_light,
            unstable=self.unstable,
            n_points=self._n,
            end_reason=reason,
            fit_times=tuple(self._times),
            fit_points=tuple(self._points),
            light_points=self._k_light.n_points if self._k_light is not None else 0,
        )
        self._clear()
        return result

    def update(self, t_s: float, mu: float, slip: float) -> ManeuverResult | None:
        """Add one time-aligned point (µ and slip negative when braking).

        Returns the finished maneuver when this point ends one, else ``None``.
        """
        if not self.active:
            if mu > self._start_mu:
                return None
            self._clear()
            self.active = True
            self._t_start = t_s
            self._last_t = t_s
            self._rls.reset()
        elif mu > self._end_mu:
            if self._released_since is None:
                self._released_since = t_s
            if t_s - self._released_since >= self._end_hold:
                return self.end(EndReason.RELEASED)
            return None
        else:
            self._released_since = None

        history = self._history
        if not self.unstable:
            if slip < self._max_slip:
                self.unstable = True
            elif len(history) == RATE_WINDOW:
                t_old, s_old = history[0]
                if (s_old - slip) > self._max_rate * (t_s - t_old):
                    self.unstable = True
        history.append((t_s, slip))
        self._last_t = t_s
        self._n += 1
        if not self.unstable:
            demand = -mu
            # min(demand, mu1, mu2) written out (the same comparisons, in min's order)
            mu1 = self._mu1
            held = demand
            if mu1 < held:
                held = mu1
            if self._mu2 < held:
                held = self._mu2
            self._mu2 = mu1
            self._mu1 = demand
            if held > self._demand:
                self._demand = held
            if not self._cut_reached:
                self._rls.update(mu, slip)
                self._points.append((mu, slip))
                self._times.append(t_s)
                if self._k_light is None and demand >= self._light_cut:
                    self._k_light = self._rls.estimate()
                if demand >= self._mu_cut:
                    self._cut_reached = True
                    self._k_cut = self._rls.estimate()
        if t_s - self._t_start > self._max_duration:
            return self.end(EndReason.TIMEOUT)
        return None


def refit(result: ManeuverResult, slips: list[float], rls: RLSConfig,
          mus: list[float] | None = None) -> ManeuverResult:
    """``result`` with its fits redone on corrected slips (one per point of ``fit_points``,
    same order) and, if given, corrected µ: the same RLS, read at the same points (the light
    tier's and µcut's), so that only the corrected values differ."""
    fit = RLSSlipSlope(rls.forgetting_factor, rls.initial_covariance, rls.min_points,
                       rls.min_mu_span)
    k_light: SlopeEstimate | None = None
    points = []
    old_mus = [mu for mu, _ in result.fit_points] if mus is None else mus
    for i, (mu, slip) in enumerate(zip(old_mus, slips, strict=True), 1):
        fit.update(mu, slip)
        points.append((mu, slip))
        if i == result.light_points:
            k_light = fit.estimate()
    k_cut = fit.estimate() if result.k_cut is not None else None
    return replace(
        result, k_cut=k_cut, k_light=k_light if result.k_light is not None else None,
        cut_points=tuple(points) if result.cut_points else (), fit_points=tuple(points),
    )
