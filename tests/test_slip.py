"""Wheel slip, eq. 2.2 (service/core/slip.py): sign, bounds, undefined cases.

s = (rω − v) / max(rω, v), negative when braking; expected values worked out by hand.
"""

from __future__ import annotations

import pytest

from service.core.slip import wheel_slip

# --------------------------------------------------------------------------- slip, eq. 2.2


class TestWheelSlip:
    def test_free_rolling_wheel_has_zero_slip(self) -> None:
        assert wheel_slip(20.0, 20.0, 3.0) == 0.0

    def test_braking_wheel(self) -> None:
        # s = (rω − v) / max(rω, v) = (19 − 20) / 20 = −0.05
        s = wheel_slip(19.0, 20.0, 3.0)
        assert s is not None
        assert s == pytest.approx(-0.05, abs=1e-15)

    def test_locked_wheel_is_minus_one(self) -> None:
        # (0 − 20) / 20 = −1
        assert wheel_slip(0.0, 20.0, 3.0) == -1.0

    def test_spinning_wheel_is_positive(self) -> None:
        # (25 − 20) / max(25, 20) = 5/25 = +0.2: the denominator is the wheel speed
        s = wheel_slip(25.0, 20.0, 3.0)
        assert s is not None
        assert s == pytest.approx(0.2, abs=1e-15)

    def test_wheel_spinning_on_the_spot_is_plus_one(self) -> None:
        # (5 − 0) / 5 = +1
        assert wheel_slip(5.0, 0.0, 3.0) == 1.0

    def test_slip_is_bounded_by_one(self) -> None:
        for w, v in [(0.0, 30.0), (3.1, 30.0), (30.0, 3.1), (30.0, 0.0), (17.0, 17.5)]:
            s = wheel_slip(w, v, 3.0)
            assert s is not None
            assert -1.0 <= s <= 1.0

    def test_below_min_speed_is_none(self) -> None:
        # max(rω, v) = 2.9 m/s < 3 m/s
        assert wheel_slip(2.9, 2.5, 3.0) is None
        assert wheel_slip(2.5, 2.9, 3.0) is None
        assert wheel_slip(0.0, 0.0, 3.0) is None
        # just above: defined, (2.9 − 3.1)/3.1
        s = wheel_slip(2.9, 3.1, 3.0)
        assert s is not None
        assert s == pytest.approx(-0.2 / 3.1)

    def test_negative_inputs_are_none(self) -> None:
        assert wheel_slip(-1.0, 20.0, 3.0) is None
        assert wheel_slip(20.0, -1.0, 3.0) is None
        assert wheel_slip(-20.0, -20.0, 3.0) is None





@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_slip_of_non_finite_speed_is_none(bad: float) -> None:
    assert wheel_slip(bad, 20.0, 3.0) is None
    assert wheel_slip(20.0, bad, 3.0) is None
