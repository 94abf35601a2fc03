"""A reload (SIGHUP) is invisible to a receiver of the daemon's frame.

The daemon builds a whole new pipeline on SIGHUP (``service.daemon.loop.Daemon._swap``). Before
the listener mechanism (``service.core.listeners``) and ``FrameProcessor.continue_from``, the
new pipeline started with its own encoder (the alive counter jumped back to 0, which an E2E
receiver counts as lost frames), its own output grid, and without the callbacks the daemon
and a live view had set on the old one (the calibration was no longer saved after a brake).

Here the same drive is fed to a daemon that reloads an unchanged configuration between two
brakes and to a processor that never reloads: the frames it publishes must be the same, byte
for byte (counter, CRC, timestamps: one grid), and every listener must keep firing. The same
on vcan with a real SIGHUP is in ``tests/test_vcan_daemon.py``.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import can
import pytest

from conftest import REPO, daemon_config_file, rf_counter
from service.can.encoder import FrameContent
from service.config import Config
from service.core.estimator import VehicleRecord
from service.daemon.loop import Daemon
from service.daemon.notify import Notifier
from service.io.config_file import load_config
from service.processor import FrameProcessor
from service.sim.drive import SimulationConfig, Simulator
from service.sim.scenario import build_program
from service.startup import build_pipeline

CONFIG = REPO / "config.yaml"


@pytest.fixture(scope="module")
def drive() -> list[can.Message]:
    frames: list[can.Message] = []
    Simulator(build_program("thesis", 4, 11), 11, SimulationConfig()).run(frames.append)
    return frames


def _key(m: can.Message) -> tuple[int, bytes, float]:
    return m.arbitration_id, bytes(m.data), round(m.timestamp, 9)


def _reference(config: Config, frames: list[can.Message]
               ) -> tuple[list[can.Message], list[VehicleRecord], FrameProcessor]:
    proc = build_pipeline(config, CONFIG, use_state=False).processor
    records: list[VehicleRecord] = []
    proc.estimator.on_vehicle.add(records.append)
    return [f for m in frames for f in proc.process(m)], records, proc


def _quiet_moment(records: list[VehicleRecord]) -> float:
    """A moment between the first and the second brake, away from both."""
    first, second = records[0].estimate, records[1].estimate
    assert second.t_start - first.t_end > 2.0, "the drive needs a gap between brakes"
    return first.t_end + 0.5 * (second.t_start - first.t_end)



def test_a_reload_between_brakes_publishes_what_no_reload_publishes(
    tmp_path: Path, drive: list[can.Message]
) -> None:
    path = daemon_config_file(tmp_path)
    config = load_config(path)
    expected, expected_records, reference = _reference(config, drive)
    assert len(expected_records) >= 3
    swap_at = _quiet_moment(expected_records)

    daemon = Daemon(path, notifier=Notifier({}))
    sent: list[can.Message] = []
    daemon.on_publish.add(sent.append)
    records: list[VehicleRecord] = []
    contents: list[FrameContent] = []
    daemon.pipeline.processor.estimator.on_vehicle.add(records.append)
    daemon.pipeline.processor.on_publish.add(lambda frame, content: contents.append(content))
    old = daemon.pipeline
    try:
        swapped = False
        for msg in drive:
            if not swapped and msg.timestamp >= swap_at:
                daemon._state_dirty = False
                daemon._swap(*daemon._build_for_reload())
                swapped = True
                assert daemon.pipeline is not old
                assert not old.processor.on_publish and not old.processor.estimator.on_vehicle
            daemon._guarded(daemon.pipeline.processor.process, msg)
        assert swapped and daemon.stats.reloads == 1 and daemon.stats.internal_errors == 0
    finally:
        daemon.bus.close()

    assert [_key(f) for f in sent] == [_key(f) for f in expected]
    after = [f for f in sent if f.timestamp >= swap_at]
    assert len(after) > 50 and len(sent) - len(after) > 50
    steps = {(rf_counter(b) - rf_counter(a)) % 15 for a, b in itertools.pairwise(sent)}
    assert steps == {1}  # no jump at the swap
    # the listeners added before the reload keep firing after it: the test's, and the daemon's
    # own (a calibrating brake after the swap marks the calibration to be saved)
    assert len(contents) == len(sent)
    # (the filters restart at the swap: a brake's end may move by a sample)
    assert [r.estimate.friction_class for r in records] == [
        r.estimate.friction_class for r in expected_records]
    assert [r.estimate.t_end for r in records] == pytest.approx(
        [r.estimate.t_end for r in expected_records], abs=0.011)
    assert any(r.estimate.t_end > swap_at for r in records)
    assert daemon._on_vehicle in list(daemon.pipeline.processor.estimator.on_vehicle)
    assert daemon._state_dirty == any(r.calibration_admitted for r in records
                                      if r.estimate.t_end > swap_at)
    # and the counts go on: the status line reports the whole drive, not what followed the swap
    now = daemon.pipeline.processor
    assert now.decoder.stats.accepted == reference.decoder.stats.accepted
    assert now.stats.by_qualifier == reference.stats.by_qualifier


def test_a_reload_with_a_new_cycle_time_starts_the_grid_at_the_last_frame(
    tmp_path: Path, drive: list[can.Message]
) -> None:
    path = daemon_config_file(tmp_path)
    _, expected_records, _ = _reference(load_config(path), drive)
    swap_at = _quiet_moment(expected_records)
    daemon = Daemon(path, notifier=Notifier({}))
    sent: list[can.Message] = []
    daemon.on_publish.add(sent.append)
    try:
        for msg in drive:
            if msg.timestamp >= swap_at and daemon.stats.reloads == 0:
                last = sent[-1].timestamp
                daemon_config_file(tmp_path, cycle_s=0.05)
                daemon._swap(*daemon._build_for_reload())
            daemon._guarded(daemon.pipeline.processor.process, msg)
    finally:
        daemon.bus.close()
    after = [f.timestamp for f in sent if f.timestamp > last]
    assert after and after[0] == pytest.approx(last + 0.05, abs=1e-9)
    gaps = [b - a for a, b in itertools.pairwise(after)]
    assert all(g == pytest.approx(0.05, abs=1e-6) for g in gaps)
    steps = {(rf_counter(b) - rf_counter(a)) % 15 for a, b in itertools.pairwise(sent)}
    assert steps == {1}
