"""The daemon's frame says FAULTY when its own bus fails: the interface down or gone, or frames
that keep not going out (a full transmit queue). The bus is scripted here (errors as python-can
raises them from a socketcan socket); the same on a real kernel's vcan is in
``tests/test_vcan_daemon.py`` (link down, link deleted, a throttled queue).

The frame's qualifier comes from ``FrameProcessor.set_external_fault``, which
``Daemon._update_bus_fault`` calls; the fault holds ``can.fault_hold_s`` after it ends, as
after the last bus-off error frame.
"""

from __future__ import annotations

import errno
import logging
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from conftest import can_os_error, daemon_config_file, rf_class, rf_qualifier
from service.core.qualifier import Qualifier
from service.daemon.bus import BusState
from service.daemon.loop import SEND_FAULT_AFTER, Daemon
from service.daemon.notify import Notifier
from service.sim.drive import SimulationConfig, Simulator
from service.sim.scenario import build_program

RF_ID = 0x3E0    # RoadFriction (dbc/roadfriction.dbc)
ERROR_CLASS = 4  # FrictionClass ERROR
HOLD_S = 1.0     # can.fault_hold_s (default)


class FailingBus(can.BusABC):
    """Sends raise the scripted errors (one per send) while ``failing`` is set."""

    def __init__(self, **kwargs: object) -> None:
        self.failing: BaseException | None = None
        self.sent: list[can.Message] = []
        super().__init__(channel="scripted")

    def _recv_internal(self, timeout: float | None):  # type: ignore[no-untyped-def]
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.failing is not None:
            raise self.failing
        self.sent.append(msg)





class Rig:
    """A daemon on a scripted bus, driven by hand on the drive's time base."""

    def __init__(self, tmp: Path) -> None:
        self.buses: list[FailingBus] = []
        self.now = 0.0
        self.daemon = Daemon(daemon_config_file(tmp), notifier=Notifier({}),
                             bus_factory=self._factory, clock=lambda: self.now)
        self.offered: list[can.Message] = []  # every frame handed to the bus
        self.daemon.on_publish.add(self.offered.append)
        self.daemon.bus.open()
        frames: list[can.Message] = []
        Simulator(build_program("thesis", 1, 3), 3, SimulationConfig()).run(frames.append)
        self.drive = frames

    def _factory(self, **kwargs: object) -> can.BusABC:
        bus = FailingBus(**kwargs)
        self.buses.append(bus)
        return bus

    @property
    def bus(self) -> FailingBus:
        return self.buses[-1]

    def feed(self, seconds: float) -> None:
        """The drive's frames for ``seconds`` more (the inputs flow)."""
        end = self.now + seconds
        for msg in self.drive:
            if self.now < msg.timestamp <= end:
                self.now = msg.timestamp
                self.daemon._guarded(self.daemon.pipeline.processor.process, msg)
        self.now = end

    def idle(self, seconds: float, step: float = 0.05) -> None:
        """No input: the loop only ticks (as while an interface is down)."""
        end = self.now + seconds
        while self.now < end:
            self.now = min(end, self.now + step)
            self.daemon._guarded(self.daemon.pipeline.processor.tick, self.now)

    def rf(self, after: float, sent_only: bool = False) -> list[can.Message]:
        frames = self.bus.sent if sent_only else self.offered
        return [f for f in frames if f.arbitration_id == RF_ID and f.timestamp > after]


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    rig = Rig(tmp_path)
    rig.now = rig.drive[0].timestamp - 1e-3
    yield rig
    rig.daemon.bus.close()


def test_interface_down_makes_the_frames_faulty_until_hold_after_it_is_up(
    rig: Rig, caplog: pytest.LogCaptureFixture
) -> None:
    rig.feed(3.0)
    assert rf_qualifier(rig.rf(rig.now - 0.5)[-1]) is Qualifier.OK
    caplog.set_level(logging.INFO)
    rig.bus.failing = can_os_error(errno.ENETDOWN)
    t_down = rig.now
    rig.feed(2.0)  # frames still arrive (they are queued), sends fail
    assert rig.daemon.bus.state is BusState.DOWN
    offered = rig.rf(t_down)
    # the first frame was computed before the send failed; every later one knows
    assert offered and all(rf_qualifier(f) is Qualifier.FAULTY and rf_class(f) == ERROR_CLASS
                           for f in offered[1:])
    rig.bus.failing = None
    t_up = rig.now
    rig.feed(3.0)
    sent = rig.rf(t_up, sent_only=True)
    assert rf_qualifier(sent[0]) is Qualifier.FAULTY  # the receiver learns of the outage
    faulty = [f for f in sent if rf_qualifier(f) is Qualifier.FAULTY]
    ok = [f for f in sent if rf_qualifier(f) is Qualifier.OK]
    assert faulty and ok and faulty[-1].timestamp < ok[0].timestamp
    assert HOLD_S - 0.15 <= faulty[-1].timestamp - sent[0].timestamp <= HOLD_S + 0.15
    assert "FAULTY for 1.0 s more" in caplog.text


def test_a_full_queue_makes_the_frames_that_get_out_faulty(
    rig: Rig, caplog: pytest.LogCaptureFixture
) -> None:
    rig.feed(3.0)
    t0 = rig.now
    # every other frame dropped: a few in a row never make a fault
    for _ in range(6):
        rig.bus.failing = can_os_error(errno.ENOBUFS)
        rig.feed(0.1)
        rig.bus.failing = None
        rig.feed(0.1)
    assert all(rf_qualifier(f) is Qualifier.OK for f in rig.rf(t0, sent_only=True))
    assert not rig.daemon.pipeline.processor.external_fault
    # SEND_FAULT_AFTER in a row: the next frames out say FAULTY
    rig.bus.failing = can_os_error(errno.ENOBUFS)
    rig.feed(0.1 * SEND_FAULT_AFTER + 0.05)
    assert rig.daemon.pipeline.processor.external_fault
    assert rig.daemon.bus.state is BusState.OPEN  # the interface itself is fine
    assert "in a row not sent" in caplog.text
    rig.bus.failing = None
    t1 = rig.now
    rig.feed(2.5)
    sent = rig.rf(t1, sent_only=True)
    assert rf_qualifier(sent[0]) is Qualifier.FAULTY
    assert rf_qualifier(sent[-1]) is Qualifier.OK
    assert rig.daemon.bus.stats.send_dropped >= 6 + SEND_FAULT_AFTER


def test_interface_gone_then_back_is_faulty_then_ok(rig: Rig) -> None:
    rig.feed(3.0)
    rig.bus.failing = can_os_error(errno.ENODEV)
    rig.idle(0.5)
    assert rig.daemon.bus.state is BusState.GONE and len(rig.buses) == 1
    assert rig.daemon.pipeline.processor.external_fault
    assert rig.daemon.bus.open()  # what the back-off does (tested with the bus manager)
    t_back = rig.now
    rig.feed(3.0)
    sent = rig.rf(t_back, sent_only=True)
    assert len(rig.buses) == 2 and rf_qualifier(sent[0]) is Qualifier.FAULTY
    assert rf_qualifier(sent[-1]) is Qualifier.OK
