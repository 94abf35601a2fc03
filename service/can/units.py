"""Speed units of wheel-speed and velocity signals, and their conversion to m/s.

Wheel speeds in the estimator are circumferential speeds rω in m/s: signals in rad/s or rpm are
multiplied by the wheel's effective radius (``estimator.vehicle.effective_radius_m``).
"""

from __future__ import annotations

import math

from service.config import SpeedUnitName

SpeedUnit = SpeedUnitName
"""A speed unit (the one list is :data:`service.config.SpeedUnitName`)."""

_ALIASES: dict[str, SpeedUnit] = {
    "km/h": "km/h", "kph": "km/h", "kmh": "km/h", "km/hr": "km/h",
    "m/s": "m/s", "mps": "m/s", "m/sec": "m/s",
    "mph": "mph", "mi/h": "mph",
    "rad/s": "rad/s", "rad/sec": "rad/s", "1/s": "rad/s",
    "rpm": "rpm", "1/min": "rpm", "u/min": "rpm", "rev/min": "rpm",
}


def normalise_unit(text: str | None) -> SpeedUnit | None:
    """The speed unit a DBC unit string names (case-insensitive), or ``None`` if unknown."""
    if not text:
        return None
    return _ALIASES.get(text.strip().lower())


def to_mps_factor(unit: SpeedUnit, radius_m: float | None = None) -> float:
    """Multiplier from ``unit`` to m/s. Angular units need the wheel's effective radius, m."""
    if unit == "km/h":
        return 1.0 / 3.6
    if unit == "m/s":
        return 1.0
    if unit == "mph":
        return 0.44704
    if radius_m is None or not radius_m > 0.0:
        raise ValueError(f"converting {unit} to m/s needs a positive wheel radius")
    if unit == "rad/s":
        return radius_m
    return radius_m * 2.0 * math.pi / 60.0  # rpm
