"""The input decoder: frames in, samples out, with every drop reason counted.

Frames are built with cantools from the project DBC (and the CRC from the checksum module's
catalogue-checked CRC-8, see test_checksums.py); the real Toyota log is checked against the
recording's own decoded speeds.
"""

from __future__ import annotations

import bisect
import csv
import math
from functools import cache
from pathlib import Path

import can
import cantools
import pytest
from real_rav4 import RAV4

from service.can.checksums import crc8_j1850
from service.can.decoder import InputDecoder
from service.can.mapping import InputMapping, build_input_mapping
from service.io.config_file import load_config, parse_config

REPO = Path(__file__).resolve().parents[1]

WHEELS_ID, VSPEED_ID, BRAKE_ID = 0xB0, 0xC0, 0xD0

BASE = """\
can:
  wheels:
    fl: {message: WheelSpeeds, signal: WheelSpeedFL}
    fr: {message: WheelSpeeds, signal: WheelSpeedFR}
    rl: {message: WheelSpeeds, signal: WheelSpeedRL}
    rr: {message: WheelSpeeds, signal: WheelSpeedRR}
  brake: {message: BrakeStatus, switch: BrakeSwitch, pressure: BrakePressure, abs_active: AbsActive}
  messages:
    WheelSpeeds: {timeout_cycles: 10}
    BrakeStatus:
      counter: {signal: BrakeStatusCounter, modulus: 15}
      checksum: {signal: BrakeStatusCrc, algorithm: e2e_crc8_j1850}
"""

VELOCITY = """\
estimator:
  velocity:
    reference_wheels: []
""" + BASE + """\
    VehicleSpeed:
      counter: {signal: VehicleSpeedCounter}
      checksum: {signal: VehicleSpeedCrc, algorithm: e2e_crc8_j1850}
  velocity:
    message: VehicleSpeed
    signal: VehicleSpeed
    qualifier: {signal: VehicleSpeedQualifier, ok_raw: [0]}
"""


@cache
def project_db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(REPO / "dbc" / "roadfriction.dbc"))


def mapping_for(text: str) -> InputMapping:
    return build_input_mapping(parse_config(text), REPO / "config.yaml")


@pytest.fixture
def dec() -> InputDecoder:
    return InputDecoder(mapping_for(BASE))


@pytest.fixture
def vdec() -> InputDecoder:
    return InputDecoder(mapping_for(VELOCITY))


def wheels(fl: float = 36.0, fr: float = 36.0, rl: float = 36.0, rr: float = 36.0,
           raw: dict[str, int] | None = None) -> bytes:
    """A WheelSpeeds payload, speeds in km/h (``raw`` overrides raw values)."""
    msg = project_db().get_message_by_name("WheelSpeeds")
    values = {n: round(v / 0.01) for n, v in zip(
        ("WheelSpeedFL", "WheelSpeedFR", "WheelSpeedRL", "WheelSpeedRR"), (fl, fr, rl, rr),
        strict=True)}
    values.update(raw or {})
    return msg.encode(values, scaling=False, strict=False)


def protect(name: str, values: dict[str, float | int], crc_ok: bool = True) -> bytes:
    """Encode with cantools, then the E2E CRC over the data ID (DBC attribute) and bytes 1-7."""
    msg = project_db().get_message_by_name(name)
    data = bytearray(msg.encode(values, scaling=False, strict=False))
    data_id = msg.dbc.attributes["E2EDataID"].value
    data[0] = crc8_j1850(bytes([data_id & 0xFF, data_id >> 8]) + bytes(data[1:]))
    if not crc_ok:
        data[0] ^= 0x01
    return bytes(data)


def brake(counter: int, switch: int = 0, abs_active: int = 0, pressure_raw: int = 0,
          crc_ok: bool = True) -> bytes:
    return protect("BrakeStatus", {"BrakeStatusCrc": 0, "BrakeStatusCounter": counter,
                                   "BrakeSwitch": switch, "AbsActive": abs_active,
                                   "BrakePressure": pressure_raw}, crc_ok)


def vspeed(counter: int, kmh: float, qualifier: int = 0, raw: int | None = None) -> bytes:
    return protect("VehicleSpeed", {
        "VehicleSpeedCrc": 0, "VehicleSpeedCounter": counter, "VehicleSpeedQualifier": qualifier,
        "VehicleSpeed": round(kmh / 0.01) if raw is None else raw})


# -- accepted frames ------------------------------------------------------------------------------


def test_wheel_frame_gives_a_sample(dec: InputDecoder) -> None:
    s = dec.on_frame(WHEELS_ID, False, wheels(36.0, 72.0, 18.0, 0.0), 5.0)
    assert s is not None
    assert s.t_s == 5.0
    assert s.wheels_mps == pytest.approx((10.0, 20.0, 5.0, 0.0), abs=1e-12)
    assert s.velocity_mps is None  # velocity from the reference wheels, not mapped
    st = dec.stats
    assert (st.frames, st.accepted, st.samples, st.ignored) == (1, 1, 1, 0)
    assert st.dropped == {} and st.invalid_values == {}


def test_brake_frame_sets_the_brake_state(dec: InputDecoder) -> None:
    assert dec.on_frame(BRAKE_ID, False, brake(0, switch=1, abs_active=1, pressure_raw=123),
                        1.0) is None
    assert dec.brake_pressed is True
    assert dec.brake_pressure_bar == pytest.approx(12.3)
    assert dec.abs_active_at(1.1) is True
    assert dec.abs_active_at(1.0 + 0.2 + 0.01) is False  # BrakeStatus timeout 20 ms x 10
    assert dec.stats.accepted == 1 and dec.stats.dropped == {}


def test_brake_pressure_out_of_range_is_an_invalid_value(dec: InputDecoder) -> None:
    # [0|409.3] bar: raw 4094 is 409.4 bar (4095 is SNA)
    dec.on_frame(BRAKE_ID, False, brake(0, pressure_raw=4094), 1.0)
    assert dec.brake_pressure_bar is None
    assert dec.stats.invalid_values == {"out_of_range BrakePressure": 1}
    dec.on_frame(BRAKE_ID, False, brake(1, pressure_raw=4095), 1.02)
    assert dec.brake_pressure_bar is None
    assert dec.stats.invalid_values["sna BrakePressure"] == 1
    assert dec.stats.accepted == 2  # the frames themselves are fine


# -- drop reasons ---------------------------------------------------------------------------------


def test_unknown_id_is_ignored(dec: InputDecoder) -> None:
    assert dec.on_frame(0x123, False, bytes(8), 1.0) is None
    assert dec.on_frame(WHEELS_ID, True, wheels(), 1.0) is None  # same number, extended ID
    assert dec.stats.ignored == 2 and dec.stats.accepted == 0 and dec.stats.dropped == {}


def test_remote_frame_is_dropped(dec: InputDecoder) -> None:
    assert dec.on_frame(WHEELS_ID, False, b"", 1.0, is_remote=True) is None
    assert dec.stats.dropped == {"remote_frame": 1}
    assert not dec.wheels_fresh(1.0)


def test_short_frame_is_dropped(dec: InputDecoder) -> None:
    assert dec.on_frame(WHEELS_ID, False, wheels()[:7], 1.0) is None
    assert dec.stats.dropped == {"short_frame": 1}
    assert dec.stats.samples == 0 and not dec.wheels_fresh(1.0)


def test_longer_frame_uses_the_dbc_length(dec: InputDecoder) -> None:
    s = dec.on_frame(WHEELS_ID, False, wheels(36.0, 36.0, 36.0, 72.0) + b"\xff" * 4, 1.0)
    assert s is not None and s.wheels_mps == pytest.approx((10.0, 10.0, 10.0, 20.0))
    assert dec.stats.dropped == {}


@pytest.mark.parametrize(("raw", "name"), [(0xFFFF, "SNA"), (0xFFFE, "FAULT")])
def test_unavailable_wheel_value_is_nan(dec: InputDecoder, raw: int, name: str) -> None:
    s = dec.on_frame(WHEELS_ID, False, wheels(raw={"WheelSpeedFL": raw}), 1.0)
    assert s is not None  # the frame is accepted, only the value is missing
    assert math.isnan(s.wheels_mps[0])
    assert s.wheels_mps[1:] == pytest.approx((10.0, 10.0, 10.0))
    assert dec.stats.invalid_values == {"sna WheelSpeedFL": 1}
    assert dec.stats.dropped == {}
    # the next good frame brings the value back
    s = dec.on_frame(WHEELS_ID, False, wheels(), 1.01)
    assert s is not None and s.wheels_mps[0] == pytest.approx(10.0)


def test_bad_crc_is_dropped(dec: InputDecoder) -> None:
    assert dec.on_frame(BRAKE_ID, False, brake(0, switch=1, crc_ok=False), 2.0) is None
    assert dec.stats.dropped == {"checksum": 1}
    assert dec.brake_pressed is None  # nothing of the frame was used
    assert dec.last_integrity_error_t == 2.0
    dec.on_frame(BRAKE_ID, False, brake(0, switch=1), 2.02)
    assert dec.brake_pressed is True and dec.stats.accepted == 1


def test_every_single_bit_flip_fails_the_crc(dec: InputDecoder) -> None:
    good = brake(3, switch=1, pressure_raw=200)
    for byte in range(8):
        for bit in range(8):
            bad = bytearray(good)
            bad[byte] ^= 1 << bit
            dec.on_frame(BRAKE_ID, False, bytes(bad), 1.0 + byte * 0.01 + bit * 0.001)
    assert dec.stats.dropped == {"checksum": 64} and dec.stats.accepted == 0


def test_counter_checks(dec: InputDecoder) -> None:
    t = iter(x * 0.02 for x in range(1, 100))
    dec.on_frame(BRAKE_ID, False, brake(5), next(t))
    assert dec.on_frame(BRAKE_ID, False, brake(5), next(t)) is None
    assert dec.stats.dropped == {"counter_repeated": 1}
    dec.on_frame(BRAKE_ID, False, brake(6), next(t))
    assert dec.stats.accepted == 2
    dec.on_frame(BRAKE_ID, False, brake(15), next(t))  # E2E P01: 15 is never sent
    assert dec.stats.dropped["counter_invalid"] == 1
    dec.on_frame(BRAKE_ID, False, brake(8), next(t))  # one frame lost: accepted, counted
    assert dec.stats.counter_events == {"counter_lost_frames": 1}
    err_before = dec.last_integrity_error_t
    dec.on_frame(BRAKE_ID, False, brake(0), next(t))  # delta 7: wrong sequence, re-sync
    assert dec.stats.counter_events["counter_wrong_sequence"] == 1
    assert dec.last_integrity_error_t is not None and dec.last_integrity_error_t != err_before
    dec.on_frame(BRAKE_ID, False, brake(1), next(t))
    assert dec.stats.accepted == 5
    # wrap-around 14 -> 0 is in sequence
    for c in [*range(2, 15), 0, 1]:
        dec.on_frame(BRAKE_ID, False, brake(c), next(t))
    assert dec.stats.accepted == 20
    assert dec.stats.counter_events == {"counter_lost_frames": 1, "counter_wrong_sequence": 1}


@pytest.mark.parametrize("t", [math.nan, math.inf, -math.inf])
def test_non_finite_timestamp_is_dropped(dec: InputDecoder, t: float) -> None:
    dec.on_frame(WHEELS_ID, False, wheels(), 1.0)
    assert dec.on_frame(WHEELS_ID, False, wheels(), t) is None
    assert dec.stats.dropped == {"bad_timestamp": 1}
    assert dec.stats.timestamp_backwards == 0
    assert dec.wheels_fresh(1.05)  # the time base is untouched
    assert dec.on_frame(WHEELS_ID, False, wheels(), 1.01) is not None


def test_timestamp_backwards_clears_freshness(dec: InputDecoder) -> None:
    dec.on_frame(BRAKE_ID, False, brake(4, switch=1), 9.99)
    dec.on_frame(WHEELS_ID, False, wheels(), 10.0)
    assert dec.wheels_fresh(9.95)  # within the timeout either way
    dec.on_frame(BRAKE_ID, False, brake(9), 9.95)  # 50 ms back in time
    assert dec.stats.timestamp_backwards == 1
    assert not dec.wheels_fresh(9.95)  # nothing from the old time base is fresh
    assert all(math.isnan(v) for v in dec.wheel_values())
    assert "WheelSpeeds" in dec.stale_messages(9.95)
    # the counter starts afresh on the new time base: 4 -> 9 is no wrong sequence
    assert dec.stats.counter_events == {}
    assert dec.stats.accepted == 3
    s = dec.on_frame(WHEELS_ID, False, wheels(), 9.96)
    assert s is not None and dec.wheels_fresh(9.96)


def test_wheel_freshness_is_ten_cycles(dec: InputDecoder) -> None:
    assert not dec.wheels_fresh(0.0)  # nothing received yet
    dec.on_frame(WHEELS_ID, False, wheels(), 1.0)
    # WheelSpeeds: GenMsgCycleTime 10 ms, timeout_cycles 10 -> fresh for 0.1 s
    assert dec.wheels_fresh(1.0)
    assert dec.wheels_fresh(1.099)
    assert not dec.wheels_fresh(1.101)
    assert dec.stale_messages(1.05) == ["BrakeStatus"]  # never received
    assert set(dec.stale_messages(1.2)) == {"WheelSpeeds", "BrakeStatus"}


def test_timeout_cycles_from_config() -> None:
    d = InputDecoder(mapping_for(BASE.replace("timeout_cycles: 10", "timeout_cycles: 3")))
    d.on_frame(WHEELS_ID, False, wheels(), 1.0)
    assert d.wheels_fresh(1.029) and not d.wheels_fresh(1.031)


# -- counters across a timeout (bug) -------------------------------------------------------------


def test_first_frame_after_a_timeout_with_the_same_counter_is_accepted(
    dec: InputDecoder,
) -> None:
    dec.on_frame(BRAKE_ID, False, brake(5), 1.0)
    assert "BrakeStatus" in dec.stale_messages(10.0)  # 9 s of silence: timed out
    dec.on_frame(BRAKE_ID, False, brake(5, switch=1), 10.0)
    assert dec.stats.dropped == {}  # got {'counter_repeated': 1}
    assert dec.brake_pressed is True


def test_first_frame_after_a_timeout_is_no_integrity_error(dec: InputDecoder) -> None:
    dec.on_frame(BRAKE_ID, False, brake(5), 1.0)
    dec.on_frame(BRAKE_ID, False, brake(12), 10.0)  # sender restarted while we were blind
    assert dec.stats.counter_events == {}  # got {'counter_wrong_sequence': 1}
    assert dec.last_integrity_error_t is None  # got 10.0 -> NOT_WITHIN_SPEC for 1 s


# -- separate velocity input ----------------------------------------------------------------------


def test_velocity_with_qualifier(vdec: InputDecoder) -> None:
    assert vdec.mapping.velocity_message == (VSPEED_ID, False)
    vdec.on_frame(VSPEED_ID, False, vspeed(0, 54.0), 1.0)
    s = vdec.on_frame(WHEELS_ID, False, wheels(), 1.005)
    assert s is not None and s.velocity_mps == pytest.approx(15.0)
    assert vdec.velocity_status(1.005) is True and vdec.velocity_qualified(1.005)
    # qualifier NOT_WITHIN_SPEC: the value is not used
    vdec.on_frame(VSPEED_ID, False, vspeed(1, 54.0, qualifier=2), 1.02)
    s = vdec.on_frame(WHEELS_ID, False, wheels(), 1.025)
    assert s is not None and s.velocity_mps is None
    assert vdec.velocity_status(1.025) is False and not vdec.velocity_qualified(1.025)
    assert vdec.stats.invalid_values == {"qualifier VehicleSpeedQualifier": 1}
    # qualifier OK again
    vdec.on_frame(VSPEED_ID, False, vspeed(2, 36.0), 1.04)
    s = vdec.on_frame(WHEELS_ID, False, wheels(), 1.045)
    assert s is not None and s.velocity_mps == pytest.approx(10.0)
    assert vdec.velocity_qualified(1.045)


def test_a_bad_qualifier_does_not_outlive_its_message(vdec: InputDecoder) -> None:
    vdec.on_frame(VSPEED_ID, False, vspeed(0, 54.0, qualifier=2), 1.0)
    assert not vdec.velocity_qualified(1.01)  # fresh and not OK: out of spec
    assert vdec.velocity_qualified(5.0)  # stale: the input is missing, not out of spec
    assert vdec.velocity_status(5.0) is False


@pytest.mark.parametrize("qualifier", [1, 2, 3])
def test_every_qualifier_but_ok_blocks_the_velocity(vdec: InputDecoder, qualifier: int) -> None:
    vdec.on_frame(VSPEED_ID, False, vspeed(0, 54.0, qualifier=qualifier), 1.0)
    assert vdec.velocity_at(1.0) is None
    s = vdec.on_frame(WHEELS_ID, False, wheels(), 1.001)
    assert s is not None and s.velocity_mps is None


def test_velocity_sna_and_staleness(vdec: InputDecoder) -> None:
    vdec.on_frame(VSPEED_ID, False, vspeed(0, 0.0, raw=0xFFFF), 1.0)
    assert vdec.velocity_at(1.0) is None
    assert vdec.stats.invalid_values == {"sna VehicleSpeed": 1}
    vdec.on_frame(VSPEED_ID, False, vspeed(1, 72.0), 1.02)
    assert vdec.velocity_at(1.02) == pytest.approx(20.0)
    # VehicleSpeed: GenMsgCycleTime 20 ms x 10 cycles
    assert vdec.velocity_at(1.219) == pytest.approx(20.0)
    s = vdec.on_frame(WHEELS_ID, False, wheels(), 1.23)
    assert s is not None and s.velocity_mps is None


def test_velocity_crc_is_checked(vdec: InputDecoder) -> None:
    bad = bytearray(vspeed(0, 54.0))
    bad[3] ^= 0x40
    vdec.on_frame(VSPEED_ID, False, bytes(bad), 1.0)
    assert vdec.stats.dropped == {"checksum": 1}
    assert vdec.velocity_at(1.0) is None


# -- the real Toyota log --------------------------------------------------------------------------


def need_rav4() -> None:
    if not (RAV4 / "bus0.log.gz").is_file() or not (RAV4 / "reference_speeds.csv").is_file():
        pytest.skip(f"real vehicle data not available at {RAV4}")


@cache
def toyota_run() -> tuple[InputDecoder, list, int]:  # type: ignore[type-arg]
    path = REPO / "examples" / "toyota_rav4.yaml"
    dec = InputDecoder(build_input_mapping(load_config(path), path))
    samples = []
    n_wheel_frames = 0
    for msg in can.LogReader(str(RAV4 / "bus0.log.gz")):
        if msg.arbitration_id == 0xAA and not msg.is_extended_id:
            n_wheel_frames += 1
        s = dec.on_frame(msg.arbitration_id, msg.is_extended_id, msg.data, msg.timestamp,
                         msg.is_remote_frame)
        if s is not None:
            samples.append(s)
    return dec, samples, n_wheel_frames


def test_toyota_log_decodes_cleanly() -> None:
    need_rav4()
    dec, samples, n_wheel_frames = toyota_run()
    assert n_wheel_frames == 4974
    assert dec.stats.dropped == {}
    assert dec.stats.invalid_values == {}
    assert dec.stats.samples == len(samples) == n_wheel_frames
    assert dec.stats.frames == 53800
    assert all(s.velocity_mps is not None for s in samples[5:])


def test_toyota_wheel_speeds_match_the_reference() -> None:
    need_rav4()
    _, samples, _ = toyota_run()
    with (RAV4 / "reference_speeds.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    times = [float(r["t"]) for r in rows]
    assert times == sorted(times)
    tol = 0.01 / 3.6 + 0.5e-5  # DBC resolution 0.01 km/h, plus the CSV's 5-decimal rounding
    worst = 0.0
    for s in samples:
        i = bisect.bisect_left(times, s.t_s)
        i = min((j for j in (i - 1, i) if 0 <= j < len(times)),
                key=lambda j: abs(times[j] - s.t_s))
        assert abs(times[i] - s.t_s) < 0.005
        row = rows[i]
        for k, wheel in enumerate(("fl", "fr", "rl", "rr")):
            err = abs(s.wheels_mps[k] - float(row[f"wheel_{wheel}_mps"]))
            worst = max(worst, err)
            assert err <= tol, (s.t_s, wheel, s.wheels_mps[k], row)
    assert samples and worst > 0.0  # the comparison really read the values
    # the speeds are plausible road speeds (8-20 m/s in this minute), i.e. offset applied
    assert min(min(s.wheels_mps) for s in samples) > 7.0
    assert max(max(s.wheels_mps) for s in samples) < 22.0


def test_toyota_speed_checksum_failure_is_dropped() -> None:
    need_rav4()
    path = REPO / "examples" / "toyota_rav4.yaml"
    dec = InputDecoder(build_input_mapping(load_config(path), path))
    frame = next(m for m in can.LogReader(str(RAV4 / "bus0.log.gz"))
                 if m.arbitration_id == 0xB4)
    dec.on_frame(0xB4, False, frame.data, frame.timestamp)
    assert dec.stats.dropped == {} and dec.stats.accepted == 1
    bad = bytearray(frame.data)
    bad[5] ^= 0x01  # one bit of SPEED
    dec.on_frame(0xB4, False, bytes(bad), frame.timestamp + 0.024)
    assert dec.stats.dropped == {"checksum": 1}


def test_toyota_velocity_is_the_latest_speed_frame() -> None:
    # Note: reference_speeds.csv's speed_mps is the mean of its four wheel columns (to 1e-5),
    # not the SPEED signal, which reads up to 1.5 m/s higher; so the velocity is checked against
    # cantools' decode of the newest SPEED frame instead.
    need_rav4()
    _, samples, _ = toyota_run()
    db = cantools.database.load_file(str(RAV4 / "toyota_nodsu_pt_generated.dbc"), strict=False)
    msg = db.get_message_by_name("SPEED")
    speed = [(m.timestamp, msg.decode(m.data)["SPEED"] / 3.6)
             for m in can.LogReader(str(RAV4 / "bus0.log.gz")) if m.arbitration_id == 0xB4]
    times = [t for t, _ in speed]
    checked = 0
    for s in samples:
        i = bisect.bisect_right(times, s.t_s) - 1
        if i < 0:
            continue
        assert s.velocity_mps == pytest.approx(speed[i][1], rel=1e-12, abs=1e-12)
        checked += 1
    assert checked > 4900
