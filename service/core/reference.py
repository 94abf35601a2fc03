"""The dry-road reference k* of a vehicle: robust self-calibration, a change-of-tyre detector and
the per-wheel factors (thesis section 5.5.3, extended to four braked wheels).

The thesis calibrates k* from the pooled points of the last ten maneuvers that proved a
high-friction road (|µ| ≥ µcal). On a production car that has three weaknesses, each measured
on the simulator (``docs/results/production.md``):

- **One brake moves it too far.** With one or two brakes in the pool, k* is their k; a noisy
  brake moved a wheel's k* by 15 %. Here each proven maneuver contributes one value, log k, and
  k* is their mean after winsorising at ±2.5 robust scatters around the median (scale
  1.4826·MAD, never below ``scatter_floor``): one brake can move k* by at most 2.5·scale / n.
  Until three values are in, the factory value counts as one more value, winsorised likewise.
- **A change of tyre takes the whole buffer to follow.** A two-sided CUSUM (Page's test, as in
  Gustafsson's slip-slope monitoring) on the standardised residuals z = (log k − log k*)/scale
  of proven brakes raises an alarm when g = Σ(|z| − drift) exceeds ``change_threshold`` and
  ``CONFIRM`` consecutive proven brakes lie beyond ``OUTLIER_Z`` scatters on that side; the
  reference then restarts from them. A softer tyre must also be shown by a brake whose demand
  exceeded the HIGH bound (0.71) and whose k alone lies beyond ``change_threshold`` scatters,
  and the reference restarts from such brakes only: µcal 0.6 lies inside a soapy road's µmax
  range (0.45-0.7), so "proven" brakes on soapy road exist, and one of them restarting the
  reference at a soapy k (what an unconfirmed CUSUM did on the thesis program) turns every
  later soapy brake into HIGH. Outlying proven brakes are held out of the buffer until they
  are confirmed.
- **A wearing tyre drifts, and a mean lags.** The buffer's mean refers to its middle, ten proven
  brakes (about thirty brakes) back: on the thesis's drift drive (slope halving over 100
  brakes) that lag was 6 %, the whole 94 % margin. Each value is stored with the brake count at
  which it was measured; from five values on, a line through them (winsorised values,
  Theil-Sen slope) is fitted, and when its slope is significant (|b| > 3·se) a brake is
  classified against the line's value at its own brake count (:meth:`TierReference.k_star_at`)
  instead of the mean, the correction capped at ±``TREND_CAP`` and extrapolated
  ``TREND_HORIZON`` brakes at most. A steady tyre rarely has a significant slope, so it mostly
  keeps the mean; the mean itself weighs brakes by e^(−age/memory), memory 20 brakes, over a
  buffer of 20. Chosen on three drives per program (seeds 211-213, 100 brakes; the results
  page uses others): drift 42.7 % misclassified with the plain mean of 10, 5.0 % with
  memory and line; thesis 2.0 % → 2.7 %, mixed 4.5 % → 5.4 %, fourwheel 10.8 % → 9.4 %.
- **Axles differ.** Brake share, load-dependent rolling radius and tyres give each wheel its
  own k. Each wheel i carries a log factor bᵢ against the vehicle scale, learned from every
  plausible maneuver in which two or more wheels gave a trusted k (the ratio between wheels on
  one road does not depend on the road, so this is safe on any surface): k*ᵢ = k*·e^{bᵢ}.

Everything is in log k, so scatters are relative (0.03 = 3 %).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

WINSOR = 2.5
"""Values further than this many robust scatters from the median are pulled in to it."""
PRIOR_UNTIL = 3
"""The factory value counts as one value while fewer than this many brakes are buffered."""
MAD_TO_SIGMA = 1.4826
OUTLIER_Z = 3.0
"""A proven brake this many scatters from k* is held out of the buffer (unless certain)."""
CONFIRM = 2
"""Consecutive outlying proven brakes on one side that confirm a change of tyre."""
TREND_MIN = 5
"""Values needed before a drift of k with tyre use is estimated."""
TREND_T = 3.0
"""A drift is used only when its slope exceeds this many standard errors."""
TREND_CAP = 0.2
"""Largest correction (log, ≈ 20 %) the drift may make to the mean."""
TREND_HORIZON = 20.0
"""Brakes beyond the newest proven one over which the drift is extrapolated, at most."""


@dataclass(frozen=True)
class ReferenceSlope:
    """k* of one tier with where it came from.

    ``source`` is ``"factory"`` (no proven brake yet) or ``"adaptive"``; ``n_maneuvers`` the
    proven brakes it is formed from; ``scatter`` the robust relative scatter of their k;
    ``changes`` how many changes of tyre have restarted it.
    """

    k_star: float
    source: str
    n_maneuvers: int
    scatter: float
    changes: int


@dataclass(frozen=True)
class CalibrationUpdate:
    """What adding one proven brake did: k* before and after, and whether it was a change."""

    k_before: float
    k_after: float
    changed: bool
    z: float


def _median(xs: Sequence[float]) -> float:
    s = sorted(xs)
    n = len(s)
    mid = n // 2
    return s[mid] if n % 2 else 0.5 * (s[mid - 1] + s[mid])


class TierReference:
    """k* for one µcut tier from the log k of recent demand-proven brakes.

    Args:
        capacity: brakes kept (the oldest leaves first).
        k_factory: the reference before any proven brake, µ per unit slip.
        scatter_floor: smallest relative scatter assumed.
        change_threshold, change_drift: the CUSUM's alarm level and allowance, in scatters.
        memory: e-folding age of a buffered brake's weight in the mean, in brakes
            (``None``: all alike).
    """

    def __init__(
        self,
        capacity: int,
        k_factory: float,
        scatter_floor: float = 0.03,
        change_threshold: float = 6.0,
        change_drift: float = 0.5,
        memory: float | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        if not (k_factory > 0.0 and math.isfinite(k_factory)):
            raise ValueError("the factory k* must be a positive number")
        self.capacity = capacity
        self.k_factory = k_factory
        self._floor = scatter_floor
        self._threshold = change_threshold
        self._drift = change_drift
        self._memory = memory
        self._values: deque[float] = deque(maxlen=capacity)
        self._at: deque[float] = deque(maxlen=capacity)
        """Brake count at which each value was measured (tyre use)."""
        # CUSUM sums and the values that built them (the new tyre's evidence on an alarm).
        self._g_pos = 0.0
        self._g_neg = 0.0
        self._run_pos: list[tuple[float, float, float]] = []
        self._run_neg: list[tuple[float, float, float]] = []
        self.changes = 0
        self._trend: tuple[float, float, float] | None = None
        self._reference = self._compute()

    # -- queries -----------------------------------------------------------------------------

    @property
    def reference(self) -> ReferenceSlope:
        """The k* in force."""
        return self._reference

    @property
    def k_star(self) -> float:
        """The k* in force, µ per unit slip."""
        return self._reference.k_star

    @property
    def fill(self) -> float:
        """Fraction of the buffer holding brakes, 0-1."""
        return len(self._values) / self.capacity

    @property
    def values(self) -> tuple[float, ...]:
        """The buffered log k, oldest first."""
        return tuple(self._values)

    @property
    def in_doubt(self) -> bool:
        """A brake proven above the HIGH bound disagreed with k* by more than ``OUTLIER_Z``
        scatters and no later proven brake has settled it yet: the reference may belong to a
        tyre that is no longer on the car, and ratio verdicts against it are withheld
        (whether the disagreement is a step or noise, the next proven brake decides)."""
        return any(c > 0.0 for _, _, c in self._run_neg) or any(
            c > 0.0 for _, _, c in self._run_pos)

    @property
    def newest_at(self) -> float | None:
        """Brake count of the newest buffered value."""
        return self._at[-1] if self._at else None

    # -- updates -----------------------------------------------------------------------------

    def add(self, k: float, at: float | None = None, certain: bool = False
            ) -> CalibrationUpdate:
        """Admit the k of one demand-proven brake (µ per unit slip, > 0) measured at brake
        count ``at`` (default: one after the newest). ``certain``: its demand also exceeded
        the HIGH bound, so the road cannot have been lubricated.

        A brake further than ``OUTLIER_Z`` scatters from k* is held out of the buffer unless
        certain (µcal 0.6 lies inside the µmax range of a soapy road, 0.45-0.7, so a "proven"
        brake can still be a lubricated one); it counts as evidence of a change of tyre.
        """
        if not (k > 0.0 and math.isfinite(k)):
            raise ValueError(f"k must be a positive number, got {k}")
        if at is None:
            at = self._at[-1] + 1.0 if self._at else 0.0
        x = math.log(k)
        before = self._reference
        z = (x - math.log(before.k_star)) / before.scatter
        changed = False
        keep = True
        if len(self._values) >= PRIOR_UNTIL:
            # Page's two-sided CUSUM on the standardised residual, confirmed by consecutive
            # outlying brakes on the same side.
            self._g_pos = max(0.0, self._g_pos + z - self._drift)
            self._g_neg = max(0.0, self._g_neg - z - self._drift)
            entry = (at, x, 1.0 if certain else 0.0)
            self._run_pos = [*self._run_pos, entry] if z > OUTLIER_Z else []
            self._run_neg = [*self._run_neg, entry] if z < -OUTLIER_Z else []
            keep = abs(z) <= OUTLIER_Z or certain
            for run, g in ((self._run_pos, self._g_pos), (self._run_neg, self._g_neg)):
                if g <= self._threshold or len(run) < CONFIRM:
                    continue
                if run is self._run_pos:  # a stiffer tyre: no lubricated road looks like it
                    self._restart((a, v) for a, v, _ in run)
                    changed = True
                    break
                # A softer tyre must be shown by a brake proven above the HIGH bound whose k
                # alone is a step (beyond change_threshold scatters), not noise; the restart
                # keeps only such brakes: the others may have been on soapy road.
                ref_log = math.log(before.k_star)
                steps = [(a, v) for a, v, c in run
                         if c > 0.0 and (v - ref_log) / before.scatter < -self._threshold]
                if steps:
                    self._restart(steps)
                    changed = True
                    break
        if not changed and keep:
            self._values.append(x)
            self._at.append(at)
        self._reference = self._compute()
        return CalibrationUpdate(before.k_star, self._reference.k_star, changed, z)

    def _restart(self, evidence: Iterable[tuple[float, float]]) -> None:
        kept = list(evidence)[-self.capacity :]
        self._values = deque((x for _, x in kept), maxlen=self.capacity)
        self._at = deque((a for a, _ in kept), maxlen=self.capacity)
        self._g_pos = self._g_neg = 0.0
        self._run_pos = []
        self._run_neg = []
        self.changes += 1

    def restart_from(self, k_values: Iterable[tuple[float, float]]) -> None:
        """Restart from these brakes' (brake count, k) (another tier detected a change of
        tyre)."""
        self._restart((a, math.log(k)) for a, k in k_values if k > 0.0 and math.isfinite(k))
        self._reference = self._compute()

    def _compute(self) -> ReferenceSlope:
        vals = list(self._values)
        n = len(vals)
        if n == 0:
            return ReferenceSlope(self.k_factory, "factory", 0, self._floor, self.changes)
        pool = vals + ([math.log(self.k_factory)] if n < PRIOR_UNTIL and not self.changes
                       else [])
        centre = _median(pool)
        scale = self._floor
        if n >= PRIOR_UNTIL:
            mad = _median([abs(v - centre) for v in vals])
            scale = max(self._floor, MAD_TO_SIGMA * mad)
        lo, hi = centre - WINSOR * scale, centre + WINSOR * scale
        clipped = [min(max(v, lo), hi) for v in pool]
        mean = sum(clipped) / len(pool)
        weights = [1.0] * n
        if self._memory is not None and n >= PRIOR_UNTIL:
            # Recent brakes weigh more (memory in brakes): a wearing tyre's old k fades. The
            # exponent is clamped at 0: a brake count from another time base never weighs more.
            newest = max(self._at)
            weights = [math.exp(-min(max(newest - a, 0.0), 700.0) / self._memory)
                       for a in self._at]
            mean = sum(w * v for w, v in zip(weights, clipped[:n], strict=True)) / sum(weights)
        self._trend = None
        if n >= TREND_MIN:
            self._trend = self._fit_drift(clipped[:n], mean, weights)
        ref = ReferenceSlope(math.exp(mean), "adaptive", n, scale, self.changes)
        if self._trend is not None:
            ref = ReferenceSlope(self.k_star_at(self._at[-1], mean), "adaptive", n, scale,
                                 self.changes)
        return ref

    def _fit_drift(self, xs: Sequence[float], mean: float, weights: Sequence[float]
                   ) -> tuple[float, float, float] | None:
        """(slope per brake, centre brake count, mean log k) of the drift line through the
        buffer when its slope is significant, else ``None``. The line passes through the
        (weighted) mean at the same weighted mean brake count, so the memory does not bias it.
        The slope is Theil and Sen's median of pairwise slopes, so one outlying brake cannot
        tilt it; its standard error is taken from the robust scatter of the residuals."""
        ats = list(self._at)
        n = len(xs)
        a_mean = sum(w * a for w, a in zip(weights, ats, strict=True)) / sum(weights)
        sxx = sum((a - a_mean) ** 2 for a in ats)
        if sxx <= 0.0 or n <= 2:
            return None
        slopes = [(xs[j] - xs[i]) / (ats[j] - ats[i]) for i in range(n) for j in range(i + 1, n)
                  if ats[j] != ats[i]]
        if not slopes:
            return None
        b = _median(slopes)
        resid = [x - mean - b * (a - a_mean) for a, x in zip(ats, xs, strict=True)]
        scale = max(self._floor, MAD_TO_SIGMA * _median([abs(r) for r in resid]))
        se = scale / math.sqrt(sxx)
        return (b, a_mean, mean) if abs(b) > TREND_T * se else None

    def k_star_at(self, at: float, mean: float | None = None) -> float:
        """k* for a brake at brake count ``at``: the drift line's value there when the buffer
        shows a significant drift (capped, extrapolated ``TREND_HORIZON`` brakes at most),
        else the buffer's mean."""
        trend = self._trend
        if trend is None or not self._at:
            return self._reference.k_star if mean is None else math.exp(mean)
        b, a_mean, centre = trend
        at = min(at, self._at[-1] + TREND_HORIZON)
        return math.exp(centre + max(-TREND_CAP, min(TREND_CAP, b * (at - a_mean))))

    # -- persistence -------------------------------------------------------------------------

    def to_json_dict(self) -> dict[str, Any]:
        """State for persistence (see :mod:`service.io.state_file`)."""
        return {
            "k_star": self._reference.k_star,
            "source": self._reference.source,
            "values": [[a, x] for a, x in zip(self._at, self._values, strict=True)],
            "changes": self.changes,
            "cusum": [self._g_pos, self._g_neg, [list(p) for p in self._run_pos],
                      [list(p) for p in self._run_neg]],
        }

    def load_json_dict(self, data: Mapping[str, Any]) -> None:
        """Restore from :meth:`to_json_dict` output; raises ``ValueError``/``TypeError``/
        ``KeyError`` on malformed data (the reference is unchanged then)."""
        pairs = [_pair(p) for p in data["values"]]
        changes = int(data.get("changes", 0))
        if changes < 0:
            raise ValueError("changes must be >= 0")
        cusum = data.get("cusum", [0.0, 0.0, [], []])
        g_pos, g_neg = float(cusum[0]), float(cusum[1])
        if not (0.0 <= g_pos < 1e6 and 0.0 <= g_neg < 1e6):
            raise ValueError("CUSUM sums out of range")
        run_pos = [_triple(p) for p in cusum[2]]
        run_neg = [_triple(p) for p in cusum[3]]
        pairs = pairs[-self.capacity :]
        self._values = deque((x for _, x in pairs), maxlen=self.capacity)
        self._at = deque((a for a, _ in pairs), maxlen=self.capacity)
        self.changes = changes
        self._g_pos, self._g_neg = g_pos, g_neg
        self._run_pos, self._run_neg = run_pos, run_neg
        self._reference = self._compute()


def _triple(p: Any) -> tuple[float, float, float]:
    a, x, c = p
    at, lk = _pair((a, x))
    return at, lk, 1.0 if float(c) else 0.0


def _pair(p: Any) -> tuple[float, float]:
    a, x = p
    at = float(a)
    if not (math.isfinite(at) and 0.0 <= at < 1e12):
        raise ValueError(f"brake count {a!r} is out of range")
    return at, _log_k(x)


def _log_k(v: Any) -> float:
    x = float(v)
    if not -5.0 < x < 10.0:  # k between 0.007 and 22,000: anything else is not a slope
        raise ValueError(f"log k {v!r} is out of range")
    return x


class WheelFactors:
    """Per-wheel log factors bᵢ of k against the vehicle scale (k*ᵢ = k*·e^{bᵢ}).

    Fitted online to the two-way model log kₘᵢ = aₘ + bᵢ (maneuver m, wheel i): for each
    maneuver aₘ is the mean of log kⱼ − bⱼ over its wheels, and each bᵢ moves towards
    log kᵢ − aₘ by a running mean over the last ``window`` maneuvers. a and b are identifiable
    only up to a constant: the vehicle scale is fixed to the *anchor* wheels (those with the
    largest brake share, which reach µcut first and most often), whose mean factor stays 0 —
    so k* means the same thing in every maneuver, whichever wheels it had a fit for.
    """

    def __init__(self, wheels: Sequence[str], window: int = 20,
                 anchors: Sequence[str] | None = None) -> None:
        if window < 1:
            raise ValueError("window must be at least 1")
        self._window = window
        self.offsets: dict[str, float] = dict.fromkeys(wheels, 0.0)
        self.counts: dict[str, int] = dict.fromkeys(wheels, 0)
        self.anchors = tuple(anchors) if anchors else tuple(wheels[:1])

    def factor(self, wheel: str) -> float:
        """e^{bᵢ}: the wheel's k relative to the vehicle scale."""
        return math.exp(self.offsets.get(wheel, 0.0))

    def update(self, ks: Mapping[str, float]) -> None:
        """Learn from one maneuver's trusted k per wheel (needs two wheels or more, one of
        them an anchor: otherwise the maneuver cannot be put on the vehicle scale)."""
        wheels = [w for w in ks if w in self.offsets and ks[w] > 0.0 and math.isfinite(ks[w])]
        anchors = [w for w in wheels if w in self.anchors]
        if len(wheels) < 2 or not anchors:
            return
        a = sum(math.log(ks[w]) - self.offsets[w] for w in wheels) / len(wheels)
        steps = {}
        for w in wheels:
            self.counts[w] += 1
            gain = 1.0 / min(self.counts[w], self._window)
            steps[w] = gain * (math.log(ks[w]) - a - self.offsets[w])
        # Keep the anchors' mean factor where it was (0): the scale does not wander.
        shift = sum(steps[w] for w in anchors) / len(anchors)
        for w in wheels:
            self.offsets[w] = max(-1.0, min(1.0, self.offsets[w] + steps[w] - shift))

    def to_json_dict(self) -> dict[str, Any]:
        """State for persistence."""
        return {"offsets": dict(self.offsets), "counts": dict(self.counts)}

    def load_json_dict(self, data: Mapping[str, Any]) -> None:
        """Restore from :meth:`to_json_dict` output (unknown wheels are ignored)."""
        offsets = {str(w): float(b) for w, b in data["offsets"].items()}
        counts = {str(w): int(c) for w, c in data["counts"].items()}
        for w, b in offsets.items():
            if not -1.0 <= b <= 1.0:
                raise ValueError(f"factor of wheel {w} ({b!r}) is out of range")
        for w, c in counts.items():
            if c < 0:
                raise ValueError(f"count of wheel {w} is negative")
        for w in self.offsets:
            self.offsets[w] = offsets.get(w, 0.0)
            self.counts[w] = counts.get(w, 0)
