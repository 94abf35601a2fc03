"""Frames in, ``RoadFriction`` frames out: the one path that the daemon and ``replay`` share.

:class:`FrameProcessor` is deterministic: its only clock is the frames' timestamps (and, for
the daemon's own publishing loop, the ``now`` it passes to :meth:`FrameProcessor.tick`, on the
same time base). The same frames therefore always give the same published frames.

Publishing: one frame every output cycle (``GenMsgCycleTime`` of the output message, 100 ms),
on the grid ``t0 + n·cycle`` from the first frame, and one at once when the published class
changes because a maneuver ended or a bus error began or ended (a timeout shows in the next
cyclic frame). A needed wheel speed that is "not available" counts as missing input (NO_DATA)
just like a timed-out message. A jump in time longer than :data:`MAX_CATCHUP_CYCLES` cycles,
or time going backwards, re-starts the grid at the new time instead of emitting a burst of
catch-up frames.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import can

from service.can.decoder import MAX_TIMESTAMP_S, InputDecoder
from service.can.encoder import FrameContent, RoadFrictionEncoder, frame_content
from service.can.error_frames import decode_error_frame
from service.can.mapping import InputMapping, OutputSpec
from service.config import WHEELS
from service.core.classifier import FrictionClass
from service.core.estimator import FrictionEstimator, Verdict
from service.core.ground_speed import GroundSpeedSource, make_ground_speed_source
from service.core.listeners import Listeners
from service.core.qualifier import InputHealth, Qualifier, decide_qualifier
from service.fleet.position import Fix, PositionTrack

MAX_CATCHUP_CYCLES = 100
POSITION_CAPACITY = 36_000
"""GNSS positions kept for the events: an hour at 10 Hz (a maneuver ends seconds after its
middle, so the track needs only seconds; an hour costs about 5 MB)."""
"""A longer silence (10 s at 100 ms) is a discontinuity: no catch-up burst is emitted."""
INTEGRITY_HOLD_S = 1.0
"""A checksum or counter error keeps the qualifier NOT_WITHIN_SPEC this long."""

_NONE: tuple[can.Message, ...] = ()


def _usable(t: float) -> bool:
    """A timestamp the output grid can run on: finite and within ±MAX_TIMESTAMP_S."""
    return -MAX_TIMESTAMP_S <= t <= MAX_TIMESTAMP_S


@dataclass
class PublishStats:
    """Counts of the published frames by class and qualifier."""

    frames: int = 0
    spontaneous: int = 0
    resyncs: int = 0
    by_class: dict[str, int] = field(default_factory=dict)
    by_qualifier: dict[str, int] = field(default_factory=dict)


class FrameProcessor:
    """Feeds decoded samples to the estimator and publishes its verdict.

    Args:
        estimator: a ready estimator (see :func:`service.startup.build_estimator`).
        mapping, output: the resolved input mapping and output message.
        fault_hold_s: how long an error-passive / bus-off error frame, or the end of a fault
            the adapter reports (:meth:`set_external_fault`), keeps FAULTY.
        channel: channel name put on published messages (``None``: the bus decides).
    """

    def __init__(
        self,
        estimator: FrictionEstimator,
        mapping: InputMapping,
        output: OutputSpec,
        *,
        fault_hold_s: float = 1.0,
        channel: str | None = None,
    ) -> None:
        self.estimator = estimator
        self.decoder = InputDecoder(mapping)
        self.encoder = RoadFrictionEncoder(output)
        self.cycle_s = output.cycle_s
        self.channel = channel
        self.stats = PublishStats()
        self._fault_hold = fault_hold_s
        self._fault_until = -math.inf
        self._external_fault = False
        self._next_due: float | None = None
        self._grid_t0 = 0.0
        self._grid_n = 0
        self._last_class: FrictionClass | None = None
        self._last_published_t = -math.inf
        ecfg = estimator.config
        # Wheels the estimate needs: the braked ones and the velocity reference wheels.
        self._needed = tuple(sorted({WHEELS.index(w) for w in (
            *ecfg.braking.braked_wheels, *ecfg.velocity.reference_wheels)}))
        self.ground_speed: GroundSpeedSource | None = None
        """The ground-speed observer, when an accelerometer is mapped (no reference wheels)."""
        if mapping.acceleration_message is not None and not ecfg.velocity.reference_wheels:
            source = make_ground_speed_source(ecfg)
            self.ground_speed = source
            self.decoder.on_acceleration = source.on_accel
            self.decoder.on_gnss_speed = source.on_gnss
            if mapping.velocity_message is not None and mapping.velocity_is_ground:
                self.decoder.on_ground_speed = source.on_sensor_speed
        self.positions: PositionTrack | None = None
        """The GNSS positions of ``can.position`` (the last hour at 10 Hz), for the events."""
        if mapping.position_message is not None:
            track = PositionTrack(capacity=POSITION_CAPACITY)
            self.positions = track

            def on_position(t: float, lat: float, lon: float, q: int | None) -> None:
                track.append(Fix(t, lat, lon, q))

            self.decoder.on_position = on_position
        gcfg = ecfg.ground_speed
        self._pedal_threshold = gcfg.pedal_threshold
        self._torque_threshold = gcfg.torque_threshold_nm
        self._needs_velocity = not ecfg.velocity.reference_wheels and self.ground_speed is None
        self._sample_complete = True
        self._has_abs = mapping.brake_message is not None
        self.last_batch: tuple[int, float | None, float | None] = (0, None, None)
        self._on_publish: Listeners[[can.Message, FrameContent]] = Listeners()

    @property
    def on_publish(self) -> Listeners[[can.Message, FrameContent]]:
        """Called with every published frame and its content (``.add`` a listener)."""
        return self._on_publish

    def continue_from(self, old: FrameProcessor) -> None:
        """Take over from ``old`` (a reload's new pipeline replacing the running one), so that
        a receiver sees one sender: the alive counter steps by one across the swap, the cyclic
        frames keep their grid (or, with a new cycle time, start it at the last frame sent),
        the verdict in force and the inputs' freshness go on (:meth:`FrictionEstimator.
        continue_from`, :meth:`InputDecoder.continue_from`), a bus fault still holds, the
        listeners keep being called and the counts go on. The calibration is carried by the
        caller (:meth:`FrictionEstimator.restore_calibration`); the filters start afresh, since
        the new configuration may change them.
        """
        self.encoder.counter = old.encoder.counter
        self._on_publish.take_from(old._on_publish)
        self.estimator.continue_from(old.estimator)
        self.decoder.continue_from(old.decoder)
        self.stats = old.stats
        self._sample_complete = old._sample_complete
        self._fault_until = old._fault_until
        self._external_fault = old._external_fault
        self._last_class = old._last_class
        self._last_published_t = old._last_published_t
        if old._next_due is None:
            return
        if self.cycle_s == old.cycle_s:
            self._grid_t0, self._grid_n, self._next_due = (
                old._grid_t0, old._grid_n, old._next_due)
        else:
            self._restart_grid(old._last_published_t)

    # -- input -------------------------------------------------------------------------------

    def process(self, msg: can.Message) -> Sequence[can.Message]:
        """Handle one received message; returns the frames to publish, oldest first: the
        cyclic ones due up to its timestamp, then a spontaneous one if the class changed."""
        t = msg.timestamp
        due = self._next_due
        # tick() only when a frame is due or time went back (most frames need neither).
        out = (
            self.tick(t)
            if due is None or t >= due or t < due - 2.0 * self.cycle_s
            else _NONE
        )
        if msg.is_error_frame:
            usable = _usable(t)
            self.decoder.count_error_frame(usable)
            if not usable:  # when it happened is unknown: it neither starts nor ends FAULTY
                return out
            state = decode_error_frame(msg.arbitration_id, msg.data)
            if state.faulty:
                self._fault_until = t + self._fault_hold
            elif state.recovered:
                self._fault_until = -math.inf
            return self._spontaneous(t, out)
        # An unmapped frame only moves the clock: the decoder counts it and returns None.
        sample = self.decoder.on_frame(
            msg.arbitration_id, msg.is_extended_id, msg.data, t, msg.is_remote_frame
        )
        if sample is None:
            return out
        w = sample.wheels_mps
        # A needed value "not available" in a fresh frame is missing input, like a timeout.
        complete = not (self._needs_velocity and sample.velocity_mps is None)
        for i in self._needed:
            if w[i] != w[i]:  # NaN
                complete = False
                break
        self._sample_complete = complete
        abs_active = self._has_abs and self.decoder.abs_active_at(t)
        source = self.ground_speed
        if source is None:
            events = self.estimator.update(
                sample.t_s, w, sample.velocity_mps, abs_active, sample.velocity_t_s
            )
        else:
            decoder = self.decoder
            est = source.on_wheels(
                sample.t_s, w, decoder.braking_at(t),
                decoder.driving_at(t, self._pedal_threshold, self._torque_threshold),
            )
            # The observer's speed is of the sample's own instant (age 0).
            self.estimator.speed_bridge = source.bridge
            events = self.estimator.update(
                sample.t_s, w, est.v_mps if est is not None else None, abs_active,
                sample.t_s if est is not None else None,
                est.sigma_mps if est is not None else math.inf,
            )
        if events:
            return self._spontaneous(t, out)
        return out

    def _spontaneous(self, t: float, out: Sequence[can.Message]) -> Sequence[can.Message]:
        """Add a frame at ``t`` if the class to publish differs from the last one published
        (a maneuver ended, a bus error began or ended). Timeouts show at the next cycle.

        Stamped no earlier than the last published frame: a frame up to two cycles older than
        the grid (which does not re-start for that) must not put the output back in time."""
        if not _usable(t):
            return out
        content = self.content(t)
        if content.friction_class is self._last_class:
            return out
        self.stats.spontaneous += 1
        frame = self._publish(max(t, self._last_published_t), content)
        return [*out, frame] if out else [frame]

    def process_all(
        self,
        frames: Iterable[can.Message],
        emit: Callable[[can.Message], object] | None = None,
    ) -> tuple[int, float | None, float | None]:
        """:meth:`process` every frame of ``frames``, handing published frames to ``emit``.

        The same steps as calling :meth:`process` per frame (``replay`` relies on that: the
        daemon calls :meth:`process`); only the common case of an unmapped frame with no
        output due is handled inline, since it is most of a full bus.

        Returns:
            (frames processed, first timestamp, last timestamp); also kept in
            :attr:`last_batch` when ``frames`` raises part-way (a damaged log).
        """
        n = 0
        first: float | None = None
        last: float | None = None
        self.last_batch = (0, None, None)
        decoder = self.decoder
        mapped = decoder.mapped_ids
        process = self.process
        cycle2 = 2.0 * self.cycle_s
        unmapped = 0  # counted by the decoder in one call, before the next frame it sees
        try:
            for msg in frames:
                n += 1
                t = msg.timestamp
                if first is None:
                    first = t
                last = t
                due = self._next_due
                if (
                    due is not None
                    and due - cycle2 <= t < due
                    and (msg.arbitration_id, msg.is_extended_id) not in mapped
                    and not msg.is_error_frame
                ):
                    unmapped += 1
                    continue
                if unmapped:
                    decoder.count_unmapped(unmapped)
                    unmapped = 0
                out = process(msg)
                if out and emit is not None:
                    for f in out:
                        emit(f)
        finally:
            if unmapped:
                decoder.count_unmapped(unmapped)
            self.last_batch = (n, first, last)
        return self.last_batch

    @property
    def next_due(self) -> float | None:
        """When the next cyclic frame is due (``None`` before the first frame)."""
        return self._next_due

    @property
    def mapped_ids(self) -> frozenset[tuple[int, bool]]:
        """``(frame_id, is_extended)`` of every mapped input message (the mapping's)."""
        return self.decoder.mapped_ids

    def set_external_fault(self, faulty: bool, now: float) -> None:
        """The adapter reports a fault outside the frames: the interface is down or gone, or
        sends keep failing (:class:`service.daemon.loop.Daemon`). Frames say FAULTY while it
        lasts and for ``fault_hold_s`` after it ends at ``now`` (the frames' time base), as
        after the last bus-off error frame: a receiver sees an outage even when no frame could
        be sent during it."""
        if self._external_fault and not faulty and _usable(now):
            self._fault_until = max(self._fault_until, now + self._fault_hold)
        self._external_fault = faulty

    @property
    def external_fault(self) -> bool:
        """An adapter-reported fault is on (:meth:`set_external_fault`)."""
        return self._external_fault

    # -- output ------------------------------------------------------------------------------

    def tick(self, now: float) -> Sequence[can.Message]:
        """The cyclic frames due at or before ``now`` (on the grid t0 + n·cycle)."""
        due = self._next_due
        if due is None or not _usable(now):  # NaN, ±inf, beyond MAX_TIMESTAMP_S: no frame
            if due is None and _usable(now):
                self._restart_grid(now)
                return [self._publish(now, self.content(now))]
            return _NONE
        if now < due:
            if now < due - 2.0 * self.cycle_s:  # time went backwards: new grid
                self.stats.resyncs += 1
                self._restart_grid(now)
                # a bus fault seen on the old time base holds at most fault_hold_s on this one
                self._fault_until = min(self._fault_until, now + self._fault_hold)
                return [self._publish(now, self.content(now))]
            return _NONE
        if now - due > MAX_CATCHUP_CYCLES * self.cycle_s:
            self.stats.resyncs += 1
            self._restart_grid(now)
            return [self._publish(now, self.content(now))]
        out = []
        cycle = self.cycle_s
        t0 = self._grid_t0
        n = self._grid_n
        while due <= now:
            out.append(self._publish(due, self.content(due)))
            n += 1
            due = t0 + n * cycle  # no accumulated rounding: the grid never drifts
        self._grid_n = n
        self._next_due = due
        return out

    def _restart_grid(self, t: float) -> None:
        """Frames go out at t + n·cycle from here on (the frame at t itself is sent now)."""
        self._grid_t0 = t
        self._grid_n = 1
        self._next_due = t + self.cycle_s

    def health(self, now: float, verdict: Verdict | None = None) -> InputHealth:
        """The inputs' state at ``now`` (``verdict``: the estimator's at ``now``, if the
        caller has it already)."""
        if verdict is None:
            verdict = self.estimator.verdict(now)
        d = self.decoder
        last_err = d.last_integrity_error_t
        return InputHealth(
            wheels_fresh=self._sample_complete and d.wheels_fresh(now),
            velocity_ok=d.velocity_status(now),
            velocity_qualified=d.velocity_qualified(now),
            abs_active=d.abs_active_at(now),
            integrity_error_recent=last_err is not None and 0.0 <= now - last_err
            <= INTEGRITY_HOLD_S,
            bus_fault=self._external_fault or now < self._fault_until,
            any_sample=d.stats.samples > 0,
            implausible_estimate=verdict.implausible,
        )

    def qualifier(self, now: float) -> Qualifier:
        """The qualifier a frame published at ``now`` carries."""
        return decide_qualifier(self.health(now))

    def content(self, now: float) -> FrameContent:
        """What a frame published at ``now`` says."""
        verdict = self.estimator.verdict(now)
        return frame_content(verdict, decide_qualifier(self.health(now, verdict)))

    def _publish(self, t: float, content: FrameContent) -> can.Message:
        frame = self.encoder.message(t, content, self.channel)
        st = self.stats
        st.frames += 1
        cname = content.friction_class.name
        st.by_class[cname] = st.by_class.get(cname, 0) + 1
        qname = content.qualifier.name
        st.by_qualifier[qname] = st.by_qualifier.get(qname, 0) + 1
        self._last_class = content.friction_class
        self._last_published_t = t
        if self._on_publish:
            self._on_publish(frame, content)
        return frame
