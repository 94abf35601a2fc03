"""Configuration: defaults, validation, and located one-line errors with exit 78."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from service.config import Config
from service.errors import ConfigError
from service.io.config_file import load_config, parse_config


def check_config(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service", "check-config", str(path)],
        capture_output=True, text=True, cwd=REPO, timeout=60,
    )


def test_shipped_config_is_exactly_the_defaults() -> None:
    shipped = load_config(REPO / "config.yaml")
    # Only the optional brake mapping of the project DBC differs from the defaults.
    assert shipped.model_copy(update={"can": Config().can}) == Config()
    assert shipped.can.brake is not None and shipped.can.brake.message == "BrakeStatus"
    assert shipped.can.model_copy(update={"brake": None, "messages": {}}) == Config().can


def test_empty_file_gives_defaults() -> None:
    assert parse_config("") == Config()


def test_typo_and_out_of_range_are_both_reported_with_field_and_line(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(
        "estimator:\n"
        "  vehicle:\n"
        "    mass_kg: -5\n"
        "  differentiator:\n"
        "    lenght: 40\n"
    )
    cfg.chmod(0o644)  # under umask 000 a world-writable file would add a warning line
    proc = check_config(cfg)
    assert proc.returncode == 78
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 2, proc.stderr
    assert f"{cfg}:3: estimator.vehicle.mass_kg:" in lines[0] and "-5" in lines[0]
    assert f"{cfg}:5: estimator.differentiator.lenght: unknown key" in lines[1]
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("estimator: [1, 2\n", ":2: invalid YAML: expected ','"),
        ("- a\n- b\n", ":1: the top level must be a mapping"),
        ("schema_version: 2\n", "schema_version: Input should be 1"),
        ("estimator:\n  sampling:\n    period_s: fast\n", ":3: estimator.sampling.period_s:"),
        ("estimator:\n  maneuver:\n    mu_cut: .nan\n", "estimator.maneuver.mu_cut:"),
        (
            "estimator:\n  braking:\n    braked_wheels: [fl, rl]\n    brake_share: {fl: 1.0}\n",
            "estimator.braking: Value error, brake_share must have exactly one entry",
        ),
        (
            "estimator:\n  braking:\n    braked_wheels: [rl]\n    brake_share: {rl: 1.0}\n",
            "cannot be both braked and velocity reference wheels",
        ),
        ("estimator:\n  braking:\n    braked_wheels: [xx]\n", "estimator.braking.braked_wheels.0:"),
        ("estimator:\n  differentiator:\n    length: 5\n    delay_samples: 5\n", "delay_samples"),
        ("estimator:\n  classifier:\n    low_ratio: 0.95\n", "low_ratio must be below"),
    ],
)
def test_each_bad_value_names_its_field(text: str, expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(text, "c.yaml")
    assert any(expected in p for p in info.value.problems), info.value.problems
    assert all(p.startswith("c.yaml") for p in info.value.problems)


def test_unreadable_and_missing_files_are_one_line(tmp_path: Path) -> None:
    for path, expected in [
        (tmp_path / "absent.yaml", "no such file"),
        (tmp_path, "is a directory, not a regular file"),
    ]:
        proc = check_config(path)
        assert proc.returncode == 78
        assert proc.stderr.count("\n") == 1 and expected in proc.stderr
        assert "Traceback" not in proc.stderr
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    proc = check_config(binary)
    assert proc.returncode == 78 and "not UTF-8" in proc.stderr


def test_valid_file_prints_resolved_config(tmp_path: Path) -> None:
    cfg = tmp_path / "ok.yaml"
    cfg.write_text("estimator:\n  vehicle:\n    mass_kg: 1500\n")
    proc = check_config(cfg)
    assert proc.returncode == 0, proc.stderr
    assert "mass_kg: 1500.0" in proc.stdout
    assert "k_star_factory: 30.0" in proc.stdout  # defaults filled in


def test_recursive_alias_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as info:
        parse_config("a: &x [*x]\n", "c.yaml")
    assert "recursive alias" in info.value.problems[0]


def test_unknown_keys_suggest_the_closest_known_key(tmp_path: Path) -> None:
    """As the DBC names do: a typo names the key it probably is, at every level (a section,
    an optional section, a per-message entry), and a key like no other says so."""
    cfg = tmp_path / "typos.yaml"
    cfg.write_text(
        "estimatr: {}\n"
        "estimator:\n  vehicle: {mas_kg: 1500}\n  sampling: {periodd_s: 0.01}\n"
        "can:\n  velocity: {message: VehicleSpeed, signal: VehicleSpeed, qualifer: {}}\n"
        "  messages:\n    WheelSpeeds: {counter: {signal: C, modulos: 15}}\n"
        "  zzzz: 1\n")
    proc = check_config(cfg)
    assert proc.returncode == 78
    err = proc.stderr
    for line in (":1: estimatr: unknown key (did you mean estimator?)",
                 ":3: estimator.vehicle.mas_kg: unknown key (did you mean mass_kg?)",
                 ":4: estimator.sampling.periodd_s: unknown key (did you mean period_s?)",
                 ":6: can.velocity.qualifer: unknown key (did you mean qualifier?)",
                 ":8: can.messages.WheelSpeeds.counter.modulos: unknown key (did you mean "
                 "modulus?)",
                 ":9: can.zzzz: unknown key (check its spelling)"):
        assert f"{cfg}{line}" in err, (line, err)
