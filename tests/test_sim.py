"""The simulator as a whole: hand-worked physics, determinism, the truth file, the CLI, and a
simulated drive through the real replay path."""

from __future__ import annotations

import json
import math
from pathlib import Path

import can
import cantools
import pytest

from conftest import REPO
from service.cli import main
from service.sim.drive import SimulationConfig, Simulator
from service.sim.scenario import ScenarioError, build_program
from service.sim.sensors import WheelSensorConfig
from service.sim.vehicle import LoadTransfer, VehicleParams, resistance_n, wheel_omega

DB = cantools.database.load_file(str(REPO / "dbc" / "roadfriction.dbc"))


def test_free_rolling_wheel_turns_at_v_over_r() -> None:
    assert wheel_omega(20.0, 0.0, 0.32) == pytest.approx(62.5)
    # braking slip −5 %: the wheel turns 5 % slower than it would roll freely
    assert wheel_omega(20.0, -0.05, 0.32) == pytest.approx(0.95 * 62.5)
    assert wheel_omega(20.0, -1.0, 0.32) == 0.0  # locked


def test_load_transfer_at_a_known_deceleration() -> None:
    p = VehicleParams()
    quasi = LoadTransfer(p, quasi_static=True)
    loads = quasi.step(-5.0, 0.002)
    # ΔN = m·a·h/L = 2000 · 5 · 0.49 / 2.98 = 1644.3 N, half of it on each front wheel
    transfer = 2000.0 * 5.0 * 0.49 / 2.98
    assert loads[0] - p.static_load_n[0] == pytest.approx(transfer / 2, rel=1e-9)
    assert p.static_load_n[2] - loads[2] == pytest.approx(transfer / 2, rel=1e-9)
    assert sum(loads) == pytest.approx(sum(p.static_load_n))
    # The pitch model lags, overshoots a little (damping 0.5), and settles at the same value.
    pitch = LoadTransfer(p)
    history = [pitch.step(-5.0, 0.002)[0] - p.static_load_n[0] for _ in range(3000)]
    assert history[0] < 0.1 * transfer / 2
    assert max(history) > transfer / 2
    assert history[-1] == pytest.approx(transfer / 2, rel=1e-3)


def test_resistance_is_drag_plus_rolling_plus_grade() -> None:
    p = VehicleParams()
    assert resistance_n(p, 20.0) == pytest.approx(0.53 * 400 + 172.0)
    assert resistance_n(p, 20.0, grade=0.05) == pytest.approx(
        0.53 * 400 + 172.0 + 2000 * 9.81 * math.sin(0.05))


def _frames(scenario: str, n: int, seed: int) -> tuple[list[can.Message], Simulator]:
    sim = Simulator(build_program(scenario, n, seed), seed)
    frames: list[can.Message] = []
    sim.run(frames.append)
    return frames, sim


def test_same_seed_same_frames_other_seed_other_frames() -> None:
    a, _ = _frames("thesis", 2, 5)
    b, _ = _frames("thesis", 2, 5)
    c, _ = _frames("thesis", 2, 6)
    assert [(f.timestamp, f.arbitration_id, bytes(f.data)) for f in a] == [
        (f.timestamp, f.arbitration_id, bytes(f.data)) for f in b]
    assert [bytes(f.data) for f in a[:500]] != [bytes(f.data) for f in c[:500]]


def test_frames_decode_at_their_rates_in_time_order() -> None:
    frames, sim = _frames("mixed", 2, 1)
    times = [f.timestamp for f in frames]
    assert times == sorted(times)
    span = times[-1] - times[0]
    counts: dict[str, int] = {}
    for f in frames:
        msg = DB.get_message_by_frame_id(f.arbitration_id)
        msg.decode(f.data)  # every frame decodes with the project DBC
        counts[msg.name] = counts.get(msg.name, 0) + 1
    assert counts["WheelSpeeds"] == pytest.approx(span / 0.010, rel=0.01)
    assert counts["VehicleSpeed"] == pytest.approx(span / 0.020, rel=0.01)
    assert counts["BrakeStatus"] == pytest.approx(span / 0.020, rel=0.01)
    assert span == pytest.approx(sim.sim_time_s, abs=0.05)


def test_braking_slows_the_car_and_the_braked_wheel_slips() -> None:
    cfg = SimulationConfig(wheel_sensor=WheelSensorConfig(tooth_error_rms=0.0),
                           radius_error_rms=0.0)
    sim = Simulator(build_program("thesis", 1, 2), 2, cfg, record_series=True)
    frames: list[can.Message] = []
    (truth,) = sim.run(frames.append)
    wheels = DB.get_message_by_name("WheelSpeeds")
    during = [wheels.decode(f.data) for f in frames
              if f.arbitration_id == wheels.frame_id
              and truth.t_start + 0.6 * (truth.t_end - truth.t_start) < f.timestamp < truth.t_end]
    assert during
    for d in during:  # front-left brakes, the others roll freely at the car's speed
        assert d["WheelSpeedFL"] < d["WheelSpeedRL"]
        assert d["WheelSpeedFR"] == pytest.approx(d["WheelSpeedRL"], abs=0.05)
    assert sim.series is not None
    braking = [a for t, _, a in sim.series if truth.t_start + 1.0 < t < truth.t_end - 0.7]
    assert braking and max(braking) < 0.0
    assert 0.0 < truth.demand_reached <= truth.peak_demand_target + 1e-9


def test_truth_records_follow_the_contract(tmp_path: Path) -> None:
    out, truth_path = tmp_path / "d.log", tmp_path / "t.json"
    assert main(["simulate", "--scenario", "thesis", "--maneuvers", "3", "--seed", "4",
                 "--out", str(out), "--truth", str(truth_path), "--no-progress"]) == 0
    doc = json.loads(truth_path.read_text())
    assert doc["scenario"] == "thesis" and doc["seed"] == 4 and doc["maneuver_count"] == 3
    frames = list(can.LogReader(str(out)))
    first, last = frames[0].timestamp, frames[-1].timestamp
    keys = {"t_start", "t_end", "mu_max", "stiffness", "demand_reached", "locked", "surface"}
    for m in doc["maneuvers"]:
        assert keys <= m.keys()
        assert first < m["t_start"] < m["t_end"] < last
        assert m["surface"] == "dry" and 0.9 <= m["mu_max"] <= 1.1


@pytest.mark.parametrize("argv, code, text", [
    (["--scenario", "snowstorm"], 2, "unknown scenario 'snowstorm'"),
    (["--scenario", "thesis", "--maneuvers", "0"], 2, "--maneuvers must be between"),
    (["--scenario", "thesis", "--maneuvers", "1", "--truth", "/nonexistent/t.json"], 73,
     "cannot create"),
])
def test_bad_simulate_arguments_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            argv: list[str], code: int, text: str) -> None:
    rc = main(["simulate", *argv, "--out", str(tmp_path / "x.log"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == code
    assert text in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_build_program_rejects_the_impossible() -> None:
    with pytest.raises(ScenarioError):
        build_program("thesis", -3, 1)
    assert len(build_program("thesis", None, 1).maneuvers) == 28
    program = build_program("thesis", 28, 1)
    assert [m.surface.surface for m in program.maneuvers] == ["dry"] * 9 + ["soapy"] * 5 + [
        "dry"] * 9 + ["soapy"] * 5


def test_simulated_drive_through_replay_classifies_the_surfaces(tmp_path: Path) -> None:
    out, truth_path, events = tmp_path / "d.log", tmp_path / "t.json", tmp_path / "e.jsonl"
    assert main(["simulate", "--scenario", "thesis", "--maneuvers", "14", "--seed", "2",
                 "--out", str(out), "--truth", str(truth_path), "--no-progress"]) == 0
    assert main(["replay", str(out), "--config", str(REPO / "config.yaml"), "--events",
                 str(events), "--no-progress"]) == 0
    truth = json.loads(truth_path.read_text())["maneuvers"]
    found = [json.loads(line) for line in events.read_text().splitlines()]
    found = [e for e in found if e["kind"] == "vehicle"]
    assert len(found) == len(truth)
    dangerous = wrong = 0
    for t, e in zip(truth, found, strict=True):
        assert t["t_start"] - 0.5 < e["t_start"] < e["t_end"] < t["t_end"] + 0.5
        if t["lubricated"]:
            dangerous += e["friction_class"] == "high"
            assert e["friction_class"] == "reduced"
        else:
            wrong += e["friction_class"] != "high"
        fl = e["per_wheel"]["FL"]
        if e["mu_cut"] == 0.4 and fl["k"] is not None:
            assert fl["k"] == pytest.approx(t["k_true"]["0.4"], rel=0.08)
    assert dangerous == 0 and wrong <= 1
