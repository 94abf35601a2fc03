"""The per-sample estimator pipeline: one call per wheel-speed sample, pure and deterministic.

Path of one sample (thesis chapter 5, figure 5.1)::

    wheel speeds rω (m/s) ──► velocity v (mean of reference wheels, or a separate input)
    v ──► Optimal FIR Derivative ──► a at n − L  ──► total road force F (eq. 5.2)
    F ──► brake shares ──► Fᵢ;   F ──► load transfer ──► Nᵢ (eq. 5.1 / B.5);   µᵢ = Fᵢ / Nᵢ
    rωᵢ, v delayed to n − L ──► slip sᵢ (eq. 2.2)
    (µᵢ, sᵢ) ──► maneuver tracker (RLS fit, k at µcut) ──► classifier vs k* ──► verdict

Every quantity that meets in one (µ, s) point refers to the same instant n − L, where L is the
differentiator's low-frequency group delay, −½·Σ i²·wᵢ for ramp-exact taps
(:func:`service.core.fir.fir_lag`). The OFD's design delay d only fixes the target
of the minimax problem (the difference x[n−d+1] − x[n−d]); at the thesis's noise level the
optimal filter smooths across its window and its estimate of a slowly changing acceleration
refers to L ≈ 17 samples back (d = 1, 40 taps), not to n − d + ½. Aligning slip to n − d + ½
would pair each slip with a µ from 0.17 s earlier: during a crescendo brake that biases k by
about −5 % (measured on the simulator: k/k_true 0.955 → 0.981, scatter 2.9 % → 1.4 %). Slip and
velocity are interpolated linearly between the samples around n − L. Timestamps only come from
the samples; a step that is not positive or longer than ``sampling.max_gap_s`` restarts the
filters instead of producing a derivative spike.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from operator import itemgetter
from typing import Any, NamedTuple

from mypy_extensions import mypyc_attr

from service.config import WHEELS, EstimatorConfig, Wheel
from service.core.calibration import CalibrationBuffer
from service.core.classifier import Basis, FrictionClass, WheelEstimate, classify_maneuver
from service.core.fir import StreamingDifferentiator, StreamingFIR, fir_lag
from service.core.fusion import (
    SPREAD_PROBLEM,
    VehicleEstimate,
    classify_vehicle,
    fuse,
    wheel_ratios,
)
from service.core.ground_speed import DRIVEN_WHEELS, SpeedBridge
from service.core.listeners import Listeners
from service.core.maneuver import EndReason, ManeuverResult, ManeuverTracker, refit
from service.core.normal_force import make_load_transfer
from service.core.reference import TierReference, WheelFactors
from service.core.regression import fit_slip_line
from service.core.road_force import RoadForce, brake_shares
from service.core.slip import slip_against
from service.core.smoothing import local_poly_taps
from service.core.traction import TractionEstimator

MAX_SPEED_MPS = 150.0
"""Wheel and vehicle speeds outside [0, 150) m/s are sensor faults."""
FACTOR_LEARNING = 5
"""Maneuvers per wheel during which its factor is learnt even from wheels that disagree."""
LIGHT_MIN_CALIBRATION = 3
"""Proven brakes the light tier's reference needs before it gives verdicts."""
BRIDGE_WAIT_S = 1.5
"""How long after its brake ended a vehicle maneuver on the observer's speed waits for the
bridge (the wheels trusted again and settled) before it is fused without one, s."""
BRIDGED_SIGMA = math.sqrt(0.5)
"""The ground speed's uncertainty inside a bridged brake, as a fraction of the observer's:
the part of its error that is a constant offset error (a straight line in speed) is gone, and
for the offset's random walk (an integrated random walk in speed, variance q·t³/3) a straight
line between the two ends leaves q·T³/48 in the middle, half the q·T³/24 the observer carried
there."""
CALIBRATION_FORMAT = 2
"""Layout of :meth:`FrictionEstimator.calibration_payload` (1: per-wheel point buffers)."""
MAX_ACCEL_MPS2 = 15.0
"""About 1.5 g: no road vehicle's velocity changes faster."""


@dataclass(frozen=True)
class SampleTrace:
    """The quantities of one uniform-grid sample, for recording (``--csv``, reports).

    All refer to the instant ``t_s`` = n − L (the differentiator's lag). Per-wheel tuples follow
    ``config.braking.braked_wheels``; slip is ``None`` below the minimum speed, ``k`` is the
    running fit's slope (``None`` outside a maneuver or before it has one). Braking slip and µ
    are negative.
    """

    t_s: float
    velocity_mps: float
    accel_mps2: float
    force_n: float
    slip: tuple[float | None, ...]
    mu: tuple[float, ...]
    k: tuple[float | None, ...]
    in_maneuver: tuple[bool, ...]
    velocity_sigma_mps: float | None = None
    """The ground speed's uncertainty (the observer's, one standard deviation), if known."""
    wheel_mps: tuple[float, ...] = ()
    """The braked wheels' circumferential speeds at ``t_s``, m/s."""


@dataclass(frozen=True)
class ManeuverRecord:
    """Every finished maneuver of one braked wheel, whether or not it gave an estimate.

    Attributes:
        result: the tracker's result (demand, fits at the µcut tiers, stability, span).
        estimate: the wheel's own verdict against its reference k*ᵢ (for display: the
            vehicle's verdict is the fused :class:`VehicleRecord`), ``None`` when it has none.
        k_ref: the wheel's reference k*ᵢ = k*·e^{bᵢ} it was compared with.
        calibration_admitted: the vehicle maneuver it belongs to entered the reference k*
            (wheel records are handed out when that maneuver is fused).
    """

    result: ManeuverResult
    estimate: WheelEstimate | None
    k_ref: float
    calibration_admitted: bool


@dataclass(frozen=True)
class VehicleRecord:
    """One finished vehicle maneuver: the fused estimate and what it did to the calibration.

    Attributes:
        estimate: the fused vehicle estimate (:mod:`service.core.fusion`).
        wheels: the wheel results it was fused from.
        k_refs: each wheel's reference k*ᵢ at the main tier when it was classified.
        calibration_admitted: its k entered the reference (a stable, plausible demand ≥ µcal).
        k_star_before, k_star_after: the main tier's k* before and after.
        tyre_change: the change detector fired on it; the reference restarted.
        tiers: per µcut tier (main, light) the fused ratio and the k* it was formed against,
            whether or not the verdict came from it (``None`` where no wheel had a fit).
    """

    estimate: VehicleEstimate
    wheels: tuple[ManeuverResult, ...]
    k_refs: dict[Wheel, float]
    calibration_admitted: bool
    k_star_before: float
    k_star_after: float
    tyre_change: bool
    tiers: dict[float, tuple[float, float] | None] = field(default_factory=dict)


class Verdict(NamedTuple):
    """The vehicle's friction verdict at time ``t_s`` (the newest sample's timestamp).

    Attributes:
        friction_class: class of the latest fresh vehicle estimate; NOT_AVAILABLE when none is
            fresh or the latest maneuver's inputs were implausible.
        estimate: the vehicle estimate the class comes from (``None`` when NOT_AVAILABLE).
        k_star: the reference the estimate was compared with (its tier's), else the main
            tier's k*, µ per unit slip.
        demand: vehicle friction demand (|µ|, ≥ 0) of the most recent maneuver.
        mu_lower_bound: highest stable vehicle demand within ``max_age_s`` (a proven lower
            bound on µmax; 0 when none).
        age_s: time since the estimate's maneuver ended (``None`` when NOT_AVAILABLE).
        calibration_fill: fill of the main tier's calibration buffer, 0-1.
        inputs_ok: the newest sample was usable and the filters are warmed up.
        implausible: the latest fresh maneuver's inputs were implausible (the frame's
            qualifier is NOT_WITHIN_SPEC then).
        calibration_changes: changes of tyre detected so far (restarts of the reference).
    """

    t_s: float
    friction_class: FrictionClass
    estimate: VehicleEstimate | None
    k_star: float
    k_star_source: str
    demand: float
    mu_lower_bound: float
    age_s: float | None
    calibration_fill: float
    inputs_ok: bool
    implausible: bool = False
    calibration_changes: int = 0


@dataclass
class WheelChannel:
    """Per braked wheel: tracker, delay line and the latest result."""

    wheel: Wheel
    index: int
    share: float
    tracker: ManeuverTracker
    last_result: ManeuverResult | None = None


def _tuple_reader(idx: tuple[int, ...]) -> Callable[[Sequence[float]], tuple[float, ...]]:
    """``w ↦ (w[i] for i in idx)`` as a tuple, in C where there are two or more."""
    if len(idx) >= 2:
        return itemgetter(*idx)
    if idx:
        i = idx[0]
        return lambda w: (w[i],)
    return lambda w: ()


Lerp = Callable[[Sequence[float], Sequence[float], float], tuple[float, ...]]


def _lerp_any(p: Sequence[float], w: Sequence[float], f: float) -> tuple[float, ...]:
    """``p + f·(w − p)`` elementwise."""
    return tuple([a + f * (b - a) for a, b in zip(p, w, strict=True)])


def _lerp1(p: Sequence[float], w: Sequence[float], f: float) -> tuple[float, ...]:
    return (p[0] + f * (w[0] - p[0]),)


def _lerp2(p: Sequence[float], w: Sequence[float], f: float) -> tuple[float, ...]:
    p0, p1 = p
    w0, w1 = w
    return (p0 + f * (w0 - p0), p1 + f * (w1 - p1))


def _lerp4(p: Sequence[float], w: Sequence[float], f: float) -> tuple[float, ...]:
    p0, p1, p2, p3 = p
    w0, w1, w2, w3 = w
    return (p0 + f * (w0 - p0), p1 + f * (w1 - p1), p2 + f * (w2 - p2), p3 + f * (w3 - p3))


def _lerp6(p: Sequence[float], w: Sequence[float], f: float) -> tuple[float, ...]:
    p0, p1, p2, p3, p4, p5 = p
    w0, w1, w2, w3, w4, w5 = w
    return (p0 + f * (w0 - p0), p1 + f * (w1 - p1), p2 + f * (w2 - p2), p3 + f * (w3 - p3),
            p4 + f * (w4 - p4), p5 + f * (w5 - p5))


_LERPS: dict[int, Lerp] = {1: _lerp1, 2: _lerp2, 4: _lerp4, 6: _lerp6}
"""The sample interpolation written out for one, two and four wheels, and four plus the two
driven ones (traction): a comprehension over a zip costs about four times as much per sample
in CPython 3.11. The same operations in the same order, so the same bits as :func:`_lerp_any`."""


# Research code subclasses the estimator to record what it sees (benchmarks/reproduce_thesis.py):
# a compiled build allows that for this class only.
@mypyc_attr(allow_interpreted_subclasses=True)
class FrictionEstimator:
    """Consumes wheel-speed samples; produces maneuver results and verdicts.

    Args:
        config: the estimator configuration.
        taps: the velocity differentiator's taps (per-sample units), designed for
            ``config.differentiator`` (see :func:`service.core.ofd.design_ofd`; adapters load
            them from the tap cache so that no design runs at start-up).
        differentiator: instead of ``taps``, any streaming differentiator (for comparing
            methods, thesis chapter 4): its ``lag_samples`` is the delay its estimate refers to
            (for FIR taps, :func:`~service.core.fir.fir_lag`), and slip and
            velocity are aligned to it.
    """

    def __init__(
        self,
        config: EstimatorConfig,
        taps: Sequence[float] | None = None,
        differentiator: StreamingDifferentiator | None = None,
    ) -> None:
        dcfg = config.differentiator
        if differentiator is None:
            if taps is None:
                raise ValueError("give the OFD taps or a differentiator")
            if len(taps) != dcfg.length:
                raise ValueError(f"expected {dcfg.length} taps, got {len(taps)}")
            # Align to the filter's actual low-frequency group delay, −½·Σ i²·wᵢ, not to the
            # design target n − d + ½: for the minimax OFD at the thesis's noise level it is
            # about 17 samples whatever d is (0.5 only for the bare difference).
            differentiator = StreamingFIR(taps, lag_samples=fir_lag(taps))
        lag = differentiator.lag_samples
        if not 0.0 <= lag <= 1000.0:
            raise ValueError(f"differentiator lag {lag} samples is out of range")
        self.config = config
        self._period = config.sampling.period_s
        self._max_gap = config.sampling.max_gap_s
        # Quantities meeting in one (µ, s) point are taken at n − lag: linear interpolation
        # between samples n − j − 1 and n − j, j = ⌊lag⌋.
        self._lag_j = math.floor(lag)
        self._lag_frac = lag - self._lag_j
        self._delay = self._lag_j + 1
        self._lag_s = lag * self._period
        self._differentiator = differentiator
        self._inv_period = 1.0 / self._period
        vehicle = config.vehicle
        self._road_force = RoadForce(vehicle)
        self._load = make_load_transfer(vehicle, config.normal_force)
        self._min_speed = config.slip.min_speed_mps
        self._ref_idx = tuple(WHEELS.index(w) for w in config.velocity.reference_wheels)
        self._ref_scale = 1.0 / len(self._ref_idx) if self._ref_idx else 0.0
        self._v_delay: deque[float] = deque(maxlen=self._delay + 1)
        # Ground speed at n − L from a quadratic fit over the 2·⌊L⌋ + 2 samples around it.
        self._smoother: StreamingFIR | None = None
        if config.velocity.smoothing and self._lag_j >= 2:
            taps_v = local_poly_taps(2 * self._lag_j + 2, lag, 2).tolist()
            self._smoother = StreamingFIR(taps_v, lag)
        self._wheel_lag = config.velocity.wheel_speed_lag_s
        self._a_last = 0.0
        shares = brake_shares(config.braking)
        self.channels: list[WheelChannel] = []
        for wheel in config.braking.braked_wheels:
            idx = WHEELS.index(wheel)
            self.channels.append(
                WheelChannel(
                    wheel=wheel,
                    index=idx,
                    share=shares[idx],
                    tracker=ManeuverTracker(wheel, config.maneuver, config.rls),
                )
            )
        self.traction: TractionEstimator | None = None
        """Verdicts while driving (:mod:`service.core.traction`), when the car has an undriven
        axle for the ground speed or the observer gives it."""
        driven = DRIVEN_WHEELS[config.vehicle.drive]
        refs = {WHEELS.index(w) for w in config.velocity.reference_wheels}
        if config.traction.enabled and not refs & set(driven):  # a driven wheel is no reference
            self.traction = TractionEstimator(
                config, driven, self._delay, lag,
                differentiator.taps if isinstance(differentiator, StreamingFIR) else None)
        self._traction_idx = driven if self.traction is not None else ()
        self._n_braked = len(self.channels)
        # Per sample: the wheels read (braked ones in channel order, then the driven ones for
        # traction), the braked wheels' delay lines and their loads' indices.
        self._sample_idx = tuple(ch.index for ch in self.channels) + self._traction_idx
        # The sample's wheels in that order, as one tuple (C, no comprehension per sample).
        read = self._sample_idx
        self._read_wheels = _tuple_reader(read)
        # Linear interpolation of those wheels between two samples, p + f·(w − p) per wheel,
        # written out for the usual numbers of them (:data:`_LERPS`).
        self._interp = _LERPS.get(len(read), _lerp_any)
        # One delay line of the grid samples' wheel tuples (braked wheels first) for all
        # wheels, instead of one per wheel: lane k reads position k of its two entries.
        self._w_delay: deque[Sequence[float]] = deque(maxlen=self._delay + 1)
        self._load_idx = tuple(ch.index for ch in self.channels)
        self._lanes = tuple((ch, k, ch.share, ch.index, ch.tracker,
                             ch.tracker.start_threshold) for k, ch in enumerate(self.channels))
        self._high_at: float | None = None
        """End of the latest braking verdict that found the road HIGH (``None`` once a
        REDUCED/LOW verdict followed): accelerations soon after it calibrate traction."""
        cal = config.calibration
        wheels = [ch.wheel for ch in self.channels]
        self.reference = TierReference(
            cal.buffer_maneuvers, config.classifier.k_star_factory, cal.scatter_floor,
            cal.change_threshold, cal.change_drift, cal.memory_maneuvers,
        )
        """k* at the main µcut (vehicle scale)."""
        self.light_reference = TierReference(
            cal.buffer_maneuvers, config.classifier.k_star_factory, cal.scatter_floor,
            cal.change_threshold, cal.change_drift, cal.memory_maneuvers,
        )
        """k* at the light tier's µcut."""
        top = max(ch.share for ch in self.channels) if self.channels else 0.0
        anchors = [ch.wheel for ch in self.channels if ch.share >= top - 1e-9]
        self.factors = WheelFactors(wheels, cal.offset_maneuvers, anchors)
        self.light_factors = WheelFactors(wheels, cal.offset_maneuvers, anchors)
        self._light_cut = config.maneuver.light_mu_cut
        self._cut_main = config.maneuver.mu_cut
        self._cut_light = self._light_cut if self._light_cut is not None else 0.0
        self._group_records: list[tuple[ManeuverResult, WheelEstimate | None, float]] = []
        """The wheel maneuvers of the vehicle maneuver in progress: result, the wheel's own
        estimate, the k*ᵢ it was compared with."""
        self._group_abs = False
        self._group_demand = 0.0
        self._mu_tot1 = self._mu_tot2 = 0.0
        self._sigma_rel = 0.0
        """The ground speed's relative uncertainty σ/v at the latest sample."""
        self._observed = False
        """The ground speed comes with an uncertainty (the observer's)."""
        self._group_sigma = [0.0, 0.0]
        """Largest σ/v of the vehicle maneuver in progress while its demand was below the main
        and the light µcut (what the fit at each tier depends on)."""
        self._max_sigma_ratio = config.ground_speed.max_uncertainty_ratio
        self.speed_bridge: SpeedBridge | None = None
        """The observer's latest bridge of a stretch without trusted wheels (the caller sets
        it with each sample): a vehicle maneuver whose brake it spans has its slips formed
        again with the speed corrected by it before it is fused (:meth:`_apply_bridge`)."""
        self._group_v: dict[float, float] = {}
        """The ground speed of each point of the vehicle maneuver in progress (observer only)."""
        self._held = False
        """A finished vehicle maneuver waits for the bridge of its brake."""
        self._late: list[VehicleEstimate] = []
        self.bridged = 0
        """Vehicle maneuvers whose slips a bridge corrected."""
        self._maneuver_count = 0
        """Vehicle maneuvers so far: the reference's measure of tyre use (drift per brake)."""
        self._last_vehicle: VehicleEstimate | None = None
        self._last_demand = 0.0
        self._demand_history: deque[tuple[float, float]] = deque(maxlen=64)
        self._history_version = 0
        self._bound_cache: tuple[int, float, float, float] | None = None
        self._t_prev: float | None = None
        self._v_prev: float | None = None
        self._w_prev: Sequence[float] = ()
        self._age_prev = 0.0
        # Largest credible change of velocity per sample: 1.5 g of acceleration plus six
        # standard deviations of the configured sample noise.
        self._noise_step = 6.0 * math.sqrt(dcfg.noise_variance_m2ps2)
        self._grid_t0: float | None = None
        self._grid_n = 0
        self._grid_eps = 1e-3 * self._period
        self._t_last: float | None = None
        self._ok = False
        self.restarts: dict[str, int] = {}
        """Count of filter restarts by reason (``start``, ``gap``, ``backwards``, ...)."""
        self.resampling: dict[str, int] = {}
        """Samples the uniform grid adjusted without a restart: ``duplicate`` (a sample at the
        previous one's instant, ignored), ``interpolated`` (grid samples filled in between two
        samples: jitter, or a dropped frame within ``sampling.max_gap_s``)."""
        self.samples = 0
        self.trace: Callable[[SampleTrace], None] | None = None
        """Called with every uniform-grid sample when set (recording only; costs time)."""
        self._on_maneuver: Listeners[[ManeuverRecord]] = Listeners()
        self._on_vehicle: Listeners[[VehicleRecord]] = Listeners()

    @property
    def on_maneuver(self) -> Listeners[[ManeuverRecord]]:
        """Called with every finished maneuver of every braked wheel (``.add`` a listener)."""
        return self._on_maneuver

    @property
    def on_vehicle(self) -> Listeners[[VehicleRecord]]:
        """Called with every finished vehicle maneuver, the fused estimate (``.add`` one)."""
        return self._on_vehicle

    @property
    def lag_samples(self) -> float:
        """The differentiator's delay, samples: road force, slip and load are all taken at
        n − this (the instant its acceleration estimate refers to)."""
        return self._differentiator.lag_samples

    # -- per-sample path ---------------------------------------------------------------------

    def _restart(self, reason: str) -> None:
        self.restarts[reason] = self.restarts.get(reason, 0) + 1
        if self._held:  # a finished brake waiting for its bridge: it goes out as it is
            self._late.append(self._finish_vehicle())
        self._differentiator.reset()
        if self._smoother is not None:
            self._smoother.reset()
        self._a_last = 0.0
        self._load.reset()
        self._v_delay.clear()
        self._v_prev = None
        self._grid_t0 = None
        self._w_delay.clear()
        for ch in self.channels:
            ch.tracker.abort()
        if self.traction is not None:
            self.traction.reset()
        self._group_records.clear()
        self._group_abs = False
        self._group_demand = 0.0
        self._mu_tot1 = self._mu_tot2 = 0.0
        self._group_sigma = [0.0, 0.0]
        self._group_v.clear()
        self._ok = False

    def update(
        self,
        t_s: float,
        wheel_speeds_mps: Sequence[float],
        velocity_mps: float | None = None,
        abs_active: bool = False,
        velocity_t_s: float | None = None,
        velocity_sigma_mps: float = 0.0,
    ) -> list[VehicleEstimate] | None:
        """Process one sample (arguments and result: :meth:`_update`)."""
        events = self._update(t_s, wheel_speeds_mps, velocity_mps, abs_active, velocity_t_s,
                              velocity_sigma_mps)
        if self._late:  # a held maneuver finished by a restart of this sample
            events = [*self._late, *(events or ())]
            self._late = []
        return events

    def _update(
        self,
        t_s: float,
        wheel_speeds_mps: Sequence[float],
        velocity_mps: float | None,
        abs_active: bool,
        velocity_t_s: float | None,
        velocity_sigma_mps: float,
    ) -> list[VehicleEstimate] | None:
        """Process one sample.

        Args:
            t_s: the sample's timestamp, s (any monotonic origin).
            wheel_speeds_mps: circumferential speeds rω of fl, fr, rl, rr, m/s (≥ 0).
            velocity_mps: ground speed, m/s, when no reference wheels are configured.
            abs_active: the brake system reports ABS modulating (a fresh brake frame says so):
                every maneuver in progress is at the friction limit, i.e. unstable.
            velocity_t_s: when the separate ground speed was measured (its frame's timestamp),
                if older than ``t_s``: the held value is advanced to ``t_s`` with the
                differentiated acceleration before slip is formed (see :meth:`_step`).
            velocity_sigma_mps: the ground speed's uncertainty (one standard deviation, m/s;
                the observer's, :mod:`service.core.ground_speed`). A brake whose uncertainty
                is too large for the slip it measures gets no ratio verdict.

        Returns:
            The vehicle estimates of maneuvers that ended with this sample, or ``None``.
        """
        self.samples += 1
        if abs_active:
            for ch in self.channels:
                if ch.tracker.active:
                    self._group_abs = True
                ch.tracker.mark_unstable()
        t_prev = self._t_prev
        if t_prev is None:
            self._restart("start")
        else:
            dt = t_s - t_prev
            if not dt > 0.0:  # also catches NaN
                if dt == 0.0:
                    self.resampling["duplicate"] = self.resampling.get("duplicate", 0) + 1
                    return None
                self._restart("backwards" if dt < 0.0 else "bad_timestamp")
            elif dt > self._max_gap:
                self._restart("gap")
        if not math.isfinite(t_s):
            self._t_prev = None
            self._ok = False
            return None

        v_age = 0.0
        if self._ref_idx:
            v = 0.0
            for i in self._ref_idx:
                w = wheel_speeds_mps[i]
                if not (w >= 0.0 and w < MAX_SPEED_MPS):  # rejects NaN as well
                    self._reject(t_s, "bad_wheel_speed")
                    return None
                v += w
            v *= self._ref_scale
        elif velocity_mps is None:
            self._reject(t_s, "missing_velocity")
            return None
        else:
            v = velocity_mps
            if velocity_t_s is not None:
                age = t_s - velocity_t_s
                if age >= 0.0:
                    # A speed older than max_gap_s is still fresh by its message's timeout:
                    # advance it by at most max_gap_s rather than not at all (a step).
                    max_gap = self._max_gap  # min(age, max_gap), without the call
                    v_age = (max_gap if max_gap < age else age) - self._wheel_lag
        if not (v >= 0.0 and v < MAX_SPEED_MPS):  # rejects NaN as well
            self._reject(t_s, "bad_velocity")
            return None
        self._sigma_rel = velocity_sigma_mps / v if v > self._min_speed else math.inf
        self._observed = velocity_sigma_mps > 0.0
        braked = self._read_wheels(wheel_speeds_mps)
        for w in braked:
            if not (w >= 0.0 and w < MAX_SPEED_MPS):
                self._reject(t_s, "bad_wheel_speed")
                return None
        v_prev = self._v_prev
        grid_t0 = self._grid_t0
        if v_prev is None or t_prev is None or grid_t0 is None:
            # The first usable sample after a (re)start anchors the uniform grid.
            self._grid_t0 = t_s
            self._grid_n = 0
            events = self._step(t_s, v, braked, v_age)
        else:
            dt = t_s - t_prev  # checked above: 0 < dt ≤ max_gap
            if abs(v - v_prev) > MAX_ACCEL_MPS2 * dt + self._noise_step:
                self._reject(t_s, "implausible_velocity_step")
                return None
            # The OFD needs uniform samples (section 4.5): resample onto t0 + n·T by linear
            # interpolation, so that frame-timing jitter neither stretches nor shrinks time and
            # dropped frames are filled in.
            events = None
            emitted = 0
            period = self._period
            w_prev = self._w_prev
            age_prev = self._age_prev
            last = t_s + self._grid_eps
            interp = self._interp
            while True:
                tg = grid_t0 + (self._grid_n + 1) * period
                if tg > last:
                    break
                self._grid_n += 1
                emitted += 1
                frac = (tg - t_prev) / dt
                ev = self._step(
                    tg,
                    v_prev + frac * (v - v_prev),
                    interp(w_prev, braked, frac),
                    age_prev + frac * (v_age - age_prev),
                )
                if ev:
                    events = ev if events is None else events + ev
            if emitted > 1:
                self.resampling["interpolated"] = (
                    self.resampling.get("interpolated", 0) + emitted - 1)
        self._t_prev = t_s
        self._t_last = t_s
        self._v_prev = v
        self._w_prev = braked
        self._age_prev = v_age
        return events

    def _reject(self, t_s: float, reason: str) -> None:
        """Restart on an unusable sample; its timestamp still counts for gap detection."""
        self._restart(reason)
        self._t_prev = t_s
        self._t_last = t_s
        self._v_prev = None
        return None

    def _step(
        self, t_s: float, v: float, braked: Sequence[float], v_age: float = 0.0
    ) -> list[VehicleEstimate] | None:
        """One uniform-grid sample: differentiate, form (µ, s) per braked wheel, track.

        ``v_age`` is how old the held ground speed ``v`` is at ``t_s`` (0 for reference
        wheels, sampled with the braked ones)."""
        # A held ground speed is the speed of its frame's instant, ``v_age`` before the wheel
        # speeds': advance it with the latest acceleration estimate (a 10 ms old speed during
        # a 0.4 g brake is 0.04 m/s high, which steepens slip in proportion to µ and biased k
        # low by about 7 % on simulated four-wheel brakes). This also removes the staircase of
        # a speed sent at half the wheel rate.
        v += self._a_last * v_age
        self._v_delay.append(v)
        w_delay = self._w_delay
        w_delay.append(braked)  # braked wheels first
        traction = self.traction
        if traction is not None:
            traction.push(braked[self._n_braked:])
        smoother = self._smoother
        v_smooth = smoother.push(v) if smoother is not None else None
        dv = self._differentiator.push(v)
        if dv is None:
            self._ok = False
            return None
        self._ok = True
        # Velocity and wheel speeds at n − L: linear interpolation between n − j − 1 and n − j.
        if len(self._v_delay) <= self._delay:  # an IIR differentiator is ready at once
            self._ok = False
            return None
        frac = self._lag_frac
        if v_smooth is not None:
            vd = v_smooth
        else:
            v_delay = self._v_delay
            vd = frac * v_delay[0] + (1.0 - frac) * v_delay[1]
        accel = dv * self._inv_period
        self._a_last = accel
        force = self._road_force(accel, vd)  # eq. 5.2
        loads = self._load.update(force, self._period)
        if loads[0] <= 0.0 or loads[1] <= 0.0 or loads[2] <= 0.0 or loads[3] <= 0.0:
            # Only an implausible force lifts a wheel; no µ exists for it.
            self._restart("implausible_load")
            return None
        t_point = t_s - self._lag_s
        events: list[VehicleEstimate] | None = None
        trace = self.trace
        if trace is not None:  # the trace's lists, only when one is recorded
            slips: list[float | None] = []
            mus: list[float] = []
            wheels: list[float] = []
        rest = 1.0 - frac
        min_speed = self._min_speed
        # wheel_slip (eq. 2.2) written out below, its check of v hoisted out of the loop.
        v_ok = 0.0 <= vd < math.inf
        any_active = False
        stable = True
        w_old, w_new = w_delay[0], w_delay[1]
        for ch, k, share, index, tracker, start_mu in self._lanes:
            mu = share * force / loads[index]
            if trace is None and not tracker.active and mu > start_mu:
                # Idle and no brake starts: the tracker would return at once (update) or
                # have nothing to end (end), so neither slip nor the call is needed.
                continue
            wd = frac * w_old[k] + rest * w_new[k]
            if v_ok and 0.0 <= wd < math.inf:
                den = wd if wd > vd else vd
                slip = None if den < min_speed else (wd - vd) / den
            else:
                slip = None
            if trace is not None:
                slips.append(slip)
                mus.append(mu)
                wheels.append(wd)
            if slip is None:  # too slow for a meaningful slip
                result = tracker.end(EndReason.LOW_SPEED)
            else:
                result = tracker.update(t_point, mu, slip)
            if result is not None:
                self._finish(ch, result)
            if tracker.active:  # final for this sample: _finish does not touch the tracker
                any_active = True
                if tracker.unstable:
                    stable = False
        if any_active:
            if self._held:  # the next brake began before the last one's bridge came
                events = [self._finish_vehicle()]
            if self._observed:
                self._group_v[t_point] = vd
            # Vehicle demand: braking force over the braked wheels' load, held for three
            # samples while every wheel is stable. It is at most the most utilised wheel's
            # |µ|, whatever the brake shares, so it is a safe proof of µmax.
            mu_total = 0.0
            for i in self._load_idx:
                mu_total += loads[i]
            mu_total = -force / mu_total
            # σ/v up to the instant the demand first reaches each tier's µcut (the fit there
            # is what the tier's verdict reads; later points do not enter it).
            sig = self._sigma_rel
            gs = self._group_sigma
            if self._group_demand < self._cut_main and sig > gs[0]:
                gs[0] = sig
            if self._group_demand < self._cut_light and sig > gs[1]:
                gs[1] = sig
            held = min(mu_total, self._mu_tot1, self._mu_tot2)
            self._mu_tot2 = self._mu_tot1
            self._mu_tot1 = mu_total
            if stable and not self._group_abs and held > self._group_demand:
                self._group_demand = held
        elif self._group_records:
            self._held = self._observed and self._awaits_bridge(t_point)
            if not self._held:
                events = [self._finish_vehicle()]
        if traction is not None and traction.step(t_point, vd, frac, force, loads,
                                                  self._sigma_rel):
            done = self._finish_traction(t_point)
            events = [done] if events is None else [*events, done]
        if trace is not None:
            active = tuple(ch.tracker.demand > 0.0 for ch in self.channels)
            ks = tuple(
                ch.tracker.live_estimate().k if act else None
                for ch, act in zip(self.channels, active, strict=True)
            )
            sigma = self._sigma_rel * vd if self._observed and math.isfinite(
                self._sigma_rel) else None
            trace(SampleTrace(t_point, vd, accel, force, tuple(slips), tuple(mus), ks, active,
                              sigma, tuple(wheels)))
        return events

    def _finish(self, ch: WheelChannel, result: ManeuverResult) -> None:
        """One wheel's maneuver ended: classify it against its own reference (for display)
        and keep it for the vehicle maneuver it belongs to."""
        ch.last_result = result
        k_ref = self.reference.k_star_at(self._maneuver_count + 1) * self.factors.factor(
            ch.wheel)
        estimate = classify_maneuver(result, k_ref, self.config.classifier)
        self._group_records.append((result, estimate, k_ref))

    def _bridge_of_group(self) -> SpeedBridge | None:
        """The observer's bridge spanning the brake of the finished maneuver, if it came."""
        bridge = self.speed_bridge
        if bridge is None or not self._group_records:
            return None
        first = min(r.t_start for r, _, _ in self._group_records)
        last = max((r.fit_times[-1] for r, _, _ in self._group_records if r.fit_times),
                   default=first)
        return bridge if bridge.t_from <= first and bridge.t_to >= last else None

    def _awaits_bridge(self, now: float) -> bool:
        """Whether the finished maneuver should wait (at most :data:`BRIDGE_WAIT_S`) for the
        observer's bridge of its brake."""
        if self._bridge_of_group() is not None:
            return False
        end = max(r.t_end for r, _, _ in self._group_records)
        return now - end < BRIDGE_WAIT_S

    def _apply_bridge(self, bridge: SpeedBridge) -> None:
        """Form the slips of the finished maneuver's fits again with the ground speed the
        bridge corrects (v − e(t), e linear through the brake), and redo the fits."""
        speeds = self._group_v
        min_speed = self._min_speed
        cfg = self.config
        records = []
        for result, estimate, k_ref in self._group_records:
            if result.fit_points:
                slips = []
                for (_, s), t in zip(result.fit_points, result.fit_times, strict=True):
                    v = speeds.get(t)
                    corrected = (None if v is None
                                 else slip_against(s, v, v - bridge.error_at(t), min_speed))
                    slips.append(s if corrected is None else corrected)
                result = refit(result, slips, cfg.rls)
                estimate = classify_maneuver(result, k_ref, cfg.classifier)
            records.append((result, estimate, k_ref))
        self._group_records = records
        self.bridged += 1

    def _finish_vehicle(self) -> VehicleEstimate:
        """Every wheel's maneuver has ended: fuse, classify, then let it calibrate."""
        cfg = self.config
        self._held = False
        bridge = self._bridge_of_group() if self._observed else None
        if bridge is not None:
            self._apply_bridge(bridge)
            self._group_sigma = [BRIDGED_SIGMA * s for s in self._group_sigma]
        self._group_v.clear()
        # A wheel that started twice within one vehicle maneuver: keep its fuller part.
        by_wheel: dict[Wheel, ManeuverResult] = {}
        for r, _, _ in self._group_records:
            old = by_wheel.get(r.wheel)
            if old is None:
                by_wheel[r.wheel] = r
                continue
            # A wheel that released and braked again: one part, the fuller fit, and the
            # instability or demand of either part.
            full = r if r.n_points > old.n_points else old
            by_wheel[r.wheel] = replace(
                full, t_start=min(r.t_start, old.t_start), t_end=max(r.t_end, old.t_end),
                demand=max(r.demand, old.demand), unstable=r.unstable or old.unstable,
                n_points=r.n_points + old.n_points,
            )
        results = list(by_wheel.values())
        abs_reported = self._group_abs
        demand = self._group_demand
        self._maneuver_count += 1
        self._group_abs = False
        self._group_demand = 0.0
        self._mu_tot1 = self._mu_tot2 = 0.0
        n_points = {r.wheel: (r.k_cut.n_points if r.k_cut is not None else 0) for r in results}
        n_light = {r.wheel: (r.k_light.n_points if r.k_light is not None else 0)
                   for r in results}
        # Each tier's k* for this brake (on a drifting tyre, the drift line's value now).
        k_main = self.reference.k_star_at(self._maneuver_count)
        k_light = self.light_reference.k_star_at(self._maneuver_count)
        refs = {r.wheel: k_main * self.factors.factor(r.wheel) for r in results}
        refs_light = {r.wheel: k_light * self.light_factors.factor(r.wheel) for r in results}
        stable = [r for r in results if not r.unstable]
        tol = cfg.classifier.outlier_tolerance
        main = fuse(wheel_ratios({r.wheel: r.k_cut for r in stable}, refs), tol, n_points)
        light = None
        if self._light_cut is not None:
            light = fuse(wheel_ratios({r.wheel: r.k_light for r in stable}, refs_light), tol,
                         n_light)
        # The light tier has no thesis value to start from (k at 0.25 sits above k at 0.4 by
        # the secant effect): it gives verdicts only once proven brakes have calibrated it.
        light_ready = self.light_reference.reference.n_maneuvers >= LIGHT_MIN_CALIBRATION
        # While a proven brake has put k* in doubt (a change of tyre not yet confirmed), the
        # ratios are against a reference that may be wrong: only demand and limit verdicts.
        doubt = self.reference.in_doubt
        # The ground speed must be known well enough for the slip measured at the tier's µcut,
        # |µcut|/k·v: its relative uncertainty σ/v against max_uncertainty_ratio·|µcut|/k.
        sigma_main, sigma_light = self._group_sigma
        self._group_sigma = [0.0, 0.0]
        speed_main = main is None or sigma_main <= self._max_sigma_ratio * cfg.maneuver.mu_cut / (
            k_main * main.ratio)
        speed_light = light is None or self._light_cut is None or (
            sigma_light <= self._max_sigma_ratio * self._light_cut / (k_light * light.ratio))
        est = classify_vehicle(
            results, demand, main, light, k_main, k_light, cfg.maneuver.mu_cut,
            self._light_cut, abs_reported, cfg.classifier,
            use_main=not doubt and speed_main,
            use_light=not doubt and light_ready and speed_light,
        )
        if bridge is not None:
            est = replace(est, speed_error_mps=bridge.error_mps)
        if not (speed_main and speed_light) and est.basis is None and est.plausible:
            worst = sigma_main if not speed_main else sigma_light
            est = replace(est, withheld=(
                f"ground speed uncertain: {100.0 * worst:.2f} % of the speed, too much for "
                f"the slip at µ {cfg.maneuver.mu_cut if not speed_main else self._light_cut}"))
        if est.friction_class is not FrictionClass.NOT_AVAILABLE or not est.plausible:
            self._last_vehicle = est
        if est.friction_class is FrictionClass.HIGH:
            self._high_at = est.t_end
        elif est.friction_class in (FrictionClass.REDUCED, FrictionClass.LOW):
            self._high_at = None
        self._last_demand = est.demand
        clean = est.plausible and not est.unstable_wheels and not abs_reported
        if clean and est.demand > 0.0:
            self._demand_history.append((est.t_end, est.demand))
            self._history_version += 1
        # Classified first, calibrated after: a maneuver never vouches for itself.
        admitted = (clean and est.demand >= cfg.calibration.mu_cal and main is not None
                    and speed_main)
        changed = False
        if admitted and main is not None:
            certain = est.demand >= cfg.classifier.high_bound_mu
            update = self.reference.add(k_main * main.ratio, self._maneuver_count, certain)
            changed = update.changed
            if light is not None:
                light_update = self.light_reference.add(k_light * light.ratio,
                                                        self._maneuver_count, certain)
                if changed and not light_update.changed:
                    self.light_reference.restart_from(
                        [(self._maneuver_count, k_light * light.ratio)])
            elif changed:
                self.light_reference.restart_from([])
            if changed and self.traction is not None:
                # A new tyre: its traction slope is unknown; the band around the new braking
                # reference decides again which accelerations calibrate.
                self.traction.reference.restart_from([])
        # The first maneuvers teach each wheel its factor even when the wheels disagree (the
        # axles' difference is what the factors are for); later a disagreement is reported.
        taught = [self.factors.counts[r.wheel] for r in stable
                  if r.k_cut is not None and r.k_cut.trusted]
        learning = (est.problem_kind == SPREAD_PROBLEM and not est.unstable_wheels
                    and not abs_reported and min(taught, default=0) < FACTOR_LEARNING)
        if clean or learning:
            self.factors.update({r.wheel: r.k_cut.k for r in stable
                                 if r.k_cut is not None and r.k_cut.trusted and r.k_cut.k})
            self.light_factors.update({r.wheel: r.k_light.k for r in stable if r.k_light
                                       is not None and r.k_light.trusted and r.k_light.k})
        # The wheels' records go out with the vehicle's decision on the calibration.
        records, self._group_records = self._group_records, []
        if self._on_maneuver:
            for result, wheel_estimate, wheel_ref in records:
                self._on_maneuver(ManeuverRecord(result, wheel_estimate, wheel_ref, admitted))
        if self._on_vehicle:
            tiers: dict[float, tuple[float, float] | None] = {
                cfg.maneuver.mu_cut: (main.ratio, k_main) if main is not None else None,
            }
            if self._light_cut is not None:
                tiers[self._light_cut] = (light.ratio, k_light) if light is not None else None
            self._on_vehicle(VehicleRecord(
                est, tuple(results), refs, admitted, k_main, self.reference.k_star, changed,
                tiers,
            ))
        return est

    def _finish_traction(self, now: float) -> VehicleEstimate:
        """An acceleration ended: its verdict joins the braking ones (the latest fresh one is
        published), and it calibrates the traction reference when the braking reference shows
        its k to be a dry road's (``traction.calibration_band``)."""
        traction = self.traction
        assert traction is not None
        tcfg = self.config.traction
        window = tcfg.calibration_window_s
        allowed = window is None or (self._high_at is not None
                                     and 0.0 <= now - self._high_at <= window)
        k_brake = self.reference.k_star_at(self._maneuver_count) * sum(
            self.factors.factor(w) for w in traction.wheels) / len(traction.wheels)
        out = traction.finish(allowed, self.speed_bridge if self._observed else None, k_brake)
        est = out.estimate
        if est.friction_class is not FrictionClass.NOT_AVAILABLE or not est.plausible:
            self._last_vehicle = est
        if est.friction_class in (FrictionClass.REDUCED, FrictionClass.LOW):
            self._high_at = None
        if est.plausible and not est.unstable_wheels and est.demand > 0.0:
            self._demand_history.append((est.t_end, est.demand))
            self._history_version += 1
        if self._on_vehicle:
            tiers: dict[float, tuple[float, float] | None] = {
                traction.mu_cut: (est.ratio, est.k_star) if est.ratio is not None else None,
            }
            self._on_vehicle(VehicleRecord(
                est, out.results, out.k_refs, out.admitted, out.k_star_before,
                out.k_star_after, False, tiers,
            ))
        return est

    # -- queries -----------------------------------------------------------------------------

    def verdict(self, t_s: float | None = None) -> Verdict:
        """The vehicle verdict at ``t_s`` (default: the newest sample's timestamp)."""
        now = t_s if t_s is not None else (self._t_last if self._t_last is not None else 0.0)
        max_age = self.config.classifier.max_age_s
        last = self._last_vehicle
        fresh = last is not None and 0.0 <= now - last.t_end <= max_age
        implausible = fresh and last is not None and not last.plausible
        best = last if fresh and not implausible else None
        reference = self.reference.reference
        if best is not None and best.basis is Basis.LIGHT_RATIO:
            reference = self.light_reference.reference
        k_star = best.k_star if best is not None else reference.k_star
        return Verdict(
            t_s=now,
            friction_class=best.friction_class if best is not None else FrictionClass.NOT_AVAILABLE,
            estimate=best,
            k_star=k_star,
            k_star_source=reference.source,
            demand=self._last_demand,
            mu_lower_bound=self._demand_bound(now, max_age),
            age_s=(now - best.t_end) if best is not None else None,
            calibration_fill=self.reference.fill,
            inputs_ok=self._ok,
            implausible=implausible,
            calibration_changes=self.reference.changes,
        )

    def _demand_bound(self, now: float, max_age: float) -> float:
        """Highest stable vehicle demand within ``max_age`` before ``now``.

        The verdict is formed every output cycle: the scan of the history is cached until an
        entry enters or leaves the window, or a new maneuver is added.
        """
        cache = self._bound_cache
        if cache is not None and cache[0] == self._history_version and cache[1] <= now < cache[2]:
            return cache[3]
        best = 0.0
        valid_until = math.inf
        for t, d in self._demand_history:
            age = now - t
            if age < 0.0:
                valid_until = min(valid_until, t)  # enters the window at t
            elif age <= max_age:
                best = max(best, d)
                valid_until = min(valid_until, t + max_age)  # leaves it after t + max_age
        self._bound_cache = (self._history_version, now, valid_until, best)
        return best

    def live(self) -> dict[Wheel, tuple[float | None, float]]:
        """Per braked wheel: the running fit's k (or ``None``) and the demand so far."""
        return {
            ch.wheel: (ch.tracker.live_estimate().k, ch.tracker.demand) for ch in self.channels
        }

    def continue_from(self, old: FrictionEstimator) -> None:
        """Take over ``old``'s recent verdicts (a reload replacing it): the last vehicle
        verdict and the demands behind the µ lower bound, which age out as they would have,
        and the window after a HIGH brake in which traction may calibrate. The listeners move
        here. The calibration is restored separately (:meth:`restore_calibration`); filters,
        a maneuver in progress and the observer start afresh under the new configuration.
        """
        self._on_maneuver.take_from(old._on_maneuver)
        self._on_vehicle.take_from(old._on_vehicle)
        self._last_vehicle = old._last_vehicle
        self._last_demand = old._last_demand
        self._demand_history = deque(old._demand_history, maxlen=old._demand_history.maxlen)
        self._history_version += 1
        self._bound_cache = None
        self._high_at = old._high_at

    # -- calibration state -------------------------------------------------------------------

    def calibration_payload(self) -> dict[str, Any]:
        """Calibration state (format 2), for :func:`service.io.state_file.write_state`."""
        return {
            "calibration_format": CALIBRATION_FORMAT,
            "maneuvers": self._maneuver_count,
            "main": self.reference.to_json_dict(),
            "light": self.light_reference.to_json_dict(),
            "factors": self.factors.to_json_dict(),
            "light_factors": self.light_factors.to_json_dict(),
            **({"traction": self.traction.reference.to_json_dict(),
                "traction_count": self.traction.count} if self.traction is not None else {}),
        }

    def restore_calibration(self, payload: dict[str, Any]) -> list[str]:
        """Restore from :meth:`calibration_payload` output, or migrate format 1 (per-wheel
        point buffers). Returns one warning per part that was missing or malformed (that part
        keeps its factory state) and one line saying a migration happened."""
        if "calibration_format" not in payload:
            return self._migrate_format_1(payload)
        if payload.get("calibration_format") != CALIBRATION_FORMAT:
            return [f"calibration format {payload.get('calibration_format')!r} is not "
                    f"{CALIBRATION_FORMAT}; starting from the factory k*"]
        warnings = []
        count = payload.get("maneuvers")
        if count is None:
            warnings.append("no maneuver count stored")
        elif (isinstance(count, int | float) and not isinstance(count, bool)
              and math.isfinite(count) and count == int(count) and 0 <= count < 10**12):
            self._maneuver_count = int(count)
        else:
            warnings.append(f"maneuver count {count!r} is malformed")
        parts: list[tuple[str, TierReference | WheelFactors]] = [
            ("main", self.reference), ("light", self.light_reference),
            ("factors", self.factors), ("light_factors", self.light_factors),
        ]
        for key, part in parts:
            data = payload.get(key)
            if data is None:
                warnings.append(f"no {key} calibration stored")
                continue
            try:
                part.load_json_dict(data)
            except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
                warnings.append(f"{key} calibration is malformed ({exc})")
        if self.traction is not None and "traction" in payload:  # absent before traction
            try:
                self.traction.reference.load_json_dict(payload["traction"])
                count = payload.get("traction_count", 0)
                if isinstance(count, int) and not isinstance(count, bool) and count >= 0:
                    self.traction.count = count
            except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
                warnings.append(f"traction calibration is malformed ({exc})")
        # Brake counts only grow: never behind the newest stored brake.
        for ref in (self.reference, self.light_reference):
            newest = ref.newest_at
            if newest is not None and newest > self._maneuver_count:
                self._maneuver_count = math.ceil(newest)
        return warnings

    def _migrate_format_1(self, payload: dict[str, Any]) -> list[str]:
        """Format 1 kept, per wheel, the (µ, s) points of its last proven maneuvers. Each
        maneuver's points give one k; each wheel's median k against the wheels' mean gives its
        factor; the wheel with the most maneuvers gives the vehicle's values."""
        warnings: list[str] = []
        per_wheel: dict[Wheel, list[float]] = {}
        rls = self.config.rls
        for ch in self.channels:
            part = payload.get(ch.wheel)
            if part is None:
                continue
            legacy = CalibrationBuffer(self.config.calibration.buffer_maneuvers,
                                       self.config.classifier.k_star_factory,
                                       rls.min_points, rls.min_mu_span)
            try:
                legacy.load_json_dict(part)
            except (KeyError, TypeError, ValueError) as exc:
                warnings.append(f"calibration of wheel {ch.wheel} is malformed ({exc})")
                continue
            ks = []
            for points in legacy.maneuvers:
                fit = fit_slip_line(points, rls.min_points, rls.min_mu_span)
                if fit.trusted and fit.k is not None:
                    ks.append(fit.k)
            if ks:
                per_wheel[ch.wheel] = ks
        if not per_wheel:
            warnings.append("calibration state of format 1 held no usable maneuver; "
                            "starting from the factory k*")
            return warnings
        medians = {w: math.log(sorted(ks)[len(ks) // 2]) for w, ks in per_wheel.items()}
        anchored = [m for w, m in medians.items() if w in self.factors.anchors]
        mean = sum(anchored or medians.values()) / len(anchored or medians)
        if len(medians) >= 2:
            for w, m in medians.items():
                self.factors.offsets[w] = max(-1.0, min(1.0, m - mean))
                self.factors.counts[w] = len(per_wheel[w])
        anchor = max(per_wheel, key=lambda w: len(per_wheel[w]))
        scale = math.exp(self.factors.offsets[anchor])
        for k in per_wheel[anchor]:
            self._maneuver_count += 1
            self.reference.add(k / scale, self._maneuver_count)
        warnings.append(
            f"calibration state migrated from format 1: {len(per_wheel[anchor])} proven "
            f"maneuvers, k* {self.reference.k_star:.1f} (light tier starts from the factory k*)"
        )
        return warnings
