"""CAN codec: checksums, alive counters, signal layouts, units, role mapping, the RoadFriction
encoder, error frames, the output qualifier and kernel filters.

Every expected value comes from an independent reference: the CRC catalogue and a bitwise CRC
written here, opendbc's Toyota checksum rule, cantools' own decode/encode, linux/can/error.h and
hand-computed unit factors. The decoder (frames to samples) is tested in test_can_decoder.py.
"""

from __future__ import annotations

import gzip
import itertools
import math
from functools import cache
from pathlib import Path

import cantools
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from service.can.checksums import CHECKSUMS, crc8_j1850, e2e_crc8, toyota_checksum
from service.can.counters import AliveCounter, CounterCheck, CounterStatus
from service.can.database import PROJECT_DBC
from service.can.encoder import FrameContent, RoadFrictionEncoder, frame_content
from service.can.error_frames import decode_error_frame
from service.can.mapping import build_input_mapping, build_output_spec
from service.can.signals import layout_of
from service.config import Config
from service.core.classifier import FrictionClass, WheelEstimate
from service.core.estimator import Verdict
from service.core.qualifier import InputHealth, Qualifier, decide_qualifier
from service.errors import ConfigError
from service.io.config_file import load_config, parse_config

REPO = Path(__file__).resolve().parents[1]
RAV4 = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "comma2k19-rav4"
TOYOTA_DBC = RAV4 / "toyota_nodsu_pt_generated.dbc"
TOYOTA_LOG = RAV4 / "bus0.log.gz"

FAST = settings(max_examples=200, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def need_rav4() -> None:
    if not (TOYOTA_DBC.is_file() and TOYOTA_LOG.is_file()):
        pytest.skip(f"real vehicle data not available at {RAV4}")


@cache
def toyota_frames() -> tuple[tuple[float, int, bytes], ...]:
    """(t, id, data) of every frame of the real log, parsed here from the candump -L text
    (independently of python-can)."""
    out = []
    with gzip.open(TOYOTA_LOG, "rt", encoding="ascii") as fh:
        for line in fh:
            parts = line.split()
            ident, _, payload = parts[2].partition("#")
            out.append((float(parts[0].strip("()")), int(ident, 16), bytes.fromhex(payload)))
    return tuple(out)


# -- 1. checksums ---------------------------------------------------------------------------------


def ref_crc8(data: bytes, poly: int, init: int, xorout: int) -> int:
    """Bitwise, non-reflected CRC-8 straight from the definition (no table)."""
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xorout


@pytest.mark.parametrize(
    ("poly", "init", "xorout", "check"),
    [
        (0x1D, 0xFF, 0xFF, 0x4B),  # CRC-8/SAE-J1850
        (0x07, 0x00, 0x00, 0xF4),  # CRC-8/SMBUS
        (0x2F, 0xFF, 0xFF, 0xDF),  # CRC-8/AUTOSAR
        (0x1D, 0xFD, 0x00, 0x7E),  # CRC-8/I-CODE
    ],
)
def test_reference_crc_matches_the_catalogue(poly: int, init: int, xorout: int, check: int) -> None:
    # The reference itself is checked against several catalogue entries before it judges anything.
    assert ref_crc8(b"123456789", poly, init, xorout) == check


def test_crc8_j1850_catalogue_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B
    assert crc8_j1850(b"") == 0x00  # init 0xFF xor-out 0xFF over nothing
    # a different start value, final XOR 0xFF still applied: CRC-8/I-CODE check value ^ 0xFF
    assert crc8_j1850(b"123456789", init=0xFD) == 0x7E ^ 0xFF


@FAST
@given(st.binary(min_size=0, max_size=64))
def test_crc8_j1850_equals_bitwise_reference(data: bytes) -> None:
    assert crc8_j1850(data) == ref_crc8(data, 0x1D, 0xFF, 0xFF)


@FAST
@given(
    payload=st.binary(min_size=1, max_size=8),
    crc_index=st.integers(0, 7),
    data_id=st.integers(0, 0xFFFF),
    frame_id=st.integers(0, 0x7FF),
)
def test_e2e_crc8_is_j1850_over_data_id_and_payload_without_crc(
    payload: bytes, crc_index: int, data_id: int, frame_id: int
) -> None:
    crc_index %= len(payload)
    body = bytes([data_id & 0xFF, data_id >> 8]) + payload[:crc_index] + payload[crc_index + 1:]
    expected = ref_crc8(body, 0x1D, 0xFF, 0xFF)
    assert e2e_crc8(frame_id, payload, crc_index, data_id) == expected
    # the CRC byte's own content and the CAN ID do not enter the CRC
    other = bytearray(payload)
    other[crc_index] ^= 0xA5
    assert e2e_crc8(frame_id ^ 0x155, bytes(other), crc_index, data_id) == expected
    assert CHECKSUMS["e2e_crc8_j1850"] is e2e_crc8


def test_e2e_crc8_every_single_bit_flip_is_detected() -> None:
    data = bytes([0, 0x31, 0x42, 0x53, 0x64, 0x75, 0x86, 0x97])
    good = e2e_crc8(0xC0, data, 0, 0xC0)
    for byte in range(1, 8):
        for bit in range(8):
            flipped = bytearray(data)
            flipped[byte] ^= 1 << bit
            assert e2e_crc8(0xC0, bytes(flipped), 0, 0xC0) != good
    # a different data ID (masquerade) changes the CRC too
    assert e2e_crc8(0xC0, data, 0, 0xC1) != good


def ref_toyota(frame_id: int, data: bytes) -> int:
    """opendbc's toyota_checksum: length + bytes of the address + data[:-1], modulo 256."""
    return (len(data) + (frame_id & 0xFF) + (frame_id >> 8) + sum(data[:-1])) & 0xFF


def test_toyota_checksum_validates_every_speed_frame_of_the_real_log() -> None:
    need_rav4()
    speed = [d for _, fid, d in toyota_frames() if fid == 0xB4]
    assert len(speed) == 2487
    for data in speed:
        assert ref_toyota(0xB4, data) == data[7]  # the reference agrees with the car
        assert toyota_checksum(0xB4, data, 7, 0) == data[7]
    assert CHECKSUMS["toyota"] is toyota_checksum


def test_toyota_checksum_one_bit_flip_fails() -> None:
    need_rav4()
    data = next(d for _, fid, d in toyota_frames() if fid == 0xB4 and any(d[:7]))
    for byte in range(8):
        for bit in range(8):
            flipped = bytearray(data)
            flipped[byte] ^= 1 << bit
            assert toyota_checksum(0xB4, bytes(flipped), 7, 0) != flipped[7], (byte, bit)


def test_toyota_checksum_hand_computed() -> None:
    # 0x2E4 (two address bytes), 8 bytes: 8 + 0xE4 + 0x02 + (1+2+...+7) = 8 + 228 + 2 + 28 = 266
    data = bytes([1, 2, 3, 4, 5, 6, 7, 0])
    assert toyota_checksum(0x2E4, data, 7, 0) == 266 & 0xFF


# -- 2. counters ----------------------------------------------------------------------------------


def test_counter_check_e2e_p01_semantics() -> None:
    c = CounterCheck(15, max_delta=3)
    assert c.check(3) is CounterStatus.INITIAL
    assert c.check(4) is CounterStatus.OK
    assert c.check(4) is CounterStatus.REPEATED
    assert c.check(5) is CounterStatus.OK  # a repeated frame does not move the reference
    assert c.check(7) is CounterStatus.LOST  # delta 2
    assert c.check(10) is CounterStatus.LOST  # delta 3 = max_delta
    assert c.check(14) is CounterStatus.WRONG_SEQUENCE  # delta 4
    assert c.check(0) is CounterStatus.OK  # re-synchronised on 14; wrap-around 14 -> 0
    assert c.check(15) is CounterStatus.INVALID
    assert c.check(200) is CounterStatus.INVALID
    assert c.check(-1) is CounterStatus.INVALID
    assert c.check(1) is CounterStatus.OK  # invalid values do not move the reference either
    assert c.check(13) is CounterStatus.WRONG_SEQUENCE  # delta 12 (a step backwards)
    assert c.check(1) is CounterStatus.LOST  # 13 -> 1 is delta 3 across the wrap
    c.reset()
    assert c.check(9) is CounterStatus.INITIAL


@pytest.mark.parametrize("max_delta", [1, 2, 5])
def test_counter_check_every_delta(max_delta: int) -> None:
    for last in range(15):
        for value in range(15):
            c = CounterCheck(15, max_delta)
            c.check(last)
            delta = (value - last) % 15
            expected = (CounterStatus.REPEATED if delta == 0 else CounterStatus.OK if delta == 1
                        else CounterStatus.LOST if delta <= max_delta
                        else CounterStatus.WRONG_SEQUENCE)
            assert c.check(value) is expected, (last, value)


def test_counter_check_rejects_modulus_below_two() -> None:
    with pytest.raises(ValueError):
        CounterCheck(1)


def test_alive_counter_wraps_0_to_14() -> None:
    a = AliveCounter()
    values = [a.next() for _ in range(32)]
    assert values == [i % 15 for i in range(32)]
    assert 15 not in values
    check = CounterCheck(15)
    statuses = [check.check(v) for v in values]
    assert statuses[0] is CounterStatus.INITIAL
    assert all(s is CounterStatus.OK for s in statuses[1:])


# -- 3. signal layout vs cantools ------------------------------------------------------------------


def one_signal_dbc(start: int, length: int, big: bool, signed: bool, scale: float, offset: float,
                   minimum: float = 0, maximum: float = 0, unit: str = "",
                   choices: dict[int, str] | None = None, frame_id: int = 100,
                   frame_length: int = 8) -> str:
    val = ""
    if choices:
        val = f"VAL_ {frame_id} S " + " ".join(f'{r} "{n}"' for r, n in choices.items()) + " ;\n"
    return (
        'VERSION ""\n\nNS_ :\n\tVAL_\n\nBS_:\n\nBU_: N\n\n'
        f"BO_ {frame_id} M: {frame_length} N\n"
        f" SG_ S : {start}|{length}@{0 if big else 1}{'-' if signed else '+'} "
        f'({scale!r},{offset!r}) [{minimum!r}|{maximum!r}] "{unit}" N\n\n' + val
    )


@st.composite
def signal_definitions(draw: st.DrawFn) -> tuple[int, int, bool, bool, float, float]:
    big = draw(st.booleans())
    start = draw(st.integers(0, 63))
    if big:
        byte, bit = divmod(start, 8)
        room = bit + 1 + 8 * (7 - byte)  # bits from the MSB down to the frame's last bit
    else:
        room = 64 - start
    length = draw(st.integers(1, room))
    signed = draw(st.booleans())
    scale = draw(st.one_of(
        st.sampled_from([1.0, 0.01, 0.1, 0.5, 2.0, 0.03125, -1.0, 1e-5]),
        st.builds(lambda m, neg: -m if neg else m, st.floats(1e-4, 1e3), st.booleans()),
    ))
    offset = draw(st.one_of(st.sampled_from([0.0, -67.67, 100.0, -40.0]),
                            st.floats(-1e4, 1e4, allow_nan=False)))
    return start, length, big, signed, scale, offset


@FAST
@given(defn=signal_definitions(), data=st.binary(min_size=8, max_size=8))
def test_layout_of_matches_cantools(
    defn: tuple[int, int, bool, bool, float, float], data: bytes
) -> None:
    start, length, big, signed, scale, offset = defn
    try:
        db = cantools.database.load_string(
            one_signal_dbc(start, length, big, signed, scale, offset), "dbc", strict=True)
    except Exception:
        assume(False)
        raise
    msg = db.get_message_by_name("M")
    lay = layout_of(msg.get_signal_by_name("S"), 8)
    assert lay.big_endian is big
    payload = int.from_bytes(data, "big" if lay.big_endian else "little")
    raw = lay.raw(payload)
    assert raw == msg.decode(data, decode_choices=False, scaling=False)["S"]
    expected = msg.decode(data, decode_choices=False)["S"]
    got = lay.physical(raw)
    assert math.isclose(got, expected, rel_tol=1e-9, abs_tol=1e-9 * (abs(offset) + abs(scale)))


@FAST
@given(defn=signal_definitions(), value=st.integers())
def test_layout_of_reads_what_cantools_encodes(
    defn: tuple[int, int, bool, bool, float, float], value: int
) -> None:
    # the other direction: a raw value cantools places into a frame is read back unchanged
    start, length, big, signed, scale, offset = defn
    try:
        db = cantools.database.load_string(
            one_signal_dbc(start, length, big, signed, scale, offset), "dbc", strict=True)
    except Exception:
        assume(False)
        raise
    lo, hi = (-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed else (0, (1 << length) - 1)
    raw = lo + value % (hi - lo + 1)
    msg = db.get_message_by_name("M")
    data = msg.encode({"S": raw}, scaling=False, strict=False)
    lay = layout_of(msg.get_signal_by_name("S"), 8)
    assert lay.raw(int.from_bytes(data, "big" if big else "little")) == raw


def test_layout_of_short_frame_big_endian() -> None:
    # a 3-byte Motorola frame: 12 bits from byte 0 bit 3 down to byte 2 bit 0 ... checked by hand
    db = cantools.database.load_string(
        one_signal_dbc(3, 12, True, False, 1.0, 0.0, frame_length=3), "dbc", strict=True)
    msg = db.get_message_by_name("M")
    lay = layout_of(msg.get_signal_by_name("S"), 3)
    data = bytes([0b0000_1010, 0b1100_0011, 0b0101_0000])
    # bits: byte0[3..0] = 1010, byte1[7..0] = 11000011 -> 12 bits 1010_1100_0011
    assert lay.raw(int.from_bytes(data, "big")) == 0b1010_1100_0011
    assert msg.decode(data, decode_choices=False)["S"] == 0b1010_1100_0011


def test_layout_of_rejects_out_of_frame_and_float_signals() -> None:
    db = cantools.database.load_string(
        one_signal_dbc(56, 8, False, False, 1.0, 0.0), "dbc", strict=True)
    with pytest.raises(ValueError, match="does not fit"):
        layout_of(db.get_message_by_name("M").get_signal_by_name("S"), 4)


def test_layout_of_matches_cantools_on_real_toyota_wheel_speeds() -> None:
    need_rav4()
    db = cantools.database.load_file(str(TOYOTA_DBC), strict=False)
    msg = db.get_message_by_name("WHEEL_SPEEDS")
    assert msg.frame_id == 0xAA
    names = ["WHEEL_SPEED_FL", "WHEEL_SPEED_FR", "WHEEL_SPEED_RL", "WHEEL_SPEED_RR"]
    layouts = [layout_of(msg.get_signal_by_name(n), msg.length) for n in names]
    assert all(lay.big_endian for lay in layouts)
    assert all(lay.offset == -67.67 and lay.scale == 0.01 for lay in layouts)
    frames = [d for _, fid, d in toyota_frames() if fid == 0xAA]
    assert len(frames) == 4974
    for data in frames:
        ref = msg.decode(data, decode_choices=False)
        payload = int.from_bytes(data, "big")
        for name, lay in zip(names, layouts, strict=True):
            assert math.isclose(lay.physical(lay.raw(payload)), ref[name], rel_tol=1e-9,
                                abs_tol=1e-9), name


# -- 4. invalid raw values ------------------------------------------------------------------------

# True: the raw value means "no number"; False: it is an ordinary value. My judgement.
CHOICE_NAMES: dict[str, bool] = {
    "SNA": True,
    "Signal not available": True,
    "Fault": True,
    "INIT": True,
    "invalid": True,
    "Error": True,
    "N/A": True,
    "Not available": True,
    "NotAvailable": True,
    "Sensor failure": True,
    "Undefined": True,
    "Not initialized": True,
    "OK": False,
    "Normal": False,
    "Valid": False,
    "Initialized": False,
    "No error": False,
    "No fault": False,
    "Reserved": False,
    # names written as identifiers (underscores) are common in DBC files
    "Signal_not_available": True,
    "SIGNAL_NOT_AVAILABLE": True,
    "Invalid_Value": True,
    "Value_Invalid": True,
    "WheelSpeed_SNA": True,
}
@cache
def choice_table() -> tuple[dict[str, int], frozenset[int]]:
    raws = {name: 60000 + i for i, name in enumerate(CHOICE_NAMES)}
    text = one_signal_dbc(0, 16, False, False, 0.01, 0.0, 0, 655.35, "km/h",
                          {r: n for n, r in raws.items()})
    db = cantools.database.load_string(text, "dbc", strict=True)
    sig = db.get_message_by_name("M").get_signal_by_name("S")
    assert {str(v) for v in sig.choices.values()} == set(CHOICE_NAMES)  # cantools read them all
    return raws, layout_of(sig, 8).invalid_raw


@pytest.mark.parametrize(
    "name",
    list(CHOICE_NAMES),
)
def test_invalid_raw_values_from_val_table(name: str) -> None:
    raws, invalid = choice_table()
    assert (raws[name] in invalid) is CHOICE_NAMES[name]


def test_no_val_table_means_no_invalid_values() -> None:
    db = cantools.database.load_string(one_signal_dbc(0, 16, False, False, 1.0, 0.0), "dbc")
    assert layout_of(db.get_message_by_name("M").get_signal_by_name("S"), 8).invalid_raw == (
        frozenset())


def test_project_wheel_speed_sna_and_fault_are_invalid() -> None:
    db = cantools.database.load_file(str(REPO / "dbc" / "roadfriction.dbc"))
    msg = db.get_message_by_name("WheelSpeeds")
    for sig in msg.signals:
        assert layout_of(sig, 8).invalid_raw == frozenset({0xFFFF, 0xFFFE})


# -- 5. mapping errors ----------------------------------------------------------------------------

PROJECT_CAN = """\
can:
  wheels:
    fl: {message: WheelSpeeds, signal: WheelSpeedFL}
    fr: {message: WheelSpeeds, signal: WheelSpeedFR}
    rl: {message: WheelSpeeds, signal: WheelSpeedRL}
    rr: {message: WheelSpeeds, signal: WheelSpeedRR}
"""


def mapping_problems(text: str, config_path: Path = REPO / "config.yaml") -> list[str]:
    with pytest.raises(ConfigError) as info:
        build_input_mapping(parse_config(text), config_path)
    problems = info.value.problems
    assert problems and all("\n" not in p for p in problems)
    return problems


def only(problems: list[str], field: str) -> str:
    hits = [p for p in problems if p.startswith(field + ":")]
    assert len(hits) == 1, problems
    return hits[0]


def test_project_mapping_builds() -> None:
    mapping = build_input_mapping(parse_config(PROJECT_CAN), REPO / "config.yaml")
    assert set(mapping.messages) == {(0xB0, False)}
    assert mapping.database.strict


def test_signal_typo_names_the_field_and_suggests() -> None:
    problems = mapping_problems(PROJECT_CAN.replace("signal: WheelSpeedFL", "signal: WheelSpedFL"))
    line = only(problems, "can.wheels.fl.signal")
    assert "WheelSpedFL" in line and "did you mean WheelSpeedFL?" in line
    assert len(problems) == 1


def test_signal_typo_fx_names_the_field() -> None:
    problems = mapping_problems(PROJECT_CAN.replace("signal: WheelSpeedFL", "signal: WheelSpeedFX"))
    line = only(problems, "can.wheels.fl.signal")
    assert "WheelSpeedFX" in line and "did you mean" in line


def test_signal_typo_fx_suggests_wheel_speed_fl() -> None:
    problems = mapping_problems(PROJECT_CAN.replace("signal: WheelSpeedFL", "signal: WheelSpeedFX"))
    assert "WheelSpeedFL" in only(problems, "can.wheels.fl.signal")


def test_unknown_message() -> None:
    problems = mapping_problems(
        PROJECT_CAN.replace("fl: {message: WheelSpeeds", "fl: {message: WheelSpeedz"))
    line = only(problems, "can.wheels.fl.message")
    assert "WheelSpeedz" in line and "did you mean WheelSpeeds?" in line
    assert len(problems) == 1


def test_missing_dbc_is_one_line_naming_can_dbc(tmp_path: Path) -> None:
    problems = mapping_problems("can:\n  dbc: no/such/file.dbc\n", tmp_path / "config.yaml")
    assert len(problems) == 1
    assert problems[0].startswith("can.dbc:")
    assert str(tmp_path / "no" / "such" / "file.dbc") in problems[0]


def test_dbc_path_is_relative_to_the_config_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "v.dbc").write_bytes((REPO / "dbc" / "roadfriction.dbc").read_bytes())
    mapping = build_input_mapping(parse_config("can:\n  dbc: sub/v.dbc\n"),
                                  tmp_path / "config.yaml")
    assert mapping.database.path == (tmp_path / "sub" / "v.dbc").resolve()


def test_not_a_dbc_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "bad.dbc").write_text("this is not a DBC file\n")
    problems = mapping_problems("can:\n  dbc: bad.dbc\n", tmp_path / "config.yaml")
    assert len(problems) == 1 and problems[0].startswith("can.dbc:")


def test_counter_modulus_larger_than_signal() -> None:
    text = PROJECT_CAN + (
        "  brake: {message: BrakeStatus, switch: BrakeSwitch}\n"
        "  messages:\n"
        "    BrakeStatus:\n"
        "      counter: {signal: BrakeStatusCounter, modulus: 17}\n"
    )
    line = only(mapping_problems(text), "can.messages.BrakeStatus.counter.modulus")
    assert "16" in line  # a 4-bit counter has 16 values
    ok = text.replace("modulus: 17", "modulus: 16")
    build_input_mapping(parse_config(ok), REPO / "config.yaml")


def test_checksum_signal_not_one_byte() -> None:
    text = PROJECT_CAN + (
        "  brake: {message: BrakeStatus, switch: BrakeSwitch}\n"
        "  messages:\n"
        "    BrakeStatus:\n"
        "      checksum: {signal: BrakePressure, algorithm: e2e_crc8_j1850}\n"
    )
    line = only(mapping_problems(text), "can.messages.BrakeStatus.checksum.signal")
    assert "BrakePressure" in line and "one byte" in line


def test_checksum_without_data_id(tmp_path: Path) -> None:
    dbc = (REPO / "dbc" / "roadfriction.dbc").read_text(encoding="cp1252")
    assert 'BA_ "E2EDataID" BO_ 208 208;' in dbc
    (tmp_path / "v.dbc").write_text(dbc.replace('BA_ "E2EDataID" BO_ 208 208;\n', ""))
    text = PROJECT_CAN.replace("can:\n", "can:\n  dbc: v.dbc\n") + (
        "  brake: {message: BrakeStatus, switch: BrakeSwitch}\n"
        "  messages:\n"
        "    BrakeStatus:\n"
        "      checksum: {signal: BrakeStatusCrc, algorithm: e2e_crc8_j1850}\n"
    )
    line = only(mapping_problems(text, tmp_path / "config.yaml"),
                "can.messages.BrakeStatus.checksum.data_id")
    assert "E2EDataID" in line
    # an explicit data_id, or an algorithm without one, is fine
    for fix in ("algorithm: e2e_crc8_j1850, data_id: 208}", "algorithm: toyota}"):
        ok = text.replace("algorithm: e2e_crc8_j1850}", fix)
        mapping = build_input_mapping(parse_config(ok), tmp_path / "config.yaml")
        cs = mapping.messages[(0xD0, False)].checksum
        assert cs is not None and cs.byte == 0


def test_messages_entry_for_unmapped_message() -> None:
    text = PROJECT_CAN + "  messages:\n    VehicleSpeed: {timeout_cycles: 5}\n"
    line = only(mapping_problems(text), "can.messages.VehicleSpeed")
    assert "VehicleSpeed" in line


def test_velocity_signal_with_unknown_unit() -> None:
    text = (
        "estimator:\n  velocity:\n    reference_wheels: []\n" + PROJECT_CAN
        + "  velocity: {message: BrakeStatus, signal: BrakePressure}\n"
    )
    line = only(mapping_problems(text), "can.velocity.unit")
    assert "'bar'" in line and "km/h" in line
    # an explicit unit makes the same mapping valid
    ok = text.replace("signal: BrakePressure}", "signal: BrakePressure, unit: m/s}")
    mapping = build_input_mapping(parse_config(ok), REPO / "config.yaml")
    assert mapping.messages[(0xD0, False)].velocity is not None


def test_empty_reference_wheels_without_velocity_signal() -> None:
    # Valid for `estimate` (its CSV may carry velocity), but no CAN mapping can be built.
    config = parse_config("estimator:\n  velocity:\n    reference_wheels: []\n")
    with pytest.raises(ConfigError) as info:
        build_input_mapping(config, REPO / "config.yaml")
    assert any(p.startswith("can.acceleration: braking verdicts need a ground speed")
               and "map `acceleration`" in p for p in info.value.problems)


def test_velocity_signal_and_reference_wheels_together_are_refused() -> None:
    config = parse_config("can:\n  velocity: {message: VehicleSpeed, signal: VehicleSpeed}\n")
    with pytest.raises(ConfigError) as info:
        build_input_mapping(config, REPO / "config.yaml")
    assert any(p.startswith("can.velocity: set, but") for p in info.value.problems)


def test_all_problems_are_reported_together() -> None:
    text = (PROJECT_CAN.replace("signal: WheelSpeedFL", "signal: Nope1")
            .replace("signal: WheelSpeedRR", "signal: Nope2")
            + "  messages:\n    Unused: {}\n")
    problems = mapping_problems(text)
    assert {p.split(":")[0] for p in problems} == {
        "can.wheels.fl.signal", "can.wheels.rr.signal", "can.messages.Unused"}


# -- 6. units -------------------------------------------------------------------------------------

UNITS_DBC = """\
VERSION ""

NS_ :

BS_:

BU_: N

BO_ 256 SpeedsA: 8 N
 SG_ SKmh : 0|16@1+ (0.01,0) [0|655.35] "km/h" N
 SG_ SMps : 16|16@1+ (0.01,0) [0|655.35] "m/s" N
 SG_ SMph : 32|16@1+ (0.01,0) [0|655.35] "mph" N
 SG_ SRads : 48|16@1+ (0.01,0) [0|655.35] "rad/s" N

BO_ 257 SpeedsB: 8 N
 SG_ SRpm : 0|16@1+ (0.1,0) [0|6553.5] "rpm" N
 SG_ SKph : 16|16@1+ (0.01,0) [0|655.35] "KPH" N
 SG_ SNone : 32|16@1+ (0.01,0) [0|655.35] "" N
 SG_ SUmin : 48|16@1+ (0.1,0) [0|6553.5] "1/min" N

BO_ 2566848513 SpeedsExt: 8 N
 SG_ SExt : 0|16@1+ (0.01,0) [0|655.35] "km/h" N

BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 256 10;
BA_ "GenMsgCycleTime" BO_ 257 20;
"""

RADII = {"fl": 0.30, "fr": 0.31, "rl": 0.32, "rr": 0.33}


def units_config(tmp_path: Path, wheels: dict[str, tuple[str, str, str | None]]) -> Path:
    (tmp_path / "units.dbc").write_text(UNITS_DBC)
    lines = ["estimator:", "  vehicle:", "    effective_radius_m: {"
             + ", ".join(f"{w}: {r}" for w, r in RADII.items()) + "}",
             "can:", "  dbc: units.dbc", "  wheels:"]
    for wheel, (message, signal, unit) in wheels.items():
        extra = f", unit: {unit}" if unit else ""
        lines.append(f"    {wheel}: {{message: {message}, signal: {signal}{extra}}}")
    path = tmp_path / "config.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def wheel_factors(path: Path) -> dict[int, float]:
    mapping = build_input_mapping(load_config(path), path)
    return {i: s.to_si for m in mapping.messages.values() for i, s in m.wheels}


def test_units_from_the_dbc(tmp_path: Path) -> None:
    path = units_config(tmp_path, {
        "fl": ("SpeedsA", "SKmh", None), "fr": ("SpeedsA", "SMps", None),
        "rl": ("SpeedsA", "SMph", None), "rr": ("SpeedsA", "SRads", None)})
    f = wheel_factors(path)
    assert f[0] == pytest.approx(1000.0 / 3600.0, rel=1e-12)
    assert f[1] == pytest.approx(1.0, rel=1e-12)
    assert f[2] == pytest.approx(1609.344 / 3600.0, rel=1e-12)  # international mile
    assert f[3] == pytest.approx(RADII["rr"], rel=1e-12)  # rad/s x r


def test_units_rpm_and_aliases(tmp_path: Path) -> None:
    path = units_config(tmp_path, {
        "fl": ("SpeedsB", "SRpm", None), "fr": ("SpeedsB", "SKph", None),
        "rl": ("SpeedsB", "SUmin", None), "rr": ("SpeedsB", "SNone", "mph")})
    f = wheel_factors(path)
    assert f[0] == pytest.approx(2.0 * math.pi * RADII["fl"] / 60.0, rel=1e-12)
    assert f[1] == pytest.approx(1.0 / 3.6, rel=1e-12)
    assert f[2] == pytest.approx(2.0 * math.pi * RADII["rl"] / 60.0, rel=1e-12)
    assert f[3] == pytest.approx(0.44704, rel=1e-12)


def test_config_unit_overrides_the_dbc(tmp_path: Path) -> None:
    path = units_config(tmp_path, {
        "fl": ("SpeedsA", "SKmh", "m/s"), "fr": ("SpeedsA", "SMps", "km/h"),
        "rl": ("SpeedsA", "SMph", "rpm"), "rr": ("SpeedsA", "SRads", None)})
    f = wheel_factors(path)
    assert f[0] == pytest.approx(1.0)
    assert f[1] == pytest.approx(1 / 3.6)
    assert f[2] == pytest.approx(2.0 * math.pi * RADII["rl"] / 60.0)


def test_signal_without_unit_needs_a_unit(tmp_path: Path) -> None:
    path = units_config(tmp_path, {
        "fl": ("SpeedsB", "SNone", None), "fr": ("SpeedsA", "SMps", None),
        "rl": ("SpeedsA", "SMph", None), "rr": ("SpeedsA", "SRads", None)})
    with pytest.raises(ConfigError) as info:
        build_input_mapping(load_config(path), path)
    assert only(info.value.problems, "can.wheels.fl.unit")


def test_units_end_to_end_through_the_decoder(tmp_path: Path) -> None:
    from service.can.decoder import InputDecoder

    path = units_config(tmp_path, {
        "fl": ("SpeedsA", "SKmh", None), "fr": ("SpeedsA", "SMph", None),
        "rl": ("SpeedsB", "SRpm", None), "rr": ("SpeedsA", "SRads", None)})
    mapping = build_input_mapping(load_config(path), path)
    db = cantools.database.load_string(UNITS_DBC, "dbc")
    a = db.get_message_by_name("SpeedsA").encode(
        {"SKmh": 72.0, "SMps": 0.0, "SMph": 45.0, "SRads": 50.0})
    b = db.get_message_by_name("SpeedsB").encode(
        {"SRpm": 600.0, "SKph": 0.0, "SNone": 0.0, "SUmin": 0.0})
    dec = InputDecoder(mapping)
    assert dec.on_frame(256, False, a, 1.0) is None  # SpeedsB still pending
    sample = dec.on_frame(257, False, b, 1.001)
    assert sample is not None and sample.t_s == 1.001
    expected = (20.0, 45.0 * 0.44704, 600.0 * 2 * math.pi * RADII["rl"] / 60.0,
                50.0 * RADII["rr"])
    assert sample.wheels_mps == pytest.approx(expected, rel=1e-9)
    assert dec.on_frame(256, False, a, 1.01) is None  # a new sample needs both again


# -- 11. kernel filters ---------------------------------------------------------------------------


def test_can_filters_default_config() -> None:
    path = REPO / "config.yaml"
    config = load_config(path)
    mapping = build_input_mapping(config, path)
    db = cantools.database.load_file(str(REPO / (config.can.dbc or "dbc/roadfriction.dbc")))
    names = {w.message for w in config.can.wheels.values()}
    if config.can.velocity is not None:
        names.add(config.can.velocity.message)
    if config.can.brake is not None:
        names.add(config.can.brake.message)
    expected = sorted(db.get_message_by_name(n).frame_id for n in names)
    filters = mapping.can_filters()
    assert [f["can_id"] for f in filters] == expected
    assert all(f["can_mask"] == 0x7FF and f["extended"] is False for f in filters)
    assert 0xB0 in expected  # WheelSpeeds


def test_can_filters_toyota() -> None:
    need_rav4()
    path = REPO / "examples" / "toyota_rav4.yaml"
    mapping = build_input_mapping(load_config(path), path)
    # KINEMATICS (accelerometer), WHEEL_SPEEDS, SPEED, GAS_PEDAL (drive): docs/can.md section 3
    assert mapping.can_filters() == [
        {"can_id": 0x24, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0xAA, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0xB4, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x2C1, "can_mask": 0x7FF, "extended": False},
    ]
    assert not mapping.database.strict and mapping.database.warning


def test_can_filters_extended_id(tmp_path: Path) -> None:
    path = units_config(tmp_path, {
        "fl": ("SpeedsExt", "SExt", None), "fr": ("SpeedsA", "SMps", None),
        "rl": ("SpeedsA", "SMph", None), "rr": ("SpeedsA", "SRads", None)})
    filters = build_input_mapping(load_config(path), path).can_filters()
    assert {"can_id": 0x18FF0001, "can_mask": 0x1FFFFFFF, "extended": True} in filters
    assert {"can_id": 256, "can_mask": 0x7FF, "extended": False} in filters


# -- 8. encoder -----------------------------------------------------------------------------------


@cache
def output_db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(PROJECT_DBC))


@cache
def encoder_spec():  # type: ignore[no-untyped-def]
    return build_output_spec(Config())


def new_encoder() -> RoadFrictionEncoder:
    return RoadFrictionEncoder(encoder_spec())


VALUE_FIELDS = {  # FrameContent field -> RoadFriction signal
    "k": "SlipSlope", "k_star": "ReferenceSlope", "demand": "FrictionDemand",
    "mu_lower_bound": "MuLowerBound", "age_s": "EstimateAge",
    "calibration_fill_pct": "CalibrationFill",
}


def sna_raw(sig: cantools.database.can.Signal) -> int:
    return next(int(r) for r, n in sig.choices.items() if str(n) == "SNA")


def check_frame(data: bytes, content: FrameContent, counter: int) -> None:
    """Every property of one encoded frame, judged by cantools and the DBC alone."""
    msg = output_db().get_message_by_name("RoadFriction")
    assert len(data) == msg.length == 8
    raw = msg.decode(data, decode_choices=False, scaling=False)
    msg.decode(data, decode_choices=False)  # no error
    for sig in msg.signals:
        value = raw[sig.name]
        lo = math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9)
        hi = math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9)
        sna = sna_raw(sig) if sig.choices and "SNA" in {str(n) for n in sig.choices.values()} \
            else None
        assert lo <= value <= hi or value == sna, (sig.name, value)
    assert raw["RoadFrictionCounter"] == counter
    assert raw["FrictionQualifier"] == int(content.qualifier)
    assert raw["FrictionClass"] == int(content.friction_class)
    data_id = msg.dbc.attributes["E2EDataID"].value
    assert data_id == 0x3E0
    crc_sig = msg.get_signal_by_name("RoadFrictionCrc")
    assert crc_sig.byte_order == "little_endian" and crc_sig.length == 8
    crc_byte = crc_sig.start // 8
    body = bytes([data_id & 0xFF, data_id >> 8]) + data[:crc_byte] + data[crc_byte + 1:]
    assert data[crc_byte] == ref_crc8(body, 0x1D, 0xFF, 0xFF)
    for field, name in VALUE_FIELDS.items():
        sig = msg.get_signal_by_name(name)
        value = getattr(content, field)
        if value is None or not math.isfinite(value):
            assert raw[name] == sna_raw(sig), (field, value)
            continue
        phys = raw[name] * sig.scale + sig.offset
        if value <= sig.minimum:
            assert phys == pytest.approx(sig.minimum), (field, value)
        elif value >= sig.maximum:
            # saturated at the largest raw value inside [min|max]
            assert sig.maximum - sig.scale < phys <= sig.maximum + 1e-9, (field, value)
        else:
            assert abs(phys - value) <= sig.scale / 2 + 1e-9, (field, value)


# Values up to 1e300 here; the float limits have their own test below.
values = st.one_of(
    st.none(),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e300, 5e-324]),
    st.floats(-1e300, 1e300, allow_nan=False),
    st.floats(-10.0, 700.0, allow_nan=False),
)
contents = st.builds(
    FrameContent,
    friction_class=st.sampled_from(list(FrictionClass)),
    qualifier=st.sampled_from(list(Qualifier)),
    k=values, k_star=values, demand=values, mu_lower_bound=values, age_s=values,
    calibration_fill_pct=values,
)


@FAST
@given(st.lists(contents, min_size=1, max_size=20))
def test_encoder_frames_are_always_valid(batch: list[FrameContent]) -> None:
    enc = new_encoder()
    for i, content in enumerate(batch):
        check_frame(enc.encode(content), content, i % 15)


def test_encoder_counter_steps_and_wraps() -> None:
    enc = new_encoder()
    content = frame_content(None, Qualifier.NO_DATA)
    msg = output_db().get_message_by_name("RoadFriction")
    counters = [msg.decode(enc.encode(content), decode_choices=False)["RoadFrictionCounter"]
                for _ in range(40)]
    assert counters == [i % 15 for i in range(40)]


def test_encoder_message_is_a_python_can_frame() -> None:
    frame = new_encoder().message(12.5, frame_content(None, Qualifier.NO_DATA), "vcan0")
    assert frame.arbitration_id == 0x3E0 and not frame.is_extended_id
    assert frame.timestamp == 12.5 and frame.dlc == 8 and frame.channel == "vcan0"


@pytest.mark.parametrize("value", [1.7976931348623157e308, -1.7976931348623157e308, 1e308])
def test_encoder_clamps_the_largest_finite_floats(value: float) -> None:
    content = FrameContent(FrictionClass.HIGH, Qualifier.OK, value, value, value, value, value,
                           value)
    check_frame(new_encoder().encode(content), content, 0)


def make_verdict(cls: FrictionClass = FrictionClass.HIGH) -> Verdict:
    est = WheelEstimate(wheel="fl", friction_class=cls, basis="ratio", k=29.0, k_star=30.0,
                        ratio=29.0 / 30.0, demand=0.45, n_points=40, t_start=1.0, t_end=3.0)
    return Verdict(t_s=10.0, friction_class=cls, estimate=est, k_star=30.0,
                   k_star_source="factory", demand=0.45, mu_lower_bound=0.45, age_s=7.0,
                   calibration_fill=0.3, inputs_ok=True)


def decode_physical(content: FrameContent) -> dict[str, float]:
    data = new_encoder().encode(content)
    check_frame(data, content, 0)
    return output_db().get_message_by_name("RoadFriction").decode(data, decode_choices=False)


def test_frame_content_no_data_without_verdict() -> None:
    content = frame_content(None, Qualifier.NO_DATA)
    assert content.friction_class is FrictionClass.NOT_AVAILABLE
    assert content.qualifier is Qualifier.NO_DATA
    raw = output_db().get_message_by_name("RoadFriction").decode(
        new_encoder().encode(content), decode_choices=False, scaling=False)
    msg = output_db().get_message_by_name("RoadFriction")
    for name in VALUE_FIELDS.values():
        assert raw[name] == sna_raw(msg.get_signal_by_name(name)), name
    assert raw["FrictionClass"] == 0 and raw["FrictionQualifier"] == 1


def test_frame_content_no_data_with_verdict_keeps_state_signals() -> None:
    content = frame_content(make_verdict(), Qualifier.NO_DATA)
    assert content.friction_class is FrictionClass.NOT_AVAILABLE
    assert (content.k, content.demand, content.mu_lower_bound, content.age_s) == (None,) * 4
    phys = decode_physical(content)
    assert phys["ReferenceSlope"] == pytest.approx(30.0)
    assert phys["CalibrationFill"] == pytest.approx(30.0)


def test_frame_content_faulty_is_class_error() -> None:
    for verdict in (None, make_verdict()):
        content = frame_content(verdict, Qualifier.FAULTY)
        assert content.friction_class is FrictionClass.ERROR
        assert content.qualifier is Qualifier.FAULTY
        assert (content.k, content.demand, content.mu_lower_bound, content.age_s) == (None,) * 4
        raw = output_db().get_message_by_name("RoadFriction").decode(
            new_encoder().encode(content), decode_choices=False, scaling=False)
        assert raw["FrictionClass"] == 4 and raw["FrictionQualifier"] == 3


@pytest.mark.parametrize("qualifier", [Qualifier.OK, Qualifier.NOT_WITHIN_SPEC])
def test_frame_content_with_estimate(qualifier: Qualifier) -> None:
    content = frame_content(make_verdict(), qualifier)
    assert content.friction_class is FrictionClass.HIGH and content.qualifier is qualifier
    phys = decode_physical(content)
    assert phys["SlipSlope"] == pytest.approx(29.0)
    assert phys["FrictionDemand"] == pytest.approx(0.45)
    assert phys["MuLowerBound"] == pytest.approx(0.45)
    assert phys["EstimateAge"] == pytest.approx(5.0)  # 7 s in 5 s steps
    assert phys["CalibrationFill"] == pytest.approx(30.0)


# -- 9. error frames ------------------------------------------------------------------------------

# linux/include/uapi/linux/can/error.h
ERR_FLAG = 0x20000000
ERR_CRTL = 0x00000004
ERR_BUSOFF = 0x00000040
ERR_RESTARTED = 0x00000100
CRTL_RX_OVERFLOW, CRTL_RX_WARNING, CRTL_TX_WARNING = 0x01, 0x04, 0x08
CRTL_RX_PASSIVE, CRTL_TX_PASSIVE, CRTL_ACTIVE = 0x10, 0x20, 0x40


def ctrl_data(status: int) -> bytes:
    return bytes([0, status, 0, 0, 0, 0, 0, 0])


def test_error_frame_bus_off() -> None:
    for can_id in (ERR_BUSOFF, ERR_BUSOFF | ERR_FLAG):
        state = decode_error_frame(can_id, bytes(8))
        assert state.bus_off and state.faulty and not state.recovered


@pytest.mark.parametrize("status", [CRTL_RX_PASSIVE, CRTL_TX_PASSIVE,
                                    CRTL_RX_PASSIVE | CRTL_TX_WARNING])
def test_error_frame_error_passive(status: int) -> None:
    state = decode_error_frame(ERR_CRTL, ctrl_data(status))
    assert state.error_passive and state.faulty and not state.bus_off


@pytest.mark.parametrize("status", [CRTL_RX_WARNING, CRTL_TX_WARNING, CRTL_RX_OVERFLOW])
def test_error_frame_warning_is_not_faulty(status: int) -> None:
    state = decode_error_frame(ERR_CRTL, ctrl_data(status))
    assert not state.faulty
    assert state.warning is bool(status & (CRTL_RX_WARNING | CRTL_TX_WARNING))


def test_error_frame_passive_bits_need_the_controller_class() -> None:
    # data[1] is the controller status only when CAN_ERR_CRTL is set (else e.g. a protocol
    # error's details): 0x10 there must not read as error-passive
    state = decode_error_frame(0x00000008, ctrl_data(CRTL_RX_PASSIVE))  # CAN_ERR_PROT
    assert not state.error_passive and not state.faulty


def test_error_frame_restarted_and_back_to_active() -> None:
    restarted = decode_error_frame(ERR_RESTARTED, bytes(8))
    assert restarted.recovered and not restarted.faulty
    active = decode_error_frame(ERR_CRTL, ctrl_data(CRTL_ACTIVE))
    assert active.recovered and not active.faulty


@pytest.mark.parametrize("data", [b"", bytes(8), bytes(1)])
def test_detail_less_error_frame_is_faulty(data: bytes) -> None:
    state = decode_error_frame(0, data)
    assert state.faulty and not state.recovered


# -- 10. qualifier precedence ---------------------------------------------------------------------


def health(**kw: object) -> InputHealth:
    base: dict[str, object] = dict(wheels_fresh=True, velocity_ok=None, velocity_qualified=True,
                                   abs_active=False, integrity_error_recent=False,
                                   bus_fault=False, any_sample=True)
    base.update(kw)
    return InputHealth(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kw", "expected"),
    [
        ({}, Qualifier.OK),
        ({"velocity_ok": True}, Qualifier.OK),
        ({"bus_fault": True}, Qualifier.FAULTY),
        ({"bus_fault": True, "any_sample": False, "wheels_fresh": False, "abs_active": True},
         Qualifier.FAULTY),
        ({"any_sample": False}, Qualifier.NO_DATA),
        ({"wheels_fresh": False}, Qualifier.NO_DATA),
        ({"wheels_fresh": False, "abs_active": True, "integrity_error_recent": True},
         Qualifier.NO_DATA),
        ({"velocity_ok": False}, Qualifier.NO_DATA),  # velocity missing / stale
        ({"velocity_ok": False, "abs_active": True}, Qualifier.NO_DATA),
        ({"velocity_ok": False, "velocity_qualified": False}, Qualifier.NOT_WITHIN_SPEC),
        ({"velocity_ok": False, "velocity_qualified": False, "wheels_fresh": False},
         Qualifier.NO_DATA),
        ({"abs_active": True}, Qualifier.NOT_WITHIN_SPEC),
        ({"integrity_error_recent": True}, Qualifier.NOT_WITHIN_SPEC),
        ({"abs_active": True, "integrity_error_recent": True, "velocity_ok": True},
         Qualifier.NOT_WITHIN_SPEC),
    ],
)
def test_decide_qualifier_precedence(kw: dict[str, object], expected: Qualifier) -> None:
    assert decide_qualifier(health(**kw)) is expected


def test_decide_qualifier_bus_fault_dominates_everything() -> None:
    for fresh, vel, qual, abs_, integ, any_ in itertools.product(
            (True, False), (None, True, False), (True, False), (True, False), (True, False),
            (True, False)):
        h = health(wheels_fresh=fresh, velocity_ok=vel, velocity_qualified=qual,
                   abs_active=abs_, integrity_error_recent=integ, any_sample=any_)
        assert decide_qualifier(h._replace(bus_fault=True)) is Qualifier.FAULTY
        if not fresh or not any_:
            assert decide_qualifier(h) is Qualifier.NO_DATA
        elif abs_ or integ:
            assert decide_qualifier(h) in (Qualifier.NO_DATA, Qualifier.NOT_WITHIN_SPEC)
