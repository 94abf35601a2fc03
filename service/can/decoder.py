"""Frames in, estimator samples out: per-frame validation of the mapped input messages.

Each accepted frame updates the latest value of the roles it carries; a *sample* (one
estimator update) is formed when every wheel-speed message has arrived since the previous
sample, at the timestamp of the frame that completed it. With all four wheels in one message
(most vehicles) that is every wheel-speed frame.

Nothing bad passes silently and nothing bad raises: unknown IDs are ignored (counted), remote
frames, short frames, checksum and counter failures drop the frame; "not available", out of
range and non-finite values drop the value (the role becomes missing). Every drop is counted by
reason. Timestamps that are not finite or beyond :data:`MAX_TIMESTAMP_S` are dropped; a
timestamp going backwards clears every latest value (nothing is fresh on a new time base) and
the estimator restarts on it. No timestamp difference is ever divided by.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final, NamedTuple

from service.can.counters import CounterCheck, CounterStatus
from service.can.mapping import InputMapping, MappedMessage, ScaledSignal
from service.can.signals import SignalLayout

NAN = float("nan")
MAX_TIMESTAMP_S = 1e11
"""Largest usable |timestamp| (Unix time of the year 5138). Beyond it a float cannot resolve
the sample and output grids (1e18 s: 128 s steps), so such a frame is a ``bad_timestamp`` like
NaN (otherwise a frame stamped 1e300 would keep the output grid from ever advancing)."""


class Sample(NamedTuple):
    """One estimator input: circumferential wheel speeds (fl, fr, rl, rr; m/s, NaN = missing)
    and the ground speed (m/s; ``None`` when not mapped, missing or stale).

    ``velocity_t_s`` is the receive time of the frame the ground speed came from (``None``
    with it): the value is held between its frames, so at ``t_s`` it is ``t_s − velocity_t_s``
    old, and the estimator corrects it for that age (a 10 ms old speed during a 0.4 g brake is
    0.04 m/s high, a slip error of 12 % at µ = 0.4 on a 25 m/s brake).
    """

    t_s: float
    wheels_mps: tuple[float, float, float, float]
    velocity_mps: float | None
    velocity_t_s: float | None = None


BRAKE_ON_PRESSURE_BAR: Final = 1.0
"""Without a brake switch (or ABS flag), a mapped brake pressure above this means braking."""


@dataclass
class DecodeStats:
    """Counts of what the decoder saw. ``dropped`` counts frames, ``invalid_values`` values.

    Written by :class:`InputDecoder` alone: a frame left out before it (by an ID filter, or by
    the processor's clock-only path for unmapped frames) is counted through
    :meth:`InputDecoder.count_unmapped`, an error frame through
    :meth:`InputDecoder.count_error_frame`.
    """

    frames: int = 0
    ignored: int = 0
    accepted: int = 0
    samples: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    invalid_values: dict[str, int] = field(default_factory=dict)
    counter_events: dict[str, int] = field(default_factory=dict)
    error_frames: int = 0
    timestamp_backwards: int = 0

    def drop(self, reason: str) -> None:
        """Count one dropped frame."""
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def invalid(self, reason: str) -> None:
        """Count one dropped value (``reason`` names the signal)."""
        self.invalid_values[reason] = self.invalid_values.get(reason, 0) + 1


# Per wheel signal, flattened for the per-frame loop: (wheel index, big-endian, shift, mask,
# sign bit, scale, offset, lowest and highest valid physical value, invalid raw values, factor
# to m/s, "sna" drop key, "out_of_range" drop key).
_WheelField = tuple[int, bool, int, int, int, float, float, float, float, frozenset[int], float,
                    str, str]


def _wheel_field(index: int, sig: ScaledSignal) -> _WheelField:
    lay = sig.layout
    lo, hi = lay.valid_bounds()
    return (index, lay.big_endian, lay.shift, lay.mask, lay.sign_bit, lay.scale, lay.offset,
            lo, hi, lay.invalid_raw, sig.to_si, "sna " + lay.name, "out_of_range " + lay.name)


class _MessageState:
    __slots__ = ("counter", "last_rx", "spec", "wheel_fields")

    def __init__(self, spec: MappedMessage) -> None:
        self.spec = spec
        self.last_rx: float | None = None
        self.counter = (
            CounterCheck(spec.counter.modulus, spec.counter.max_delta) if spec.counter else None
        )
        self.wheel_fields = tuple(_wheel_field(i, sig) for i, sig in spec.wheels)


class InputDecoder:
    """Validates mapped frames and forms estimator samples (see the module docstring)."""

    def __init__(self, mapping: InputMapping) -> None:
        self.mapping = mapping
        self.stats = DecodeStats()
        self.mapped_ids = mapping.mapped_ids
        """``(frame_id, is_extended)`` of the frames this decoder reads (the mapping's)."""
        self._states = {key: _MessageState(spec) for key, spec in mapping.messages.items()}
        self._wheel_keys = set(mapping.wheel_messages)
        self._pending: set[tuple[int, bool]] = set(self._wheel_keys)
        self._single = len(self._wheel_keys) == 1  # all wheels in one message: no assembly
        self._wheels = [NAN, NAN, NAN, NAN]
        self._velocity: float | None = None
        self._velocity_ok = True
        self._velocity_state = (
            self._states[mapping.velocity_message] if mapping.velocity_message else None
        )
        self.brake_pressed: bool | None = None
        self.brake_pressure_bar: float | None = None
        self.abs_active: bool | None = None
        self._last_t: float | None = None
        self.last_integrity_error_t: float | None = None
        self.accel_pedal: float | None = None
        self.drive_torque_nm: float | None = None
        self._drive_state = (
            self._states[mapping.drive_message] if mapping.drive_message else None
        )
        self.on_acceleration: Callable[[float, float], None] | None = None
        """Called with (timestamp, m/s² forward positive) for every valid acceleration."""
        self.on_gnss_speed: Callable[[float, float], None] | None = None
        """Called with (timestamp, m/s) for every valid GNSS speed."""
        self.on_ground_speed: Callable[[float, float], None] | None = None
        """Called with (timestamp, m/s) for every valid ``can.velocity`` value."""
        self.on_position: Callable[[float, float, float, int | None], None] | None = None
        """Called with (timestamp, latitude °, longitude °, fix quality or ``None``) for every
        valid ``can.position`` (a fix quality of 0, no fix, is not passed on)."""

    # -- per frame ---------------------------------------------------------------------------

    def count_unmapped(self, n: int = 1) -> None:
        """Count ``n`` frames of unmapped IDs that were left out before :meth:`on_frame` (as
        it counts one it is given: seen, ignored)."""
        stats = self.stats
        stats.frames += n
        stats.ignored += n

    def count_error_frame(self, usable_timestamp: bool) -> None:
        """Count one error frame; one without a usable timestamp is also a dropped frame
        (``bad_timestamp``): when it happened is unknown."""
        stats = self.stats
        stats.error_frames += 1
        if not usable_timestamp:
            stats.drop("bad_timestamp")

    def on_frame(
        self,
        frame_id: int,
        is_extended: bool,
        data: bytes | bytearray,
        t_s: float,
        is_remote: bool = False,
    ) -> Sample | None:
        """Process one received frame; returns the sample it completes, if any."""
        stats = self.stats
        stats.frames += 1
        state = self._states.get((frame_id, is_extended))
        if state is None:
            stats.ignored += 1
            return None
        spec = state.spec
        if is_remote:
            stats.drop("remote_frame")
            return None
        if not -MAX_TIMESTAMP_S <= t_s <= MAX_TIMESTAMP_S:  # NaN and ±inf included
            stats.drop("bad_timestamp")
            return None
        length = spec.length
        if len(data) != length:
            if len(data) < length:
                stats.drop("short_frame")
                return None
            data = data[:length]  # bytes beyond the DBC length carry no mapped signal
        last_t = self._last_t
        if last_t is not None and t_s < last_t:
            stats.timestamp_backwards += 1
            self._new_time_base()
        self._last_t = t_s
        little = int.from_bytes(data, "little") if spec.little_endian else 0
        big = int.from_bytes(data, "big") if spec.big_endian else 0
        if spec.checksum is not None:
            cs = spec.checksum
            got = cs.layout.raw(big if cs.layout.big_endian else little)
            if got != cs.function(spec.frame_id, data, cs.byte, cs.data_id):
                stats.drop("checksum")
                self.last_integrity_error_t = t_s
                return None
        if state.counter is not None and spec.counter is not None:
            last_rx = state.last_rx
            if last_rx is None or t_s - last_rx > spec.timeout_s:
                state.counter.reset()  # after a timeout the next counter is a fresh start
            lay = spec.counter.layout
            status = state.counter.check(lay.raw(big if lay.big_endian else little))
            if status is CounterStatus.INVALID or status is CounterStatus.REPEATED:
                stats.drop(status.value)
                self.last_integrity_error_t = t_s
                return None
            if status is CounterStatus.LOST or status is CounterStatus.WRONG_SEQUENCE:
                stats.counter_events[status.value] = stats.counter_events.get(status.value, 0) + 1
                if status is CounterStatus.WRONG_SEQUENCE:
                    self.last_integrity_error_t = t_s
        stats.accepted += 1
        state.last_rx = t_s

        wheels = self._wheels
        # SignalLayout.raw, .physical and .in_range inlined over flattened fields: the per-frame
        # loop of every wheel (equal to them and to cantools: tests/test_can_decoder.py).
        for (index, is_big, shift, mask, sign_bit, scale, offset, lo, hi, invalid, to_si,
             sna_key, range_key) in state.wheel_fields:
            raw = ((big if is_big else little) >> shift) & mask
            if sign_bit and raw & sign_bit:
                raw -= sign_bit << 1
            if raw in invalid:
                stats.invalid(sna_key)
                wheels[index] = NAN
                continue
            phys = raw * scale + offset
            if lo <= phys <= hi:
                wheels[index] = phys * to_si
            else:
                stats.invalid(range_key)
                wheels[index] = NAN
        if spec.velocity is not None:
            self._decode_velocity(spec, big, little)
        if spec.abs_active is not None or spec.brake_switch is not None or spec.brake_pressure:
            self._decode_brake(spec, big, little)
        if spec.acceleration is not None or spec.gnss_speed is not None:
            self._decode_motion(spec, big, little, t_s)
        if spec.accel_pedal is not None:
            self.accel_pedal = self._read(spec.accel_pedal, big, little)
        if spec.drive_torque is not None:
            self.drive_torque_nm = self._read(spec.drive_torque, big, little)
        if spec.position is not None and self.on_position is not None:
            self._decode_position(spec.position, big, little, t_s)

        if not state.wheel_fields:
            return None
        if not self._single:
            pending = self._pending
            pending.discard((frame_id, is_extended))
            if pending:
                return None
            pending.update(self._wheel_keys)
        stats.samples += 1
        vstate = self._velocity_state
        if vstate is None:
            return Sample(t_s, (wheels[0], wheels[1], wheels[2], wheels[3]), None)
        velocity = self.velocity_at(t_s)
        return Sample(
            t_s, (wheels[0], wheels[1], wheels[2], wheels[3]), velocity,
            vstate.last_rx if velocity is not None else None,
        )

    def _decode_velocity(self, spec: MappedMessage, big: int, little: int) -> None:
        sig = spec.velocity
        assert sig is not None
        self._velocity = None
        if spec.velocity_qualifier is not None:
            qlay, ok = spec.velocity_qualifier
            self._velocity_ok = qlay.raw(big if qlay.big_endian else little) in ok
            if not self._velocity_ok:
                self.stats.invalid("qualifier " + qlay.name)
                return
        phys = self._read(sig.layout, big, little)
        if phys is not None:
            self._velocity = phys * sig.to_si
            if self.on_ground_speed is not None and self._last_t is not None:
                self.on_ground_speed(self._last_t, self._velocity)

    def _decode_position(self, pos: tuple[SignalLayout, SignalLayout, SignalLayout | None],
                         big: int, little: int, t_s: float) -> None:
        lat_lay, lon_lay, fix_lay = pos
        lat = self._read(lat_lay, big, little)
        lon = self._read(lon_lay, big, little)
        quality = None
        if fix_lay is not None:
            quality = fix_lay.raw(big if fix_lay.big_endian else little)
            if quality <= 0:
                return  # no fix: the receiver says its position is not one
        if lat is None or lon is None or not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.stats.invalid(f"range {lat_lay.name}/{lon_lay.name}")
            return
        assert self.on_position is not None
        self.on_position(t_s, lat, lon, quality)

    def _decode_motion(self, spec: MappedMessage, big: int, little: int, t_s: float) -> None:
        """The accelerometer and GNSS roles: handed to their listeners as they arrive (the
        ground-speed observer integrates every value, not only the latest)."""
        if spec.acceleration is not None:
            phys = self._read(spec.acceleration.layout, big, little)
            if phys is not None and self.on_acceleration is not None:
                self.on_acceleration(t_s, phys * spec.acceleration.to_si
                                     - spec.acceleration_offset)
        if spec.gnss_speed is not None:
            phys = self._read(spec.gnss_speed.layout, big, little)
            if phys is not None and phys >= 0.0 and self.on_gnss_speed is not None:
                self.on_gnss_speed(t_s, phys * spec.gnss_speed.to_si)

    def driving_at(self, now: float, pedal_threshold: float, torque_threshold: float
                   ) -> bool | None:
        """The powertrain drives the wheels (pedal or torque above its threshold, from a fresh
        frame); ``None`` when no drive signal is mapped or its message is stale."""
        st = self._drive_state
        if st is None or not self._fresh(st, now):
            return None
        pedal, torque = self.accel_pedal, self.drive_torque_nm
        if pedal is None and torque is None:
            return None
        return (pedal is not None and pedal > pedal_threshold) or (
            torque is not None and torque > torque_threshold)

    def braking_at(self, now: float) -> bool | None:
        """The brake switch (or ABS) says the brake is on, from a fresh brake frame; ``None``
        when no such signal is mapped or its message is stale."""
        key = self.mapping.brake_message
        if key is None or not self._fresh(self._states[key], now):
            return None
        if self.brake_pressed is None and self.abs_active is None:
            if self.brake_pressure_bar is None:
                return None
            return self.brake_pressure_bar > BRAKE_ON_PRESSURE_BAR
        return bool(self.brake_pressed) or bool(self.abs_active)

    def _read(self, lay: SignalLayout, big: int, little: int) -> float | None:
        """A validated physical value, or ``None`` (counted) if not available / out of range."""
        raw = lay.raw(big if lay.big_endian else little)
        if raw in lay.invalid_raw:
            self.stats.invalid("sna " + lay.name)
            return None
        phys = lay.physical(raw)
        if not lay.in_range(phys):
            self.stats.invalid("out_of_range " + lay.name)
            return None
        return phys

    def _decode_brake(self, spec: MappedMessage, big: int, little: int) -> None:
        if spec.abs_active is not None:
            v = self._read(spec.abs_active, big, little)
            self.abs_active = None if v is None else v != 0
        if spec.brake_switch is not None:
            v = self._read(spec.brake_switch, big, little)
            self.brake_pressed = None if v is None else v != 0
        if spec.brake_pressure is not None:
            self.brake_pressure_bar = self._read(spec.brake_pressure, big, little)

    def _new_time_base(self) -> None:
        """Time went backwards: nothing received so far is fresh on the new time base."""
        for st in self._states.values():
            st.last_rx = None
            if st.counter is not None:
                st.counter.reset()
        self._wheels = [NAN, NAN, NAN, NAN]
        self._velocity = None
        self._velocity_ok = True
        self._pending = set(self._wheel_keys)
        self.abs_active = self.brake_pressed = None
        self.brake_pressure_bar = None
        self.accel_pedal = self.drive_torque_nm = None
        self.last_integrity_error_t = None

    @property
    def last_t(self) -> float | None:
        """Timestamp of the newest mapped frame (the decoder's "now")."""
        return self._last_t

    # -- freshness ---------------------------------------------------------------------------

    def _fresh(self, state: _MessageState, now: float) -> bool:
        last = state.last_rx
        return last is not None and -state.spec.timeout_s <= now - last <= state.spec.timeout_s

    def velocity_at(self, now: float) -> float | None:
        """The latest ground speed if its message is fresh at ``now`` (else ``None``)."""
        st = self._velocity_state
        if st is None or self._velocity is None or not self._fresh(st, now):
            return None
        return self._velocity

    def continue_from(self, old: InputDecoder) -> None:
        """Take over ``old``'s counts and, when the mapping is the same, what it last
        received (values, reception times, input alive counters), so that a reload does not
        make fresh inputs look missing until each message is received again. With another
        mapping the inputs start unseen (NO_DATA until every needed message arrives)."""
        self.stats = old.stats
        self.last_integrity_error_t = old.last_integrity_error_t
        if self.mapping != old.mapping:
            return
        for key, state in self._states.items():
            prev = old._states[key]
            state.last_rx = prev.last_rx
            state.counter = prev.counter
        self._pending = set(old._pending)
        self._wheels = list(old._wheels)
        self._velocity = old._velocity
        self._velocity_ok = old._velocity_ok
        self.brake_pressed = old.brake_pressed
        self.brake_pressure_bar = old.brake_pressure_bar
        self.abs_active = old.abs_active
        self._last_t = old._last_t
        self.accel_pedal = old.accel_pedal
        self.drive_torque_nm = old.drive_torque_nm

    def wheels_fresh(self, now: float) -> bool:
        """Every wheel-speed message is fresh at ``now``."""
        return all(self._fresh(self._states[k], now) for k in self._wheel_keys)

    def velocity_status(self, now: float) -> bool | None:
        """``None`` when no velocity signal is mapped; else whether a valid fresh value exists
        and the sensor's qualifier (if mapped) says it is valid."""
        if self._velocity_state is None:
            return None
        return self.velocity_at(now) is not None

    def velocity_qualified(self, now: float) -> bool:
        """The velocity sensor's own qualifier allows its value (True when unmapped, or when
        its message is stale: then the input is missing rather than out of spec)."""
        st = self._velocity_state
        if st is None or not self._fresh(st, now):
            return True
        return self._velocity_ok

    def abs_active_at(self, now: float) -> bool:
        """ABS was reported active by a fresh brake message."""
        key = self.mapping.brake_message
        if key is None or not self.abs_active:
            return False
        return self._fresh(self._states[key], now)

    def stale_messages(self, now: float) -> list[str]:
        """Names of the mapped messages not fresh at ``now``."""
        return [st.spec.name for st in self._states.values() if not self._fresh(st, now)]

    def wheel_values(self) -> tuple[float, float, float, float]:
        """The latest decoded wheel speeds, m/s (NaN = missing)."""
        w = self._wheels
        return (w[0], w[1], w[2], w[3])
