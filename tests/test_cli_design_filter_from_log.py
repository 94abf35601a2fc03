"""``design-filter --from-log``: σ² and Δ2 measured from simulated drives and the RAV4 minute."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from real_rav4 import RAV4

from conftest import REPO


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service", *args], capture_output=True,
                          text=True, cwd=REPO, timeout=300)


def simulate(out: Path, *args: str) -> Path:
    proc = cli("simulate", *args, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def thesis_drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return simulate(tmp_path_factory.mktemp("sim") / "drive.log", "--scenario", "thesis",
                    "--maneuvers", "4")


def measure(*args: str) -> dict[str, Any]:
    proc = cli("design-filter", "--json", *args)
    assert proc.returncode == 0, proc.stderr
    out: dict[str, Any] = json.loads(proc.stdout)
    return out


def test_thesis_drive_reads_the_wheel_sensors_noise(thesis_drive: Path) -> None:
    """The simulator's rear wheels (50-tooth tone wheels, 0.2 % spacing error, 10 ms period
    measurement) give σ ≈ 0.014 m/s on their mean: σ² ≈ 2e-4 (m/s)², 200 times below the
    thesis's 0.04; Δ2 of a brake crescendo a few 1e-4 m/s."""
    out = measure("--from-log", str(thesis_drive), "--config", "config.yaml")
    m = out["measurement"]
    assert 1e-4 < m["noise_variance_m2ps2"] < 4e-4
    assert m["grid_factor"] == pytest.approx(1.0, abs=0.02)  # wheel frames every 10 ms
    assert 2e-4 < m["second_difference_bound_mps"] < 1.5e-3
    assert m["steady_s"] >= 20 and m["brake_signal"].startswith("BrakeStatus")
    assert out["length"] == 40 and out["delay"] == 1  # config's estimator.differentiator
    assert out["sigma2"] == m["noise_variance_m2ps2"]
    assert out["d2"] == m["second_difference_bound_mps"]
    assert len(out["taps"]) == 40
    assert m["config_design"]["worst_case_mse_measured"] > out["worst_case_mse"]


def test_text_output_and_the_yaml_to_paste(thesis_drive: Path, tmp_path: Path) -> None:
    png = tmp_path / "taps.png"
    proc = cli("design-filter", "--from-log", str(thesis_drive), "--config", "config.yaml",
               "--length", "30", "--delay", "2", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    for words in ("steady driving:", "second differences", "quantisation: resolution",
                  "sensitivity", "config's design (m=40", "m=30 delay=2", "taps (w[0]"):
        assert words in text
    lines = text.splitlines()
    at = lines.index("paste into estimator.differentiator:")
    pasted = yaml.safe_load("\n".join(lines[at + 1 : at + 3]))
    assert set(pasted) == {"second_difference_bound_mps", "noise_variance_m2ps2"}
    assert all(isinstance(v, float) and v > 0 for v in pasted.values())
    assert png.stat().st_size > 0


def test_mixed_program_reads_the_ground_speed_sensor(tmp_path: Path) -> None:
    """VehicleSpeed: 0.03 m/s RMS white noise every 20 ms; on the 10 ms grid each value is
    used about twice, so σ² ≈ 2·9e-4."""
    log = simulate(tmp_path / "m.log", "--scenario", "mixed", "--maneuvers", "3", "--seed", "5")
    m = measure("--from-log", str(log), "--config", "examples/four_wheel_braking.yaml")[
        "measurement"]
    assert m["source_noise_variance_m2ps2"] == pytest.approx(9e-4, rel=0.15)
    assert m["grid_factor"] == pytest.approx(2.0, rel=0.2)
    assert m["velocity"] == "VehicleSpeed.VehicleSpeed"


def test_too_little_driving_is_bad_input_data(thesis_drive: Path, tmp_path: Path) -> None:
    short = tmp_path / "short.log"
    lines = thesis_drive.read_text().splitlines()
    short.write_text("\n".join(lines[:400]) + "\n")  # under 3 s of frames
    proc = cli("design-filter", "--from-log", str(short), "--config", "config.yaml")
    assert proc.returncode == 65
    assert "steady driving" in proc.stderr and "at least 5 s" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.splitlines()) == 1


@pytest.mark.parametrize("args", [
    ["--from-log", "x.log", "--d2", "0.001"],
    ["--from-log", "x.log", "--d2-quantile", "1.5"],
    ["--d2", "0.001", "--sigma2", "0.01"],  # manual mode without --length
    ["-m", "20", "--d2", "0.001", "--sigma2", "0.01", "--config", "config.yaml"],
])
def test_usage_errors(args: list[str]) -> None:
    proc = cli("design-filter", *args)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr


def test_missing_log_and_bad_config(tmp_path: Path) -> None:
    proc = cli("design-filter", "--from-log", str(tmp_path / "none.log"))
    assert proc.returncode == 65 and "no such file" in proc.stderr
    proc = cli("design-filter", "--from-log", "x.log", "--config", str(tmp_path / "no.yaml"))
    assert proc.returncode == 78


@pytest.mark.skipif(not (RAV4 / "bus0.log.gz").exists(), reason="comma2k19 RAV4 data absent")
def test_rav4_minute() -> None:
    out = measure("--from-log", str(RAV4 / "bus0.log.gz"), "--config",
                  "examples/toyota_rav4.yaml")
    m = out["measurement"]
    assert m["velocity"] == "SPEED.SPEED" and m["brake_signal"] is None
    assert m["steady_s"] >= 50
    assert 1e-4 < m["source_noise_variance_m2ps2"] < 1e-3
    assert m["grid_factor"] == pytest.approx(2.0, rel=0.1)  # SPEED every 24 ms, grid 12 ms
    assert 1e-4 < m["second_difference_bound_mps"] < 1e-2
    assert out["length"] == 40
    with gzip.open(RAV4 / "bus0.log.gz", "rt") as fh:
        assert fh.readline()  # the data really was read from the shared folder
