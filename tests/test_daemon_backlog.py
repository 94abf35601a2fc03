"""The daemon's loop behind its input: a backlog must publish what replay publishes.

A daemon on a slow machine (the TCG test VM, a loaded gateway) or after a stall finds many
frames queued at once. Its clock then runs ahead of their timestamps; cyclic frames served by
that clock before the queue is drained would restart the output grid and sample the estimator
at the wrong moments, so the live frames would differ from a replay of the same input (one
maneuver record fewer, seen on vcan). Here the whole drive is queued before the loop starts and
its clock reads past the drive's end: the frames it publishes up to the last input must equal
:class:`service.processor.FrameProcessor` over the same frames, byte for byte.
"""

from __future__ import annotations

import itertools
import os
from collections import deque
from pathlib import Path
from typing import Any

import can

from conftest import REPO
from service.config import BusConfig, Config
from service.daemon.loop import MAX_BATCH, Daemon
from service.daemon.notify import Notifier
from service.io.config_file import load_config
from service.sim.drive import SimulationConfig, Simulator
from service.sim.scenario import build_program
from service.startup import build_pipeline

CONFIG = REPO / "config.yaml"
_channels = itertools.count()


class QueuedBus(can.BusABC):
    """Every frame of a drive already in the receive queue; sends are recorded."""

    def __init__(self, frames: list[can.Message], **kwargs: Any) -> None:
        self.queue = deque(frames)
        self.sent: list[can.Message] = []
        super().__init__(channel="queued")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.popleft() if self.queue else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)


def _config(tmp: Path) -> Config:
    base = load_config(CONFIG)
    return base.model_copy(update={
        "can": base.can.model_copy(update={"bus": BusConfig(
            interface="virtual", channel=f"rf-backlog-{os.getpid()}-{next(_channels)}")}),
        "files": base.files.model_copy(update={"state_file": str(tmp / "state.json"),
                                               "tap_cache_dir": str(tmp / "cache")}),
    })


def _drive() -> list[can.Message]:
    frames: list[can.Message] = []
    Simulator(build_program("thesis", 3, 7), 7, SimulationConfig()).run(frames.append)
    return frames


def _key(m: can.Message) -> tuple[int, bytes, float]:
    return m.arbitration_id, bytes(m.data), round(m.timestamp, 9)


def test_a_drive_found_queued_publishes_what_replay_publishes(tmp_path: Path) -> None:
    frames = _drive()
    assert len(frames) > 3 * MAX_BATCH  # several passes of the loop, each cut by the batch
    end = frames[-1].timestamp
    config = _config(tmp_path)

    reference = build_pipeline(config, CONFIG, use_state=False).processor
    replayed = [f for m in frames for f in reference.process(m)]

    bus = QueuedBus(frames)
    daemon = Daemon(CONFIG, config=config, state_path=tmp_path / "state.json",
                    notifier=Notifier({}), bus_factory=lambda **kw: bus,
                    clock=lambda: end + 5.0)  # the clock is far past every queued frame
    daemon.run(max_seconds=1.0)
    while bus.queue:  # a slow machine: let the loop finish the queue
        daemon.run(max_seconds=1.0)
    live = [f for f in bus.sent if f.timestamp <= end]

    assert len(replayed) > 100
    assert [_key(f) for f in live] == [_key(f) for f in replayed]
    # and once the queue is empty the clock serves the frames after the drive (NO_DATA)
    assert any(f.timestamp > end for f in bus.sent)
