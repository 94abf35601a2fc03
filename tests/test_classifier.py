"""Relative-threshold classification (classify_maneuver, most_cautious) and the k* buffer."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from service.config import ClassifierConfig
from service.core.calibration import CalibrationBuffer
from service.core.classifier import (
    FrictionClass,
    WheelEstimate,
    classify_maneuver,
    most_cautious,
)
from service.core.maneuver import EndReason, ManeuverResult
from service.core.rls import SlopeEstimate

CFG = ClassifierConfig()  # k* factory 30, high_ratio 0.94, no LOW, high_bound_mu 0.71
CFG_LOW = ClassifierConfig(low_ratio=0.75)
K_STAR = 30.0


def _fit(k: float | None, trusted: bool = True, n: int = 40) -> SlopeEstimate:
    return SlopeEstimate(k=k, delta=0.0, n_points=n, mu_span=0.35, trusted=trusted)


def _result(
    k: float | None = 30.0,
    *,
    trusted: bool = True,
    demand: float = 0.45,
    unstable: bool = False,
    no_fit: bool = False,
    t_end: float = 12.0,
) -> ManeuverResult:
    return ManeuverResult(
        wheel="fl",
        t_start=10.0,
        t_end=t_end,
        demand=demand,
        k_cut=None if no_fit else _fit(k, trusted),
        cut_points=(),
        k_light=None,
        unstable=unstable,
        n_points=150,
        end_reason=EndReason.RELEASED,
    )


# -------------------------------------------------------------- classify_maneuver


def test_ratio_above_high_ratio_is_high() -> None:
    # 28.5 / 30 = 0.95 > 0.94
    est = classify_maneuver(_result(28.5), K_STAR, CFG)
    assert est is not None
    assert est.friction_class is FrictionClass.HIGH
    assert est.basis == "ratio"
    assert est.ratio == pytest.approx(0.95)
    assert est.k == 28.5 and est.k_star == K_STAR
    assert est.demand == 0.45
    assert est.n_points == 40
    assert (est.t_start, est.t_end) == (10.0, 12.0)
    assert est.wheel == "fl"


def test_ratio_below_high_ratio_is_reduced() -> None:
    # 27.9 / 30 = 0.93 < 0.94
    est = classify_maneuver(_result(27.9), K_STAR, CFG)
    assert est is not None
    assert est.friction_class is FrictionClass.REDUCED
    assert est.basis == "ratio"
    assert est.ratio == pytest.approx(0.93)


def test_ratio_exactly_at_threshold_is_not_high() -> None:
    # "above 0.94" is strict: a ratio of exactly 0.94 is REDUCED (47/50 rounds to the float 0.94).
    assert 47.0 / 50.0 == 0.94
    est = classify_maneuver(_result(47.0), 50.0, CFG)
    assert est is not None and est.friction_class is FrictionClass.REDUCED


def test_without_low_ratio_even_a_tiny_ratio_is_reduced() -> None:
    est = classify_maneuver(_result(6.0), K_STAR, CFG)  # ratio 0.2
    assert est is not None
    assert est.friction_class is FrictionClass.REDUCED


def test_low_ratio_gives_low() -> None:
    # 21 / 30 = 0.7 < 0.75 → LOW; 24 / 30 = 0.8 → REDUCED; 29 / 30 ≈ 0.967 → HIGH
    low = classify_maneuver(_result(21.0), K_STAR, CFG_LOW)
    mid = classify_maneuver(_result(24.0), K_STAR, CFG_LOW)
    high = classify_maneuver(_result(29.0), K_STAR, CFG_LOW)
    assert low is not None and mid is not None and high is not None
    assert low.friction_class is FrictionClass.LOW and low.basis == "ratio"
    assert mid.friction_class is FrictionClass.REDUCED and mid.basis == "ratio"
    assert high.friction_class is FrictionClass.HIGH


def test_ratio_uses_the_given_k_star() -> None:
    # k = 28.5 is HIGH against k* = 30 but REDUCED against k* = 40 (ratio 0.7125).
    est = classify_maneuver(_result(28.5), 40.0, CFG)
    assert est is not None
    assert est.friction_class is FrictionClass.REDUCED
    assert est.ratio == pytest.approx(28.5 / 40.0)


def test_high_demand_proves_high_even_with_low_ratio() -> None:
    # ratio 10/30 ≈ 0.33 would be LOW, but a stable demand ≥ 0.71 proves µmax ≥ 0.71.
    for demand in (0.71, 0.9):
        est = classify_maneuver(_result(10.0, demand=demand), K_STAR, CFG_LOW)
        assert est is not None
        assert est.friction_class is FrictionClass.HIGH
        assert est.basis == "demand"
        assert est.ratio == pytest.approx(1.0 / 3.0)
    just_below = classify_maneuver(_result(10.0, demand=0.70), K_STAR, CFG_LOW)
    assert just_below is not None and just_below.friction_class is FrictionClass.LOW


def test_high_demand_without_fit_is_still_high() -> None:
    est = classify_maneuver(_result(no_fit=True, demand=0.8), K_STAR, CFG)
    assert est is not None
    assert est.friction_class is FrictionClass.HIGH and est.basis == "demand"
    assert est.k is None and est.ratio is None and est.n_points == 0


def test_unstable_below_bound_is_reduced_limit() -> None:
    # The wheel locked at demand 0.3 < 0.71: friction limit reached, even with a good ratio.
    for res in (_result(30.0, demand=0.3, unstable=True), _result(no_fit=True, unstable=True)):
        est = classify_maneuver(res, K_STAR, CFG)
        assert est is not None
        assert est.friction_class is FrictionClass.REDUCED
        assert est.basis == "limit"
    # ...but a stable demand above the bound wins over later instability
    est = classify_maneuver(_result(30.0, demand=0.75, unstable=True), K_STAR, CFG)
    assert est is not None and est.basis == "demand"


def test_untrusted_or_missing_fit_without_instability_gives_none() -> None:
    assert classify_maneuver(_result(20.0, trusted=False), K_STAR, CFG_LOW) is None
    assert classify_maneuver(_result(no_fit=True), K_STAR, CFG) is None
    assert classify_maneuver(_result(None), K_STAR, CFG) is None


# ------------------------------------------------------------------ most_cautious


def _est(cls: FrictionClass, t_end: float) -> WheelEstimate:
    return WheelEstimate(
        wheel="fl",
        friction_class=cls,
        basis="ratio",
        k=25.0,
        k_star=30.0,
        ratio=25.0 / 30.0,
        demand=0.45,
        n_points=40,
        t_start=t_end - 2.0,
        t_end=t_end,
    )


def test_most_cautious_ranks_low_reduced_high() -> None:
    high, reduced, low = (
        _est(FrictionClass.HIGH, 30.0),
        _est(FrictionClass.REDUCED, 20.0),
        _est(FrictionClass.LOW, 10.0),
    )
    assert most_cautious([high, reduced, low]) is low
    assert most_cautious([low, high, reduced]) is low
    assert most_cautious([high, reduced]) is reduced
    assert most_cautious([reduced, high]) is reduced
    assert most_cautious([high]) is high
    assert most_cautious([]) is None
    assert most_cautious(iter([high, low])) is low


def test_most_cautious_prefers_newest_among_equals() -> None:
    old, new = _est(FrictionClass.REDUCED, 10.0), _est(FrictionClass.REDUCED, 20.0)
    assert most_cautious([old, new]) is new
    assert most_cautious([new, old]) is new
    h_old, h_new = _est(FrictionClass.HIGH, 5.0), _est(FrictionClass.HIGH, 50.0)
    assert most_cautious([h_new, old, h_old]) is old


# ---------------------------------------------------------------- CalibrationBuffer


def _line_points(
    k: float, delta: float = 0.0, n: int = 30, mu_lo: float = -0.05, mu_hi: float = -0.6
) -> list[tuple[float, float]]:
    return [(float(mu), float(mu / k + delta)) for mu in np.linspace(mu_lo, mu_hi, n)]


def test_buffer_starts_at_factory() -> None:
    buf = CalibrationBuffer(10, 30.0)
    ref = buf.reference
    assert ref.k_star == 30.0
    assert ref.source == "factory"
    assert ref.delta is None
    assert ref.n_maneuvers == 0 and ref.n_points == 0
    assert buf.fill == 0.0
    assert buf.maneuvers == ()


def test_buffer_adapts_to_a_line() -> None:
    buf = CalibrationBuffer(10, 30.0)
    pts = _line_points(25.0, delta=-0.002)  # 30 points spanning µ 0.55 ≥ 0.1
    ref = buf.add(pts)
    assert ref is buf.reference
    assert ref.source == "adaptive"
    assert ref.k_star == pytest.approx(25.0, rel=1e-9)
    assert ref.delta == pytest.approx(-0.002, abs=1e-12)
    assert ref.n_maneuvers == 1 and ref.n_points == 30


def test_buffer_stays_factory_without_excitation() -> None:
    buf = CalibrationBuffer(10, 30.0, min_points=10, min_mu_span=0.1)
    buf.add(_line_points(25.0, n=9))  # 9 < 10 points
    assert buf.reference.source == "factory" and buf.reference.k_star == 30.0
    buf2 = CalibrationBuffer(10, 30.0, min_points=10, min_mu_span=0.1)
    buf2.add(_line_points(25.0, n=40, mu_lo=-0.50, mu_hi=-0.55))  # span 0.05 < 0.1
    assert buf2.reference.source == "factory"
    # once enough points are pooled it adapts
    buf.add(_line_points(25.0, n=9))
    assert buf.reference.source == "adaptive"
    assert buf.reference.k_star == pytest.approx(25.0, rel=1e-9)


def test_buffer_ignores_empty_maneuvers() -> None:
    buf = CalibrationBuffer(10, 30.0)
    buf.add([])
    assert buf.fill == 0.0 and buf.maneuvers == ()


def test_buffer_fifo_keeps_last_capacity_maneuvers() -> None:
    ks = np.linspace(30.0, 15.0, 12)
    maneuvers = [_line_points(float(k), delta=0.001 * i, n=20) for i, k in enumerate(ks)]
    buf = CalibrationBuffer(10, 30.0)
    for m in maneuvers:
        buf.add(m)

    def pooled_k(ms: list[list[tuple[float, float]]]) -> float:
        mus = np.array([p[0] for m in ms for p in m])
        ss = np.array([p[1] for m in ms for p in m])
        return 1.0 / np.polyfit(mus, ss, 1)[0]

    expected = pooled_k(maneuvers[2:])
    all_twelve = pooled_k(maneuvers)
    assert abs(expected - all_twelve) > 0.2  # the test can tell the two apart
    ref = buf.reference
    assert ref.k_star == pytest.approx(expected, rel=1e-9)
    assert ref.n_maneuvers == 10
    assert ref.n_points == 200
    assert buf.fill == 1.0
    assert buf.maneuvers == tuple(tuple(m) for m in maneuvers[2:])


def test_buffer_fill_goes_from_zero_to_one() -> None:
    buf = CalibrationBuffer(4, 30.0)
    fills = [buf.fill]
    for _ in range(6):
        buf.add(_line_points(25.0))
        fills.append(buf.fill)
    assert fills == [0.0, 0.25, 0.5, 0.75, 1.0, 1.0, 1.0]


def test_buffer_rejects_bad_capacity() -> None:
    with pytest.raises(ValueError):
        CalibrationBuffer(0, 30.0)


def _filled_buffer() -> CalibrationBuffer:
    buf = CalibrationBuffer(5, 30.0)
    for i, k in enumerate((26.0, 25.0, 24.0)):
        buf.add(_line_points(k, delta=-0.001 * i, n=15))
    return buf


def test_json_round_trip() -> None:
    buf = _filled_buffer()
    data = json.loads(json.dumps(buf.to_json_dict()))
    assert data["source"] == "adaptive"
    assert data["k_star"] == buf.reference.k_star
    assert len(data["maneuvers"]) == 3

    restored = CalibrationBuffer(5, 30.0)
    restored.load_json_dict(data)
    assert restored.maneuvers == buf.maneuvers
    assert restored.reference == buf.reference
    assert restored.fill == pytest.approx(3 / 5)
    assert restored.to_json_dict() == buf.to_json_dict()


def test_json_load_truncates_to_capacity() -> None:
    data = _filled_buffer().to_json_dict()
    small = CalibrationBuffer(2, 30.0)
    small.load_json_dict(data)
    assert len(small.maneuvers) == 2
    assert small.maneuvers == _filled_buffer().maneuvers[-2:]  # the newest kept
    # and the FIFO bound still applies after loading
    small.add(_line_points(20.0))
    assert len(small.maneuvers) == 2


def test_json_round_trip_of_factory_state() -> None:
    buf = CalibrationBuffer(5, 30.0)
    data = json.loads(json.dumps(buf.to_json_dict()))
    assert data == {"k_star": 30.0, "source": "factory", "delta": None, "maneuvers": []}
    other = _filled_buffer()
    other.load_json_dict(data)
    assert other.maneuvers == ()
    assert other.reference.source == "factory" and other.reference.k_star == 30.0


@pytest.mark.parametrize(
    "mutate,exc",
    [
        (lambda d: d["maneuvers"][1].append([-0.3, -1.5]), ValueError),  # |s| > 1
        (lambda d: d["maneuvers"][0].append([-0.3, float("nan")]), ValueError),
        (lambda d: d["maneuvers"][0].append([-12.0, -0.01]), ValueError),  # |µ| ≥ 10
        (lambda d: d["maneuvers"][2].__setitem__(0, ["abc", -0.01]), ValueError),
        (lambda d: d["maneuvers"][2].__setitem__(0, [None, -0.01]), TypeError),
        (lambda d: d["maneuvers"][0].__setitem__(3, [-0.3]), ValueError),  # not a pair
        (lambda d: d.pop("maneuvers"), KeyError),
    ],
)
def test_json_load_malformed_leaves_buffer_unchanged(
    mutate: Callable[[dict[str, Any]], object], exc: type[Exception]
) -> None:
    buf = _filled_buffer()
    before_maneuvers, before_ref = buf.maneuvers, buf.reference
    # Load into a *different* valid buffer state so that "unchanged" is observable.
    data = CalibrationBuffer(5, 30.0).to_json_dict()
    data["maneuvers"] = [
        [list(p) for p in _line_points(20.0, n=12)],
        [list(p) for p in _line_points(21.0, n=12)],
        [list(p) for p in _line_points(22.0, n=12)],
    ]
    mutate(data)
    with pytest.raises(exc):
        buf.load_json_dict(data)
    assert buf.maneuvers == before_maneuvers
    assert buf.reference == before_ref
    assert buf.fill == pytest.approx(3 / 5)


def test_reference_is_frozen() -> None:
    ref = CalibrationBuffer(5, 30.0).reference
    with pytest.raises(AttributeError):
        ref.k_star = 1.0  # type: ignore[misc]
    assert ref.k_star == 30.0
