"""The output qualifier's precedence (``service.core.qualifier``).

Every expected value comes from an independent reference."""

from __future__ import annotations

import itertools

import pytest

from service.core.qualifier import InputHealth, Qualifier, decide_qualifier

# -- 10. qualifier precedence ---------------------------------------------------------------------


def health(**kw: object) -> InputHealth:
    base: dict[str, object] = dict(wheels_fresh=True, velocity_ok=None, velocity_qualified=True,
                                   abs_active=False, integrity_error_recent=False,
                                   bus_fault=False, any_sample=True)
    base.update(kw)
    return InputHealth(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kw", "expected"),
    [
        ({}, Qualifier.OK),
        ({"velocity_ok": True}, Qualifier.OK),
        ({"bus_fault": True}, Qualifier.FAULTY),
        ({"bus_fault": True, "any_sample": False, "wheels_fresh": False, "abs_active": True},
         Qualifier.FAULTY),
        ({"any_sample": False}, Qualifier.NO_DATA),
        ({"wheels_fresh": False}, Qualifier.NO_DATA),
        ({"wheels_fresh": False, "abs_active": True, "integrity_error_recent": True},
         Qualifier.NO_DATA),
        ({"velocity_ok": False}, Qualifier.NO_DATA),  # velocity missing / stale
        ({"velocity_ok": False, "abs_active": True}, Qualifier.NO_DATA),
        ({"velocity_ok": False, "velocity_qualified": False}, Qualifier.NOT_WITHIN_SPEC),
        ({"velocity_ok": False, "velocity_qualified": False, "wheels_fresh": False},
         Qualifier.NO_DATA),
        ({"abs_active": True}, Qualifier.NOT_WITHIN_SPEC),
        ({"integrity_error_recent": True}, Qualifier.NOT_WITHIN_SPEC),
        ({"abs_active": True, "integrity_error_recent": True, "velocity_ok": True},
         Qualifier.NOT_WITHIN_SPEC),
    ],
)
def test_decide_qualifier_precedence(kw: dict[str, object], expected: Qualifier) -> None:
    assert decide_qualifier(health(**kw)) is expected


def test_decide_qualifier_bus_fault_dominates_everything() -> None:
    for fresh, vel, qual, abs_, integ, any_ in itertools.product(
            (True, False), (None, True, False), (True, False), (True, False), (True, False),
            (True, False)):
        h = health(wheels_fresh=fresh, velocity_ok=vel, velocity_qualified=qual,
                   abs_active=abs_, integrity_error_recent=integ, any_sample=any_)
        assert decide_qualifier(h._replace(bus_fault=True)) is Qualifier.FAULTY
        if not fresh or not any_:
            assert decide_qualifier(h) is Qualifier.NO_DATA
        elif abs_ or integ:
            assert decide_qualifier(h) in (Qualifier.NO_DATA, Qualifier.NOT_WITHIN_SPEC)
