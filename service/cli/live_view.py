"""The live view of a running daemon: each brake's fused verdict, and every change of the
published ``RoadFriction`` frame, one line each, in time order.

Used by ``roadfriction demo`` (with the simulator's truth beside each brake and a score at the
end) and meant for any front end that watches the daemon's frames. It is fed two callbacks:
:meth:`LiveView.on_frame` with each published frame (a listener of ``Daemon.on_publish``) and
:meth:`LiveView.on_vehicle` with each brake (a listener of the estimator's ``on_vehicle``).

Every line is stamped with simulated (bus) time relative to ``t0``: a frame with its own
timestamp, a brake with the time its verdict became known (the newest frame the daemon had
read, from ``clock``), which is when the frame it changes goes out. The stamps never go back
(a line is never stamped before the line above it), so the lines read in time order.

The score (:meth:`LiveView.score`) is :func:`service.scoring.score` over the same vehicle
events and truth records that ``replay --truth`` scores, so the demo and a replay of the same
drive count the same brakes as wrong; a brake without a verdict (NOT_AVAILABLE, an implausible
one included) is never wrong.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TextIO

from service.core.classifier import FrictionClass
from service.core.estimator import VehicleRecord
from service.core.qualifier import Qualifier
from service.io.events_jsonl import vehicle_event_dict
from service.scoring import Score, score

_CLASS_VALUES = frozenset(c.value for c in FrictionClass)
TRUTH_WINDOW_S = 0.5
"""A brake's verdict is shown beside the true maneuver it starts in (or this long before)."""


class LiveView:
    """Prints the lines (see the module docstring) to ``stream``.

    Args:
        output: the cantools message of ``RoadFriction`` (decodes the published frames).
        t0: the time printed as 0 (s, bus time).
        stream: where the lines go (flushed after each).
        truth: the simulator's maneuver records (``ManeuverTruth.to_json()``), or ``None``
            when there is no truth to show and score.
        clock: the bus time at which a brake's verdict is known (default: its end).
        qualifier: the qualifier in force at a bus time (for the events scored).
    """

    def __init__(self, output: Any, t0: float, stream: TextIO,
                 truth: Sequence[dict[str, Any]] | None = None,
                 clock: Callable[[], float | None] | None = None,
                 qualifier: Callable[[float], Qualifier] | None = None) -> None:
        self.output = output
        self.t0 = t0
        self.stream = stream
        self.truth = list(truth) if truth is not None else None
        self.clock = clock
        self.qualifier = qualifier
        self.last: tuple[str, str] | None = None
        """(class, qualifier) of the last frame shown."""
        self.last_frame_line: str | None = None
        self.events: list[dict[str, Any]] = []
        """The vehicle events seen (``vehicle_event_dict``), for the score."""
        self._t = -float("inf")

    # -- callbacks ---------------------------------------------------------------------------

    def on_vehicle(self, record: VehicleRecord) -> None:
        """One brake's fused verdict: a line (and one for an implausible cause)."""
        est = record.estimate
        now = self.clock() if self.clock is not None else None
        at = est.t_end if now is None else max(now, est.t_end)
        q = self.qualifier(at) if self.qualifier is not None else Qualifier.OK
        self.events.append(vehicle_event_dict(record, q))
        k = f"{est.k:5.1f}" if est.k is not None else "  -  "
        told = ""
        truth = self._truth_of(est.t_start)
        if truth is not None:
            k_true = truth.get("k_true", {}).get("0.4", 0.0)
            told = (f"   truth: {truth['surface']:5} µmax {truth['mu_max']:.2f} "
                    f"k {k_true:.1f}")
        basis = est.basis or "-"
        self._line(at, f"brake: {est.friction_class.name:<13} k={k} k*={est.k_star:5.1f} "
                       f"demand {est.demand:.2f} ({basis}){told}")
        if not est.plausible:
            self._text(f"           implausible: {est.problem}")

    def on_frame(self, frame: Any) -> None:
        """A published frame: a line when its class or qualifier differs from the last one."""
        d = self.output.decode(frame.data, decode_choices=False)
        raw_cls = int(d["FrictionClass"])
        cls = FrictionClass(raw_cls).name if raw_cls in _CLASS_VALUES else "?"
        q = Qualifier(int(d["FrictionQualifier"]) & 3).name
        key = (cls, q)
        if key == self.last:
            return
        self.last = key
        k = "-" if d["SlipSlope"] > 102 else f"{d['SlipSlope']:.1f}"
        ks = "-" if d["ReferenceSlope"] > 102 else f"{d['ReferenceSlope']:.1f}"
        dem = "-" if d["FrictionDemand"] > 2.54 else f"{d['FrictionDemand']:.2f}"
        self.last_frame_line = (f"RoadFriction: {cls:<13} qualifier {q:<15} k={k} k*={ks} "
                                f"demand={dem}")
        self._line(float(frame.timestamp), self.last_frame_line)

    # -- output ------------------------------------------------------------------------------

    def _truth_of(self, t_start: float) -> dict[str, Any] | None:
        for t in self.truth or ():
            if float(t["t_start"]) - TRUTH_WINDOW_S <= t_start <= float(t["t_end"]):
                return t
        return None

    def _line(self, t: float, text: str) -> None:
        self._t = max(self._t, t)
        self._text(f"t={self._t - self.t0:6.1f}s  {text}")

    def _text(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()

    def score(self) -> Score | None:
        """The brakes seen, scored against the truth (``None`` without one)."""
        if self.truth is None:
            return None
        return score(self.truth, self.events)

    def summary(self) -> None:
        """One line: brakes classified, wrong, dangerous (only with a truth)."""
        s = self.score()
        if s is None:
            return
        none = s.n - s.classified
        self._text(f"demo: {s.classified} brakes classified ({none} without a verdict), "
                   f"{s.wrong} wrong, {s.dangerous} dangerous (a lubricated road called HIGH)")
