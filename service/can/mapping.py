"""The role mapping: configuration roles (wheel speeds, velocity, brake, output) resolved against
the DBC files, checked once at start-up, compiled for the per-frame path.

Every problem is collected as ``(field, message)`` — ``field`` is the config key path, e.g.
``can.wheels.fl.signal`` — so that one :class:`service.errors.ConfigError` lists all of them.
A problem of the DBC's own content is located in the DBC: its field reads
``PATH:LINE: can.wheels.fl.signal``.

What the DBC says is checked before it is used, as the configuration's values are: every
message the product reads or writes has a frame ID no other message of its DBC has, a length a
CAN frame can have and, where given, a ``GenMsgCycleTime`` a car's message can have
(:data:`service.config.INPUT_CYCLE_S`, :data:`service.config.OUTPUT_CYCLE_S`) and an
``E2EDataID`` of 16 bits; every signal it reads or writes has a finite, non-zero factor and a
finite offset and range (the output's a positive factor, a "not available" raw value inside
its bits); a speed signal resolves 1 km/h or finer and reaches 72 km/h. Across the two DBCs
(:func:`build_mappings`), the published frame's ID is no input's and no other message's of the
vehicle DBC: two senders on one ID break both frames.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from service.can.checksums import CHECKSUMS, ChecksumFunction
from service.can.database import (
    CAN_LENGTHS,
    PROJECT_DBC,
    DbcSource,
    LoadedDatabase,
    cycle_time_ms,
    e2e_data_id,
    load_dbc,
)
from service.can.signals import SignalLayout, layout_of
from service.can.units import SpeedUnit, normalise_unit, to_mps_factor
from service.config import (
    INPUT_CYCLE_S,
    OUTPUT_CYCLE_S,
    WHEELS,
    CanConfig,
    Config,
    MessageConfig,
    VelocitySignalConfig,
)
from service.errors import ConfigError
from service.spelling import did_you_mean

log = logging.getLogger(__name__)

Problem = tuple[str, str]


@dataclass(frozen=True, slots=True)
class ScaledSignal:
    """A signal and the factor that turns its physical value into SI (m/s)."""

    layout: SignalLayout
    to_si: float


@dataclass(frozen=True, slots=True)
class CounterSpec:
    """An alive counter signal and its sequence rule."""

    layout: SignalLayout
    modulus: int
    max_delta: int


@dataclass(frozen=True, slots=True)
class ChecksumSpec:
    """A checksum signal, its algorithm, the byte it occupies and its E2E data ID."""

    layout: SignalLayout
    algorithm: str
    function: ChecksumFunction
    byte: int
    data_id: int


@dataclass(frozen=True, slots=True)
class MappedMessage:
    """One input message with every role it carries, compiled for decoding."""

    name: str
    frame_id: int
    is_extended: bool
    length: int
    cycle_s: float
    timeout_s: float
    big_endian: bool
    little_endian: bool
    wheels: tuple[tuple[int, ScaledSignal], ...]
    velocity: ScaledSignal | None
    velocity_qualifier: tuple[SignalLayout, frozenset[int]] | None
    brake_switch: SignalLayout | None
    brake_pressure: SignalLayout | None
    abs_active: SignalLayout | None
    counter: CounterSpec | None
    checksum: ChecksumSpec | None
    acceleration: ScaledSignal | None = None
    """Longitudinal acceleration; ``to_si`` includes the configured sign (m/s², forward +)."""
    acceleration_offset: float = 0.0
    gnss_speed: ScaledSignal | None = None
    accel_pedal: SignalLayout | None = None
    drive_torque: SignalLayout | None = None
    position: tuple[SignalLayout, SignalLayout, SignalLayout | None] | None = None
    """(latitude, longitude, fix quality) in degrees and the receiver's raw code."""


@dataclass(frozen=True)
class InputMapping:
    """Every mapped input message, keyed by ``(frame_id, is_extended)``."""

    messages: dict[tuple[int, bool], MappedMessage]
    wheel_messages: tuple[tuple[int, bool], ...]
    velocity_message: tuple[int, bool] | None
    brake_message: tuple[int, bool] | None
    database: DbcSource
    acceleration_message: tuple[int, bool] | None = None
    gnss_message: tuple[int, bool] | None = None
    drive_message: tuple[int, bool] | None = None
    velocity_is_ground: bool = True
    position_message: tuple[int, bool] | None = None
    """``can.velocity`` is an independent ground speed (not the ABS unit's wheel-based one)."""

    @property
    def mapped_ids(self) -> frozenset[tuple[int, bool]]:
        """``(frame_id, is_extended)`` of every mapped message: the one definition of which
        frames are inputs. The daemon's kernel filter (:meth:`can_filters`), replay's
        :class:`service.io.can_log.IdFilter` and the decoder all take it from here."""
        return frozenset(self.messages)

    def can_filters(self) -> list[dict[str, Any]]:
        """Kernel receive filters (python-can's ``can_filters`` format) for the mapped IDs."""
        return [
            {
                "can_id": fid,
                "can_mask": 0x1FFFFFFF if ext else 0x7FF,
                "extended": ext,
            }
            for fid, ext in sorted(self.mapped_ids)
        ]


@dataclass(frozen=True, slots=True)
class OutputSignal:
    """One signal of the output frame: raw limits and the "not available" raw value."""

    layout: SignalLayout
    min_raw: int
    max_raw: int
    sna_raw: int | None


@dataclass(frozen=True)
class OutputSpec:
    """The output message resolved from its DBC."""

    message: Any  # cantools Message
    name: str
    frame_id: int
    is_extended: bool
    length: int
    cycle_s: float
    data_id: int
    signals: dict[str, OutputSignal]
    crc_byte: int
    database: DbcSource


MAX_SPEED_STEP_MPS = 1 / 3.6
"""A speed signal coarser than 1 km/h per raw step cannot show a brake's slip (0.5-5 %)."""
MIN_SPEED_RANGE_MPS = 72 / 3.6
"""A speed signal must reach at least 72 km/h."""
MAX_TIMEOUT_S = 60.0
"""An input older than a minute is no car's present state, whatever its cycle."""
OUTPUT_LENGTHS = range(1, 9)
"""The published frame is a classic CAN frame."""


def _message(db: LoadedDatabase, name: str, field: str, problems: list[Problem],
             lengths: Any = CAN_LENGTHS) -> Any:
    try:
        msg = db.db.get_message_by_name(name)
    except KeyError:
        names = [m.name for m in db.db.messages]
        problems.append((field, f"no message {name!r} in {db.path}{did_you_mean(name, names)}"))
        return None
    others = db.others_on_id(msg)
    if others:  # the frames of one ID cannot be told apart; cantools keeps one silently
        named = ", ".join(
            f"{o.name} ({db.where(o)})" if o.name != name else f"again at {db.where(o, nth=1)}"
            for o in others)
        problems.append((f"{db.where(msg)}: {field}", f"{name} (0x{msg.frame_id:X}) is not "
                         f"the only message of its frame ID or name: {named}; a frame of that "
                         "ID cannot be told apart: remove or renumber one of them"))
        return None
    if int(msg.length) not in lengths:
        problems.append((f"{db.where(msg)}: {field}", f"{name} is {msg.length} bytes long; a "
                         f"{'classic CAN' if lengths is OUTPUT_LENGTHS else 'CAN or CAN FD'} "
                         f"frame is {_lengths_text(lengths)} bytes"))
        return None
    return msg


def _lengths_text(lengths: Any) -> str:
    return "1-8" if lengths is OUTPUT_LENGTHS else "0-8, 12, 16, 20, 24, 32, 48 or 64"


def _check_signals(db: LoadedDatabase, msg: Any, layouts: list[SignalLayout], field: str,
                   problems: list[Problem], output: bool = False) -> None:
    """Every mapped signal's scaling is a number the product can compute with: a factor of
    0 makes every raw value the same speed (and the output's encoder divide by zero)."""
    for lay in layouts:
        where = f"{db.where(msg, lay.name)}: {field}"
        bounds = [b for b in (lay.minimum, lay.maximum) if b is not None]
        if not (math.isfinite(lay.scale) and math.isfinite(lay.offset)
                and all(math.isfinite(b) for b in bounds)):
            problems.append((where, f"signal {lay.name} has factor {lay.scale:g}, offset "
                             f"{lay.offset:g}, range [{lay.minimum}|{lay.maximum}]: not finite"))
        elif lay.scale == 0 or (output and lay.scale < 0):
            problems.append((where, f"signal {lay.name} has factor {lay.scale:g}: every raw "
                             "value must scale to its own value (a factor "
                             f"{'> 0' if output else 'other than 0'})"))
        elif lay.minimum is not None and lay.maximum is not None and lay.minimum > lay.maximum:
            problems.append((where, f"signal {lay.name} has the range [{lay.minimum:g}|"
                             f"{lay.maximum:g}]: its minimum is above its maximum"))


def _check_speed_signal(db: LoadedDatabase, msg: Any, lay: SignalLayout, to_si: float,
                        field: str, problems: list[Problem]) -> None:
    """A speed signal must resolve a brake's slip and reach a car's speed."""
    step = abs(lay.scale * to_si)
    if not math.isfinite(step) or step == 0:
        return  # reported by _check_signals
    raws = (-lay.sign_bit, lay.sign_bit - 1) if lay.sign_bit else (0, lay.mask)
    reach = max(abs(lay.physical(r) * to_si) for r in raws)
    if lay.maximum is not None:
        reach = min(reach, abs(lay.maximum * to_si))
    where = f"{db.where(msg, lay.name)}: {field}"
    if step > MAX_SPEED_STEP_MPS:
        problems.append((where, f"signal {lay.name} steps by {step * 3.6:.3g} km/h per raw "
                         "value; a speed coarser than 1 km/h cannot show a brake's slip"))
    elif reach < MIN_SPEED_RANGE_MPS:
        problems.append((where, f"signal {lay.name} reaches only {reach * 3.6:.3g} km/h; a "
                         "car's speed signal reaches at least 72 km/h"))


def _cycle_s(db: LoadedDatabase, msg: Any, field: str, bounds: tuple[float, float],
             problems: list[Problem]) -> float | None:
    """The DBC's ``GenMsgCycleTime`` in s if it is one a car's message can have (``None``:
    not given, or reported as a problem)."""
    ms = cycle_time_ms(msg)
    if ms is None:
        return None
    lo, hi = bounds
    if isinstance(ms, str) or not lo <= ms / 1000.0 <= hi:
        shown = ms if isinstance(ms, str) else f"{ms:g}"
        problems.append((f"{db.where(msg, attribute='GenMsgCycleTime')}: {field}",
                         f"{msg.name} has GenMsgCycleTime {shown} ms; a car's message repeats "
                         f"every {lo * 1000:g}-{hi * 1000:g} ms (set {field} to override the "
                         "DBC)"))
        return None
    return ms / 1000.0


def _data_id(db: LoadedDatabase, msg: Any, field: str, problems: list[Problem]) -> int | None:
    """The DBC's ``E2EDataID`` if it is a 16-bit data ID (``None``: not given, or reported)."""
    value = e2e_data_id(msg)
    if isinstance(value, str):
        problems.append((f"{db.where(msg, attribute='E2EDataID')}: {field}",
                         f"{msg.name} has E2EDataID {value}; an E2E data ID is an integer "
                         f"0-65535 (0x0000-0xFFFF); set {field} to override the DBC"))
        return None
    return value


def _layout(
    msg: Any, signal: str, field: str, problems: list[Problem], hint: str = ""
) -> SignalLayout | None:
    names = [s.name for s in msg.signals]
    if signal not in names:
        problems.append(
            (field, f"no signal {signal!r} in message {msg.name}"
             f"{did_you_mean(signal, names, hint)}")
        )
        return None
    try:
        return layout_of(msg.get_signal_by_name(signal), int(msg.length))
    except ValueError as exc:
        problems.append((field, str(exc)))
        return None


def _crc_byte(layout: SignalLayout) -> int | None:
    """Index of the byte a whole-byte signal occupies, or ``None`` if it is not one byte."""
    if layout.mask != 0xFF or layout.shift % 8:
        return None
    byte = layout.shift // 8
    return layout.length_bytes - 1 - byte if layout.big_endian else byte


def _speed_factor(
    layout: SignalLayout, unit: SpeedUnit | None, radius: float, field: str,
    problems: list[Problem],
) -> float:
    resolved = unit or normalise_unit(layout.unit)
    if resolved is None:
        problems.append(
            (field, f"signal {layout.name} has unit {layout.unit!r} in the DBC, which is not a "
             "known speed unit; set unit: km/h, m/s, mph, rad/s or rpm")
        )
        return 1.0
    return to_mps_factor(resolved, radius)


_ACCEL_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "mps2": 1.0, "g": 9.80665}


def _accel_factor(
    layout: SignalLayout, unit: str | None, field: str, problems: list[Problem]
) -> float:
    """Factor from the signal's physical unit to m/s² (configured unit, else the DBC's)."""
    name = (unit or layout.unit or "").strip().lower().replace(" ", "")
    factor = _ACCEL_UNITS.get(name)
    if factor is None:
        problems.append((field, f"signal {layout.name} has unit {layout.unit!r} in the DBC, "
                         "which is not an acceleration unit; set unit: m/s^2 or g"))
        return 1.0
    return factor


def _resolve_dbc(config_path: Path | None, value: str) -> Path:
    path = Path(value).expanduser()
    if not path.is_absolute() and config_path is not None:
        path = config_path.resolve().parent / path
    return path.resolve()


@dataclass
class _Roles:
    """The signals mapped into one input message, while the mapping is resolved."""

    msg: Any
    wheels: list[tuple[int, ScaledSignal]] = field(default_factory=list)
    velocity: ScaledSignal | None = None
    qualifier: tuple[SignalLayout, frozenset[int]] | None = None
    switch: SignalLayout | None = None
    pressure: SignalLayout | None = None
    abs: SignalLayout | None = None
    accel: ScaledSignal | None = None
    gnss: ScaledSignal | None = None
    pedal: SignalLayout | None = None
    torque: SignalLayout | None = None
    lat: SignalLayout | None = None
    lon: SignalLayout | None = None
    fix: SignalLayout | None = None

    def layouts(self) -> list[SignalLayout]:
        """Every mapped signal's layout (their bits must not overlap)."""
        out = [s.layout for _, s in self.wheels]
        if self.velocity is not None:
            out.append(self.velocity.layout)
        if self.qualifier is not None:
            out.append(self.qualifier[0])
        out += [x for x in (self.switch, self.pressure, self.abs, self.pedal, self.torque,
                            self.lat, self.lon, self.fix) if x]
        out += [x.layout for x in (self.accel, self.gnss) if x]
        return out


class _Resolver:
    """What every role's resolver shares: the DBC, the problems found so far, and the
    messages roles were mapped into (a message refused once is reported once)."""

    def __init__(self, config: Config, db: LoadedDatabase) -> None:
        self.config = config
        self.db = db
        self.problems: list[Problem] = []
        self.roles: dict[str, _Roles] = {}
        self.refused: set[str] = set()

    def entry(self, name: str, field: str) -> _Roles | None:
        """The roles of message ``name`` (``field``: the config key naming it)."""
        if name in self.roles:
            return self.roles[name]
        msg = None if name in self.refused else _message(self.db, name, field, self.problems)
        if msg is None:
            self.refused.add(name)
            return None
        self.roles[name] = _Roles(msg)
        return self.roles[name]

    def layout(self, entry: _Roles, signal: str, field: str, hint: str = ""
               ) -> SignalLayout | None:
        return _layout(entry.msg, signal, field, self.problems, hint)


# -- one resolver per role ------------------------------------------------------------------


def _ground_speed_problems(config: Config, problems: list[Problem]) -> None:
    """Braking verdicts need exactly one source of ground speed."""
    can_cfg = config.can
    refs = config.estimator.velocity.reference_wheels
    if refs and can_cfg.velocity is not None:
        problems.append(("can.velocity", "set, but estimator.velocity.reference_wheels "
                         f"({', '.join(refs)}) already gives the velocity; remove one of them"))
    ground = can_cfg.velocity is not None and can_cfg.velocity.kind == "ground"
    if not refs and not ground and can_cfg.acceleration is None:
        what = ("can.velocity is the ABS unit's wheel-based speed, which slips with the "
                "braked wheels" if can_cfg.velocity is not None else
                "estimator.velocity.reference_wheels is empty and nothing else is mapped")
        problems.append(("can.acceleration", f"braking verdicts need a ground speed: {what}; "
                         "map `acceleration` (the ground-speed observer) or an independent "
                         "`velocity` (kind: ground)"))
    if refs and can_cfg.acceleration is not None:
        problems.append(("can.acceleration", "set, but estimator.velocity.reference_wheels "
                         f"({', '.join(refs)}) already gives the ground speed; remove one"))


def _resolve_wheels(r: _Resolver) -> None:
    radii = r.config.estimator.vehicle.effective_radius_m.as_tuple()
    for i, wheel in enumerate(WHEELS):
        wcfg = r.config.can.wheels[wheel]
        base = f"can.wheels.{wheel}"
        entry = r.entry(wcfg.message, f"{base}.message")
        if entry is None:
            continue
        layout = r.layout(entry, wcfg.signal, f"{base}.signal", wheel)
        if layout is not None:
            factor = _speed_factor(layout, wcfg.unit, radii[i], f"{base}.unit", r.problems)
            _check_speed_signal(r.db, entry.msg, layout, factor, f"{base}.signal", r.problems)
            entry.wheels.append((i, ScaledSignal(layout, factor)))


def _resolve_speed(r: _Resolver, vcfg: VelocitySignalConfig, base: str, gnss: bool) -> None:
    """``can.velocity`` or ``can.gnss_speed``: a linear speed, with an optional qualifier
    (velocity only)."""
    entry = r.entry(vcfg.message, f"{base}.message")
    if entry is None:
        return
    problems = r.problems
    layout = r.layout(entry, vcfg.signal, f"{base}.signal")
    unit = vcfg.unit or (normalise_unit(layout.unit) if layout is not None else None)
    if layout is not None and unit in ("rad/s", "rpm"):
        problems.append((f"{base}.unit", f"{layout.name} is in {unit}: a ground "
                         "speed must be a linear speed (km/h, m/s or mph)"))
    elif layout is not None:
        scaled = ScaledSignal(layout, _speed_factor(layout, vcfg.unit, 1.0, f"{base}.unit",
                                                    problems))
        if gnss:
            entry.gnss = scaled
        else:
            entry.velocity = scaled
        _check_speed_signal(r.db, entry.msg, layout, scaled.to_si, f"{base}.signal", problems)
    if vcfg.qualifier is None:
        return
    if gnss:
        problems.append((f"{base}.qualifier", "not supported for the GNSS speed"))
        return
    q = r.layout(entry, vcfg.qualifier.signal, f"{base}.qualifier.signal")
    beyond = [raw for raw in vcfg.qualifier.ok_raw if q is not None and raw > q.mask]
    if beyond:
        problems.append((f"{base}.qualifier.ok_raw", f"{beyond} can never be raw values "
                         f"of {vcfg.qualifier.signal} (0-{q.mask if q else 0}): the "
                         "speed would never count as valid"))
    elif q is not None:
        entry.qualifier = (q, frozenset(vcfg.qualifier.ok_raw))


def _resolve_acceleration(r: _Resolver) -> None:
    acfg = r.config.can.acceleration
    if acfg is None:
        return
    entry = r.entry(acfg.message, "can.acceleration.message")
    if entry is None:
        return
    layout = r.layout(entry, acfg.signal, "can.acceleration.signal")
    if layout is not None and acfg.valid_range is not None:
        layout = replace(layout, minimum=acfg.valid_range[0], maximum=acfg.valid_range[1])
    if layout is not None:
        factor = _accel_factor(layout, acfg.unit, "can.acceleration.unit", r.problems)
        entry.accel = ScaledSignal(layout, factor * acfg.sign)


def _resolve_layouts(r: _Resolver, message: str, base: str,
                     signals: tuple[tuple[str, str, str | None], ...]) -> None:
    """Plain signals of one message: ``(attribute of _Roles, config key, signal name)``."""
    entry = r.entry(message, f"{base}.message")
    if entry is None:
        return
    for attr, key, signal in signals:
        if signal is not None:
            setattr(entry, attr, r.layout(entry, signal, f"{base}.{key}"))


def _resolve_drive(r: _Resolver) -> None:
    dcfg = r.config.can.drive
    if dcfg is not None:
        _resolve_layouts(r, dcfg.message, "can.drive", (
            ("pedal", "accel_pedal", dcfg.accel_pedal),
            ("torque", "drive_torque", dcfg.drive_torque)))


DEGREE_UNITS = frozenset({"", "deg", "degree", "degrees", "°", "deg n", "deg e"})
"""Units a latitude or longitude signal may carry in a DBC (none: degrees assumed)."""


def _resolve_position(r: _Resolver) -> None:
    pcfg = r.config.can.position
    if pcfg is None:
        return
    _resolve_layouts(r, pcfg.message, "can.position", (
        ("lat", "latitude", pcfg.latitude), ("lon", "longitude", pcfg.longitude),
        ("fix", "fix", pcfg.fix)))
    entry = r.roles.get(pcfg.message)
    if entry is None:
        return
    for key, lay, bound in (("latitude", entry.lat, 90.0), ("longitude", entry.lon, 180.0)):
        if lay is None:
            continue
        unit = (lay.unit or "").strip().lower()
        if unit not in DEGREE_UNITS:
            r.problems.append((f"can.position.{key}", f"{lay.name} is in {lay.unit!r}: a "
                               "position must be in degrees"))
        # The signal must reach the whole range (a truncated one would fold positions).
        raw_lo, raw_hi = (-lay.sign_bit, lay.sign_bit - 1) if lay.sign_bit else (0, lay.mask)
        top = min(abs(lay.physical(raw_lo)), abs(lay.physical(raw_hi)))
        if top < bound - abs(lay.scale):
            r.problems.append((f"can.position.{key}", f"{lay.name} reaches only ±{top:g}°, "
                               f"a {key} needs ±{bound:g}°"))


def _resolve_brake(r: _Resolver) -> None:
    bcfg = r.config.can.brake
    if bcfg is not None:
        _resolve_layouts(r, bcfg.message, "can.brake", (
            ("switch", "switch", bcfg.switch), ("pressure", "pressure", bcfg.pressure),
            ("abs", "abs_active", bcfg.abs_active)))


def _resolve_integrity(r: _Resolver, name: str, entry: _Roles, mcfg: MessageConfig,
                       layouts: list[SignalLayout]
                       ) -> tuple[CounterSpec | None, ChecksumSpec | None]:
    """``can.messages.NAME.counter`` and ``.checksum`` (their layouts join ``layouts``)."""
    field = f"can.messages.{name}"
    problems = r.problems
    counter = checksum = None
    if mcfg.counter is not None:
        lay = r.layout(entry, mcfg.counter.signal, f"{field}.counter.signal")
        if lay is not None:
            if mcfg.counter.modulus > lay.mask + 1:
                problems.append((f"{field}.counter.modulus", f"{lay.name} has only "
                                 f"{lay.mask + 1} values"))
            counter = CounterSpec(lay, mcfg.counter.modulus, mcfg.counter.max_delta)
            layouts.append(lay)
    if mcfg.checksum is not None:
        ccfg = mcfg.checksum
        lay = r.layout(entry, ccfg.signal, f"{field}.checksum.signal")
        if lay is not None:
            byte = _crc_byte(lay)
            data_id = (ccfg.data_id if ccfg.data_id is not None else
                       _data_id(r.db, entry.msg, f"{field}.checksum.data_id", problems))
            if byte is None:
                problems.append((f"{field}.checksum.signal",
                                 f"{lay.name} does not occupy exactly one byte"))
            elif ccfg.algorithm == "e2e_crc8_j1850" and data_id is None:
                problems.append((f"{field}.checksum.data_id", f"no data_id given and "
                                 f"the DBC has no E2EDataID attribute for {name}"))
            else:
                checksum = ChecksumSpec(lay, ccfg.algorithm, CHECKSUMS[ccfg.algorithm],
                                        byte, data_id or 0)
                layouts.append(lay)
    return counter, checksum


def _mapped_message(r: _Resolver, name: str, entry: _Roles) -> MappedMessage:
    """One input message compiled: cycle, timeout, integrity checks and every role."""
    config, db, problems = r.config, r.db, r.problems
    msg = entry.msg
    mcfg = config.can.messages.get(name, MessageConfig())
    field = f"can.messages.{name}"
    cycle = mcfg.cycle_time_s
    if cycle is None:
        cycle = _cycle_s(db, msg, f"{field}.cycle_time_s", INPUT_CYCLE_S, problems)
    if cycle is None and entry.wheels:
        cycle = config.estimator.sampling.period_s
    if cycle is None:
        problems.append((f"{field}.cycle_time_s", f"the DBC gives no GenMsgCycleTime for "
                         f"{name}; set can.messages.{name}.cycle_time_s"))
        cycle = 1.0
    layouts = entry.layouts()
    counter, checksum = _resolve_integrity(r, name, entry, mcfg, layouts)
    _check_signals(db, msg, layouts, field, problems)
    _check_timing(config, name, bool(entry.wheels), cycle, mcfg, field, problems)
    acfg = config.can.acceleration
    return MappedMessage(
        name=name,
        frame_id=int(msg.frame_id),
        is_extended=bool(msg.is_extended_frame),
        length=int(msg.length),
        cycle_s=cycle,
        timeout_s=cycle * mcfg.timeout_cycles,
        big_endian=any(lay.big_endian for lay in layouts),
        little_endian=any(not lay.big_endian for lay in layouts),
        wheels=tuple(entry.wheels),
        velocity=entry.velocity,
        velocity_qualifier=entry.qualifier,
        brake_switch=entry.switch,
        brake_pressure=entry.pressure,
        abs_active=entry.abs,
        counter=counter,
        checksum=checksum,
        acceleration=entry.accel,
        acceleration_offset=(acfg.offset_mps2 if entry.accel is not None and acfg is not None
                             else 0.0),
        gnss_speed=entry.gnss,
        accel_pedal=entry.pedal,
        drive_torque=entry.torque,
        position=((entry.lat, entry.lon, entry.fix)
                  if entry.lat is not None and entry.lon is not None else None),
    )


def build_input_mapping(
    config: Config, config_path: Path | None = None, db: LoadedDatabase | None = None
) -> InputMapping:
    """Resolve ``config.can`` against its DBC: each role by its resolver, then each message
    the roles landed in (cycle, integrity, layout and timing checks).

    Raises:
        ConfigError: one line per problem, each naming the config field.
    """
    can_cfg: CanConfig = config.can
    if db is None:
        path = PROJECT_DBC if can_cfg.dbc is None else _resolve_dbc(config_path, can_cfg.dbc)
        db = load_dbc(path, "can.dbc")
    r = _Resolver(config, db)
    _ground_speed_problems(config, r.problems)
    _resolve_wheels(r)
    if can_cfg.velocity is not None:
        _resolve_speed(r, can_cfg.velocity, "can.velocity", gnss=False)
    if can_cfg.gnss_speed is not None:
        _resolve_speed(r, can_cfg.gnss_speed, "can.gnss_speed", gnss=True)
    _resolve_acceleration(r)
    _resolve_drive(r)
    _resolve_brake(r)
    _resolve_position(r)
    for name in can_cfg.messages:
        if name not in r.roles and name not in r.refused:
            r.problems.append((f"can.messages.{name}", f"message {name!r} carries no mapped "
                               "signal (map a wheel, velocity, acceleration, brake or drive "
                               "signal in it, or remove it)"))

    messages: dict[tuple[int, bool], MappedMessage] = {}
    wheel_keys: list[tuple[int, bool]] = []
    velocity_key = brake_key = accel_key = gnss_key = drive_key = position_key = None
    for name, entry in r.roles.items():
        mapped = _mapped_message(r, name, entry)
        key = (mapped.frame_id, mapped.is_extended)
        messages[key] = mapped
        if mapped.wheels:
            wheel_keys.append(key)
        if mapped.velocity is not None:
            velocity_key = key
        if can_cfg.brake is not None and name == can_cfg.brake.message:
            brake_key = key
        if mapped.acceleration is not None:
            accel_key = key
        if mapped.gnss_speed is not None:
            gnss_key = key
        if mapped.accel_pedal is not None or mapped.drive_torque is not None:
            drive_key = key
        if mapped.position is not None:
            position_key = key
    if r.problems:
        raise ConfigError([f"{field}: {text}" for field, text in r.problems])
    ground = can_cfg.velocity is not None and can_cfg.velocity.kind == "ground"
    return InputMapping(messages, tuple(wheel_keys), velocity_key, brake_key, db.source,
                        accel_key, gnss_key, drive_key, ground, position_key)


def ground_speed_source(config: Config, mapping: InputMapping) -> str:
    """One line on where the estimator's ground speed comes from with this mapping, and what
    the estimator can do with it (``check-config`` prints it)."""
    refs = config.estimator.velocity.reference_wheels
    if refs:
        return (f"ground speed: the free-rolling wheels {', '.join(refs)} (the thesis's "
                "setup): braking verdicts on the braked wheels")
    if mapping.acceleration_message is None:
        return ("ground speed: the independent sensor can.velocity: braking verdicts on "
                "every braked wheel")
    extra = []
    if mapping.velocity_message is not None and mapping.velocity_is_ground:
        extra.append("can.velocity")
    if mapping.gnss_message is not None:
        extra.append("can.gnss_speed")
    helpers = f", corrected by {' and '.join(extra)}" if extra else ""
    drive = config.estimator.vehicle.drive
    between = ("the undriven axle between brakes" if drive != "all" else
               "all wheels while neither braking nor driving (all-wheel drive)")
    signals = []
    if mapping.brake_message is None:
        signals.append("no brake signal: braking inferred from the deceleration")
    if mapping.drive_message is None:
        signals.append("no pedal/torque signal: driving inferred from the acceleration")
    note = f" ({'; '.join(signals)})" if signals else ""
    return (f"ground speed: the observer, can.acceleration integrated through each brake, its "
            f"offset learned from {between}{helpers}: braking verdicts on every braked wheel, "
            f"withheld when its uncertainty is too large for the slip{note}")


def _check_timing(config: Config, name: str, has_wheels: bool, cycle: float,
                  mcfg: MessageConfig, field: str, problems: list[Problem]) -> None:
    """A message's freshness must be a car's, and wheel speeds must come often enough that
    consecutive samples do not restart the filters."""
    timeout = cycle * mcfg.timeout_cycles
    if timeout > MAX_TIMEOUT_S:
        problems.append((f"{field}.timeout_cycles", f"{name} would count as fresh for "
                         f"{timeout:g} s ({mcfg.timeout_cycles:g} cycles of {cycle:g} s); at "
                         f"most {MAX_TIMEOUT_S:g} s"))
    max_gap = config.estimator.sampling.max_gap_s
    if has_wheels and 1.5 * cycle > max_gap:
        problems.append((f"{field}.cycle_time_s", f"{name} carries wheel speeds every "
                         f"{cycle:g} s, but estimator.sampling.max_gap_s is {max_gap:g} s: "
                         "every sample would restart the filters (max_gap_s must be at least "
                         "1.5 cycles)"))


OUTPUT_SIGNALS = (
    "RoadFrictionCrc", "RoadFrictionCounter", "FrictionQualifier", "FrictionClass", "SlipSlope",
    "ReferenceSlope", "FrictionDemand", "MuLowerBound", "EstimateAge", "CalibrationFill",
)
"""Signals the output message must define (their names, as in ``dbc/roadfriction.dbc``)."""


VALUE_SIGNALS = (
    "SlipSlope", "ReferenceSlope", "FrictionDemand", "MuLowerBound", "EstimateAge",
    "CalibrationFill",
)
"""Output signals that carry an estimate: each needs a "not available" raw value, sent when
there is no estimate (NO_DATA, FAULTY) or the value is not finite."""

RAW_OUTPUT_VALUES = {"RoadFrictionCounter": 14, "FrictionQualifier": 3, "FrictionClass": 4}
"""The largest raw value the encoder writes into each signal set by raw value (the counter
0-14, the qualifier and class enumerations): the signal must have room for it."""


def build_output_spec(
    config: Config, config_path: Path | None = None, db: LoadedDatabase | None = None
) -> OutputSpec:
    """Resolve ``config.can.output`` against its DBC (default: the project DBC; ``db``: that
    DBC already loaded).

    Raises:
        ConfigError: one line per problem.
    """
    ocfg = config.can.output
    if db is None:
        db = load_dbc(output_dbc_path(config, config_path), "can.output.dbc")
    problems: list[Problem] = []
    msg = _message(db, ocfg.message, "can.output.message", problems, OUTPUT_LENGTHS)
    if msg is None:
        raise ConfigError([f"{f}: {t}" for f, t in problems])
    layouts = [lay for name in OUTPUT_SIGNALS
               if (lay := _layout(msg, name, "can.output.message", problems)) is not None]
    checked = len(problems)
    _check_signals(db, msg, layouts, "can.output.message", problems, output=True)
    if len(problems) > checked:  # the raw limits below divide by the factor
        raise ConfigError([f"{f}: {t}" for f, t in problems])
    signals: dict[str, OutputSignal] = {}
    for lay in layouts:
        name = lay.name
        where = f"{db.where(msg, name)}: can.output.message"
        sig = msg.get_signal_by_name(name)
        lo = 0 if lay.minimum is None else round((lay.minimum - lay.offset) / lay.scale)
        hi = lay.mask if lay.maximum is None else int((lay.maximum - lay.offset) / lay.scale
                                                      + 1e-9)
        lo, hi = max(lo, 0), min(hi, lay.mask)
        if lo > hi or RAW_OUTPUT_VALUES.get(name, 0) > hi:
            problems.append((where, f"signal {name} holds raw values {lo}-{hi}, which leaves "
                             f"no room for the values it carries (0-"
                             f"{RAW_OUTPUT_VALUES.get(name, 'its range')})"))
            continue
        # "Not available": the VAL_ named SNA, else a GenSigStartValue outside the valid range.
        choices = sig.choices or {}
        sna = next((int(r) for r, n in choices.items() if str(n).upper() == "SNA"), None)
        initial = sig.raw_initial
        if sna is None and isinstance(initial, int | float) and not lo <= initial <= hi:
            sna = int(initial) if float(initial).is_integer() else -1
        if sna is not None and not 0 <= sna <= lay.mask:
            problems.append((where, f"signal {name}'s 'not available' raw value {sna} does "
                             f"not fit its {lay.mask.bit_length()} bits (0-{lay.mask})"))
            continue
        signals[name] = OutputSignal(lay, lo, hi, sna)
    missing = [n for n in VALUE_SIGNALS if n in signals and signals[n].sna_raw is None]
    if missing:
        problems.append((f"{db.where(msg)}: can.output.message",
                         f"{', '.join(missing)} of {ocfg.message} "
                         f"{'has' if len(missing) == 1 else 'have'} no 'not available' raw "
                         "value (a VAL_ named SNA, or a GenSigStartValue outside the signal's "
                         "range): the frame could not say that there is no estimate"))
    crc = signals.get("RoadFrictionCrc")
    crc_byte = _crc_byte(crc.layout) if crc is not None else None
    if crc is not None and crc_byte is None:
        problems.append(("can.output.message", "RoadFrictionCrc must occupy exactly one byte"))
    data_id = (ocfg.data_id if ocfg.data_id is not None else
               _data_id(db, msg, "can.output.data_id", problems))
    if data_id is None and ocfg.data_id is None and e2e_data_id(msg) is None:
        problems.append(("can.output.data_id", f"no data_id given and the DBC has no "
                         f"E2EDataID attribute for {ocfg.message}"))
    cycle = ocfg.cycle_time_s
    if cycle is None:
        cycle = _cycle_s(db, msg, "can.output.cycle_time_s", OUTPUT_CYCLE_S, problems)
        if cycle is None and cycle_time_ms(msg) is None:
            problems.append(("can.output.cycle_time_s", f"the DBC gives no GenMsgCycleTime "
                             f"for {ocfg.message}; set can.output.cycle_time_s"))
    if problems:
        raise ConfigError([f"{f}: {t}" for f, t in problems])
    assert cycle is not None and data_id is not None and crc_byte is not None
    return OutputSpec(msg, str(msg.name), int(msg.frame_id), bool(msg.is_extended_frame),
                      int(msg.length), cycle, data_id, signals, crc_byte, db.source)


def input_dbc_path(config: Config, config_path: Path | None = None) -> Path:
    """The vehicle DBC ``can.dbc`` names (default: the project DBC)."""
    dbc = config.can.dbc
    return PROJECT_DBC if dbc is None else _resolve_dbc(config_path, dbc)


def output_dbc_path(config: Config, config_path: Path | None = None) -> Path:
    """The DBC ``can.output.dbc`` names (default: the project DBC)."""
    dbc = config.can.output.dbc
    return PROJECT_DBC if dbc is None else _resolve_dbc(config_path, dbc)


def build_mappings(config: Config, config_path: Path | None = None
                   ) -> tuple[InputMapping, OutputSpec]:
    """The input mapping and the output spec, checked against each other: the published
    frame's ID must be no input's, and no other message's of the vehicle DBC (that ID has a
    sender already). Every problem of both is reported at once.

    One DBC is parsed at a time, and neither stays loaded: the result keeps only what it
    compiled (and the output's cantools message). The same file for both is parsed once.

    Raises:
        ConfigError: one line per problem.
    """
    in_path, out_path = input_dbc_path(config, config_path), output_dbc_path(config, config_path)
    problems: list[str] = []
    output: OutputSpec | None = None
    db: LoadedDatabase | None = None
    try:
        db = load_dbc(out_path, "can.output.dbc")
        output = _interpreted(build_output_spec, config, config_path, db, "can.output.dbc")
    except ConfigError as exc:
        problems += exc.problems
    if out_path != in_path:
        db = None  # freed before the next parse
        try:
            db = load_dbc(in_path, "can.dbc")
        except ConfigError as exc:
            problems += exc.problems
    mapping: InputMapping | None = None
    if db is not None:
        try:
            mapping = _interpreted(build_input_mapping, config, config_path, db, "can.dbc")
            if output is not None:
                problems += _output_conflicts(output, mapping, db)
        except ConfigError as exc:
            problems += exc.problems
    if problems:
        raise ConfigError(problems)
    assert mapping is not None and output is not None
    return mapping, output


def _interpreted(build: Any, config: Config, config_path: Path | None, db: LoadedDatabase,
                 field: str) -> Any:
    """``build(config, config_path, db)``; anything but a ConfigError it raises (a DBC
    whose content no check here foresaw) is a configuration error naming the DBC, never a
    traceback that ends the daemon or a reload."""
    try:
        return build(config, config_path, db)
    except ConfigError:
        raise
    except Exception as exc:
        log.debug("interpreting %s", db.path, exc_info=True)
        raise ConfigError([f"{field}: {db.path}: cannot be used: {type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else ''}"]) from None


def _output_conflicts(output: OutputSpec, mapping: InputMapping, in_db: LoadedDatabase
                      ) -> list[str]:
    key = (output.frame_id, output.is_extended)
    if key in mapping.messages:
        inp = mapping.messages[key]
        where = in_db.where(in_db.db.get_message_by_name(inp.name))
        return [f"{where}: can.output.message: {output.name} (0x{output.frame_id:X}) has the "
                f"frame ID of the input {inp.name}: the service would send the frames it reads"]
    return [f"{in_db.where(other)}: can.output.message: {output.name} (0x{output.frame_id:X}) "
            f"has the frame ID of {other.name} in the vehicle DBC: two senders on one ID "
            "break both frames; give the output another ID"
            for other in in_db.messages_on(*key) if other.name != output.name]
