"""``FrameProcessor`` on its own (``service/processor.py``): the output grid, unmapped frames,
a fault reported by the adapter and its hold, and handing over to a new processor.

The frame path as a whole (daemon = replay, fuzzing) is tested in
``tests/test_replay_equals_daemon.py`` and ``tests/test_fuzz_frames.py``.
"""

from __future__ import annotations

import itertools
import math

import can
import pytest

from conftest import REPO, rf_counter, rf_qualifier
from service.core.qualifier import Qualifier
from service.io.config_file import load_config
from service.processor import FrameProcessor
from service.sim.drive import SimulationConfig, Simulator
from service.sim.scenario import build_program
from service.startup import build_pipeline

CONFIG = REPO / "config.yaml"
CYCLE_S = 0.1  # RoadFriction's GenMsgCycleTime
HOLD_S = 1.0   # can.fault_hold_s (default)


def _processor() -> FrameProcessor:
    return build_pipeline(load_config(CONFIG), CONFIG, use_state=False).processor


@pytest.fixture(scope="module")
def drive() -> list[can.Message]:
    frames: list[can.Message] = []
    Simulator(build_program("thesis", 1, 5), 5, SimulationConfig()).run(frames.append)
    return frames



def _feed(proc: FrameProcessor, frames: list[can.Message], until: float) -> list[can.Message]:
    return [out for m in frames if m.timestamp <= until for out in proc.process(m)]


def test_frames_go_out_on_a_grid_from_the_first_frame(drive: list[can.Message]) -> None:
    proc = _processor()
    out = _feed(proc, drive, drive[0].timestamp + 5.0)
    cyclic = [f.timestamp for f in out]
    assert cyclic[0] == drive[0].timestamp
    # t0 + n·cycle (to the float resolution of an epoch timestamp, ~2e-7 s)
    steps = [(t - cyclic[0]) / CYCLE_S for t in cyclic]
    assert all(abs(n - round(n)) < 1e-4 for n in steps)
    assert [round(n) for n in steps] == list(range(len(steps)))  # none missing, none extra
    assert len(out) == pytest.approx(5.0 / CYCLE_S, abs=2)


def test_an_unmapped_frame_is_counted_and_changes_nothing(drive: list[can.Message]) -> None:
    proc = _processor()
    _feed(proc, drive, drive[0].timestamp + 2.0)
    before = (proc.decoder.stats.ignored, proc.decoder.stats.accepted)
    t = max(m.timestamp for m in drive if m.timestamp <= drive[0].timestamp + 2.0)  # none due
    assert not proc.process(can.Message(timestamp=t, arbitration_id=0x7FF, data=bytes(8)))
    assert proc.decoder.stats.ignored == before[0] + 1
    assert proc.decoder.stats.accepted == before[1]


def test_an_external_fault_is_faulty_while_on_and_held_after_it_ends(
    drive: list[can.Message]
) -> None:
    proc = _processor()
    t0 = drive[0].timestamp
    _feed(proc, drive, t0 + 3.0)
    assert proc.qualifier(t0 + 3.0) is Qualifier.OK
    proc.set_external_fault(True, t0 + 3.0)
    assert proc.external_fault and proc.qualifier(t0 + 3.0) is Qualifier.FAULTY
    proc.set_external_fault(False, t0 + 4.0)
    assert not proc.external_fault
    assert proc.qualifier(t0 + 4.0 + HOLD_S - 0.01) is Qualifier.FAULTY
    rest = [m for m in drive if t0 + 3.0 < m.timestamp <= t0 + 7.0]
    out = [f for m in rest for f in proc.process(m)]
    faulty = [f.timestamp for f in out if rf_qualifier(f) is Qualifier.FAULTY]
    assert faulty and max(faulty) < t0 + 4.0 + HOLD_S
    assert rf_qualifier(out[-1]) is Qualifier.OK


def test_a_fault_ending_never_shortens_a_longer_hold() -> None:
    proc = _processor()
    proc.set_external_fault(True, 100.0)
    proc.set_external_fault(False, 100.0)
    proc.set_external_fault(True, 100.5)
    proc.set_external_fault(False, 100.5)  # held to 101.5
    assert proc.health(101.4).bus_fault and not proc.health(101.6).bus_fault
    proc.set_external_fault(False, 200.0)  # no fault on: nothing starts
    assert not proc.health(200.5).bus_fault
    proc.set_external_fault(True, 300.0)
    proc.set_external_fault(False, math.nan)  # no usable time: the fault ends, no hold
    assert not proc.health(300.0).bus_fault


def test_continue_from_hands_over_counter_grid_and_fault(drive: list[can.Message]) -> None:
    old = _processor()
    t0 = drive[0].timestamp
    first = _feed(old, drive, t0 + 2.0)
    old.set_external_fault(True, t0 + 2.0)
    new = _processor()
    new.continue_from(old)
    assert new.external_fault
    new.set_external_fault(False, t0 + 2.0)
    later = [f for m in drive if t0 + 2.0 < m.timestamp <= t0 + 4.0 for f in new.process(m)]
    frames = first + later
    counters = [rf_counter(f) for f in frames]
    assert {(b - a) % 15 for a, b in itertools.pairwise(counters)} == {1}
    gaps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(frames)]
    assert all(abs(g - CYCLE_S) < 1e-5 for g in gaps)  # one grid across the hand-over
