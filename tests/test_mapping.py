"""The role mapping (``service.can.mapping``): located errors for a config that does not fit
the DBC, speed units and their factors, and the kernel filters it derives.

Every expected value comes from an independent reference."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest
from real_rav4 import need_rav4

from service.can.mapping import build_input_mapping
from service.errors import ConfigError
from service.io.config_file import load_config, parse_config

REPO = Path(__file__).resolve().parents[1]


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
    assert mapping.can_filters() == [
        {"can_id": 0x24, "can_mask": 0x7FF, "extended": False},  # KINEMATICS (accelerometer)
        {"can_id": 0xAA, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0xB4, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x2C1, "can_mask": 0x7FF, "extended": False},  # GAS_PEDAL
    ]
    assert not mapping.database.strict and mapping.database.warning


def test_can_filters_extended_id(tmp_path: Path) -> None:
    path = units_config(tmp_path, {
        "fl": ("SpeedsExt", "SExt", None), "fr": ("SpeedsA", "SMps", None),
        "rl": ("SpeedsA", "SMph", None), "rr": ("SpeedsA", "SRads", None)})
    filters = build_input_mapping(load_config(path), path).can_filters()
    assert {"can_id": 0x18FF0001, "can_mask": 0x1FFFFFFF, "extended": True} in filters
    assert {"can_id": 256, "can_mask": 0x7FF, "extended": False} in filters


