"""Offline adapter: recorded CAN logs through the daemon's own :class:`FrameProcessor`.

The frames of every log are processed in order as one stream (a gap or a timestamp going back
between files restarts the filters, as it would live). The daemon reads one interface; a log
may hold several channels (buses): ``channel`` selects one, and without it the mapped frames
are tallied per channel so that the caller can warn when several buses were mixed. What the
daemon would have published goes to an optional python-can writer; maneuvers, per-sample
values and published frames can be recorded for the events file, the CSV and the report.

Every event object carries ``vehicle``, ``log`` (the file name of the log being read when the
maneuver ended), a stable ``event_id`` (:func:`service.fleet.event_id.event_id`) and
``position``: the GNSS position at the maneuver's middle, from a position track recorded
beside the logs (``track``, :class:`service.fleet.position.PositionTrack`) or else from the
vehicle's own ``can.position`` messages; ``null`` without either, or outside the track.
"""

from __future__ import annotations

import math
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from service.can.encoder import FrameContent
from service.core.estimator import ManeuverRecord, SampleTrace, VehicleRecord
from service.fleet.event_id import identify
from service.fleet.position import PositionTrack
from service.io.can_log import (
    NO_CHANNEL,
    ChannelFilter,
    IdFilter,
    LogFormatError,
    LogProblem,
    channel_name,
    read_log,
)
from service.io.events_jsonl import EventsWriter, event_dict, vehicle_event_dict
from service.io.timeseries_csv import TimeseriesWriter
from service.processor import FrameProcessor


@dataclass
class ManeuverTrace:
    """One maneuver's event object and its (t, µ, s) points, for the report."""

    event: dict[str, Any]
    points: list[tuple[float, float, float]]
    delta: float | None


@dataclass
class Recording:
    """What the report plots. Time series are thinned to about ``series_rate_hz``; maneuver
    points are kept in full."""

    braked_wheels: tuple[str, ...]
    mu_cut: float
    high_ratio: float
    t: array[float] = field(default_factory=lambda: array("d"))
    v: array[float] = field(default_factory=lambda: array("d"))
    a: array[float] = field(default_factory=lambda: array("d"))
    v_sigma: array[float] = field(default_factory=lambda: array("d"))
    """The observer's uncertainty at each ``t`` (NaN without an observer)."""
    wheel_min: array[float] = field(default_factory=lambda: array("d"))
    wheel_max: array[float] = field(default_factory=lambda: array("d"))
    """Slowest and fastest braked wheel at each ``t``, m/s."""
    maneuvers: list[ManeuverTrace] = field(default_factory=list)
    out_t: array[float] = field(default_factory=lambda: array("d"))
    out_class: array[int] = field(default_factory=lambda: array("b"))
    out_qualifier: array[int] = field(default_factory=lambda: array("b"))
    out_k: array[float] = field(default_factory=lambda: array("d"))
    out_k_star: array[float] = field(default_factory=lambda: array("d"))


@dataclass
class ReplayResult:
    """How the replay went.

    ``frames`` counts every frame read from the logs, those left out by the ID filter and the
    channel filter included. ``mapped_by_channel``: frames of mapped IDs given to the processor,
    per channel name (:func:`service.io.can_log.channel_name`; ``"(none)"`` for frames without
    a channel). With ``channel`` set: ``other_channel`` counts the frames left out per channel,
    ``channel_passed`` is non-zero when frames of the channel were read (see
    :attr:`service.io.can_log.ChannelFilter.passed`), ``unnamed_channel`` counts the frames let
    through because they had no channel at all.
    """

    files: int = 0
    frames: int = 0
    problems: list[LogProblem] = field(default_factory=list)
    problem_count: int = 0
    fatal: LogFormatError | None = None
    elapsed_s: float = 0.0
    first_t: float | None = None
    last_t: float | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    """Wheel events (``kind`` "wheel"), one per braked wheel and maneuver."""
    vehicle_events: list[dict[str, Any]] = field(default_factory=list)
    """Vehicle events (``kind`` "vehicle"): the fused verdict of each maneuver."""
    channel: str | None = None
    mapped_by_channel: dict[str, int] = field(default_factory=dict)
    other_channel: dict[str, int] = field(default_factory=dict)
    channel_passed: int = 0
    unnamed_channel: int = 0

    @property
    def mixed_channels(self) -> dict[str, int]:
        """Without a channel selected: the mapped frames per channel when they came on more
        than one named channel (several buses replayed as one), else ``{}``. Frames without a
        channel do not make a second channel (they do not say which bus they are from)."""
        if self.channel is not None:
            return {}
        named = {k: v for k, v in self.mapped_by_channel.items() if k != NO_CHANNEL}
        return dict(self.mapped_by_channel) if len(named) > 1 else {}


MAX_PROBLEMS_KEPT = 1000


class Replayer:
    """Runs logs through a processor, fanning results out to the requested outputs.

    Args:
        processor: from :func:`service.startup.build_pipeline`.
        output_log: a python-can writer for the published frames (``None``: not written).
        events, timeseries: writers for ``--events`` and ``--csv``.
        record: keep a :class:`Recording` for the report.
        realtime: pace frames by their timestamps (wall clock) instead of as fast as possible.
        progress: called with (frames so far, file index) every 4096 frames.
        filter_ids: read only the mapped IDs and error frames, as the daemon's kernel filter
            does (the other frames are counted, not parsed). The published frames are the same
            either way: nothing else changes the processor's state.
        channel: read only the frames of this channel (python-can's ``Message.channel`` as
            text; frames without a channel pass), as the daemon bound to one interface would;
            the others are counted in the result's ``other_channel`` and otherwise unseen
            (they neither anchor nor advance the output grid). ``None``: every channel.
        vehicle: the vehicle's name in the events and their ids.
        track: positions for the events (``None``: ``position`` is ``null``).
    """

    def __init__(
        self,
        processor: FrameProcessor,
        *,
        output_log: can.io.generic.MessageWriter | None = None,
        events: EventsWriter | None = None,
        timeseries: TimeseriesWriter | None = None,
        record: bool = False,
        realtime: bool = False,
        progress: Callable[[int, int], None] | None = None,
        filter_ids: bool = True,
        channel: str | None = None,
        vehicle: str = "vehicle",
        track: PositionTrack | None = None,
    ) -> None:
        self.processor = processor
        self.vehicle = vehicle
        self.track = track
        self._log = ""
        self.channel = channel
        self.output_log = output_log
        self.events = events
        self.timeseries = timeseries
        self.realtime = realtime
        self.progress = progress
        self.filter_ids = filter_ids
        self.result = ReplayResult(channel=None if channel is None else channel_name(channel))
        est = processor.estimator
        cfg = est.config
        self.recording: Recording | None = None
        if record:
            self.recording = Recording(
                tuple(cfg.braking.braked_wheels), cfg.maneuver.mu_cut, cfg.classifier.high_ratio
            )
            self._stride = max(1, round(0.05 / cfg.sampling.period_s))
            self._pending: list[deque[tuple[float, float, float]]] = [
                deque(maxlen=20000) for _ in cfg.braking.braked_wheels
            ]
            self._n_trace = 0
            processor.on_publish.add(self._record_publish)
        est.on_maneuver.add(self._on_maneuver)
        est.on_vehicle.add(self._on_vehicle)
        if timeseries is not None or record:
            est.trace = self._on_trace

    # -- callbacks ---------------------------------------------------------------------------

    def _on_maneuver(self, record: ManeuverRecord) -> None:
        # The qualifier in force when the maneuver was recognised as finished (now), not at its
        # last point: freshness is judged against the newest frame.
        now = self.processor.decoder.last_t
        q = self.processor.qualifier(record.result.t_end if now is None else now)
        obj = self._identified(event_dict(record, q), f"wheel:{record.result.wheel}")
        if self.events is not None:
            self.events.write_object(obj)
        self.result.events.append(obj)
        rec = self.recording
        if rec is not None:
            i = rec.braked_wheels.index(record.result.wheel)
            r = record.result
            pts = [p for p in self._pending[i] if r.t_start - 1e-9 <= p[0] <= r.t_end + 1e-9]
            self._pending[i].clear()
            delta = r.k_cut.delta if r.k_cut is not None else None
            rec.maneuvers.append(ManeuverTrace(obj, pts, delta))

    def _on_vehicle(self, record: VehicleRecord) -> None:
        now = self.processor.decoder.last_t
        q = self.processor.qualifier(record.estimate.t_end if now is None else now)
        obj = self._identified(vehicle_event_dict(record, q),
                               f"vehicle:{record.estimate.phase}")
        if self.events is not None:
            self.events.write_object(obj)
        self.result.vehicle_events.append(obj)

    def _identified(self, obj: dict[str, Any], kind: str) -> dict[str, Any]:
        """``obj`` with its vehicle, log, stable id and position (module docstring)."""
        track = self.track if self.track is not None else self.processor.positions
        return identify(obj, self.vehicle, self._log, kind, track)

    def _on_trace(self, s: SampleTrace) -> None:
        if self.timeseries is not None:
            self.timeseries.write(s)
        rec = self.recording
        if rec is None:
            return
        for i, active in enumerate(s.in_maneuver):
            slip = s.slip[i]
            if active and slip is not None:
                self._pending[i].append((s.t_s, s.mu[i], slip))
        self._n_trace += 1
        if self._n_trace % self._stride == 0:
            rec.t.append(s.t_s)
            rec.v.append(s.velocity_mps)
            rec.a.append(s.accel_mps2)
            sigma = s.velocity_sigma_mps
            rec.v_sigma.append(math.nan if sigma is None else sigma)
            rec.wheel_min.append(min(s.wheel_mps) if s.wheel_mps else math.nan)
            rec.wheel_max.append(max(s.wheel_mps) if s.wheel_mps else math.nan)

    def _record_publish(self, frame: can.Message, c: FrameContent) -> None:
        rec = self.recording
        assert rec is not None
        rec.out_t.append(frame.timestamp)
        rec.out_class.append(int(c.friction_class))
        rec.out_qualifier.append(int(c.qualifier))
        rec.out_k.append(math.nan if c.k is None else c.k)
        rec.out_k_star.append(math.nan if c.k_star is None else c.k_star)

    def _on_problem(self, problem: LogProblem) -> None:
        res = self.result
        res.problem_count += 1
        if len(res.problems) < MAX_PROBLEMS_KEPT:
            res.problems.append(problem)

    # -- running -----------------------------------------------------------------------------

    def _emit(self, frames: Sequence[can.Message]) -> None:
        writer = self.output_log
        if writer is not None:
            for f in frames:
                writer.on_message_received(f)

    def _counted(self, frames: Iterator[can.Message], index: int, done: int
                 ) -> Iterator[can.Message]:
        """Pass frames through, reporting progress every 4096 (only when a display is on)."""
        progress = self.progress
        assert progress is not None
        n = done
        for msg in frames:
            n += 1
            if not n & 4095:
                progress(n, index)
            yield msg

    def _tallied(self, frames: Iterator[can.Message]) -> Iterator[can.Message]:
        """Pass frames through, counting those of mapped IDs per channel."""
        counts = self.result.mapped_by_channel
        mapped = self.processor.mapped_ids
        for msg in frames:
            if (msg.arbitration_id, msg.is_extended_id) in mapped and not msg.is_error_frame:
                name = channel_name(msg.channel)
                counts[name] = counts.get(name, 0) + 1
            yield msg

    def _paced(self, frames: Iterator[can.Message]) -> Iterator[can.Message]:
        """Yield frames no faster than their timestamps advance (``--realtime``); a timestamp
        going back or jumping more than a second re-anchors the pacing instead of sleeping."""
        wall0 = time.monotonic()
        log0: float | None = None
        for msg in frames:
            t = msg.timestamp
            if log0 is None:
                log0 = t
            wait = (t - log0) - (time.monotonic() - wall0)
            if wait > 1.0 or wait < -1.0:
                wall0, log0 = time.monotonic(), t
            elif wait > 0.0:
                time.sleep(wait)
            yield msg

    def run(self, paths: Sequence[Path]) -> ReplayResult:
        """Replay ``paths`` in order; stops at the first file that is not a log (the result's
        ``fatal``). Everything up to that point has been processed and written."""
        res = self.result
        writer = self.output_log
        emit = writer.on_message_received if writer is not None else None
        progress = self.progress
        start = time.perf_counter()
        n = 0
        last_t: float | None = None
        try:
            for index, path in enumerate(paths):
                res.files += 1
                self._log = Path(path).name
                flt = IdFilter(self.processor.mapped_ids) if self.filter_ids else None
                cflt = ChannelFilter(self.channel) if self.channel is not None else None
                try:
                    frames = self._tallied(read_log(path, self._on_problem, flt, cflt))
                    if self.realtime:
                        frames = self._paced(frames)
                    if progress is not None:
                        frames = self._counted(frames, index, n)
                    try:
                        self.processor.process_all(frames, emit)
                    finally:  # also when the file turns out to be damaged part-way
                        count, first, last = self.processor.last_batch
                        n += count
                        if res.first_t is None:
                            res.first_t = first
                        if flt is not None and flt.skipped:
                            n += flt.skipped
                            self.processor.decoder.count_unmapped(flt.skipped)
                            skipped_t = flt.last_t
                            if skipped_t is not None and (last is None or skipped_t > last):
                                last = skipped_t
                        if cflt is not None:  # unseen by the processor: counted, no clock
                            n += cflt.skipped_total
                            res.channel_passed += cflt.passed
                            res.unnamed_channel += cflt.unnamed
                            for name, count in cflt.skipped.items():
                                res.other_channel[name] = res.other_channel.get(name, 0) + count
                        if last is not None:
                            last_t = last
                except LogFormatError as exc:
                    res.fatal = exc
                    break
        finally:
            res.frames = n
            res.last_t = last_t
            if last_t is not None:
                self._emit(self.processor.tick(last_t))
            res.elapsed_s = time.perf_counter() - start
        return res
