"""Relative-threshold µmax classification (thesis sections 5.4-5.5.2).

A maneuver's k_µcut is compared with the dry-road reference k*: k_µcut / k* above 0.94 means
"not slippery, µmax > 0.71" (HIGH); below, the road may be slippery (REDUCED; optionally LOW
below a second ratio). Reaching a friction demand beyond the HIGH bound while the wheel stays
stable proves µmax directly. The vehicle's verdict is the most cautious fresh wheel verdict.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum, StrEnum

from service.config import ClassifierConfig, Wheel
from service.core.maneuver import ManeuverResult


class FrictionClass(IntEnum):
    """Friction class; values are the raw values of the ``RoadFriction`` frame's class signal."""

    NOT_AVAILABLE = 0
    HIGH = 1
    REDUCED = 2
    LOW = 3
    ERROR = 4


_CAUTION = {
    FrictionClass.NOT_AVAILABLE: 0,
    FrictionClass.HIGH: 1,
    FrictionClass.REDUCED: 2,
    FrictionClass.LOW: 3,
    FrictionClass.ERROR: 4,
}


class Basis(StrEnum):
    """What a verdict rests on (``basis`` in events, the report and the score)."""

    RATIO = "ratio"                    # k_µcut / k* at the main µcut
    DEMAND = "demand"                  # a stable demand beyond the HIGH bound: proven HIGH
    LIMIT = "limit"                    # unstable below the HIGH bound: the limit was found
    LIGHT_RATIO = "light_ratio"        # the fused ratio at the light µcut (fusion.py)
    TRACTION_RATIO = "traction_ratio"  # the driven wheels' ratio while accelerating
    # ... against the band's lower edge around the proven braking k*, until the traction
    # reference has calibrated (traction.py)
    TRACTION_PROVISIONAL = "traction_provisional"



@dataclass(frozen=True)
class WheelEstimate:
    """One wheel's verdict from one maneuver, with every input it was formed from.

    ``basis`` is ``"ratio"`` (k_µcut / k*), ``"demand"`` (a stable demand beyond the HIGH
    bound) or ``"limit"`` (the wheel became unstable below the HIGH bound: friction limit hit).
    """

    wheel: Wheel
    friction_class: FrictionClass
    basis: Basis
    k: float | None
    k_star: float
    ratio: float | None
    demand: float
    n_points: int
    t_start: float
    t_end: float


def classify_maneuver(
    result: ManeuverResult, k_star: float, cfg: ClassifierConfig
) -> WheelEstimate | None:
    """The wheel's verdict for one maneuver, or ``None`` when it does not support one
    (demand below µcut without instability, or too little excitation for a trusted k)."""
    fit = result.k_cut
    k = fit.k if fit is not None and fit.trusted else None
    ratio = k / k_star if k is not None else None
    if result.demand >= cfg.high_bound_mu:
        cls, basis = FrictionClass.HIGH, Basis.DEMAND
    elif result.unstable:
        # The wheel reached its friction limit below the HIGH bound: µmax ≈ demand.
        cls, basis = FrictionClass.REDUCED, Basis.LIMIT
    elif ratio is None:
        return None
    elif ratio > cfg.high_ratio:
        cls, basis = FrictionClass.HIGH, Basis.RATIO
    elif cfg.low_ratio is not None and ratio < cfg.low_ratio:
        cls, basis = FrictionClass.LOW, Basis.RATIO
    else:
        cls, basis = FrictionClass.REDUCED, Basis.RATIO
    return WheelEstimate(
        wheel=result.wheel,
        friction_class=cls,
        basis=basis,
        k=k,
        k_star=k_star,
        ratio=ratio,
        demand=result.demand,
        n_points=fit.n_points if fit is not None else 0,
        t_start=result.t_start,
        t_end=result.t_end,
    )


def most_cautious(estimates: Iterable[WheelEstimate]) -> WheelEstimate | None:
    """The estimate with the most cautious class (LOW > REDUCED > HIGH); ties: the newest."""
    best: WheelEstimate | None = None
    for est in estimates:
        if best is None:
            best = est
            continue
        a, b = _CAUTION[est.friction_class], _CAUTION[best.friction_class]
        if a > b or (a == b and est.t_end > best.t_end):
            best = est
    return best
