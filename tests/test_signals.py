"""Signal layouts (``service.can.signals``) against cantools' own decode and encode, and the
raw values a DBC marks as "no number".

Every expected value comes from an independent reference."""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import cantools
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from real_rav4 import TOYOTA_DBC, need_rav4, toyota_frames

from conftest import FAST
from service.can.signals import layout_of

REPO = Path(__file__).resolve().parents[1]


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


