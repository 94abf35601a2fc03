"""The one encoder of the ``RoadFriction`` frame, shared by the daemon and ``replay``.

Content rules (see :mod:`service.core.qualifier`): NO_DATA sends class NOT_AVAILABLE, FAULTY
sends class ERROR, and both send every estimate signal as "not available"; k* and the
calibration fill are state, not estimates, and are always sent. A value that does not exist,
or is not finite, is sent as the signal's "not available" raw value; a finite value outside the
signal's range is clamped to it (saturation). The frame therefore never carries a NaN or an
out-of-range raw value, whatever the estimator produced.

Then the alive counter (0-14) and the E2E CRC8 (:func:`service.can.checksums.e2e_crc8`) over
the data ID and the payload are set. The raw values are packed with the layouts cantools
compiled from the DBC (:mod:`service.can.signals`); the tests check every frame against
cantools' own decoding.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import can

from service.can.checksums import e2e_crc8
from service.can.counters import AliveCounter
from service.can.mapping import VALUE_SIGNALS, OutputSignal, OutputSpec
from service.core.classifier import FrictionClass
from service.core.estimator import Verdict
from service.core.qualifier import Qualifier


class FrameContent(NamedTuple):
    """What one ``RoadFriction`` frame says, in physical units (``None`` = not available).

    ``demand`` and ``mu_lower_bound`` are magnitudes |µ|; ``calibration_fill_pct`` is 0-100.
    """

    friction_class: FrictionClass
    qualifier: Qualifier
    k: float | None
    k_star: float | None
    demand: float | None
    mu_lower_bound: float | None
    age_s: float | None
    calibration_fill_pct: float | None


def frame_content(verdict: Verdict | None, qualifier: Qualifier) -> FrameContent:
    """The content rules of the module docstring applied to a verdict."""
    k_star = verdict.k_star if verdict is not None else None
    fill = 100.0 * verdict.calibration_fill if verdict is not None else None
    if verdict is None or qualifier in (Qualifier.NO_DATA, Qualifier.FAULTY):
        cls = FrictionClass.ERROR if qualifier is Qualifier.FAULTY else FrictionClass.NOT_AVAILABLE
        return FrameContent(cls, qualifier, None, k_star, None, None, None, fill)
    est = verdict.estimate
    has = verdict.friction_class is not FrictionClass.NOT_AVAILABLE
    return FrameContent(
        friction_class=verdict.friction_class,
        qualifier=qualifier,
        k=est.k if est is not None else None,
        k_star=k_star,
        demand=verdict.demand if verdict.demand > 0.0 else None,
        mu_lower_bound=verdict.mu_lower_bound if verdict.mu_lower_bound > 0.0 else None,
        age_s=verdict.age_s if has else None,
        calibration_fill_pct=fill,
    )


def _raw(sig: OutputSignal, value: float | None) -> int:
    if value is None or not math.isfinite(value):
        assert sig.sna_raw is not None
        return sig.sna_raw
    lay = sig.layout
    scaled = (value - lay.offset) / lay.scale
    if not math.isfinite(scaled):  # |value| near the float limit: saturate, do not overflow
        return sig.max_raw if scaled > 0 else sig.min_raw
    return min(max(round(scaled), sig.min_raw), sig.max_raw)


class RoadFrictionEncoder:
    """Builds ``RoadFriction`` payloads: content → raw values → cantools → counter → CRC."""

    def __init__(self, spec: OutputSpec) -> None:
        # build_output_spec refused a value signal without one (a ConfigError at start)
        assert all(spec.signals[n].sna_raw is not None for n in VALUE_SIGNALS)
        self.spec = spec
        self.counter = AliveCounter(15)
        self._little = [(n, sig.layout.shift) for n, sig in spec.signals.items()
                        if not sig.layout.big_endian]
        self._big = [(n, sig.layout.shift) for n, sig in spec.signals.items()
                     if sig.layout.big_endian]

    def raw_values(self, content: FrameContent, counter: int) -> dict[str, int]:
        """The raw value of every signal (the CRC still 0)."""
        s = self.spec.signals
        return {
            "RoadFrictionCrc": 0,
            "RoadFrictionCounter": counter,
            "FrictionQualifier": int(content.qualifier),
            "FrictionClass": int(content.friction_class),
            "SlipSlope": _raw(s["SlipSlope"], content.k),
            "ReferenceSlope": _raw(s["ReferenceSlope"], content.k_star),
            "FrictionDemand": _raw(s["FrictionDemand"], content.demand),
            "MuLowerBound": _raw(s["MuLowerBound"], content.mu_lower_bound),
            "EstimateAge": _raw(s["EstimateAge"], content.age_s),
            "CalibrationFill": _raw(s["CalibrationFill"], content.calibration_fill_pct),
        }

    def encode(self, content: FrameContent) -> bytes:
        """The next frame's payload (steps the alive counter)."""
        spec = self.spec
        raw = self.raw_values(content, self.counter.next())
        little = 0
        for name, shift in self._little:  # raw values are within their masks (see _raw)
            little |= raw[name] << shift
        data = bytearray(little.to_bytes(spec.length, "little"))
        if self._big:
            big = 0
            for name, shift in self._big:
                big |= raw[name] << shift
            for i, b in enumerate(big.to_bytes(spec.length, "big")):
                data[i] |= b
        data[spec.crc_byte] = e2e_crc8(spec.frame_id, data, spec.crc_byte, spec.data_id)
        return bytes(data)

    def message(self, t_s: float, content: FrameContent, channel: str | None = None
                ) -> can.Message:
        """The next frame as a python-can message stamped ``t_s``."""
        spec = self.spec
        return can.Message(
            timestamp=t_s,
            arbitration_id=spec.frame_id,
            is_extended_id=spec.is_extended,
            data=self.encode(content),
            is_rx=False,
            channel=channel,
        )
