"""A car with no free-rolling wheel end to end: the configuration says where the ground speed
comes from (and refuses one without), the production car's frames through ``replay`` equal the
frame path in process, the traction tier's events and their scoring."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import pytest
from real_rav4 import RAV4

from service.io.can_log import open_log_writer
from service.io.config_file import load_config
from service.scoring import score_traction
from service.sim.drive import Simulator
from service.sim.scenario import build_program
from service.sim.truth import replay_config
from service.startup import build_pipeline

REPO = Path(__file__).resolve().parents[1]
PRODUCTION = REPO / "examples" / "production_car.yaml"


def cli(*args: str | Path, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_a_four_wheel_car_without_a_ground_speed_is_refused(tmp_path: Path) -> None:
    cfg = tmp_path / "no_ground_speed.yaml"
    cfg.write_text(
        "estimator:\n  velocity: {reference_wheels: []}\n  braking:\n"
        "    braked_wheels: [fl, fr, rl, rr]\n"
        "    brake_share: {fl: 0.35, fr: 0.35, rl: 0.15, rr: 0.15}\n"
        "can:\n  velocity: {message: VehicleSpeed, signal: VehicleSpeed, kind: wheel_based}\n")
    proc = cli("check-config", cfg)
    assert proc.returncode == 78, proc.stderr
    assert proc.stdout == ""
    line = proc.stderr.strip()
    assert "braking verdicts need a ground speed" in line
    assert "map `acceleration`" in line and "wheel-based" in line
    assert "Traceback" not in proc.stderr


def test_check_config_says_where_the_ground_speed_comes_from() -> None:
    observer = cli("check-config", PRODUCTION)
    assert observer.returncode == 0, observer.stderr
    assert "# ground speed: the observer, can.acceleration" in observer.stdout
    thesis = cli("check-config", REPO / "config.yaml")
    assert "# ground speed: the free-rolling wheels rl, rr" in thesis.stdout
    data = json.loads(cli("check-config", "--json", PRODUCTION).stdout)
    assert data["ground_speed"].startswith("ground speed: the observer")


@pytest.mark.skipif(not (RAV4 / "toyota_nodsu_pt_generated.dbc").exists(),
                    reason=f"the RAV4 data is not at {RAV4}")
def test_rav4_accelerometer_sign_and_range_are_applied() -> None:
    path = REPO / "examples" / "toyota_rav4.yaml"
    pipe = build_pipeline(load_config(path), path, use_state=False)
    key = pipe.mapping.acceleration_message
    assert key == (0x24, False)
    spec = pipe.mapping.messages[key]
    assert spec.acceleration is not None
    assert spec.acceleration.to_si == -1.0  # ACCEL_X reads deceleration positive
    assert spec.acceleration.layout.minimum == -20.0  # the DBC's [0, 65535] replaced
    assert pipe.processor.ground_speed is not None
    assert not pipe.mapping.velocity_is_ground  # SPEED is the wheels' mean


@pytest.fixture(scope="module")
def production_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Any]]:
    program = build_program("production", 4, 7)
    assert replay_config(program) == "examples/production_car.yaml"
    frames: list[can.Message] = []
    Simulator(program, 7).run(frames.append)
    path = tmp_path_factory.mktemp("production") / "drive.log"
    with open_log_writer(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    return path, frames


def test_replay_equals_the_frame_path_in_process(production_log: tuple[Path, list[Any]],
                                                 tmp_path: Path) -> None:
    path, _ = production_log
    out, events, series = tmp_path / "out.log", tmp_path / "ev.jsonl", tmp_path / "s.csv"
    proc = cli("replay", path, "--config", PRODUCTION, "--output-log", out, "--events", events,
               "--series", series, "--no-progress")
    assert proc.returncode == 0, proc.stderr
    pipe = build_pipeline(load_config(PRODUCTION), PRODUCTION, use_state=False)
    published = []
    for msg in can.LogReader(str(path)):  # the very frames replay read (µs timestamps)
        published += [(round(f.timestamp, 6), bytes(f.data).hex())
                      for f in pipe.processor.process(msg)]
    replayed = [(round(m.timestamp, 6), bytes(m.data).hex())
                for m in can.LogReader(str(out)) if m.arbitration_id == 0x3E0]
    assert replayed == published and len(published) > 100
    vehicle = [json.loads(line) for line in events.read_text().splitlines()]
    vehicle = [e for e in vehicle if e["kind"] == "vehicle" and e["phase"] == "braking"]
    assert len(vehicle) == 4
    header = series.read_text().splitlines()[0].split(",")
    assert "v_sigma_mps" in header and "wheel_fl_mps" in header
    sigmas = [row.split(",")[header.index("v_sigma_mps")]
              for row in series.read_text().splitlines()[1:]]
    assert all(s != "" for s in sigmas[-100:])  # the observer's uncertainty is reported


def test_score_traction_counts_blocks_and_false_alarms() -> None:
    acc = [{"t_start": float(i * 10), "t_end": float(i * 10 + 3), "lubricated": lub,
            "mu_max": 0.3 if lub else 1.0, "demand_reached": 0.2}
           for i, lub in enumerate([False, False, True, True, True, False, True, True])]

    def ev(i: int, cls: str) -> dict[str, Any]:
        return {"kind": "vehicle", "phase": "traction", "t_start": i * 10 + 0.5,
                "t_end": i * 10 + 2.5, "friction_class": cls}

    events = [ev(1, "reduced"), ev(3, "reduced"), ev(4, "reduced"), ev(6, "not_available"),
              {"kind": "vehicle", "phase": "braking", "t_start": 70.5, "t_end": 72.0,
               "friction_class": "reduced"}]
    s = score_traction(acc, events)
    assert s.accelerations == 8 and s.verdicts == 3
    assert (s.dry_reduced, s.dry_total) == (1, 3)
    assert s.to_first == [2, None]  # second of the first block; none in the last
    assert s.dangerous == 0


def test_traction_program_gives_traction_events_with_physical_slopes() -> None:
    program = build_program("traction", 12, 3)
    frames: list[can.Message] = []
    sim = Simulator(program, 3)
    sim.run(frames.append)
    assert len(sim.accelerations) >= 8
    assert all(a.demand_reached > 0.1 for a in sim.accelerations)
    pipe = build_pipeline(load_config(PRODUCTION), PRODUCTION, use_state=False)
    records: list[Any] = []
    pipe.processor.estimator.on_vehicle.add(records.append)
    for msg in frames:
        pipe.processor.process(msg)
    traction = [r.estimate for r in records if r.estimate.phase == "traction"]
    assert len(traction) >= 8
    ks = [e.k for e in traction if e.k is not None]
    assert ks and all(5.0 < k < 200.0 for k in ks)
    assert all(e.demand < 0.5 for e in traction)
