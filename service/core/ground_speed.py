"""Ground speed without a free-rolling wheel: a Kalman observer fusing the car's longitudinal
accelerometer with the wheel speeds (and, where one is on the bus, a GNSS or sensor speed).

Slip needs the true ground speed v. The thesis takes it from two rear wheels that roll freely
while only the front-left wheel brakes (eq. 2.2). A production car brakes every wheel, and the
speed its ABS unit sends is computed from those same wheels, so during a brake it slips with
them. The observer here carries v through a brake on the integrated accelerometer and learns the
accelerometer's offset between brakes, from wheels that cannot be slipping much.

Model (time from frame timestamps only; units m, s)::

    states          x = [v, b, r]         ground speed (m/s), accelerometer offset (m/s²),
                                          its rate of change (m/s³)
    accelerometer   a_m = (1 + g·κ)·a + b + n_a
    dynamics        dv/dt = a = (a_m − b) / (1 + g·κ)
                    db/dt = r + w_b       (random walk plus a trend)
                    dr/dt = w_r           (random walk)
    measurement     z = v + n_z           trusted wheels' mean speed, a ground-speed sensor, GNSS

``b`` holds the sensor's own offset *and* the road grade's g·sin(θ), which a body-fixed
accelerometer also measures (a specific force): grade changes slowly, so it is a disturbance
that ``w_b`` follows between brakes, and ``r`` is its trend (on a road whose grade changes
steadily, the trend learned before a brake carries the grade on through it: a constant offset
error δb is a speed error δb·t that grows through the brake, i.e. with µ on a crescendo brake,
which tilts the slip-µ line itself). The car's pitch under braking or traction tilts the sensor
by κ·a (κ, the body's pitch gradient, rad per m/s²; 1°/g ≈ 1.8·10⁻³): a quasi-static scale
error (1 + g·κ) that is removed with the configured κ; what κ is not known to (a fraction
``pitch_uncertainty`` of it) is accumulated as a *systematic* speed error (it adds up
coherently over a brake, so it is summed linearly, not as variance) and reported in
:attr:`GroundSpeedEstimate.sigma_mps` together with the filter's own variance (the two are
independent: root of the sum of squares).

The accelerometer value is held from one accelerometer frame to the next (zero-order hold);
prediction runs to every measurement's timestamp. Without a fresh accelerometer value the
observer only follows the measurements (acceleration unknown: large process noise), and while
nothing is trusted its uncertainty grows until braking verdicts are withheld.

After a brake, the wheels' first trusted speeds say how far the speed carried through it had
drifted: :class:`GroundSpeedSource` sums the filter's corrections over
:data:`BRIDGE_SETTLE_S` into a :class:`SpeedBridge`, and the estimator, which holds the brake's
fit until then, forms its slips again with that error taken out linearly through the brake
(the two ends of a fixed-interval smoother; :meth:`FrictionEstimator._apply_bridge
<service.core.estimator.FrictionEstimator._apply_bridge>`).

Deterministic: the same calls in the same order give the same estimates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from service.config import WHEELS, EstimatorConfig

__all__ = [
    "GroundSpeedEstimate",
    "GroundSpeedObserver",
    "GroundSpeedSource",
    "ObserverSettings",
    "SourceSettings",
    "SpeedBridge",
    "make_ground_speed_source",
]

G = 9.80665
"""Standard gravity, m/s²."""


@dataclass(frozen=True, slots=True)
class ObserverSettings:
    """The observer's noise model and limits (see the module docstring for the model).

    Attributes:
        accel_noise_mps2: white noise of one accelerometer value, m/s² (RMS).
        accel_period_s: the accelerometer's sample period, s (the noise's correlation time).
        accel_latency_s: how far the accelerometer value lags the car (the sensor cluster's
            filter plus half a sample of hold), s. The integrated speed lags by as much, an
            error of a·latency that grows with the deceleration, i.e. with µ, which would tilt
            the slip-µ line (20 ms at 0.4 g: 0.08 m/s, a third of the slip at µ 0.4 and
            25 m/s); speeds are compared and given out advanced by it.
        bias_walk_mps2_per_sqrt_s: random-walk rate of the offset b (sensor drift and road
            grade changes), m/s²/√s.
        bias_rate_walk_mps3_per_sqrt_s: random-walk rate of the offset's trend r, m/s³/√s
            (0: no trend state, the offset is a plain random walk).
        initial_bias_mps2: standard deviation of b before anything was learned, m/s².
        wheel_noise_mps: noise of one trusted-wheel speed measurement, m/s (RMS).
        pitch_gradient_rad_per_mps2: κ, body pitch per unit longitudinal acceleration.
        pitch_uncertainty: fraction of κ that is not known (0.3: κ within ±30 %).
        max_accel_age_s: an accelerometer value older than this is not used.
        unknown_accel_mps2: acceleration spread assumed while no accelerometer value is fresh
            (the filter then follows its measurements), m/s².
        gate_sigmas: a measurement further than this many standard deviations of its
            innovation from the prediction is rejected (a slipping wheel).
        max_rejections: consecutive rejected measurements after which the observer restarts
            on the next measurement (it has lost track).
    """

    accel_noise_mps2: float = 0.05
    accel_period_s: float = 0.01
    accel_latency_s: float = 0.025
    bias_walk_mps2_per_sqrt_s: float = 0.003
    bias_rate_walk_mps3_per_sqrt_s: float = 0.0
    initial_bias_mps2: float = 0.3
    wheel_noise_mps: float = 0.03
    pitch_gradient_rad_per_mps2: float = 0.0
    pitch_uncertainty: float = 0.3
    max_accel_age_s: float = 0.1
    unknown_accel_mps2: float = 5.0
    gate_sigmas: float = 5.0
    max_rejections: int = 50


class GroundSpeedEstimate(NamedTuple):
    """The observer's ground speed at one instant (immutable; a named tuple because one is
    made per wheel sample, and a frozen dataclass costs three times as much to build).

    Attributes:
        t_s: the instant, s (frame time base).
        v_mps: ground speed, m/s (≥ 0).
        sigma_mps: its uncertainty, m/s (one standard deviation of the filter plus the
            accumulated pitch-model error; see the module docstring).
        bias_mps2: the learned accelerometer offset (sensor offset + grade), m/s².
        accel_mps2: the acceleration used, offset and pitch removed, m/s² (NaN without a fresh
            accelerometer value).
        trusted: the measurement of this instant was used (wheels could not be slipping).
    """

    t_s: float
    v_mps: float
    sigma_mps: float
    bias_mps2: float
    accel_mps2: float
    trusted: bool


class GroundSpeedObserver:
    """Two-state Kalman filter for ground speed and accelerometer offset (module docstring)."""

    def __init__(self, settings: ObserverSettings) -> None:
        self.settings = s = settings
        self._scale = 1.0 / (1.0 + G * s.pitch_gradient_rad_per_mps2)
        self._kappa_err = s.pitch_uncertainty * G * s.pitch_gradient_rad_per_mps2 * self._scale
        # Integrated white accelerometer noise: variance σa²·τ per second of integration.
        self._q_accel = s.accel_noise_mps2**2 * s.accel_period_s * self._scale**2
        self._q_bias = s.bias_walk_mps2_per_sqrt_s**2
        self._q_rate = s.bias_rate_walk_mps3_per_sqrt_s**2
        self._q_unknown = s.unknown_accel_mps2**2
        self._latency = s.accel_latency_s
        self._max_age = s.max_accel_age_s
        self._gate = s.gate_sigmas
        self._max_rejections = s.max_rejections
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new time base, a gap)."""
        self._t: float | None = None
        self._v = 0.0
        self._b = 0.0
        self._r = 0.0
        self._pvv = self._pvb = self._pbb = 0.0
        self._pvr = self._pbr = self._prr = 0.0
        self._sys = 0.0  # accumulated systematic (pitch-model) speed error, m/s
        self._a_m: float | None = None
        self._a_t = -math.inf
        self._rejections = 0
        self._started = False
        self.updates = 0
        """Measurements used since the last restart."""
        self.rejected = 0
        """Measurements rejected by the innovation gate since the last restart."""
        self.last_correction = 0.0
        """How much the latest used measurement moved the speed, m/s."""
        self.bias_learned = False
        """The offset has been observed (a trusted measurement came after accelerometer
        values): until then the integrated accelerometer is not a ground speed."""

    @property
    def started(self) -> bool:
        """A first measurement has set the speed."""
        return self._started

    # -- prediction --------------------------------------------------------------------------

    def _accel(self, t: float) -> float | None:
        a_m = self._a_m
        if a_m is None or not -1e-9 <= t - self._a_t <= self._max_age:
            return None
        return a_m

    def _predict(self, t: float) -> None:
        t0 = self._t
        if t0 is None:
            self._t = t
            return
        dt = t - t0
        if not dt > 0.0:
            return
        a_m = self._accel(t0)
        pvv, pvb, pbb = self._pvv, self._pvb, self._pbb
        pvr, pbr, prr = self._pvr, self._pbr, self._prr
        if a_m is None:
            # Acceleration unknown: the speed is a random walk with the spread of a car's
            # acceleration; the offset is not observed (its trend still runs).
            self._b += self._r * dt
            self._pvv = pvv + self._q_unknown * dt * dt
            self._pbb = pbb + 2.0 * dt * pbr + dt * dt * prr + self._q_bias * dt
            self._pbr = pbr + dt * prr
            self._prr = prr + self._q_rate * dt
        else:
            c = self._scale
            a = (a_m - self._b - 0.5 * self._r * dt) * c
            v = self._v + a * dt  # max(0.0, v), without the call (the same comparison)
            self._v = v if v > 0.0 else 0.0
            self._b += self._r * dt
            # F = [[1, −c·dt, −c·dt²/2], [0, 1, dt], [0, 0, 1]]; P ← F·P·Fᵀ + Q
            cdt = c * dt
            h = 0.5 * cdt * dt
            avv = pvv - cdt * pvb - h * pvr
            avb = pvb - cdt * pbb - h * pbr
            avr = pvr - cdt * pbr - h * prr
            abb = pbb + dt * pbr
            abr = pbr + dt * prr
            self._pvv = avv - cdt * avb - h * avr + self._q_accel * dt
            self._pvb = avb + dt * avr
            self._pvr = avr
            self._pbb = abb + dt * abr + self._q_bias * dt
            self._pbr = abr
            self._prr = prr + self._q_rate * dt
            self._sys += self._kappa_err * abs(a) * dt
        self._t = t

    def on_accel(self, t_s: float, accel_mps2: float) -> None:
        """An accelerometer value (forward positive, m/s², as the sensor reads it) at ``t_s``."""
        if not math.isfinite(accel_mps2):
            return
        if self._t is not None and t_s < self._t:
            self.reset()
        self._predict(t_s)
        self._a_m = accel_mps2
        self._a_t = t_s

    # -- measurements ------------------------------------------------------------------------

    def measure(self, t_s: float, speed_mps: float, noise_mps: float) -> bool:
        """A ground-speed measurement of the instant ``t_s`` (already aligned to it).

        Returns whether it was used (``False``: rejected by the innovation gate)."""
        if not (speed_mps >= 0.0 and math.isfinite(speed_mps)):
            return False
        if self._t is not None and t_s < self._t:
            self.reset()
        r = noise_mps * noise_mps
        if not self._started:
            self.last_correction = 0.0
            self._t = t_s
            self._v = speed_mps
            self._pvv = r
            self._pvb = self._pvr = self._pbr = 0.0
            self._pbb = self.settings.initial_bias_mps2**2
            self._r = 0.0
            self._prr = 0.0
            self._sys = 0.0
            self._started = True
            self._rejections = 0
            self.updates += 1
            return True
        if t_s != self._t:  # a wheel sample has run the prediction to its instant already
            self._predict(t_s)
        # The state is the speed of t − latency (the accelerometer's lag): delay z to it.
        a_m = self._accel(t_s)
        lead = 0.0 if a_m is None else (a_m - self._b) * self._scale * self._latency
        innovation = speed_mps - lead - self._v
        s = self._pvv + r
        spread = math.sqrt(s + self._sys * self._sys)
        if abs(innovation) > self._gate * spread:
            self.rejected += 1
            self._rejections += 1
            if self._rejections >= self._max_rejections:
                self._started = False  # lost track: the next measurement starts afresh
            return False
        self._rejections = 0
        pvv, pvb, pvr = self._pvv, self._pvb, self._pvr
        kv = pvv / s
        kb = pvb / s
        kr = pvr / s
        v_before = self._v
        v = v_before + kv * innovation  # max(0.0, v), without the call
        self._v = v if v > 0.0 else 0.0
        self.last_correction = self._v - v_before
        self._b += kb * innovation
        self._r += kr * innovation
        # P ← P − K·(first row of P)
        self._pvv = pvv - kv * pvv
        self._pvb = pvb - kv * pvb
        self._pvr = pvr - kv * pvr
        self._pbb -= kb * pvb
        self._pbr -= kb * pvr
        self._prr -= kr * pvr
        self._sys *= 1.0 - kv
        self.updates += 1
        if self._a_m is not None:
            self.bias_learned = True
        return True

    def estimate(self, t_s: float, trusted: bool = False) -> GroundSpeedEstimate | None:
        """The speed at ``t_s`` (predicted from the last state; nothing changes), or ``None``
        before a first measurement or on a time base older than the state."""
        if not self._started or self._t is None or t_s < self._t - 1e-9:
            return None
        t0 = self._t
        dt = t_s - t0  # max(0.0, dt), without the call
        if not dt > 0.0:
            dt = 0.0
        a_m = self._accel(t0)
        if a_m is None:
            a = math.nan
            v = self._v
            pvv = self._pvv + self._q_unknown * dt * dt
        else:
            a = (a_m - self._b - 0.5 * self._r * dt) * self._scale
            v = self._v + a * (dt + self._latency)  # max(0.0, v), without the call
            if not v > 0.0:
                v = 0.0
            pvv = self._pvv + self._q_accel * dt
        # The filter's variance and the pitch model's error are independent.
        sigma = math.sqrt((0.0 if pvv < 0.0 else pvv) + self._sys * self._sys)  # max(pvv, 0.0)
        return GroundSpeedEstimate(t_s, v, sigma, self._b, a, trusted)

    @property
    def bias_mps2(self) -> float:
        """The offset b at the latest state, m/s²."""
        return self._b

    @property
    def scale(self) -> float:
        """1/(1 + g·κ): the pitch model's scale on the accelerometer."""
        return self._scale

    @property
    def speed_sigma_mps(self) -> float:
        """The filter's own speed uncertainty at its latest state, m/s."""
        return math.sqrt(max(self._pvv, 0.0))

    def acceleration(self) -> float:
        """The acceleration in use at the latest state, offset and pitch removed, m/s² (NaN
        without a fresh accelerometer value)."""
        t = self._t
        a_m = self._accel(t) if t is not None else None
        if a_m is None:
            return math.nan
        return (a_m - self._b) * self._scale

    def advance(self, t_s: float) -> None:
        """Run the prediction to ``t_s`` (a sample with nothing to measure)."""
        if self._t is not None and t_s < self._t:
            self.reset()
            return
        self._predict(t_s)


BRIDGE_MIN_GAP_S = 0.5
"""A stretch without a trusted measurement at least this long (a brake) is bridged."""
BRIDGE_SETTLE_S = 0.5
"""After such a stretch, the corrections of this long of trusted measurements are summed into
the speed error the stretch ended with."""


@dataclass(frozen=True, slots=True)
class SpeedBridge:
    """What the wheels said, once trusted again, about the speed carried through a brake.

    Through a stretch without trusted measurements the speed rests on the integrated
    accelerometer, and its error grows as the offset (grade, drift) and the pitch model err.
    When the wheels roll freely again the filter corrects the speed; the corrections of its
    first :data:`BRIDGE_SETTLE_S` are that error. Its growth through the stretch is taken as
    linear in time (a constant offset error), so the speed of an instant inside it was off by
    :meth:`error_at`: a brake's slips can be formed again once it is over (a fixed-interval
    smoother's correction, of the two ends only).

    Attributes:
        t_from: the last trusted measurement before the stretch, s.
        t_to: the first one after it, s.
        error_mps: how far the speed at ``t_to`` was above the ground speed, m/s.
        sigma_mps: the filter's speed uncertainty once settled, m/s.
    """

    t_from: float
    t_to: float
    error_mps: float
    sigma_mps: float

    def error_at(self, t_s: float) -> float:
        """The speed's error at ``t_s``, m/s (0 before the stretch, ``error_mps`` after)."""
        if t_s <= self.t_from:
            return 0.0
        if t_s >= self.t_to:
            return self.error_mps
        return self.error_mps * (t_s - self.t_from) / (self.t_to - self.t_from)

    def running_error_at(self, t_s: float) -> float:
        """The error of the speed as the observer gave it at ``t_s`` (not smoothed), m/s:
        :meth:`error_at` through the stretch, 0 from ``t_to`` on, where the first trusted
        measurement corrects it (a step: the filter trusts the free wheels far more than its
        prediction). What a differentiator fed the running speed saw."""
        return 0.0 if t_s >= self.t_to else self.error_at(t_s)


DRIVEN_WHEELS: dict[str, tuple[int, ...]] = {"front": (0, 1), "rear": (2, 3), "all": (0, 1, 2, 3)}
"""Wheel indices (fl, fr, rl, rr order) driven by each drive layout."""
BRAKE_RELEASE_HOLD_S = 0.3
"""After a brake (or inferred deceleration) ends, the wheels are trusted again only this much
later: a released wheel spins back up to the ground speed within a few tenths of a second."""
AXLE_AGREEMENT = (0.01, 0.1)
"""Front and rear axle means must agree within 1 % + 0.1 m/s to be taken as the ground speed
(one axle slipping); left and right may differ by a bend's geometry."""


@dataclass(frozen=True, slots=True)
class SourceSettings:
    """Which wheels may give the ground speed, and the other measurements' noise.

    Attributes:
        braked: indices of the braked wheels (fl, fr, rl, rr = 0..3).
        driven: indices of the driven wheels.
        wheel_lag_s: how long before its frame a wheel speed was measured, s.
        brake_decel_mps2: without a brake signal, a deceleration beyond this is braking.
        drive_accel_mps2: without a drive signal, an acceleration beyond this is driving.
        sensor_noise_mps: noise of an independent ground-speed sensor value, m/s.
        gnss_noise_mps, gnss_latency_s: noise of a GNSS speed, m/s, and how old it is, s.
    """

    braked: tuple[int, ...]
    driven: tuple[int, ...]
    wheel_lag_s: float = 0.005
    brake_decel_mps2: float = 0.6
    drive_accel_mps2: float = 0.4
    sensor_noise_mps: float = 0.03
    gnss_noise_mps: float = 0.1
    gnss_latency_s: float = 0.1


class GroundSpeedSource:
    """The observer fed from the bus: decides per wheel sample which wheels can be trusted.

    A wheel is trusted when it can be slipping only a little: not braked while the brake is on
    (or, without a brake signal, while the car decelerates beyond ``brake_decel_mps2``) and for
    :data:`BRAKE_RELEASE_HOLD_S` after; not driven while the powertrain drives (pedal or torque
    mapped; otherwise an acceleration beyond ``drive_accel_mps2``), and never a driven wheel
    while an undriven one is available (it carries the traction slip of cruising). The trusted
    wheels' mean, advanced by ``wheel_lag_s`` to its frame's instant, is the measurement, if
    the axles agree (:data:`AXLE_AGREEMENT`). A four-wheel-braked, all-wheel-driven car under
    power has no trusted wheel: the accelerometer alone carries the speed, and its uncertainty
    grows until a verdict is withheld.
    """

    def __init__(self, observer: ObserverSettings, settings: SourceSettings) -> None:
        self.observer = GroundSpeedObserver(observer)
        self.settings = settings
        self._braked = frozenset(settings.braked)
        self._driven = frozenset(settings.driven)
        self._undriven = tuple(i for i in range(4) if i not in self._driven)
        self._untrusted_until = -math.inf
        # The trust rule depends on which wheels have a value, whether the brake hold is on and
        # whether the powertrain drives: 64 cases, tabled once rather than decided per sample.
        noise = observer.wheel_noise_mps
        self._trust_table: list[_Trusted | None] = []
        for finite in range(16):
            for braked_now in (False, True):
                for driving in (False, True):
                    idx = self._trusted_wheels(finite, braked_now, driving)
                    self._trust_table.append(None if not idx else _Trusted(
                        idx, tuple(i for i in idx if i < 2), tuple(i for i in idx if i >= 2),
                        noise / math.sqrt(len(idx))))
        self.last: GroundSpeedEstimate | None = None
        """The estimate at the latest wheel sample."""
        self._last_used = -math.inf
        self._settling: tuple[float, float, float, float, float] | None = None
        self.bridge: SpeedBridge | None = None
        """The latest bridged stretch (:class:`SpeedBridge`), once settled."""

    def reset(self) -> None:
        """A new time base: forget everything."""
        self.observer.reset()
        self._untrusted_until = -math.inf
        self.last = None
        self._last_used = -math.inf
        self._settling = None
        self.bridge = None

    def _measured(self, t_s: float, used: bool, bias_before: float) -> None:
        """Bookkeeping of a measurement at ``t_s`` (``bias_before``: the offset before it):
        the bridge of a stretch without any (:class:`SpeedBridge`)."""
        obs = self.observer
        if not used:
            if not obs.started:  # lost track: no stretch can be bridged across the restart
                self._last_used = -math.inf
                self._settling = None
            return
        settling = self._settling
        if settling is not None:
            # The filter corrects the speed directly, and through the offset it integrates
            # from here on: both are the error the stretch left (relative to carrying on with
            # the offset it had).
            t_from, t_to, total, b0, t_prev = settling
            total += obs.last_correction - (bias_before - b0) * obs.scale * (t_s - t_prev)
            if t_s - t_to >= BRIDGE_SETTLE_S:
                # What carrying on with the old offset would have drifted since t_to (the
                # offset learned meanwhile is the better value) is no error of the stretch.
                since = (obs.bias_mps2 - b0) * obs.scale * (t_s - t_to)
                self.bridge = SpeedBridge(t_from, t_to, -total - since, obs.speed_sigma_mps)
                self._settling = None
            else:
                self._settling = (t_from, t_to, total, b0, t_s)
        elif t_s - self._last_used >= BRIDGE_MIN_GAP_S and math.isfinite(self._last_used):
            self._settling = (self._last_used, t_s, obs.last_correction, bias_before, t_s)
        self._last_used = t_s

    def on_accel(self, t_s: float, accel_mps2: float) -> None:
        """An accelerometer value, m/s² forward positive (sign and unit already applied)."""
        self.observer.on_accel(t_s, accel_mps2)

    @staticmethod
    def _advanced(z: float, age_s: float, a: float) -> float:
        """``z`` measured ``age_s`` before the observer's latest state, advanced to it with the
        acceleration ``a`` in use there (NaN: none)."""
        return z if a != a else z + a * age_s

    def on_sensor_speed(self, t_s: float, speed_mps: float) -> None:
        """An independent ground-speed sensor's value at ``t_s``."""
        obs = self.observer
        b = obs.bias_mps2
        self._measured(t_s, obs.measure(t_s, speed_mps, self.settings.sensor_noise_mps), b)

    def on_gnss(self, t_s: float, speed_mps: float) -> None:
        """A GNSS speed received at ``t_s`` (measured ``gnss_latency_s`` before)."""
        s = self.settings
        obs = self.observer
        if obs.started:
            obs.advance(t_s)
        b = obs.bias_mps2
        self._measured(t_s, obs.measure(t_s, self._advanced(speed_mps, s.gnss_latency_s,
                                                             obs.acceleration()),
                                        s.gnss_noise_mps), b)

    def on_wheels(
        self,
        t_s: float,
        wheels_mps: tuple[float, float, float, float],
        braking: bool | None,
        driving: bool | None,
    ) -> GroundSpeedEstimate | None:
        """One wheel sample: measure with the trusted wheels (if any), then the speed at
        ``t_s``. ``braking``/``driving``: what the brake and powertrain signals say (``None``:
        not mapped or stale, then inferred from the acceleration)."""
        s = self.settings
        obs = self.observer
        if obs._started:
            obs.advance(t_s)
        started = obs._started  # the advance restarts the observer on a time base going back
        accel = obs.acceleration() if started else math.nan
        if braking is None:
            braking = accel == accel and accel < -s.brake_decel_mps2
        if driving is None:
            driving = accel == accel and accel > s.drive_accel_mps2
        if braking:
            self._untrusted_until = t_s + BRAKE_RELEASE_HOLD_S
        braked_now = t_s < self._untrusted_until
        w = wheels_mps
        finite = (w[0] == w[0]) + 2 * (w[1] == w[1]) + 4 * (w[2] == w[2]) + 8 * (w[3] == w[3])
        trusted = self._trust_table[4 * finite + 2 * braked_now + bool(driving)]
        used = False
        b = obs.bias_mps2
        if trusted is not None:
            z = self._axle_mean(w, trusted)
            if z is not None:
                # Before a first measurement the acceleration is not taken as known above, but
                # the offset-free accelerometer still advances the wheels' mean.
                a = accel if started else obs.acceleration()
                used = obs.measure(t_s, self._advanced(z, s.wheel_lag_s, a), trusted.noise_mps)
        self._measured(t_s, used, b)
        est = obs.estimate(t_s, used)
        self.last = est
        return est

    def _trusted_wheels(self, finite: int, braked_now: bool, driving: bool) -> tuple[int, ...]:
        """The wheels whose mean is the ground speed: of those with a value (bit i of
        ``finite``), not the braked ones while the brake hold is on, and the undriven ones if
        there are any or the powertrain drives (a driven wheel carries the traction slip of
        cruising)."""
        usable = [i for i in range(4) if finite >> i & 1
                  and not (braked_now and i in self._braked)]
        undriven = [i for i in usable if i not in self._driven]
        return tuple(undriven if undriven or driving else usable)

    @staticmethod
    def _axle_mean(wheels: tuple[float, float, float, float], trusted: _Trusted) -> float | None:
        """Mean speed of the trusted wheels; ``None`` when the front and rear axles disagree."""
        front, rear = trusted.front, trusted.rear
        if front and rear:
            get = wheels.__getitem__  # sum over map: the same additions, in the same order
            vf = sum(map(get, front)) / len(front)
            vr = sum(map(get, rear)) / len(rear)
            rel, absolute = AXLE_AGREEMENT
            if abs(vf - vr) > rel * (vr if vr > vf else vf) + absolute:  # max(vf, vr)
                return None
        idx = trusted.wheels
        return sum(map(wheels.__getitem__, idx)) / len(idx)


class _Trusted(NamedTuple):
    """One case of the trust rule: the trusted wheels, those of each axle, and the noise of
    their mean, m/s."""

    wheels: tuple[int, ...]
    front: tuple[int, ...]
    rear: tuple[int, ...]
    noise_mps: float


def make_ground_speed_source(config: EstimatorConfig) -> GroundSpeedSource:
    """The observer and wheel-trust rule for an estimator configuration."""
    g = config.ground_speed
    vehicle = config.vehicle
    kappa = math.radians(vehicle.pitch_gradient_deg_per_g) / G
    observer = ObserverSettings(
        accel_noise_mps2=g.accel_noise_mps2,
        accel_period_s=g.accel_period_s,
        accel_latency_s=g.accel_latency_s,
        bias_walk_mps2_per_sqrt_s=g.bias_walk_mps2_per_sqrt_s,
        bias_rate_walk_mps3_per_sqrt_s=g.bias_rate_walk_mps3_per_sqrt_s,
        initial_bias_mps2=g.initial_bias_mps2,
        wheel_noise_mps=g.wheel_noise_mps,
        pitch_gradient_rad_per_mps2=kappa,
        pitch_uncertainty=g.pitch_uncertainty,
        max_accel_age_s=max(0.1, 10.0 * g.accel_period_s),
    )
    source = SourceSettings(
        braked=tuple(WHEELS.index(w) for w in config.braking.braked_wheels),
        driven=DRIVEN_WHEELS[vehicle.drive],
        wheel_lag_s=config.velocity.wheel_speed_lag_s,
        brake_decel_mps2=g.brake_decel_mps2,
        drive_accel_mps2=g.drive_accel_mps2,
        sensor_noise_mps=g.sensor_noise_mps,
        gnss_noise_mps=g.gnss_noise_mps,
        gnss_latency_s=g.gnss_latency_s,
    )
    return GroundSpeedSource(observer, source)
