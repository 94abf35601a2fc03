"""Alive counters: E2E profile 1 semantics for received counters, and the counter the
RoadFriction encoder sends.

Every expected value comes from an independent reference."""

from __future__ import annotations

import pytest

from service.can.counters import AliveCounter, CounterCheck, CounterStatus

# -- 2. counters ----------------------------------------------------------------------------------


def test_counter_check_e2e_p01_semantics() -> None:
    c = CounterCheck(15, max_delta=3)
    assert c.check(3) is CounterStatus.INITIAL
    assert c.check(4) is CounterStatus.OK
    assert c.check(4) is CounterStatus.REPEATED
    assert c.check(5) is CounterStatus.OK  # a repeated frame does not move the reference
    assert c.check(7) is CounterStatus.LOST  # delta 2
    assert c.check(10) is CounterStatus.LOST  # delta 3 = max_delta
    assert c.check(14) is CounterStatus.WRONG_SEQUENCE  # delta 4
    assert c.check(0) is CounterStatus.OK  # re-synchronised on 14; wrap-around 14 -> 0
    assert c.check(15) is CounterStatus.INVALID
    assert c.check(200) is CounterStatus.INVALID
    assert c.check(-1) is CounterStatus.INVALID
    assert c.check(1) is CounterStatus.OK  # invalid values do not move the reference either
    assert c.check(13) is CounterStatus.WRONG_SEQUENCE  # delta 12 (a step backwards)
    assert c.check(1) is CounterStatus.LOST  # 13 -> 1 is delta 3 across the wrap
    c.reset()
    assert c.check(9) is CounterStatus.INITIAL


@pytest.mark.parametrize("max_delta", [1, 2, 5])
def test_counter_check_every_delta(max_delta: int) -> None:
    for last in range(15):
        for value in range(15):
            c = CounterCheck(15, max_delta)
            c.check(last)
            delta = (value - last) % 15
            expected = (CounterStatus.REPEATED if delta == 0 else CounterStatus.OK if delta == 1
                        else CounterStatus.LOST if delta <= max_delta
                        else CounterStatus.WRONG_SEQUENCE)
            assert c.check(value) is expected, (last, value)


def test_counter_check_rejects_modulus_below_two() -> None:
    with pytest.raises(ValueError):
        CounterCheck(1)


def test_alive_counter_wraps_0_to_14() -> None:
    a = AliveCounter()
    values = [a.next() for _ in range(32)]
    assert values == [i % 15 for i in range(32)]
    assert 15 not in values
    check = CounterCheck(15)
    statuses = [check.check(v) for v in values]
    assert statuses[0] is CounterStatus.INITIAL
    assert all(s is CounterStatus.OK for s in statuses[1:])


