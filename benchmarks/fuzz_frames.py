"""Frame fuzzing of the decode → estimate → encode path, the long run.

    .venv/bin/python benchmarks/fuzz_frames.py --frames 1000000 [--seed S]
        [--config NAME ...] [--json]

Throws random and damaged frames at :meth:`service.processor.FrameProcessor.process` and random
clock values at :meth:`~service.processor.FrameProcessor.tick` (as the daemon's loop does),
interleaved with a valid simulated drive so that the estimator gets into braking maneuvers, and
checks every published frame against the project DBC with cantools (not with the product's own
encoder tables). Configurations: ``default`` (``config.yaml``: project DBC, front-left braking),
``four_wheel`` (``examples/four_wheel_braking.yaml``: ``VehicleSpeed`` with E2E CRC, counter and
qualifier, ``BrakeStatus`` with CRC and counter) and ``rav4`` (``examples/toyota_rav4.yaml``,
big-endian signals with an offset and the Toyota checksum; only when
``../shared/data/comma2k19-rav4`` exists). The frame budget is split evenly between them.

Invariants, checked on every step (:class:`Oracle`):

1. no exception escapes ``process``, ``tick`` or ``content``;
2. every published frame is 8 bytes of ID 0x3E0 (standard), decodes with cantools
   (``decode_choices=False``), carries a valid E2E CRC (``e2e_crc8(0x3E0, data, 0, 0x3E0)``)
   and an alive counter that steps by one modulo 15 across *all* frames the processor ever
   published;
3. no raw value outside its signal's DBC range, except the documented "not available" raw
   (``GenSigStartValue``) of the six value signals;
4. qualifier NO_DATA ⇒ class NOT_AVAILABLE, FAULTY ⇒ class ERROR, and under both every
   estimate signal (SlipSlope, FrictionDemand, MuLowerBound, EstimateAge) is "not available";
5. no NaN or infinity in :meth:`~service.processor.FrameProcessor.content` at any finite time
   (checked on every published frame's content and on a sample of the input timestamps);
6. published timestamps are finite and never decrease within a time base: only a grid restart
   (``stats.resyncs`` going up: time went back more than two output cycles, or jumped ahead by
   more than 100) may publish a frame older than the previous one;
7. one call publishes at most ``MAX_CATCHUP_CYCLES + 2`` frames (no unbounded burst, no hang).

A violation prints the configuration, the seed, the step and the offending input, and the run
exits 1. ``--seed S --config NAME --frames N`` reproduces it exactly (the generator is a plain
``random.Random(seed)`` loop; per configuration the seed is ``S`` itself).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import random
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from service.can.checksums import e2e_crc8  # noqa: E402
from service.can.encoder import FrameContent  # noqa: E402
from service.config import Config  # noqa: E402
from service.core.classifier import FrictionClass  # noqa: E402
from service.core.estimator import FrictionEstimator  # noqa: E402
from service.core.qualifier import Qualifier  # noqa: E402
from service.io.config_file import load_config  # noqa: E402
from service.processor import MAX_CATCHUP_CYCLES, FrameProcessor  # noqa: E402
from service.startup import Pipeline, build_pipeline  # noqa: E402
from synthetic_can import frames_from_rows, read_rows  # noqa: E402

RAV4_DIR = REPO.parent / "shared" / "data" / "comma2k19-rav4"
CONFIGS: dict[str, Path] = {
    "default": REPO / "config.yaml",
    "four_wheel": REPO / "examples" / "four_wheel_braking.yaml",
    "rav4": REPO / "examples" / "toyota_rav4.yaml",
}
PROJECT_DB = cantools.database.load_file(str(REPO / "dbc" / "roadfriction.dbc"))
ROAD_FRICTION = PROJECT_DB.get_message_by_name("RoadFriction")
OUT_ID = 0x3E0
DATA_ID = 0x3E0
VALUE_SIGNALS = ("SlipSlope", "ReferenceSlope", "FrictionDemand", "MuLowerBound",
                 "EstimateAge", "CalibrationFill")
ESTIMATE_SIGNALS = ("SlipSlope", "FrictionDemand", "MuLowerBound", "EstimateAge")
MAX_FRAMES_PER_CALL = MAX_CATCHUP_CYCLES + 2
ERR_FLAG = 0x20000000


def available_configs() -> list[str]:
    """The configurations that can run here (``rav4`` needs the shared recording)."""
    return [n for n in CONFIGS if n != "rav4" or RAV4_DIR.is_dir()]


@functools.cache
def pipeline(name: str) -> tuple[Config, Pipeline]:
    """The configuration and its pipeline from :func:`service.startup.build_pipeline`
    (factory calibration), built once per configuration."""
    path = CONFIGS[name]
    config = load_config(path)
    return config, build_pipeline(config, path, use_state=False)


def build_processor(name: str) -> FrameProcessor:
    """A fresh processor (factory calibration), assembled from :func:`pipeline`'s immutable
    parts (taps, input mapping, output spec) exactly as ``build_pipeline`` assembles them, so
    that each example does not parse the DBC again (≈ 20 ms); ``tests/test_fuzz_frames.py``
    checks it publishes what ``build_pipeline``'s own processor publishes."""
    config, pipe = pipeline(name)
    estimator = FrictionEstimator(config.estimator, pipe.startup.design.taps)
    return FrameProcessor(estimator, pipe.mapping, pipe.output,
                          fault_hold_s=config.can.fault_hold_s)


@functools.cache
def valid_stream(name: str) -> tuple[can.Message, ...]:
    """A valid drive for the configuration, in order, with braking maneuvers in it.

    ``default``: ``examples/two_surfaces.csv`` as project-DBC frames (5 brakes, 40 s);
    ``four_wheel``: the simulator's ``mixed`` scenario (WheelSpeeds, VehicleSpeed and
    BrakeStatus with CRCs and counters, 3 brakes); ``rav4``: the mapped frames of the recorded
    minute (light braking only).
    """
    if name == "default":
        return tuple(frames_from_rows(read_rows(REPO / "examples" / "two_surfaces.csv")))
    if name == "four_wheel":
        from service.sim.drive import SimulationConfig, Simulator
        from service.sim.scenario import build_program

        frames: list[can.Message] = []
        Simulator(build_program("mixed", 3, 1), 1, SimulationConfig()).run(frames.append)
        return tuple(frames)
    from service.io.can_log import read_log

    proc = build_processor("rav4")
    mapped = proc.mapped_ids
    out: list[can.Message] = []
    for msg in read_log(RAV4_DIR / "bus0.log.gz"):
        if (msg.arbitration_id, msg.is_extended_id) in mapped:
            out.append(msg)
    return tuple(out)


class Violation(AssertionError):
    """An invariant did not hold."""


def _raw_limits() -> dict[str, tuple[int, int, int | None]]:
    limits: dict[str, tuple[int, int, int | None]] = {}
    for sig in ROAD_FRICTION.signals:
        lo = round((sig.minimum - sig.offset) / sig.scale)
        hi = round((sig.maximum - sig.offset) / sig.scale)
        sna = int(sig.raw_initial) if sig.name in VALUE_SIGNALS else None
        limits[sig.name] = (lo, hi, sna)
    return limits


RAW_LIMITS = _raw_limits()
SNA = {name: lim[2] for name, lim in RAW_LIMITS.items()}


def _finite_or_none(value: float | None) -> bool:
    return value is None or math.isfinite(value)


@dataclass
class Oracle:
    """Every invariant of the module docstring, over everything one processor publishes."""

    proc: FrameProcessor
    published: int = 0
    time_bases: int = 0
    backwards_published: int = 0
    by_qualifier: dict[str, int] = field(default_factory=dict)
    by_class: dict[str, int] = field(default_factory=dict)
    max_per_call: int = 0
    _last_t: float | None = None
    _resyncs: int = 0

    def __post_init__(self) -> None:
        self.proc.on_publish.add(self._on_publish)

    def _on_publish(self, frame: can.Message, content: FrameContent) -> None:
        self.check_content(content, f"published content at t={frame.timestamp!r}")

    def check_content(self, c: FrameContent, where: str) -> None:
        """Invariant 5 (and the content half of 4) on one content."""
        for name in ("k", "k_star", "demand", "mu_lower_bound", "age_s",
                     "calibration_fill_pct"):
            if not _finite_or_none(getattr(c, name)):
                raise Violation(f"{where}: content.{name} = {getattr(c, name)!r}")
        if c.qualifier is Qualifier.NO_DATA and c.friction_class is not FrictionClass.NOT_AVAILABLE:
            raise Violation(f"{where}: NO_DATA with class {c.friction_class.name}")
        if c.qualifier is Qualifier.FAULTY and c.friction_class is not FrictionClass.ERROR:
            raise Violation(f"{where}: FAULTY with class {c.friction_class.name}")

    def content_at(self, t: float) -> None:
        """Invariant 5 at an arbitrary finite time."""
        if math.isfinite(t):
            self.check_content(self.proc.content(t), f"content({t!r})")

    def frames(self, out: Sequence[can.Message], where: str) -> None:
        """Invariants 2, 3, 4, 6 and 7 on the frames one call returned."""
        if len(out) > MAX_FRAMES_PER_CALL:
            raise Violation(f"{where}: {len(out)} frames published by one call")
        self.max_per_call = max(self.max_per_call, len(out))
        resyncs = self.proc.stats.resyncs
        new_base = resyncs != self._resyncs
        self._resyncs = resyncs
        for i, f in enumerate(out):
            self.frame(f, where, new_base and i == 0)  # a resync frame comes first
        if self.published != self.proc.stats.frames:
            raise Violation(f"{where}: {self.proc.stats.frames} frames counted, "
                            f"{self.published} returned")

    def frame(self, f: can.Message, where: str, new_base: bool) -> None:
        """One published frame."""
        n = self.published
        self.published += 1
        t = f.timestamp
        where = f"{where}: published frame #{n} (t={t!r}, data={bytes(f.data).hex()})"
        if f.arbitration_id != OUT_ID or f.is_extended_id or len(f.data) != 8:
            raise Violation(f"{where}: ID 0x{f.arbitration_id:X}, {len(f.data)} bytes")
        if f.is_error_frame or f.is_remote_frame:
            raise Violation(f"{where}: error/remote frame")
        data = bytes(f.data)
        if data[0] != e2e_crc8(OUT_ID, data, 0, DATA_ID):
            raise Violation(f"{where}: bad CRC")
        try:
            raw = ROAD_FRICTION.decode(data, decode_choices=False, scaling=False)
            ROAD_FRICTION.decode(data, decode_choices=False)
        except Exception as exc:  # cantools refused it
            raise Violation(f"{where}: cantools cannot decode it ({exc!r})") from exc
        if raw["RoadFrictionCounter"] != n % 15:
            raise Violation(f"{where}: counter {raw['RoadFrictionCounter']}, expected {n % 15}")
        for name, value in raw.items():
            lo, hi, sna = RAW_LIMITS[name]
            if not (lo <= value <= hi or value == sna):
                raise Violation(f"{where}: {name} raw {value} outside [{lo}, {hi}]")
        q = Qualifier(raw["FrictionQualifier"])
        cls = FrictionClass(raw["FrictionClass"])
        if (cls is FrictionClass.ERROR) != (q is Qualifier.FAULTY):
            raise Violation(f"{where}: class {cls.name} with qualifier {q.name}")
        for name in ("ReferenceSlope", "CalibrationFill"):  # state: sent under every qualifier
            if raw[name] == SNA[name]:
                raise Violation(f"{where}: {name} not available")
        if cls in (FrictionClass.NOT_AVAILABLE, FrictionClass.ERROR):
            for name in ("SlipSlope", "EstimateAge"):  # no estimate behind the class
                if raw[name] != SNA[name]:
                    raise Violation(f"{where}: {name} = {raw[name]} with class {cls.name}")
        if q in (Qualifier.NO_DATA, Qualifier.FAULTY):
            want = FrictionClass.ERROR if q is Qualifier.FAULTY else FrictionClass.NOT_AVAILABLE
            if cls is not want:
                raise Violation(f"{where}: qualifier {q.name} with class {cls.name}")
            for name in ESTIMATE_SIGNALS:
                if raw[name] != SNA[name]:
                    raise Violation(f"{where}: {name} = {raw[name]} under {q.name}")
        if not math.isfinite(t):
            raise Violation(f"{where}: timestamp not finite")
        last = self._last_t
        if last is None or new_base:
            self.time_bases += 1
        elif t < last:
            raise Violation(f"{where}: timestamp goes back from {last!r} on one time base")
        if last is not None and t < last:
            self.backwards_published += 1
        self._last_t = t
        self.by_qualifier[q.name] = self.by_qualifier.get(q.name, 0) + 1
        self.by_class[cls.name] = self.by_class.get(cls.name, 0) + 1


# -- the random generator ----------------------------------------------------------------------

SPECIAL_TIMES = (math.nan, math.inf, -math.inf, -1.0, 0.0, -1e18, 1e18, 1e300, -0.0, 5e-324,
                 1.7e9, 2.0**53)


@dataclass
class Target:
    """One mapped message: where its mapped signals sit (for value mutations) and how its
    CRC/counter are formed (to get mutations past the integrity checks on purpose)."""

    frame_id: int
    extended: bool
    length: int
    message: Any  # cantools Message
    value_signals: tuple[str, ...]
    crc_signal: str | None
    counter_signal: str | None
    fix: Callable[[bytearray], None] | None


@functools.cache
def _vehicle_dbc(path: Path) -> Any:
    """cantools' reading of a vehicle DBC (the pipeline keeps only what it compiled)."""
    return cantools.database.load_file(str(path), strict=False)


def targets(proc: FrameProcessor) -> list[Target]:
    """The processor's mapped messages, with what a mutation needs to know about each."""
    db = _vehicle_dbc(proc.decoder.mapping.database.path)
    out = []
    for (fid, ext), spec in sorted(proc.decoder.mapping.messages.items()):
        msg = db.get_message_by_frame_id(fid)
        names = [sig.layout.name for _, sig in spec.wheels]
        names += [s.layout.name for s in (spec.velocity,) if s is not None]
        if spec.velocity_qualifier is not None:
            names.append(spec.velocity_qualifier[0].name)
        names += [s.name for s in (spec.brake_switch, spec.brake_pressure, spec.abs_active,
                                    spec.accel_pedal, spec.drive_torque) if s is not None]
        names += [s.layout.name for s in (spec.acceleration, spec.gnss_speed) if s is not None]
        fix = None
        if spec.checksum is not None:
            cs = spec.checksum

            def fix(data: bytearray, cs: Any = cs, fid: int = fid) -> None:
                # the checksum signal is one whole byte: recompute it over the mutated payload
                data[cs.byte] = cs.function(fid, data, cs.byte, cs.data_id)

        out.append(Target(fid, ext, spec.length, msg, tuple(names),
                          spec.checksum.layout.name if spec.checksum else None,
                          spec.counter.layout.name if spec.counter else None, fix))
    return out


class Generator:
    """Random inputs for one processor: the valid drive, damaged copies of it, and garbage.

    Each :meth:`next_action` returns ``("frame", msg)`` or ``("tick", t)``. The valid drive is
    replayed in a loop on a moving time offset; a "rebase" moves the offset (backwards, or a
    long jump ahead), so that the drive continues on the new time base and maneuvers happen on
    it too.
    """

    def __init__(self, proc: FrameProcessor, stream: Sequence[can.Message], rng: random.Random
                 ) -> None:
        self.rng = rng
        self.stream = stream
        self.targets = targets(proc)
        self.by_id = {(t.frame_id, t.extended): t for t in self.targets}
        span = stream[-1].timestamp - stream[0].timestamp
        self.span = span + 1.0
        self.i = 0
        self.offset = 0.0
        self.last_t = stream[0].timestamp
        self.counter_seq: dict[tuple[int, bool], int] = {}
        self.phase = "clean"
        self.daemon = False
        self.pending_tick: float | None = None
        self.phase_left = 0
        self.garbage_p = 0.0
        self.keep_time = 1.0
        self.phases: dict[str, int] = {}

    def _new_phase(self) -> None:
        """Clean stretches (long enough for whole maneuvers), light damage (a few per cent
        of frames, timestamps mostly right) and storms (garbage, time going everywhere)."""
        rng = self.rng
        r = rng.random()
        self.daemon = False
        if r < 0.25:
            self.phase, self.phase_left, self.garbage_p, self.keep_time = (
                "clean", rng.randint(200, 6000), 0.0, 1.0)
        elif r < 0.40:  # the daemon's loop: tick(clock) after every frame, the clock ahead
            self.phase, self.phase_left, self.garbage_p, self.keep_time = (
                "daemon", rng.randint(500, 6000), rng.choice((0.0, 0.01, 0.03)), 0.99)
            self.daemon = True
        elif r < 0.75:
            self.phase, self.phase_left, self.garbage_p, self.keep_time = (
                "light", rng.randint(500, 6000), rng.choice((0.005, 0.02, 0.05)), 0.97)
        else:
            self.phase, self.phase_left, self.garbage_p, self.keep_time = (
                "storm", rng.randint(20, 600), rng.choice((0.2, 0.4, 0.8)), 0.5)
        self.phases[self.phase] = self.phases.get(self.phase, 0) + 1

    # timestamps
    def _time(self, base: float) -> float:
        r = self.rng.random()
        if r < self.keep_time:
            return base
        r = self.rng.random()
        if r < 0.35:
            return self.last_t  # duplicate / burst of identical timestamps
        if r < 0.60:
            return base - self.rng.choice((1e-4, 0.005, 0.05, 0.15, 0.3, 2.0, 30.0, 1e6))
        if r < 0.80:
            return base + self.rng.choice((1e-4, 0.05, 0.2, 5.0, 11.0, 100.0, 1e6))
        return self.rng.choice(SPECIAL_TIMES)

    def _next_valid(self) -> can.Message:
        s = self.stream
        if self.i >= len(s):
            self.i = 0
            self.offset += self.span
        m = s[self.i]
        self.i += 1
        return self._shifted(m)

    def _shifted(self, m: can.Message) -> can.Message:
        return can.Message(timestamp=m.timestamp + self.offset, arbitration_id=m.arbitration_id,
                           is_extended_id=m.is_extended_id, data=m.data, channel=m.channel)

    def _mutated(self, base: can.Message) -> can.Message:
        """A damaged copy of a valid frame (the drive's position does not move)."""
        rng = self.rng
        tgt = self.by_id.get((base.arbitration_id, base.is_extended_id))
        data = bytearray(base.data)
        kind = rng.random()
        if tgt is not None and kind < 0.5 and tgt.value_signals:
            # one mapped signal set to a special raw: all ones (SNA), all ones − 1 (FAULT),
            # zero, one beyond the range, random bits
            raw = tgt.message.decode(bytes(data), decode_choices=False, scaling=False)
            name = rng.choice(tgt.value_signals)
            sig = tgt.message.get_signal_by_name(name)
            top = (1 << sig.length) - 1
            hi_raw = round((sig.maximum - sig.offset) / sig.scale) if sig.maximum is not None \
                else top
            raw[name] = rng.choice((top, top - 1, 0, min(top, hi_raw + 1), rng.randint(0, top)))
            if tgt.counter_signal is not None and rng.random() < 0.7:
                key = (tgt.frame_id, tgt.extended)
                c = self.counter_seq.get(key, raw[tgt.counter_signal])
                raw[tgt.counter_signal] = (c + rng.choice((1, 1, 1, 0, 2, 5))) % 15
                self.counter_seq[key] = raw[tgt.counter_signal]
            try:
                data = bytearray(tgt.message.encode(raw, scaling=False, strict=False))
            except Exception:
                return base
            if tgt.fix is not None and rng.random() < 0.8:
                tgt.fix(data)
        elif kind < 0.75:
            data = bytearray(rng.getrandbits(8) for _ in range(len(data)))
            if tgt is not None and tgt.fix is not None and rng.random() < 0.5:
                tgt.fix(data)
        elif kind < 0.85:
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)  # one bit flipped
        else:
            n = rng.choice((0, 1, 3, 7, 9, 12, 64))
            data = bytearray((data + bytes(64))[:n]) if n <= 8 else bytearray(
                rng.getrandbits(8) for _ in range(n))
        is_fd = len(data) > 8
        return can.Message(timestamp=self._time(base.timestamp), arbitration_id=base.arbitration_id,
                           is_extended_id=base.is_extended_id, data=bytes(data),
                           is_fd=is_fd, is_remote_frame=rng.random() < 0.05, check=False)

    def _garbage(self, t: float) -> can.Message:
        rng = self.rng
        r = rng.random()
        if r < 0.3:  # error frame with random class bits and controller status
            n = rng.randint(0, 8)
            data = bytes(rng.getrandbits(8) for _ in range(n))
            if rng.random() < 0.3:
                data = bytes(n)  # no details, as read back from a log
            return can.Message(timestamp=self._time(t), is_error_frame=True,
                               arbitration_id=rng.choice((0, rng.getrandbits(29),
                                                          rng.getrandbits(10))),
                               is_extended_id=rng.random() < 0.5, data=data, check=False)
        if r < 0.45 and self.targets:  # a mapped ID, random length and payload
            tgt = rng.choice(self.targets)
            fid, ext = tgt.frame_id, tgt.extended
            if rng.random() < 0.2:
                ext = not ext  # same number, other ID space: unmapped
        elif r < 0.55:
            fid, ext = rng.choice((0xB0, 0xC0, 0xD0, 0x3E0, 0xAA, 0xB4)), rng.random() < 0.3
        else:
            ext = rng.random() < 0.4
            fid = rng.getrandbits(29 if ext else 11)
        n = rng.choice((0, 1, 2, 4, 7, 8, 8, 8, 12, 64))
        return can.Message(timestamp=self._time(t), arbitration_id=fid, is_extended_id=ext,
                           data=bytes(rng.getrandbits(8) for _ in range(n)), is_fd=n > 8,
                           is_remote_frame=rng.random() < 0.1, check=False)

    def next_action(self) -> tuple[str, Any]:
        rng = self.rng
        if self.pending_tick is not None:
            t, self.pending_tick = self.pending_tick, None
            return "tick", t
        if self.phase_left <= 0:
            self._new_phase()
        self.phase_left -= 1
        r = rng.random()
        if r >= self.garbage_p:
            msg = self._next_valid()
        else:
            r = rng.random()
            if r < 0.45:
                msg = self._mutated(self._next_valid() if rng.random() < 0.5 else
                                    self._shifted(self.stream[max(0, self.i - 1)]))
            elif r < 0.85:
                msg = self._garbage(self.last_t)
            elif r < 0.97:
                return "tick", self._time(self.last_t + rng.random() * 0.2)
            else:  # rebase: the drive continues on a new time base
                self.offset += rng.choice((-3600.0, -100.0, -1.0, -0.15, 20.0, 1e5))
                msg = self._next_valid()
        if math.isfinite(msg.timestamp):
            self.last_t = msg.timestamp
            if self.daemon:
                self.pending_tick = msg.timestamp + rng.uniform(0.0, 0.06)
        return "frame", msg


# -- the run ----------------------------------------------------------------------------------


@contextlib.contextmanager
def watchdog(progress: Callable[[], int], stall_s: float = 5.0) -> Iterator[None]:
    """Raise :class:`Violation` in the main thread when ``progress()`` has not changed for
    ``stall_s`` (a hang inside ``process``/``tick``: pure Python, so the signal gets in)."""
    if not hasattr(signal, "setitimer"):
        yield
        return
    seen = [progress() - 1]

    def check(signum: int, frame: Any) -> None:
        now = progress()
        if now == seen[0]:
            raise Violation(f"no progress for {stall_s:g} s (a hang) at step {now}")
        seen[0] = now

    previous = signal.signal(signal.SIGALRM, check)
    signal.setitimer(signal.ITIMER_REAL, stall_s, stall_s)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


@dataclass
class RunResult:
    """Figures of one configuration's run."""

    config: str
    seed: int
    frames: int = 0
    ticks: int = 0
    published: int = 0
    time_bases: int = 0
    backwards_published: int = 0
    maneuvers: int = 0
    max_per_call: int = 0
    elapsed_s: float = 0.0
    by_qualifier: dict[str, int] = field(default_factory=dict)
    by_class: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    phases: dict[str, int] = field(default_factory=dict)
    violation: str | None = None


def fuzz(config: str, frames: int, seed: int, content_every: int = 97) -> RunResult:
    """Run ``frames`` frames (plus the ticks in between) through a fresh processor."""
    proc = build_processor(config)
    oracle = Oracle(proc)
    maneuvers = 0

    def count(_: Any) -> None:
        nonlocal maneuvers
        maneuvers += 1

    proc.estimator.on_maneuver.add(count)
    gen = Generator(proc, valid_stream(config), random.Random(seed))
    res = RunResult(config, seed)
    start = time.perf_counter()
    step = 0
    action: tuple[str, Any] = ("none", None)
    try:
        with watchdog(lambda: step):
            while res.frames < frames:
                step += 1
                action = gen.next_action()
                kind, arg = action
                if kind == "tick":
                    res.ticks += 1
                    oracle.frames(proc.tick(arg), f"step {step} tick({arg!r})")
                else:
                    res.frames += 1
                    oracle.frames(proc.process(arg), f"step {step} process")
                    if step % content_every == 0:
                        oracle.content_at(arg.timestamp)
    except Exception as exc:
        what = _describe_action(action)
        kind = "violation" if isinstance(exc, Violation) else f"exception {exc!r}"
        res.violation = (f"{config}, seed {seed}, step {step}: {kind}: {exc}; input: {what}")
    res.elapsed_s = time.perf_counter() - start
    res.published = oracle.published
    res.time_bases = oracle.time_bases
    res.backwards_published = oracle.backwards_published
    res.max_per_call = oracle.max_per_call
    res.maneuvers = maneuvers
    res.by_qualifier = dict(sorted(oracle.by_qualifier.items()))
    res.by_class = dict(sorted(oracle.by_class.items()))
    res.dropped = dict(sorted(proc.decoder.stats.dropped.items()))
    res.phases = dict(sorted(gen.phases.items()))
    return res


def _describe_action(action: tuple[str, Any]) -> str:
    kind, arg = action
    if kind == "tick":
        return f"tick({arg!r})"
    if isinstance(arg, can.Message):
        flags = "".join(f for f, on in (("E", arg.is_error_frame), ("R", arg.is_remote_frame),
                                        ("X", arg.is_extended_id), ("F", arg.is_fd)) if on)
        return (f"Message(t={arg.timestamp!r}, id=0x{arg.arbitration_id:X}, flags={flags!r}, "
                f"data={bytes(arg.data).hex()!r})")
    return repr(action)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--frames", type=int, default=1_000_000,
                        help="frames in total, split over the configurations")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--config", action="append", choices=tuple(CONFIGS),
                        help="run only these (repeatable; default: every available one)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    names = args.config or available_configs()
    missing = [n for n in names if n not in available_configs()]
    if missing:
        print(f"fuzz_frames: {', '.join(missing)}: {RAV4_DIR} is absent", file=sys.stderr)
        return 2
    per = math.ceil(args.frames / len(names))
    results = []
    for name in names:
        valid_stream(name)  # build the drive outside the timed part
        res = fuzz(name, per, args.seed)
        results.append(res)
        if not args.json:
            rate = res.frames / res.elapsed_s if res.elapsed_s else 0.0
            print(f"{name:10s} seed {res.seed}: {res.frames:,} frames + {res.ticks:,} ticks in "
                  f"{res.elapsed_s:.1f} s ({rate:,.0f} frames/s); published {res.published:,} "
                  f"frames checked ({res.time_bases:,} time bases, "
                  f"{res.backwards_published:,} re-based backwards, at most "
                  f"{res.max_per_call} per call); {res.maneuvers:,} maneuvers")
            print(f"{'':10s} qualifiers {res.by_qualifier}; classes {res.by_class}")
            print(f"{'':10s} dropped {res.dropped}; phases {res.phases}")
            if res.violation:
                print(f"VIOLATION {res.violation}")
    total = sum(r.frames for r in results)
    checked = sum(r.published for r in results)
    wall = sum(r.elapsed_s for r in results)
    bad = [r.violation for r in results if r.violation]
    if args.json:
        print(json.dumps({"frames": total, "published_checked": checked, "elapsed_s": wall,
                          "violations": bad, "runs": [r.__dict__ for r in results]}))
    else:
        print(f"total: {total:,} frames tried, {checked:,} published frames checked, "
              f"{wall:.1f} s, {len(bad)} violation(s)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
