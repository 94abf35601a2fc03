"""The role mapping: configuration roles (wheel speeds, velocity, brake, output) resolved against
the DBC files, checked once at start-up, compiled for the per-frame path.

Every problem is collected as ``(field, message)`` — ``field`` is the config key path, e.g.
``can.wheels.fl.signal`` — so that one :class:`service.errors.ConfigError` lists all of them.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from service.can.checksums import CHECKSUMS, ChecksumFunction
from service.can.database import PROJECT_DBC, LoadedDatabase, load_dbc
from service.can.signals import SignalLayout, layout_of
from service.can.units import SpeedUnit, normalise_unit, to_mps_factor
from service.config import WHEELS, CanConfig, Config, MessageConfig
from service.errors import ConfigError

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


@dataclass(frozen=True)
class InputMapping:
    """Every mapped input message, keyed by ``(frame_id, is_extended)``."""

    messages: dict[tuple[int, bool], MappedMessage]
    wheel_messages: tuple[tuple[int, bool], ...]
    velocity_message: tuple[int, bool] | None
    brake_message: tuple[int, bool] | None
    database: LoadedDatabase
    acceleration_message: tuple[int, bool] | None = None
    gnss_message: tuple[int, bool] | None = None
    drive_message: tuple[int, bool] | None = None
    velocity_is_ground: bool = True
    """``can.velocity`` is an independent ground speed (not the ABS unit's wheel-based one)."""

    def can_filters(self) -> list[dict[str, Any]]:
        """Kernel receive filters (python-can's ``can_filters`` format) for the mapped IDs."""
        return [
            {
                "can_id": fid,
                "can_mask": 0x1FFFFFFF if ext else 0x7FF,
                "extended": ext,
            }
            for fid, ext in sorted(self.messages)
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
    database: LoadedDatabase


def _suggest(name: str, options: Iterable[str], hint: str = "") -> str:
    """`` (did you mean X?)`` for the closest option; among close ones, one containing ``hint``
    (the wheel being mapped) wins, so that a typo in the fl signal never suggests fr's."""
    close = difflib.get_close_matches(name, list(options), n=4, cutoff=0.6)
    if hint:
        close = sorted(close, key=lambda c: hint.lower() not in c.lower())
    return f" (did you mean {close[0]}?)" if close else ""


def _message(db: LoadedDatabase, name: str, field: str, problems: list[Problem]) -> Any:
    try:
        return db.db.get_message_by_name(name)
    except KeyError:
        names = [m.name for m in db.db.messages]
        problems.append((field, f"no message {name!r} in {db.path}{_suggest(name, names)}"))
        return None


def _layout(
    msg: Any, signal: str, field: str, problems: list[Problem], hint: str = ""
) -> SignalLayout | None:
    names = [s.name for s in msg.signals]
    if signal not in names:
        problems.append(
            (field, f"no signal {signal!r} in message {msg.name}"
             f"{_suggest(signal, names, hint)}")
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


def _data_id_attribute(msg: Any) -> int | None:
    try:
        attr = msg.dbc.attributes.get("E2EDataID") if msg.dbc is not None else None
    except AttributeError:
        return None
    return None if attr is None else int(attr.value)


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


def build_input_mapping(
    config: Config, config_path: Path | None = None, db: LoadedDatabase | None = None
) -> InputMapping:
    """Resolve ``config.can`` against its DBC.

    Raises:
        ConfigError: one line per problem, each naming the config field.
    """
    can_cfg: CanConfig = config.can
    if db is None:
        path = PROJECT_DBC if can_cfg.dbc is None else _resolve_dbc(config_path, can_cfg.dbc)
        db = load_dbc(path, "can.dbc")
    problems: list[Problem] = []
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
    radii = config.estimator.vehicle.effective_radius_m
    roles: dict[str, dict[str, Any]] = {}

    def role_entry(name: str, field: str) -> dict[str, Any] | None:
        if name in roles:
            return roles[name]
        msg = _message(db, name, field, problems)
        if msg is None:
            return None
        roles[name] = {"msg": msg, "wheels": [], "velocity": None, "qualifier": None,
                       "switch": None, "pressure": None, "abs": None, "accel": None,
                       "gnss": None, "pedal": None, "torque": None}
        return roles[name]

    for i, wheel in enumerate(WHEELS):
        wcfg = can_cfg.wheels[wheel]
        base = f"can.wheels.{wheel}"
        entry = role_entry(wcfg.message, f"{base}.message")
        if entry is None:
            continue
        layout = _layout(entry["msg"], wcfg.signal, f"{base}.signal", problems, wheel)
        if layout is not None:
            factor = _speed_factor(layout, wcfg.unit, radii.as_tuple()[i], f"{base}.unit",
                                   problems)
            entry["wheels"].append((i, ScaledSignal(layout, factor)))

    for role, vcfg in (("velocity", can_cfg.velocity), ("gnss", can_cfg.gnss_speed)):
        if vcfg is None:
            continue
        base = "can.velocity" if role == "velocity" else "can.gnss_speed"
        entry = role_entry(vcfg.message, f"{base}.message")
        if entry is None:
            continue
        layout = _layout(entry["msg"], vcfg.signal, f"{base}.signal", problems)
        unit = vcfg.unit or (normalise_unit(layout.unit) if layout is not None else None)
        if layout is not None and unit in ("rad/s", "rpm"):
            problems.append((f"{base}.unit", f"{layout.name} is in {unit}: a ground "
                             "speed must be a linear speed (km/h, m/s or mph)"))
        elif layout is not None:
            entry[role] = ScaledSignal(
                layout, _speed_factor(layout, vcfg.unit, 1.0, f"{base}.unit", problems)
            )
        if vcfg.qualifier is not None:
            if role == "gnss":
                problems.append((f"{base}.qualifier", "not supported for the GNSS speed"))
                continue
            q = _layout(entry["msg"], vcfg.qualifier.signal, f"{base}.qualifier.signal",
                        problems)
            if q is not None:
                entry["qualifier"] = (q, frozenset(vcfg.qualifier.ok_raw))

    if can_cfg.acceleration is not None:
        acfg = can_cfg.acceleration
        entry = role_entry(acfg.message, "can.acceleration.message")
        if entry is not None:
            layout = _layout(entry["msg"], acfg.signal, "can.acceleration.signal", problems)
            if layout is not None and acfg.valid_range is not None:
                layout = replace(layout, minimum=acfg.valid_range[0],
                                 maximum=acfg.valid_range[1])
            if layout is not None:
                factor = _accel_factor(layout, acfg.unit, "can.acceleration.unit", problems)
                entry["accel"] = ScaledSignal(layout, factor * acfg.sign)

    if can_cfg.drive is not None:
        dcfg = can_cfg.drive
        entry = role_entry(dcfg.message, "can.drive.message")
        if entry is not None:
            for role, signal in (("pedal", dcfg.accel_pedal), ("torque", dcfg.drive_torque)):
                if signal is not None:
                    field = "can.drive." + ("accel_pedal" if role == "pedal" else "drive_torque")
                    entry[role] = _layout(entry["msg"], signal, field, problems)

    if can_cfg.brake is not None:
        bcfg = can_cfg.brake
        entry = role_entry(bcfg.message, "can.brake.message")
        if entry is not None:
            for role, signal in (("switch", bcfg.switch), ("pressure", bcfg.pressure),
                                 ("abs", bcfg.abs_active)):
                if signal is not None:
                    field = "can.brake." + ("abs_active" if role == "abs" else role)
                    entry[role] = _layout(entry["msg"], signal, field, problems)

    for name in can_cfg.messages:
        if name not in roles:
            problems.append((f"can.messages.{name}", f"message {name!r} carries no mapped "
                             "signal (map a wheel, velocity, acceleration, brake or drive "
                             "signal in it, or remove it)"))

    messages: dict[tuple[int, bool], MappedMessage] = {}
    wheel_keys: list[tuple[int, bool]] = []
    velocity_key: tuple[int, bool] | None = None
    brake_key: tuple[int, bool] | None = None
    accel_key: tuple[int, bool] | None = None
    gnss_key: tuple[int, bool] | None = None
    drive_key: tuple[int, bool] | None = None
    for name, entry in roles.items():
        msg = entry["msg"]
        mcfg = can_cfg.messages.get(name, MessageConfig())
        field = f"can.messages.{name}"
        cycle = mcfg.cycle_time_s
        if cycle is None and msg.cycle_time:
            cycle = float(msg.cycle_time) / 1000.0
        if cycle is None and entry["wheels"]:
            cycle = config.estimator.sampling.period_s
        if cycle is None:
            problems.append((f"{field}.cycle_time_s", f"the DBC gives no GenMsgCycleTime for "
                             f"{name}; set can.messages.{name}.cycle_time_s"))
            cycle = 1.0
        layouts = [s.layout for _, s in entry["wheels"]]
        if entry["velocity"] is not None:
            layouts.append(entry["velocity"].layout)
        if entry["qualifier"] is not None:
            layouts.append(entry["qualifier"][0])
        layouts += [x for x in (entry["switch"], entry["pressure"], entry["abs"], entry["pedal"],
                                entry["torque"]) if x]
        layouts += [x.layout for x in (entry["accel"], entry["gnss"]) if x]
        counter = checksum = None
        if mcfg.counter is not None:
            lay = _layout(msg, mcfg.counter.signal, f"{field}.counter.signal", problems)
            if lay is not None:
                if mcfg.counter.modulus > lay.mask + 1:
                    problems.append((f"{field}.counter.modulus", f"{lay.name} has only "
                                     f"{lay.mask + 1} values"))
                counter = CounterSpec(lay, mcfg.counter.modulus, mcfg.counter.max_delta)
                layouts.append(lay)
        if mcfg.checksum is not None:
            ccfg = mcfg.checksum
            lay = _layout(msg, ccfg.signal, f"{field}.checksum.signal", problems)
            if lay is not None:
                byte = _crc_byte(lay)
                data_id = ccfg.data_id if ccfg.data_id is not None else _data_id_attribute(msg)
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
        key = (int(msg.frame_id), bool(msg.is_extended_frame))
        mapped = MappedMessage(
            name=name,
            frame_id=key[0],
            is_extended=key[1],
            length=int(msg.length),
            cycle_s=cycle,
            timeout_s=cycle * mcfg.timeout_cycles,
            big_endian=any(lay.big_endian for lay in layouts),
            little_endian=any(not lay.big_endian for lay in layouts),
            wheels=tuple(entry["wheels"]),
            velocity=entry["velocity"],
            velocity_qualifier=entry["qualifier"],
            brake_switch=entry["switch"],
            brake_pressure=entry["pressure"],
            abs_active=entry["abs"],
            counter=counter,
            checksum=checksum,
            acceleration=entry["accel"],
            acceleration_offset=(
                can_cfg.acceleration.offset_mps2 if entry["accel"] is not None
                and can_cfg.acceleration is not None else 0.0
            ),
            gnss_speed=entry["gnss"],
            accel_pedal=entry["pedal"],
            drive_torque=entry["torque"],
        )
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
    if problems:
        raise ConfigError([f"{field}: {text}" for field, text in problems])
    return InputMapping(messages, tuple(wheel_keys), velocity_key, brake_key, db,
                        accel_key, gnss_key, drive_key, ground)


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


OUTPUT_SIGNALS = (
    "RoadFrictionCrc", "RoadFrictionCounter", "FrictionQualifier", "FrictionClass", "SlipSlope",
    "ReferenceSlope", "FrictionDemand", "MuLowerBound", "EstimateAge", "CalibrationFill",
)
"""Signals the output message must define (their names, as in ``dbc/roadfriction.dbc``)."""


def build_output_spec(config: Config, config_path: Path | None = None) -> OutputSpec:
    """Resolve ``config.can.output`` against its DBC (default: the project DBC).

    Raises:
        ConfigError: one line per problem.
    """
    ocfg = config.can.output
    path = PROJECT_DBC if ocfg.dbc is None else _resolve_dbc(config_path, ocfg.dbc)
    db = load_dbc(path, "can.output.dbc")
    problems: list[Problem] = []
    msg = _message(db, ocfg.message, "can.output.message", problems)
    if msg is None:
        raise ConfigError([f"{f}: {t}" for f, t in problems])
    signals: dict[str, OutputSignal] = {}
    for name in OUTPUT_SIGNALS:
        lay = _layout(msg, name, "can.output.message", problems)
        if lay is None:
            continue
        sig = msg.get_signal_by_name(name)
        lo = 0 if lay.minimum is None else round((lay.minimum - lay.offset) / lay.scale)
        hi = lay.mask if lay.maximum is None else int((lay.maximum - lay.offset) / lay.scale
                                                      + 1e-9)
        # "Not available": the VAL_ named SNA, else a GenSigStartValue outside the valid range.
        choices = sig.choices or {}
        sna = next((int(r) for r, n in choices.items() if str(n).upper() == "SNA"), None)
        if sna is None and sig.raw_initial is not None and not lo <= sig.raw_initial <= hi:
            sna = int(sig.raw_initial)
        signals[name] = OutputSignal(lay, max(lo, 0), min(hi, lay.mask), sna)
    crc = signals.get("RoadFrictionCrc")
    crc_byte = _crc_byte(crc.layout) if crc is not None else None
    if crc is not None and crc_byte is None:
        problems.append(("can.output.message", "RoadFrictionCrc must occupy exactly one byte"))
    data_id = ocfg.data_id if ocfg.data_id is not None else _data_id_attribute(msg)
    if data_id is None:
        problems.append(("can.output.data_id", f"no data_id given and the DBC has no "
                         f"E2EDataID attribute for {ocfg.message}"))
    cycle = ocfg.cycle_time_s
    if cycle is None and msg.cycle_time:
        cycle = float(msg.cycle_time) / 1000.0
    if cycle is None:
        problems.append(("can.output.cycle_time_s", f"the DBC gives no GenMsgCycleTime for "
                         f"{ocfg.message}; set can.output.cycle_time_s"))
    if problems:
        raise ConfigError([f"{f}: {t}" for f, t in problems])
    assert cycle is not None and data_id is not None and crc_byte is not None
    return OutputSpec(msg, str(msg.name), int(msg.frame_id), bool(msg.is_extended_frame),
                      int(msg.length), cycle, data_id, signals, crc_byte, db)
