"""Frame fuzzing of the decode → estimate → encode path (``FrameProcessor.process``/``tick``),
the CI version: hypothesis examples around the braking maneuvers of a valid drive, for the
default configuration, the four-wheel one (``VehicleSpeed`` with CRC, counter and qualifier)
and the Toyota RAV4 mapping (when ``../shared/data/comma2k19-rav4`` exists).

The invariants and the frame generator live in ``benchmarks/fuzz_frames.py`` (the long run,
``.venv/bin/python benchmarks/fuzz_frames.py --frames 1000000``), so that both check exactly
the same things; see its docstring for the list. The regression tests at the end pin the defects the
fuzzing found (see ``docs/reliability.md``).
"""

from __future__ import annotations

import functools
import math
import sys
from typing import Any

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import REPO
from measured import time_limit
from service.can.decoder import MAX_TIMESTAMP_S
from service.core.classifier import FrictionClass
from service.core.qualifier import Qualifier
from service.io.config_file import load_config
from service.startup import build_pipeline

sys.path.insert(0, str(REPO / "benchmarks"))

from fuzz_frames import CONFIGS as CONFIG_PATHS
from fuzz_frames import (
    ROAD_FRICTION,
    SPECIAL_TIMES,
    Oracle,
    Target,
    Violation,
    available_configs,
    build_processor,
    fuzz,
    pipeline,
    targets,
    valid_stream,
)

CONFIGS = available_configs()
FAST = settings(max_examples=100, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@functools.cache
def windows(name: str) -> tuple[tuple[int, int], ...]:
    """Index ranges of the valid drive around each maneuver (0.6 s before its start for the
    40-tap filter to warm up, 0.5 s after its end), so that short examples finish maneuvers."""
    proc = build_processor(name)
    spans: list[tuple[float, float]] = []
    proc.estimator.on_maneuver.add(lambda r: spans.append((r.result.t_start, r.result.t_end)))
    stream = valid_stream(name)
    for msg in stream:
        proc.process(msg)
    out = set()
    for t0, t1 in spans:
        lo = next(i for i, m in enumerate(stream) if m.timestamp >= t0 - 0.6)
        hi = next((i for i, m in enumerate(stream) if m.timestamp > t1 + 0.5), len(stream))
        out.add((lo, hi))
    return tuple(sorted(out))


@functools.cache
def target_map(name: str) -> dict[tuple[int, bool], Target]:
    return {(t.frame_id, t.extended): t for t in targets(build_processor(name))}


# -- strategies ---------------------------------------------------------------------------------

times = st.one_of(
    st.just(("same",)),
    st.just(("last",)),  # the previous input's timestamp: duplicates, bursts
    st.tuples(st.just("delta"), st.sampled_from(
        (-1e6, -30.0, -2.0, -0.3, -0.15, -0.05, -0.005, -1e-4, 1e-4, 0.05, 0.2, 5.0, 11.0,
         100.0, 1e6))),
    st.tuples(st.just("delta"), st.floats(-1e3, 1e3)),
    st.tuples(st.just("abs"), st.sampled_from(SPECIAL_TIMES)),
    st.tuples(st.just("abs"), st.floats(allow_nan=True, allow_infinity=True)),
)

payloads = st.one_of(
    st.binary(min_size=0, max_size=8),
    st.sampled_from((12, 16, 20, 24, 32, 48, 64)).flatmap(
        lambda n: st.binary(min_size=n, max_size=n)),
)

garbage = st.tuples(
    st.just("garbage"),
    st.one_of(st.sampled_from((0xB0, 0xC0, 0xD0, 0xAA, 0xB4, 0x3E0, 0x7FF, 0)),
              st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF)),
    st.booleans(),   # extended
    payloads,
    st.booleans(),   # remote
    times,
)
error_frames = st.tuples(
    st.just("error"),
    st.one_of(st.integers(0, 0x1FFFFFFF), st.sampled_from((0, 0x4, 0x40, 0x100, 0x44, 0x104))),
    st.binary(min_size=0, max_size=8),
    times,
)
damage = st.tuples(
    st.just("damage"),
    st.sampled_from(("sna", "fault", "zero", "beyond", "random", "payload", "bitflip",
                     "short", "long")),
    st.integers(0, 1000),   # which signal / byte / bit
    st.booleans(),          # recompute the checksum (to get past it on purpose)
    st.sampled_from((None, 0, 1, 1, 2, 5)),  # counter step (None: leave it)
    st.booleans(),          # remote
    times,
)
ticks = st.tuples(st.just("tick"), times)
rebases = st.tuples(st.just("rebase"), st.sampled_from((-3600.0, -100.0, -1.0, -0.15, -0.01,
                                                         0.0, 0.3, 20.0, 1e5)))
bursts = st.tuples(st.just("burst"), st.integers(2, 40))
actions = st.one_of(garbage, error_frames, damage, ticks, rebases, bursts)


def _time(spec: tuple[Any, ...], base: float, last: float) -> float:
    if spec[0] == "same":
        return base
    if spec[0] == "last":
        return last
    if spec[0] == "delta":
        return float(base + spec[1])
    return float(spec[1])


def _damaged(tgt: Target | None, valid: can.Message, action: tuple[Any, ...], t: float,
             counters: dict[tuple[int, bool], int]) -> can.Message:
    _, op, which, fix, step, remote, _ = action
    data = bytearray(valid.data)
    if tgt is not None and op in ("sna", "fault", "zero", "beyond", "random"):
        raw = tgt.message.decode(bytes(data), decode_choices=False, scaling=False)
        name = tgt.value_signals[which % len(tgt.value_signals)]
        sig = tgt.message.get_signal_by_name(name)
        top = (1 << sig.length) - 1
        hi = round((sig.maximum - sig.offset) / sig.scale) if sig.maximum is not None else top
        raw[name] = {"sna": top, "fault": top - 1, "zero": 0, "beyond": min(top, hi + 1),
                     "random": which % (top + 1)}[op]
        if tgt.counter_signal is not None and step is not None:
            key = (tgt.frame_id, tgt.extended)
            raw[tgt.counter_signal] = (counters.get(key, raw[tgt.counter_signal]) + step) % 15
            counters[key] = raw[tgt.counter_signal]
        data = bytearray(tgt.message.encode(raw, scaling=False, strict=False))
    elif op == "payload":
        data = bytearray((which * 2654435761 >> (8 * i)) & 0xFF for i in range(len(data)))
    elif op == "bitflip":
        data[which % len(data)] ^= 1 << (which % 8)
    elif op == "short":
        data = data[: which % len(data)]
    elif op == "long":
        data = data + bytes(64 - len(data))
    if fix and tgt is not None and tgt.fix is not None and len(data) >= tgt.length:
        tgt.fix(data)
    return can.Message(timestamp=t, arbitration_id=valid.arbitration_id,
                       is_extended_id=valid.is_extended_id, data=bytes(data),
                       is_fd=len(data) > 8, is_remote_frame=remote, check=False)


def run_with_insertions(name: str, window: tuple[int, int], inserts: list[tuple[int, Any]],
                        daemon_lag: list[float] | None = None) -> Oracle:
    """Feed the valid frames of ``window``, the actions of ``inserts`` before the frame at
    their position; check every call. ``daemon_lag``: after each frame, ``tick(t + lag)`` as
    the daemon's loop does with its own clock (lags cycled)."""
    proc = build_processor(name)
    oracle = Oracle(proc)
    stream = valid_stream(name)
    tmap = target_map(name)
    lo, hi = window
    at: dict[int, list[Any]] = {}
    for pos, action in inserts:
        at.setdefault(lo + pos % max(1, hi - lo), []).append(action)
    offset = 0.0
    last = stream[lo].timestamp
    counters: dict[tuple[int, bool], int] = {}
    k = 0

    def feed(msg: can.Message, where: str, check_content: bool = True) -> None:
        nonlocal last, k
        oracle.frames(proc.process(msg), where)
        if math.isfinite(msg.timestamp):
            if check_content:
                oracle.content_at(msg.timestamp)
            last = msg.timestamp
        if daemon_lag:
            now = msg.timestamp + daemon_lag[k % len(daemon_lag)]
            k += 1
            oracle.frames(proc.tick(now), f"{where} then tick({now!r})")

    with time_limit(5.0, Violation):
        for i in range(lo, hi):
            m = stream[i]
            valid = can.Message(timestamp=m.timestamp + offset, arbitration_id=m.arbitration_id,
                                is_extended_id=m.is_extended_id, data=m.data)
            for action in at.get(i, ()):
                where = f"before frame {i}: {action!r}"
                kind = action[0]
                if kind == "garbage":
                    _, fid, ext, data, remote, tspec = action
                    if not ext:
                        fid &= 0x7FF
                    feed(can.Message(timestamp=_time(tspec, valid.timestamp, last),
                                     arbitration_id=fid, is_extended_id=ext, data=data,
                                     is_fd=len(data) > 8, is_remote_frame=remote, check=False),
                         where)
                elif kind == "error":
                    _, cid, data, tspec = action
                    feed(can.Message(timestamp=_time(tspec, valid.timestamp, last),
                                     arbitration_id=cid, is_error_frame=True, data=data,
                                     check=False), where)
                elif kind == "damage":
                    t = _time(action[-1], valid.timestamp, last)
                    tgt = tmap.get((valid.arbitration_id, valid.is_extended_id))
                    feed(_damaged(tgt, valid, action, t, counters), where)
                elif kind == "tick":
                    oracle.frames(proc.tick(_time(action[1], valid.timestamp, last)), where)
                elif kind == "rebase":
                    offset += action[1]
                    valid.timestamp += action[1]
                elif kind == "burst":
                    for _ in range(action[1]):
                        feed(can.Message(timestamp=valid.timestamp,
                                         arbitration_id=valid.arbitration_id,
                                         is_extended_id=valid.is_extended_id, data=valid.data),
                             where)
            # content at every damaged input and every 4th valid one (and at every published
            # frame, by the oracle)
            feed(valid, f"valid frame {i}", check_content=bool(at.get(i)) or i % 4 == 0)
    return oracle


def _window(name: str) -> st.SearchStrategy[tuple[int, int]]:
    return st.sampled_from(windows(name))


# -- properties -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CONFIGS)
@FAST
@given(data=st.data())
def test_garbage_interleaved_with_a_braking_drive(name: str, data: st.DataObject) -> None:
    """Up to 40 insertions of garbage, damaged copies, error frames, ticks, time re-bases and
    bursts of identical timestamps around one braking maneuver of the valid drive."""
    window = data.draw(_window(name), label="window")
    inserts = data.draw(st.lists(st.tuples(st.integers(0, 5000), actions), max_size=40),
                        label="inserts")
    run_with_insertions(name, window, inserts)


@pytest.mark.parametrize("name", CONFIGS)
@FAST
@given(data=st.data())
def test_daemon_clock_ahead_of_frame_timestamps(name: str, data: st.DataObject) -> None:
    """As in the daemon: ``tick(clock())`` after every frame, the clock up to 60 ms ahead of the
    frame timestamps (frames are stamped at reception, processed later), with sparse damage."""
    window = data.draw(_window(name), label="window")
    lags = data.draw(st.lists(st.floats(0.0, 0.06), min_size=1, max_size=8), label="lags")
    inserts = data.draw(st.lists(st.tuples(st.integers(0, 5000),
                                           st.one_of(error_frames, damage, garbage)),
                                 max_size=15), label="inserts")
    run_with_insertions(name, window, inserts, daemon_lag=lags)


@pytest.mark.parametrize("name", CONFIGS)
@FAST
@given(data=st.data())
def test_random_frames_and_ticks_alone(name: str, data: st.DataObject) -> None:
    """Nothing but random frames (random wheel-speed payloads do reach the estimator) and
    random clock values."""
    proc = build_processor(name)
    oracle = Oracle(proc)
    t = data.draw(st.sampled_from((0.0, 1000.0, 1.7e9, -50.0)), label="t0")
    steps = data.draw(st.lists(st.one_of(garbage, error_frames, ticks), min_size=1,
                               max_size=150), label="steps")
    last = t
    with time_limit(5.0, Violation):
        for action in steps:
            t += 0.01
            kind = action[0]
            if kind == "tick":
                oracle.frames(proc.tick(_time(action[1], t, last)), repr(action))
                continue
            if kind == "garbage":
                _, fid, ext, payload, remote, tspec = action
                msg = can.Message(timestamp=_time(tspec, t, last),
                                  arbitration_id=fid if ext else fid & 0x7FF,
                                  is_extended_id=ext, data=payload, is_fd=len(payload) > 8,
                                  is_remote_frame=remote, check=False)
            else:
                _, cid, payload, tspec = action
                msg = can.Message(timestamp=_time(tspec, t, last), arbitration_id=cid,
                                  is_error_frame=True, data=payload, check=False)
            oracle.frames(proc.process(msg), repr(action))
            if math.isfinite(msg.timestamp):
                oracle.content_at(msg.timestamp)
                last = msg.timestamp


# -- the harness itself -----------------------------------------------------------------------


@pytest.mark.parametrize("name", CONFIGS)
def test_fresh_processors_publish_what_build_pipeline_publishes(name: str) -> None:
    """The examples' processors are assembled from build_pipeline's parts: same output."""
    path = CONFIG_PATHS[name]
    reference = build_pipeline(load_config(path), path, use_state=False).processor
    assert pipeline(name)[1].mapping.messages.keys() == reference.mapped_ids
    fresh = build_processor(name)
    hi = windows(name)[0][1]
    for msg in valid_stream(name)[: hi + 200]:
        a, b = reference.process(msg), fresh.process(msg)
        assert [bytes(f.data) for f in a] == [bytes(f.data) for f in b]
        assert [f.timestamp for f in a] == [f.timestamp for f in b]
    assert reference.stats.frames > 0 and reference.stats == fresh.stats


@pytest.mark.parametrize("name", CONFIGS)
def test_examples_reach_finished_maneuvers(name: str) -> None:
    """Each window alone finishes a maneuver; with damage that does not restart the filters
    (unmapped garbage every 10 frames, short and remote frames of mapped IDs, error-warning
    frames) it is still classified and published."""
    for window in windows(name):
        oracle = run_with_insertions(name, window, [])
        assert oracle.proc.estimator.verdict().friction_class is not FrictionClass.NOT_AVAILABLE \
            or name == "rav4"  # the RAV4's light brakes stay not available
    lo, hi = windows(name)[0]
    n = hi - lo
    sparse: list[tuple[int, Any]] = [
        *((p, ("garbage", 0x123, False, b"\x01", False, ("same",))) for p in range(0, n, 10)),
        *((p, ("damage", "short", p, False, None, False, ("same",))) for p in range(3, n, 30)),
        *((p, ("damage", "zero", p, False, None, True, ("same",))) for p in range(7, n, 45)),
        *((p, ("error", 0x4, b"\x00\x04", ("same",))) for p in range(5, n, 50)),  # warning
    ]
    oracle = run_with_insertions(name, (lo, hi), sparse)
    assert oracle.published > 10
    if name != "rav4":
        assert set(oracle.by_class) & {"HIGH", "REDUCED"}, oracle.by_class


def test_long_run_finds_nothing_in_a_short_seeded_run() -> None:
    """The long-run generator itself, briefly (the CI smoke test of the benchmark)."""
    for name in CONFIGS:
        res = fuzz(name, 20_000, seed=5)
        assert res.violation is None, res.violation
        assert res.published > 100 and res.frames == 20_000


def test_the_oracle_catches_a_broken_frame() -> None:
    """The checks bite: a wrong CRC, a skipped counter, NO_DATA with a class."""
    proc = build_processor("default")
    oracle = Oracle(proc)
    good = proc.tick(1000.0)
    oracle.frames(good, "first")
    bad = bytearray(good[0].data)
    bad[3] ^= 1
    for data in (bytes(bad), bytes(good[0].data)):  # bad CRC; then a repeated counter
        with pytest.raises(Violation):
            oracle.frame(can.Message(timestamp=1000.1, arbitration_id=0x3E0,
                                     is_extended_id=False, data=data), "forged", False)
    sig = ROAD_FRICTION.decode(good[0].data, decode_choices=False, scaling=False)
    assert sig["FrictionQualifier"] == Qualifier.NO_DATA and sig["FrictionClass"] == 0


# -- regressions of the defects found -----------------------------------------------------------


def _wheels(t: float, kmh: float = 72.0) -> can.Message:
    raw = round(kmh / 0.01)
    return can.Message(timestamp=t, arbitration_id=0xB0, is_extended_id=False,
                       data=raw.to_bytes(2, "little") * 4)


@pytest.mark.parametrize("t", [1e18, -1e18, 1e300, 2.0**63, MAX_TIMESTAMP_S * 1.0001])
def test_huge_timestamps_neither_hang_nor_burst(t: float) -> None:
    """Found by the long run: a frame stamped 1e18 published 640 frames at once (the grid
    t0 + n·0.1 s cannot advance where a float's step is 128 s) and 1e300 never returned.
    Such a timestamp is now a bad timestamp, like NaN: no frame, no time base."""
    proc = build_processor("default")
    oracle = Oracle(proc)
    with time_limit(5.0, Violation):
        for msg in (_wheels(t), _wheels(t), can.Message(timestamp=t, arbitration_id=0x123),
                    can.Message(timestamp=t, is_error_frame=True)):
            oracle.frames(proc.process(msg), repr(msg))
        oracle.frames(proc.tick(t), "tick")
    assert oracle.published == 0 and proc.next_due is None
    assert proc.decoder.stats.dropped == {"bad_timestamp": 3}
    oracle.frames(proc.process(_wheels(1000.0)), "then a sane frame")
    assert oracle.published == 1 and proc.next_due == pytest.approx(1000.1)


def test_spontaneous_frame_never_goes_back_in_time() -> None:
    """Found by fuzzing: an error frame (or a maneuver's last frame) up to two cycles older than
    the last cyclic frame published a spontaneous frame stamped before it. In the daemon this
    is the normal case: its clock ticks ahead of the frames' reception timestamps."""
    proc = build_processor("default")
    oracle = Oracle(proc)
    for i in range(31):
        oracle.frames(proc.process(_wheels(1000.0 + 0.01 * i)), f"frame {i}")
    oracle.frames(proc.tick(1000.42), "daemon tick: its clock is ahead of the frames")
    last = proc.stats.frames
    late = can.Message(timestamp=1000.31, is_error_frame=True, arbitration_id=0x40)  # bus-off
    out = proc.process(late)
    oracle.frames(out, "late error frame")
    assert len(out) == 1 and proc.stats.frames == last + 1
    assert out[0].timestamp == pytest.approx(1000.4)  # the last cyclic frame's time, not 1000.31
    assert ROAD_FRICTION.decode(out[0].data)["FrictionQualifier"] == "FAULTY"


@pytest.mark.parametrize("t", [math.inf, -math.inf, math.nan, 1e300])
def test_error_frame_with_a_bad_timestamp_neither_starts_nor_ends_a_fault(t: float) -> None:
    """Before: an error frame stamped +inf made the output FAULTY for ever; one stamped NaN
    ended a running FAULTY period at once. Now it is counted (``error_frames``, ``dropped``
    ``bad_timestamp``) and changes nothing."""
    proc = build_processor("default")
    for i in range(10):
        proc.process(_wheels(1000.0 + 0.01 * i))
    proc.process(can.Message(timestamp=t, is_error_frame=True, arbitration_id=0x40))
    assert proc.qualifier(1000.1) is Qualifier.OK
    assert proc.qualifier(1010.0) is not Qualifier.FAULTY
    proc.process(can.Message(timestamp=1000.1, is_error_frame=True, arbitration_id=0x40))
    proc.process(can.Message(timestamp=t, is_error_frame=True, arbitration_id=0x100))
    assert proc.qualifier(1000.5) is Qualifier.FAULTY  # still the bus-off of 1000.1
    assert proc.decoder.stats.error_frames == 3
    assert proc.decoder.stats.dropped == {"bad_timestamp": 2}


def test_fault_from_an_older_time_base_holds_at_most_fault_hold() -> None:
    """Before: a bus-off at t = 2000 followed by a log starting at t = 1000 (two files replayed
    in order) kept FAULTY for the 1000 s until 2001 of the new time base."""
    proc = build_processor("default")
    for i in range(10):
        proc.process(_wheels(2000.0 + 0.01 * i))
    proc.process(can.Message(timestamp=2000.1, is_error_frame=True, arbitration_id=0x40))
    assert proc.qualifier(2000.2) is Qualifier.FAULTY
    published = []
    for i in range(300):  # three seconds of the next log
        published += proc.process(_wheels(1000.0 + 0.01 * i))
    quals = [ROAD_FRICTION.decode(f.data)["FrictionQualifier"] for f in published]
    assert quals[0] == "FAULTY"  # the held fault is not forgotten at once ...
    assert quals[-5:] == ["OK"] * 5  # ... but ends within fault_hold_s (1 s)
    assert sum(q == "FAULTY" for q in quals) <= 11


def test_what_happens_when_time_goes_backwards() -> None:
    """Documented behaviour (docs/reliability.md): a step back of at most two output cycles
    keeps the output grid (the inputs start a new time base, the filters restart); a longer
    one publishes one frame at the new time and starts a new grid; published timestamps
    never go back except at that re-sync frame."""
    proc = build_processor("default")
    oracle = Oracle(proc)
    for i in range(100):
        oracle.frames(proc.process(_wheels(1000.0 + 0.01 * i)), f"frame {i}")
    n, resyncs = proc.stats.frames, proc.stats.resyncs
    oracle.frames(proc.process(_wheels(1000.0 + 0.99 - 0.15)), "0.15 s back")
    assert proc.stats.frames == n and proc.stats.resyncs == resyncs
    assert proc.decoder.stats.timestamp_backwards == 1
    assert proc.estimator.restarts.get("backwards") == 1
    out = proc.process(_wheels(900.0))
    oracle.frames(out, "100 s back")
    assert len(out) == 1 and out[0].timestamp == 900.0 and proc.stats.resyncs == resyncs + 1
    assert oracle.backwards_published == 1 and oracle.time_bases == 2
