"""Load transfer (service/core/normal_force.py): the quasi-static model and the pitch model.

Expected values are worked out by hand from the thesis defaults (appendix A):
m = 2000 kg, l_f = 1.36 m, l_r = 1.62 m (L = 2.98 m), h = 0.49 m, c_d = 0.53 kg/m,
F_r = 172 N, static loads fl/fr/rl/rr = 5297/5396/4416/4513 N (sum 19622 N).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from service.config import NormalForceConfig, VehicleConfig
from service.core.normal_force import (
    PitchLoadTransfer,
    QuasiStaticLoadTransfer,
    make_load_transfer,
)

VEH = VehicleConfig()
STATIC = (5297.0, 5396.0, 4416.0, 4513.0)
STATIC_SUM = 5297.0 + 5396.0 + 4416.0 + 4513.0  # = 19622 N
H_OVER_L = 0.49 / (1.36 + 1.62)  # = 0.49 / 2.98


def _pitch(damping: float = 3000.0, stiffness: float = 30000.0) -> PitchLoadTransfer:
    return PitchLoadTransfer(
        VEH,
        NormalForceConfig(
            model="pitch",
            suspension_stiffness_n_per_m=stiffness,
            suspension_damping_ns_per_m=damping,
        ),
    )


def _quasi_static_expected(force_n: float) -> tuple[float, float, float, float]:
    # ΔN per wheel = −F·h/(2L): half of the axle's shift −F·h/L.
    shift = -force_n * H_OVER_L / 2
    return (STATIC[0] + shift, STATIC[1] + shift, STATIC[2] - shift, STATIC[3] - shift)



# --------------------------------------------------------------- quasi-static transfer


def test_quasi_static_zero_force_gives_static_loads() -> None:
    assert QuasiStaticLoadTransfer(VEH).update(0.0, 0.01) == pytest.approx(STATIC)


def test_quasi_static_known_deceleration() -> None:
    # F = −2000·4 = −8000 N: front axle gains 8000·0.49/2.98 ≈ 1315.44 N, 657.72 N per wheel;
    # the rear axle loses the same.
    per_wheel = 8000.0 * 0.49 / 2.98 / 2
    assert per_wheel == pytest.approx(657.718, abs=1e-3)
    loads = QuasiStaticLoadTransfer(VEH).update(-2000.0 * 4.0, 0.01)
    assert loads == pytest.approx(
        (5297.0 + per_wheel, 5396.0 + per_wheel, 4416.0 - per_wheel, 4513.0 - per_wheel),
        abs=1e-9,
    )
    assert loads[0] + loads[1] - (5297.0 + 5396.0) == pytest.approx(8000.0 * 0.49 / 2.98)
    assert sum(loads) == pytest.approx(STATIC_SUM, abs=1e-9)


def test_quasi_static_ignores_dt_and_has_no_state() -> None:
    model = QuasiStaticLoadTransfer(VEH)
    a = model.update(-5000.0, 0.01)
    b = model.update(-5000.0, 0.1)
    model.reset()
    c = model.update(-5000.0, 0.0)
    assert a == b == c


def test_quasi_static_traction_unloads_the_front() -> None:
    loads = QuasiStaticLoadTransfer(VEH).update(+3000.0, 0.01)
    assert loads[0] < STATIC[0] and loads[1] < STATIC[1]
    assert loads[2] > STATIC[2] and loads[3] > STATIC[3]


@given(st.floats(min_value=-1e7, max_value=1e7, allow_nan=False, allow_infinity=False))
def test_quasi_static_conserves_total_load(force: float) -> None:
    # Bounded to |F| ≤ 10 MN (far beyond any car) so that the sum is not swamped by round-off.
    loads = QuasiStaticLoadTransfer(VEH).update(force, 0.01)
    assert sum(loads) == pytest.approx(STATIC_SUM, abs=1e-9 * max(1.0, abs(force)))
    # and both wheels of an axle move by the same amount, −F·h/(2L)
    assert loads == pytest.approx(_quasi_static_expected(force), abs=1e-9 * max(1.0, abs(force)))


def test_make_load_transfer_selects_model() -> None:
    assert isinstance(make_load_transfer(VEH, NormalForceConfig()), QuasiStaticLoadTransfer)
    assert isinstance(make_load_transfer(VEH, NormalForceConfig(model="pitch")), PitchLoadTransfer)


# ---------------------------------------------------------------------- pitch transfer


def test_pitch_starts_at_static_loads() -> None:
    model = _pitch()
    assert model.update(0.0, 0.01) == pytest.approx(STATIC, abs=1e-12)
    assert model.update(0.0, 0.1) == pytest.approx(STATIC, abs=1e-12)


def test_pitch_first_step_moves_only_a_little() -> None:
    # A suspension cannot shift the load instantly: after 10 ms far less than the steady shift.
    loads = _pitch().update(-8000.0, 0.01)
    steady_gain = 8000.0 * 0.49 / 2.98 / 2
    assert 0.0 < loads[0] - STATIC[0] < 0.5 * steady_gain


@pytest.mark.parametrize("force", [-8000.0, -3000.0, 2000.0])
def test_pitch_converges_to_quasi_static(force: float) -> None:
    model = _pitch()
    loads = STATIC
    for _ in range(1000):  # 10 s at dt = 0.01
        loads = model.update(force, 0.01)
    assert loads == pytest.approx(_quasi_static_expected(force), abs=0.01)
    # steady state: heave force vanishes, total load equals the static sum
    assert sum(loads) == pytest.approx(STATIC_SUM, abs=0.01)
    # and both wheels of an axle carry the same shift
    assert loads[0] - STATIC[0] == pytest.approx(loads[1] - STATIC[1], abs=1e-9)
    assert loads[2] - STATIC[2] == pytest.approx(loads[3] - STATIC[3], abs=1e-9)


def test_pitch_steady_state_after_a_few_seconds() -> None:
    model = _pitch()
    loads = STATIC
    for _ in range(300):  # 3 s: the default suspension settles within ~1 s
        loads = model.update(-8000.0, 0.01)
    assert loads == pytest.approx(_quasi_static_expected(-8000.0), abs=1.0)


def test_pitch_reset_returns_to_static() -> None:
    model = _pitch()
    for _ in range(100):
        model.update(-8000.0, 0.01)
    assert model.update(-8000.0, 0.01)[0] > STATIC[0] + 100.0
    model.reset()
    assert model.update(0.0, 0.01) == pytest.approx(STATIC, abs=1e-12)
    # and it then behaves like a fresh model
    fresh = _pitch()
    model.reset()
    for _ in range(50):
        a = model.update(-5000.0, 0.01)
        b = fresh.update(-5000.0, 0.01)
    assert a == pytest.approx(b, abs=1e-9)


@pytest.mark.parametrize("dt", [0.02, 0.05, 0.1])
@pytest.mark.parametrize("stiffness,damping", [(30000.0, 3000.0), (200000.0, 20000.0)])
def test_pitch_stable_for_long_steps(dt: float, stiffness: float, damping: float) -> None:
    model = _pitch(damping=damping, stiffness=stiffness)
    steady = _quasi_static_expected(-8000.0)
    gain = 8000.0 * 0.49 / 2.98 / 2
    loads = STATIC
    for _ in range(round(10.0 / dt)):
        loads = model.update(-8000.0, dt)
        assert all(math.isfinite(x) for x in loads)
        # never more than three times the steady shift away from static
        assert max(abs(x - s) for x, s in zip(loads, STATIC, strict=True)) < 3.0 * gain
    assert loads == pytest.approx(steady, abs=0.5)


def test_pitch_long_steps_track_short_steps() -> None:
    # Sub-stepping: 0.1 s steps follow the same trajectory as 0.01 s steps (to a few %).
    coarse, fine = _pitch(), _pitch()
    gain = 8000.0 * 0.49 / 2.98 / 2
    for _ in range(5):  # 0.5 s
        a = coarse.update(-8000.0, 0.1)
        for _ in range(10):
            b = fine.update(-8000.0, 0.01)
    assert a == pytest.approx(b, abs=0.1 * gain)


def test_pitch_low_damping_overshoots() -> None:
    steady_gain = 8000.0 * 0.49 / 2.98 / 2  # front-left steady gain, N

    def peak_gain(damping: float) -> float:
        model = _pitch(damping=damping)
        return max(model.update(-8000.0, 0.01)[0] - STATIC[0] for _ in range(500))

    low = peak_gain(500.0)
    default = peak_gain(3000.0)
    # Lightly damped (ζ < 0.1): the front load overshoots its steady value clearly.
    assert low > 1.3 * steady_gain
    assert low > default
    # ...and still settles to the quasi-static value
    model = _pitch(damping=500.0)
    for _ in range(3000):  # 30 s
        loads = model.update(-8000.0, 0.01)
    assert loads[0] == pytest.approx(STATIC[0] + steady_gain, abs=5.0)
