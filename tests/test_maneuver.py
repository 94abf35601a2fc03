"""Braking-maneuver segmentation (ManeuverTracker) on synthetic 100 Hz (t, µ, s) sequences.

Defaults (ManeuverConfig): start_mu 0.05, end_mu 0.03, end_hold_s 0.2, max_duration_s 20,
mu_cut 0.4, max_slip 0.15, max_slip_rate_per_s 2.
"""

from __future__ import annotations

import numpy as np
import pytest

from service.config import ManeuverConfig, RLSConfig
from service.core.maneuver import EndReason, ManeuverResult, ManeuverTracker

DT = 0.01
CFG = ManeuverConfig()


def _tracker(cfg: ManeuverConfig = CFG) -> ManeuverTracker:
    return ManeuverTracker("fl", cfg, RLSConfig())


def _crescendo_mu(peak: float, t_ramp: float = 2.0, t_hold: float = 0.0) -> np.ndarray:
    """µ(t): 0.5 s of coasting, ramp to −peak, hold, ramp back, 1 s of coasting."""
    n_ramp = round(t_ramp / DT)
    up = -peak * np.arange(n_ramp + 1) / n_ramp  # ends exactly at −peak
    hold = np.full(round(t_hold / DT), -peak)
    down = up[::-1][1:]
    zeros = np.zeros(round(0.5 / DT))
    return np.concatenate([zeros, up, hold, down, np.zeros(round(1.0 / DT))])


def _times(n: int, t0: float = 100.0) -> np.ndarray:
    return t0 + DT * np.arange(n)


def held_demand(mu_values) -> float:
    """Friction demand of a maneuver's stable points, independent of the tracker: the largest
    |µ| held for three points in a row, the two values before the first point counting as 0."""
    a = np.concatenate([[0.0, 0.0], np.abs(np.asarray(mu_values, dtype=float))])
    if len(a) == 2:
        return 0.0
    return float(np.max(np.minimum(np.minimum(a[2:], a[1:-1]), a[:-2])))


def first_unstable(t: np.ndarray, s: np.ndarray, cfg: ManeuverConfig = CFG) -> int | None:
    """Index (within a maneuver's points t, s) of the first unstable point, or None: |s| beyond
    max_slip, or slip run-away across a 10-point window faster than max_slip_rate_per_s."""
    for j in range(len(s)):
        if s[j] < -cfg.max_slip:
            return j
        if j >= 10 and (s[j - 10] - s[j]) > cfg.max_slip_rate_per_s * (t[j] - t[j - 10]):
            return j
    return None


def _feed(
    tracker: ManeuverTracker, t: np.ndarray, mu: np.ndarray, s: np.ndarray
) -> list[tuple[int, ManeuverResult]]:
    out = []
    for i, (ti, mi, si) in enumerate(zip(t, mu, s, strict=True)):
        r = tracker.update(float(ti), float(mi), float(si))
        if r is not None:
            out.append((i, r))
    return out


# ------------------------------------------------------------------ normal crescendo


@pytest.mark.parametrize("k,delta", [(30.0, 0.0), (22.0, -0.003), (45.0, 0.002)])
def test_crescendo_gives_one_maneuver(k: float, delta: float) -> None:
    mu = _crescendo_mu(0.5)
    s = mu / k + delta
    t = _times(len(mu))
    tracker = _tracker()
    results = _feed(tracker, t, mu, s)

    assert len(results) == 1
    idx, r = results[0]
    assert not tracker.active

    # Independent segmentation: start = first µ ≤ −0.05; the release starts at the first
    # point after the peak with µ > −0.03 and the result comes once end_hold_s have passed.
    i_start = int(np.argmax(mu <= -0.05))
    i_peak = int(np.argmin(mu))
    i_release = i_peak + int(np.argmax(mu[i_peak:] > -0.03))
    assert t[idx] - t[i_release] >= 0.2 - 1e-9
    assert t[idx] - t[i_release] < 0.2 + DT + 1e-9  # ...at the first such sample
    assert r.end_reason is EndReason.RELEASED
    assert r.wheel == "fl"
    assert r.t_start == pytest.approx(t[i_start])
    assert r.t_end == pytest.approx(t[i_release - 1])  # last braking point
    assert r.n_points == i_release - i_start
    assert not r.unstable
    assert first_unstable(t[i_start:i_release], s[i_start:i_release]) is None

    # the single peak sample (0.5) is not held for three points; its neighbours (0.4975) are
    assert r.demand == pytest.approx(held_demand(mu[i_start:i_release]), abs=1e-12)
    assert r.demand == pytest.approx(0.4975, abs=1e-12)

    # The cut fit: points from the start up to and including the first with |µ| ≥ µcut.
    i_cut = int(np.argmax(-mu >= 0.4))
    assert len(r.cut_points) == i_cut - i_start + 1
    mus = np.array([p[0] for p in r.cut_points])
    slips = np.array([p[1] for p in r.cut_points])
    assert np.all(np.abs(mus[:-1]) < 0.4)
    assert abs(mus[-1]) >= 0.4
    assert mus[-1] == mu[i_cut] and slips[-1] == s[i_cut]
    assert mus[0] == mu[i_start]
    np.testing.assert_array_equal(mus, mu[i_start : i_cut + 1])
    np.testing.assert_array_equal(slips, s[i_start : i_cut + 1])
    assert np.all(mus < 0)

    assert r.k_cut is not None
    assert r.k_cut.trusted
    assert r.k_cut.n_points == len(r.cut_points)
    slope, offset = np.polyfit(mus, slips, 1)
    assert 1.0 / slope == pytest.approx(k, rel=1e-9)  # noise-free line
    assert offset == pytest.approx(delta, abs=1e-12)
    assert r.k_cut.k == pytest.approx(k, rel=1e-3)  # RLS prior P₀ = 1e4 adds a tiny bias
    assert r.k_cut.delta == pytest.approx(delta, abs=2e-5)
    assert r.k_cut.mu_span == pytest.approx(-mus.min() - -mus.max())


def test_tracker_is_idle_while_coasting() -> None:
    tracker = _tracker()
    for i in range(200):
        mu = -0.049 if i % 2 else 0.01  # never reaches −start_mu
        assert tracker.update(i * DT, mu, mu / 30) is None
        assert not tracker.active
        assert tracker.demand == 0.0


def test_crescendo_below_mu_cut() -> None:
    mu = _crescendo_mu(0.3)
    s = mu / 30
    results = _feed(_tracker(), _times(len(mu)), mu, s)
    assert len(results) == 1
    r = results[0][1]
    i_start = int(np.argmax(mu <= -0.05))
    i_peak = int(np.argmin(mu))
    i_release = i_peak + int(np.argmax(mu[i_peak:] > -0.03))
    assert r.demand == pytest.approx(held_demand(mu[i_start:i_release]), abs=1e-12)
    assert 0.29 < r.demand < 0.3
    assert r.k_cut is None
    assert r.cut_points == ()
    assert not r.unstable
    assert r.end_reason is EndReason.RELEASED


def test_two_crescendos_give_two_maneuvers() -> None:
    mu = np.concatenate([_crescendo_mu(0.5), _crescendo_mu(0.3)])
    s = mu / 30
    results = _feed(_tracker(), _times(len(mu)), mu, s)
    n1 = len(_crescendo_mu(0.5))
    expected = []
    for seg in (mu[:n1], mu[n1:]):
        i_start = int(np.argmax(seg <= -0.05))
        i_peak = int(np.argmin(seg))
        i_release = i_peak + int(np.argmax(seg[i_peak:] > -0.03))
        expected.append(round(held_demand(seg[i_start:i_release]), 9))
    assert expected == [0.4975, 0.2985]
    assert [round(r.demand, 9) for _, r in results] == expected
    assert results[0][1].k_cut is not None
    assert results[1][1].k_cut is None  # the second fit starts afresh


def test_live_demand_while_braking() -> None:
    mu = _crescendo_mu(0.5)
    tracker = _tracker()
    i_peak = int(np.argmin(mu))
    t = _times(len(mu))
    for i in range(i_peak + 20):
        tracker.update(float(t[i]), float(mu[i]), float(mu[i]) / 30)
    assert tracker.active
    i_start = int(np.argmax(mu <= -0.05))
    assert tracker.demand == pytest.approx(held_demand(mu[i_start : i_peak + 20]), abs=1e-12)
    assert tracker.demand == pytest.approx(0.4975, abs=1e-12)


# ----------------------------------------------------------------------- instability


def test_slip_beyond_max_slip_marks_unstable() -> None:
    # k = 2: s = µ/2 passes −0.15 at µ = −0.3, before µcut = 0.4. The slip rate is only
    # 0.25/s ÷ 2 = 0.125/s, so the slip limit, not the rate limit, trips.
    mu = _crescendo_mu(0.5)
    s = mu / 2
    t = _times(len(mu))
    assert np.max(np.abs(np.diff(s))) / DT < 2.0
    results = _feed(_tracker(), t, mu, s)
    assert len(results) == 1
    r = results[0][1]
    i_unstable = int(np.argmax(s < -0.15))
    i_start = int(np.argmax(mu <= -0.05))
    assert first_unstable(t[i_start:], s[i_start:]) == i_unstable - i_start
    assert r.unstable
    # demand frozen at the last stable point: held over the last three stable points
    assert r.demand == pytest.approx(held_demand(mu[i_start:i_unstable]), abs=1e-12)
    assert r.demand == pytest.approx(-mu[i_unstable - 3], abs=1e-12)
    assert r.demand < 0.3
    assert r.k_cut is None
    assert r.cut_points == ()


def test_locking_after_mu_cut_keeps_the_cut_fit() -> None:
    # Stable line k = 30 beyond µcut, then the wheel locks (slip ramps to −1 at 5/s).
    mu = _crescendo_mu(0.5)
    s = mu / 30
    i_peak = int(np.argmin(mu))
    lock = np.clip(-np.arange(len(mu) - i_peak) * DT * 5.0, -1.0, None)
    s = s.copy()
    s[i_peak:] += lock
    t = _times(len(mu))
    results = _feed(_tracker(), t, mu, s)
    assert len(results) == 1
    r = results[0][1]
    assert r.unstable
    assert r.k_cut is not None
    assert r.k_cut.k == pytest.approx(30.0, rel=1e-3)
    i_start = int(np.argmax(mu <= -0.05))
    j = first_unstable(t[i_start:], s[i_start:])
    assert j is not None
    i_unstable = i_start + j
    assert i_unstable > i_peak + 1  # the peak and the point after it were still stable
    assert r.demand == pytest.approx(held_demand(mu[i_start:i_unstable]), abs=1e-12)
    assert r.demand == pytest.approx(0.4975, abs=1e-12)


def test_fast_slip_jump_marks_unstable() -> None:
    # Slip jumps by −0.05 in one 10 ms step and stays there, while |s| stays well below 0.15.
    # Across the 10-point window (0.1 s) that is 0.5/s > max_slip_rate_per_s = 0.3/s.
    cfg = ManeuverConfig(max_slip_rate_per_s=0.3)
    mu = _crescendo_mu(0.5)
    s = mu / 30
    t = _times(len(mu))
    i_jump = int(np.argmax(-mu >= 0.2))
    s = s.copy()
    s[i_jump:] -= 0.05
    assert np.max(np.abs(s)) < 0.15
    i_start = int(np.argmax(mu <= -0.05))
    assert i_jump - i_start >= 10  # a full window of history before the jump
    assert first_unstable(t[i_start:], s[i_start:], cfg) == i_jump - i_start
    results = _feed(_tracker(cfg), t, mu, s)
    assert len(results) == 1
    r = results[0][1]
    assert r.unstable
    assert r.demand == pytest.approx(held_demand(mu[i_start:i_jump]), abs=1e-12)
    assert r.demand == pytest.approx(-mu[i_jump - 3], abs=1e-12)
    assert r.k_cut is None and r.cut_points == ()


def test_slow_slip_drift_is_stable() -> None:
    # The same −0.05 offset spread over 0.5 s (0.1/s) is no runaway.
    mu = _crescendo_mu(0.5)
    s = mu / 30
    i0 = int(np.argmax(-mu >= 0.2))
    s = s.copy()
    s[i0:] -= np.clip(np.arange(len(mu) - i0) * DT * 0.1, 0.0, 0.05)
    t = _times(len(mu))
    r = _feed(_tracker(), t, mu, s)[0][1]
    assert not r.unstable
    i_start = int(np.argmax(mu <= -0.05))
    i_peak = int(np.argmin(mu))
    i_release = i_peak + int(np.argmax(mu[i_peak:] > -0.03))
    assert first_unstable(t[i_start:i_release], s[i_start:i_release]) is None
    assert r.demand == pytest.approx(held_demand(mu[i_start:i_release]), abs=1e-12)
    assert r.demand == pytest.approx(0.4975, abs=1e-12)


# ------------------------------------------------------------------------- ending


def test_long_hold_times_out() -> None:
    # Ramp to −0.3 in 1 s, then hold for 25 s > max_duration_s = 20 s.
    mu = np.concatenate([-0.3 * np.arange(101) / 100, np.full(2500, -0.3)])
    s = mu / 30
    t = _times(len(mu))
    tracker = _tracker()
    results = _feed(tracker, t, mu, s)
    assert len(results) == 1
    idx, r = results[0]
    assert r.end_reason is EndReason.TIMEOUT
    i_start = int(np.argmax(mu <= -0.05))
    assert t[idx] - t[i_start] > 20.0
    assert t[idx] - t[i_start] <= 20.0 + DT + 1e-9
    assert r.t_start == pytest.approx(t[i_start])
    assert r.t_end == pytest.approx(t[idx])
    assert r.demand == pytest.approx(0.3)
    # braking goes on: a new maneuver starts with the next point (≈ 6 s, no second timeout)
    assert tracker.active
    assert tracker.demand == pytest.approx(0.3)


def test_end_low_speed_and_end_when_idle() -> None:
    tracker = _tracker()
    assert tracker.end(EndReason.LOW_SPEED) is None
    for i in range(50):
        tracker.update(i * DT, -0.2, -0.2 / 30)
    r = tracker.end(EndReason.LOW_SPEED)
    assert r is not None
    assert r.end_reason is EndReason.LOW_SPEED
    assert r.n_points == 50
    assert r.demand == pytest.approx(0.2)
    assert not tracker.active
    assert tracker.end(EndReason.LOW_SPEED) is None


def test_abort_drops_the_maneuver() -> None:
    mu = _crescendo_mu(0.5)
    s = mu / 30
    t = _times(len(mu))
    tracker = _tracker()
    i_peak = int(np.argmin(mu))
    assert _feed(tracker, t[: i_peak + 1], mu[: i_peak + 1], s[: i_peak + 1]) == []
    assert tracker.active
    tracker.abort()
    assert not tracker.active
    assert tracker.demand == 0.0
    # Pure release after the abort: nothing is reported.
    tail = np.zeros(100)
    assert _feed(tracker, t[-1] + DT * (1 + np.arange(100)), tail, tail) == []


def test_abort_then_remaining_ramp_is_a_new_maneuver() -> None:
    mu = _crescendo_mu(0.5)
    s = mu / 30
    t = _times(len(mu))
    tracker = _tracker()
    i_peak = int(np.argmin(mu))
    _feed(tracker, t[: i_peak + 1], mu[: i_peak + 1], s[: i_peak + 1])
    tracker.abort()
    results = _feed(tracker, t[i_peak + 1 :], mu[i_peak + 1 :], s[i_peak + 1 :])
    assert len(results) == 1
    r = results[0][1]
    # the aborted part (start, peak 0.5) is gone
    assert r.t_start == pytest.approx(t[i_peak + 1])
    i_release = i_peak + int(np.argmax(mu[i_peak:] > -0.03))
    # the first two points of the new maneuver count 0: the third is the first held value
    assert r.demand == pytest.approx(held_demand(mu[i_peak + 1 : i_release]), abs=1e-12)
    assert r.demand == pytest.approx(-mu[i_peak + 3], abs=1e-12)
    assert r.demand < -mu[i_peak + 1]


@pytest.mark.parametrize("dip_samples", [5, 15, 19])
def test_short_dip_does_not_end_the_maneuver(dip_samples: int) -> None:
    # A release above −end_mu lasting < end_hold_s (0.2 s = 20 samples at 100 Hz, counted from
    # the first released sample to the sample that would end it) in the middle of the brake.
    mu = _crescendo_mu(0.5).copy()
    i_dip = int(np.argmax(-mu >= 0.25))
    mu[i_dip : i_dip + dip_samples] = 0.0
    s = mu / 30
    t = _times(len(mu))
    results = _feed(_tracker(), t, mu, s)
    assert len(results) == 1
    r = results[0][1]
    i_start = int(np.argmax(mu <= -0.05))
    assert r.t_start == pytest.approx(t[i_start])
    i_peak = int(np.argmin(mu))
    i_release = i_peak + int(np.argmax(mu[i_peak:] > -0.03))
    braking = mu[i_start:i_release]
    braking = braking[braking <= -0.03]  # the dip's points are not part of the maneuver
    assert len(braking) == i_release - i_start - dip_samples
    assert r.demand == pytest.approx(held_demand(braking), abs=1e-12)
    assert r.demand == pytest.approx(0.4975, abs=1e-12)
    assert r.k_cut is not None
    # the dip's points are not part of the maneuver or its fit
    assert r.n_points == i_release - i_start - dip_samples
    assert all(p[0] <= -0.03 for p in r.cut_points)


def test_long_dip_ends_the_maneuver() -> None:
    # The same dip held for 0.3 s > end_hold_s splits the brake into two maneuvers.
    mu = _crescendo_mu(0.5).copy()
    i_dip = int(np.argmax(-mu >= 0.25))
    mu[i_dip : i_dip + 30] = 0.0
    results = _feed(_tracker(), _times(len(mu)), mu, mu / 30)
    assert len(results) == 2
    first = results[0][1]
    i_start = int(np.argmax(mu <= -0.05))
    assert first.demand == pytest.approx(held_demand(mu[i_start:i_dip]), abs=1e-12)
    assert first.demand == pytest.approx(-mu[i_dip - 3], abs=1e-12)
    assert first.k_cut is None
    i_start2 = i_dip + 30
    i_peak = int(np.argmin(mu))
    i_release = i_peak + int(np.argmax(mu[i_peak:] > -0.03))
    assert results[1][1].demand == pytest.approx(held_demand(mu[i_start2:i_release]), abs=1e-12)
    assert results[1][1].demand == pytest.approx(0.4975, abs=1e-12)


def test_end_hold_zero_ends_at_first_release() -> None:
    cfg = ManeuverConfig(end_hold_s=0.0)
    mu = _crescendo_mu(0.5)
    t = _times(len(mu))
    results = _feed(_tracker(cfg), t, mu, mu / 30)
    assert len(results) == 1
    i_peak = int(np.argmin(mu))
    i_release = i_peak + int(np.argmax(mu[i_peak:] > -0.03))
    assert results[0][0] == i_release
