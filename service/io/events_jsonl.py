"""The events JSONL file of ``replay --events``: one object per finished braking maneuver per
braked wheel (``"kind": "wheel"``), then one per vehicle maneuver (``"kind": "vehicle"``), the
fused verdict the frame publishes.

Wheel objects (every key always present; ``null`` where a value does not exist):
``kind``, ``t_start``, ``t_end`` (log timestamps, s), ``wheel`` (``FL``/``FR``/``RL``/``RR``),
``friction_demand`` (|µ| reached while stable), ``k`` (slope at µcut; null if µcut was not
reached), ``k_trusted``, ``k_ref`` (the k* it was compared with), ``ratio`` (k / k_ref; null
unless k is trusted), ``friction_class`` (``high``/``reduced``/``low``/``not_available``),
``basis`` (``ratio``/``demand``/``limit``/null), ``qualifier`` (of the frame published when
the maneuver was recognised as finished), ``calibration_admitted``, ``n_points``,
``unstable``, ``end_reason``, ``k_light`` (slope at the light tier's µcut, null if not
reached), ``k_rel_se`` (relative standard error of ``k``).

Vehicle objects: ``kind``, ``t_start``, ``t_end``, ``wheel`` (always null), ``wheels`` (used in
the ratio), ``outliers`` (left out), ``friction_class``, ``basis`` (``ratio``/``light_ratio``/
``demand``/``limit``/null), ``mu_cut`` (tier of the ratio), ``ratio``, ``k``, ``k_ref`` (k* of
that tier), ``friction_demand`` (vehicle demand), ``plausible``, ``problem`` (the likely cause
when not plausible), ``problem_kind`` (``demand``/``slope``/``spread``), ``unstable_wheels``,
``calibration_admitted``, ``k_star_before``, ``k_star_after`` (main tier), ``tyre_change``
(the change detector restarted the reference), ``per_wheel`` (wheel → {k, k_ref, k_light,
demand, unstable}), ``tiers`` (µcut → {ratio, k, k_ref}: the fused evidence of each tier,
whatever the verdict's basis; null where no wheel had a fit), ``qualifier``, ``n_points``,
``withheld`` (why a ratio verdict was withheld although the fit exists — the ground speed's
uncertainty, an uncalibrated traction reference — else null), ``speed_error_mps`` (on the
ground-speed observer: the speed error found at the end of the brake, the slips having been
corrected for it; null otherwise), ``phase`` (``braking``/``traction``).
"""

from __future__ import annotations

import json
import math
from types import TracebackType
from typing import IO, Any

from service.core.estimator import ManeuverRecord, VehicleRecord
from service.core.qualifier import Qualifier


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 6)


def event_dict(record: ManeuverRecord, qualifier: Qualifier) -> dict[str, Any]:
    """The JSON object of one maneuver (see the module docstring)."""
    r = record.result
    est = record.estimate
    fit = r.k_cut
    k = fit.k if fit is not None else None
    trusted = fit is not None and fit.trusted
    ratio = est.ratio if est is not None else (
        k / record.k_ref if trusted and k is not None and record.k_ref > 0 else None
    )
    light = r.k_light
    return {
        "kind": "wheel",
        "t_start": _num(r.t_start),
        "t_end": _num(r.t_end),
        "wheel": r.wheel.upper(),
        "friction_demand": _num(r.demand),
        "k": _num(k),
        "k_trusted": trusted,
        "k_ref": _num(record.k_ref),
        "ratio": _num(ratio),
        "friction_class": est.friction_class.name.lower() if est is not None
        else "not_available",
        "basis": est.basis if est is not None else None,
        "qualifier": qualifier.name,
        "calibration_admitted": record.calibration_admitted,
        "n_points": r.n_points,
        "unstable": r.unstable,
        "end_reason": str(r.end_reason),
        "k_light": _num(light.k) if light is not None and light.trusted else None,
        "k_rel_se": _num(fit.rel_se) if fit is not None else None,
    }


def vehicle_event_dict(record: VehicleRecord, qualifier: Qualifier) -> dict[str, Any]:
    """The JSON object of one vehicle maneuver (see the module docstring)."""
    e = record.estimate
    per_wheel = {}
    for r in record.wheels:
        fit, light = r.k_cut, r.k_light
        per_wheel[r.wheel.upper()] = {
            "k": _num(fit.k) if fit is not None and fit.trusted else None,
            "k_ref": _num(record.k_refs.get(r.wheel)),
            "k_light": _num(light.k) if light is not None and light.trusted else None,
            "demand": _num(r.demand),
            "unstable": r.unstable,
        }
    return {
        "kind": "vehicle",
        "t_start": _num(e.t_start),
        "t_end": _num(e.t_end),
        "wheel": None,
        "wheels": [w.upper() for w in e.wheels],
        "outliers": [w.upper() for w in e.outliers],
        "friction_class": e.friction_class.name.lower(),
        "basis": e.basis,
        "mu_cut": e.mu_cut,
        "ratio": _num(e.ratio),
        "k": _num(e.k),
        "k_ref": _num(e.k_star),
        "friction_demand": _num(e.demand),
        "plausible": e.plausible,
        "problem": e.problem,
        "problem_kind": e.problem_kind,
        "withheld": e.withheld,
        "speed_error_mps": _num(e.speed_error_mps),
        "phase": e.phase,
        "unstable_wheels": [w.upper() for w in e.unstable_wheels],
        "calibration_admitted": record.calibration_admitted,
        "k_star_before": _num(record.k_star_before),
        "k_star_after": _num(record.k_star_after),
        "tyre_change": record.tyre_change,
        "per_wheel": per_wheel,
        "tiers": {
            f"{cut:g}": None if tier is None else
            {"ratio": _num(tier[0]), "k": _num(tier[0] * tier[1]), "k_ref": _num(tier[1])}
            for cut, tier in record.tiers.items()
        },
        "qualifier": qualifier.name,
        "n_points": e.n_points,
    }


class EventsWriter:
    """Writes one line per maneuver; lines are flushed so that a crash keeps what was seen."""

    def __init__(self, stream: IO[str]) -> None:
        self._stream = stream
        self.count = 0

    def write(self, record: ManeuverRecord, qualifier: Qualifier) -> dict[str, Any]:
        """Append one wheel event; returns its object."""
        return self._emit(event_dict(record, qualifier))

    def write_vehicle(self, record: VehicleRecord, qualifier: Qualifier) -> dict[str, Any]:
        """Append one vehicle event; returns its object."""
        return self._emit(vehicle_event_dict(record, qualifier))

    def write_object(self, obj: dict[str, Any]) -> dict[str, Any]:
        """Append an event object already formed (and completed by the replay)."""
        return self._emit(obj)

    def _emit(self, obj: dict[str, Any]) -> dict[str, Any]:
        self._stream.write(json.dumps(obj, allow_nan=False) + "\n")
        self._stream.flush()
        self.count += 1
        return obj

    def __enter__(self) -> EventsWriter:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._stream.close()
