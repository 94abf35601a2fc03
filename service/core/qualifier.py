"""The output qualifier: how far a consumer may trust the published frame (pure logic).

Precedence, most severe first:

- FAULTY: the bus is faulty (controller error-passive / bus-off error frames), or the daemon
  reports a fault outside the frames (its interface down or gone, frames repeatedly not sent:
  ``Daemon._update_bus_fault``); either holds ``can.fault_hold_s`` after it ends. FrictionClass
  is ERROR.
- NO_DATA: the inputs needed for an estimate are missing or timed out. FrictionClass is
  NOT_AVAILABLE and every estimate signal is "not available".
- NOT_WITHIN_SPEC: inputs arrive but are outside the method's operating range just now (ABS
  active, integrity errors in the last second, the ground-speed sensor's qualifier not OK), or
  the latest maneuver's inputs were implausible (a demand beyond tyres, a slip slope outside the
  physical range, wheels that disagree: a configuration that does not fit the car). The last
  estimate is still sent (NOT_AVAILABLE after an implausible maneuver); the consumer decides.
- OK.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple


class Qualifier(IntEnum):
    """Values of the ``FrictionQualifier`` signal (``VAL_`` table of ``RoadFriction``)."""

    OK = 0
    NO_DATA = 1
    NOT_WITHIN_SPEC = 2
    FAULTY = 3


class InputHealth(NamedTuple):
    """The adapter's view of its inputs at one instant."""

    wheels_fresh: bool
    velocity_ok: bool | None  # None: velocity comes from reference wheels
    velocity_qualified: bool
    abs_active: bool
    integrity_error_recent: bool
    bus_fault: bool
    any_sample: bool
    implausible_estimate: bool = False


def decide_qualifier(h: InputHealth) -> Qualifier:
    """The qualifier for ``h`` (see the module docstring for the precedence)."""
    if h.bus_fault:
        return Qualifier.FAULTY
    if not h.any_sample or not h.wheels_fresh:
        return Qualifier.NO_DATA
    if h.velocity_ok is False:
        return Qualifier.NOT_WITHIN_SPEC if not h.velocity_qualified else Qualifier.NO_DATA
    if h.abs_active or h.integrity_error_recent or h.implausible_estimate:
        return Qualifier.NOT_WITHIN_SPEC
    return Qualifier.OK
