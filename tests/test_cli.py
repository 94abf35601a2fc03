"""The command line as a user runs it: real subprocesses, exit codes, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from conftest import REPO


def cli(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service", *args],
        capture_output=True, text=True, cwd=cwd, timeout=120,
    )


def test_design_filter_json_has_exact_taps() -> None:
    proc = cli("design-filter", "--length", "20", "--d2", "0.2", "--sigma2", "0.08", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    taps = np.array(out["taps"])
    assert len(taps) == 20 and abs(taps.sum()) < 1e-9
    assert abs(taps @ np.arange(20) + 1) < 1e-9  # exact on ramps
    assert out["worst_case_mse"] > 0


def test_design_filter_text_and_plot(tmp_path: Path) -> None:
    png = tmp_path / "ofd.png"
    proc = cli("design-filter", "-m", "40", "--d2", "0.001", "--sigma2", "0.33", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    assert "worst-case MSE J(w)" in proc.stdout and "solve time" in proc.stdout
    assert "w[ 39]" in proc.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_design_filter_bad_arguments_are_usage_errors() -> None:
    for args in (["-m", "2"], ["-m", "10", "--delay", "10"], ["-m", "10", "--sigma2", "0"]):
        full = ["design-filter", "--d2", "0.1", "--sigma2", "0.1", *args]
        proc = cli(*full)
        assert proc.returncode == 2, (args, proc.stderr)
        assert "Traceback" not in proc.stderr and proc.stderr.startswith("roadfriction")


def test_estimate_example_drive(tmp_path: Path) -> None:
    state = tmp_path / "cal.json"
    proc = cli("estimate", "examples/two_surfaces.csv", "--state", str(state), "--save-state",
               "--json")
    assert proc.returncode == 0, proc.stderr
    events = [json.loads(line) for line in proc.stdout.splitlines()]
    maneuvers = [e for e in events if e["event"] == "maneuver"]
    # The example: three dry brakes (k≈30) then two slippery ones (k≈20).
    assert [m["class"] for m in maneuvers] == ["HIGH"] * 3 + ["REDUCED"] * 2
    assert events[-1]["event"] == "verdict" and events[-1]["class"] == "REDUCED"
    assert state.is_file()
    # A second run starts from the saved, adapted k*.
    again = cli("estimate", "examples/two_surfaces.csv", "--state", str(state), "--json")
    first = json.loads(again.stdout.splitlines()[0])
    assert first["k_star"] != 30.0


def test_estimate_reports_bad_lines_and_rejects_non_csv(tmp_path: Path) -> None:
    src = (REPO / "examples" / "two_surfaces.csv").read_text().splitlines()
    bad = tmp_path / "bad.csv"
    lines = [*src[:500], "1.0,abc,1,1,1", "2.0,1,1", *src[500:]]
    bad.write_text("\n".join(lines) + "\n")
    proc = cli("estimate", str(bad), "--factory")
    assert proc.returncode == 0, proc.stderr
    assert f"{bad}:501: skipped: not a number" in proc.stderr
    assert f"{bad}:502: skipped: expected 5 fields, got 3" in proc.stderr
    garbage = tmp_path / "garbage.csv"
    garbage.write_bytes(bytes(range(256)) * 4)
    proc = cli("estimate", str(garbage), "--factory")
    assert proc.returncode == 65 and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1


def test_version_and_module_entry_point() -> None:
    proc = cli("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("roadfriction ")


def test_design_filter_save_to_bad_places_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": 1, "designs": {"x": {}}}')
    for target in (bad, tmp_path / "nodir" / "x.json"):
        proc = cli("design-filter", "-m", "10", "--d2", "0.001", "--sigma2", "0.01", "--json",
                   "--save", str(target))
        assert proc.returncode == 73, proc.stderr  # an output it cannot write (it was 65)
        assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


def test_estimate_without_any_velocity_source_says_so(tmp_path: Path) -> None:
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("estimator:\n  velocity:\n    reference_wheels: []\n")
    proc = cli("estimate", "examples/two_surfaces.csv", "--config", str(cfg), "--factory")
    assert proc.returncode == 65 and "no velocity_mps column" in proc.stderr


def test_factory_run_can_still_save_state(tmp_path: Path) -> None:
    state = tmp_path / "s.json"
    proc = cli("estimate", "examples/two_surfaces.csv", "--factory", "--save-state",
               "--state", str(state))
    assert proc.returncode == 0 and state.is_file()
