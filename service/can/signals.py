"""Raw-value extraction and scaling of one DBC signal, compiled from cantools' description.

cantools parses the DBC; this module turns one signal's layout into a shift and a mask on the
payload read as a single integer, so that the per-frame path costs one ``int.from_bytes`` per
message and two integer operations per signal. Tests check it against ``cantools`` decoding for
every layout (Intel and Motorola byte order, signed, offsets).

Raw values named like "signal not available" in the signal's ``VAL_`` table (SNA, INVALID,
FAULT, ERROR, INIT, NOT AVAILABLE, …) are *invalid*: they are never turned into numbers.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

INVALID_CHOICE = re.compile(
    r"(?<![A-Z0-9])(SNA|N/?A|NOT[\s_]*AVAIL\w*|UNAVAIL\w*|INVALID\w*|INVLD|FAULT\w*|ERROR|ERR|"
    r"FAIL\w*|INIT|INITIAL|INITIALI[SZ]ING|NOT[\s_]*INIT\w*|UNINIT\w*|UNDEF\w*|UNKNOWN)"
    r"(?![A-Z0-9])",
    re.IGNORECASE,
)
NEGATED_CHOICE = re.compile(r"^\s*NO[\s_]+(ERROR|FAULT|FAILURE|FAIL)\b", re.IGNORECASE)
"""``VAL_`` names that mark a raw value as "no number": whole words, where ``_`` separates words
too (``Signal_not_available``, ``WheelSpeed_SNA``). ``NEGATED_CHOICE`` ("No error", "No_fault")
marks a valid value."""


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """Where one signal sits in its frame and how its raw value becomes physical.

    Attributes:
        shift, mask: ``raw = (payload_int >> shift) & mask``; ``payload_int`` is the frame read
            little-endian (Intel signals) or big-endian over ``length_bytes`` (Motorola).
        big_endian: which integer reading of the payload ``shift`` refers to.
        sign_bit: ``1 << (length − 1)`` for signed signals, else 0.
        minimum, maximum: the DBC's physical range (``None`` when the DBC gives none).
        invalid_raw: raw values that mean "not available" / "fault".
    """

    name: str
    shift: int
    mask: int
    big_endian: bool
    sign_bit: int
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    invalid_raw: frozenset[int]
    length_bytes: int
    unit: str | None

    def raw(self, payload_int: int) -> int:
        """The raw (unscaled, sign-extended) value from the payload integer."""
        raw = (payload_int >> self.shift) & self.mask
        if self.sign_bit and raw & self.sign_bit:
            raw -= self.sign_bit << 1
        return raw

    def physical(self, raw: int) -> float:
        """Scaled value ``raw · factor + offset``."""
        return raw * self.scale + self.offset

    def valid_bounds(self) -> tuple[float, float]:
        """The DBC's [min|max] widened by a tiny tolerance for rounding (±inf where unset)."""
        tol = abs(self.scale) * 1e-6
        lo = -math.inf if self.minimum is None else self.minimum - tol
        hi = math.inf if self.maximum is None else self.maximum + tol
        return lo, hi

    def in_range(self, value: float) -> bool:
        """``value`` is finite and inside :meth:`valid_bounds`."""
        if not math.isfinite(value):
            return False
        lo, hi = self.valid_bounds()
        return lo <= value <= hi


def invalid_raw_values(choices: Any) -> frozenset[int]:
    """Raw values whose ``VAL_`` name marks them as not available or faulty."""
    if not choices:
        return frozenset()
    return frozenset(
        int(raw) for raw, name in choices.items()
        if INVALID_CHOICE.search(str(name)) and not NEGATED_CHOICE.search(str(name))
    )


def layout_of(signal: Any, frame_length: int) -> SignalLayout:
    """Compile a ``cantools`` signal of a frame of ``frame_length`` bytes.

    Raises:
        ValueError: multiplexed, floating-point or out-of-frame signals (not supported as
            inputs; the message says which).
    """
    if getattr(signal, "is_float", False):
        raise ValueError(f"signal {signal.name} is a floating-point signal (not supported)")
    if getattr(signal, "multiplexer_ids", None):
        raise ValueError(f"signal {signal.name} is multiplexed (not supported)")
    length = int(signal.length)
    start = int(signal.start)
    big = signal.byte_order == "big_endian"
    if big:
        # DBC Motorola start bit = the MSB, numbered byte*8 + bit-in-byte (bit 0 = LSB).
        byte, bit = divmod(start, 8)
        msb = (frame_length - 1 - byte) * 8 + bit
        shift = msb - (length - 1)
    else:
        shift = start
    if shift < 0 or shift + length > 8 * frame_length:
        raise ValueError(
            f"signal {signal.name} ({start}|{length}) does not fit in {frame_length} bytes"
        )
    minimum = signal.minimum
    maximum = signal.maximum
    if minimum is not None and maximum is not None and minimum == maximum == 0:
        minimum = maximum = None  # "[0|0]" means "no range given" in many DBCs
    return SignalLayout(
        name=str(signal.name),
        shift=shift,
        mask=(1 << length) - 1,
        big_endian=big,
        sign_bit=(1 << (length - 1)) if signal.is_signed else 0,
        scale=float(signal.scale),
        offset=float(signal.offset),
        minimum=None if minimum is None else float(minimum),
        maximum=None if maximum is None else float(maximum),
        invalid_raw=invalid_raw_values(signal.choices),
        length_bytes=frame_length,
        unit=signal.unit or None,
    )
