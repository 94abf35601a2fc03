"""The ground-speed observer and the traction tier live on vcan (``bash tests/vm/run.sh``): a car
with no speed sensor (``examples/production_car.yaml``: wheel speeds, the accelerometer, brake
and powertrain frames) played onto vcan0 while the daemon runs; its published frames must equal
the shared frame path over the very frames the kernel delivered (live = replay). Skipped
wherever vcan0 is not up (the host)."""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from test_vcan_daemon import (
    MAX_GAP_S,
    RF,
    RF_ID,
    DaemonProcess,
    class_sequence,
    maneuver_records,
    open_bus,
    play,
    read_candump_log,
    rf_frames,
)
from vcan_link import VCAN_MARKS, sayer, vcan_available

pytestmark = VCAN_MARKS
REPO = Path(__file__).resolve().parents[1]
CHANNEL = "vcan0"
INPUT_IDS = (0x0B0, 0x0C8, 0x0D0, 0x0E0)
"""WheelSpeeds, VehicleAccel, BrakeStatus, Powertrain: what the configuration maps."""
PLAN = (("dry", 0.75, 0.2), ("soapy", 0.5, 0.2), ("dry", 0.3, 0.25))
"""(road, brake demand, traction µ of the acceleration before it)."""

if vcan_available():
    import can


def _drive() -> list[Any]:
    import numpy as np

    from service.sim.drive import SimulationConfig, Simulator
    from service.sim.program import BrakeManeuver, Program
    from service.sim.scenario import PRODUCTION_STYLE
    from service.sim.surface import SURFACES, sample_surface

    rng = np.random.default_rng(5)
    maneuvers = tuple(
        BrakeManeuver(index=i, surface=sample_surface(SURFACES[s], rng), peak_demand=d,
                      ramp_s=2.5, hold_s=0.4, release_s=0.6, v_start_mps=20.0, cruise_s=4.0,
                      traction_mu=mu)
        for i, (s, d, mu) in enumerate(PLAN)
    )
    program = Program("vcan-observer", maneuvers, "four_wheel", (0.33, 0.33, 0.17, 0.17),
                      False, style=PRODUCTION_STYLE, drive="front", abs_reference_speed=True,
                      motion_sensors=True)
    frames: list[Any] = []
    Simulator(program, 5, SimulationConfig(end_cruise_s=1.0)).run(frames.append)
    return frames


def _config(tmp: Path) -> Path:
    (tmp / "state").mkdir(exist_ok=True)
    text = (REPO / "examples" / "production_car.yaml").read_text()
    text = text.replace("estimator:\n", f"estimator:\n  sampling: {{max_gap_s: {MAX_GAP_S}}}\n", 1)
    text = text.replace("can:\n", f"can:\n  bus: {{interface: socketcan, channel: {CHANNEL}}}\n",
                        1)
    text += (f"files:\n  state_file: {tmp / 'state' / 'calibration.json'}\n"
             f"  tap_cache_dir: {tmp / 'cache'}\n")
    path = tmp / "observer.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def say(request: pytest.FixtureRequest) -> Callable[[str], None]:
    """Print a measured figure on the console, also under ``-q`` and output capture."""
    return sayer(request, "vcan-observer")


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory, say: Callable[[str], None]
         ) -> tuple[Path, list[tuple[float, int, bytes]]]:
    if shutil.which("candump") is None:
        pytest.skip("needs candump (can-utils) to record the bus")
    tmp = tmp_path_factory.mktemp("vcan_observer")
    cfg = _config(tmp)
    frames = _drive()
    capture_path = tmp / "capture.log"
    with capture_path.open("w") as out:
        dump = subprocess.Popen(["candump", "-L", "-r", str(8 << 20), CHANNEL], stdout=out,
                                stderr=subprocess.DEVNULL)
    daemon = DaemonProcess(cfg, tmp, "observer")
    try:
        ready = daemon.wait_ready()
        tx = open_bus(CHANNEL)
        try:
            worst = play(tx, frames)
        finally:
            tx.shutdown()
        time.sleep(1.0)
        rc = daemon.stop()
    finally:
        daemon.kill()
        dump.send_signal(signal.SIGTERM)
        try:
            dump.wait(10)
        except subprocess.TimeoutExpired:
            dump.kill()
    assert rc == 0, daemon.stderr()[-2000:]
    capture = read_candump_log(capture_path)
    say(f"observer: READY {ready:.1f} s, {len(frames)} frames played (worst lateness "
        f"{worst * 1000:.0f} ms), {len(rf_frames(capture))} RoadFriction frames")
    return cfg, capture


def test_live_equals_the_frame_path_over_the_delivered_frames(
    live: tuple[Path, list[tuple[float, int, bytes]]], say: Callable[[str], None]
) -> None:
    from service.io.config_file import load_config
    from service.startup import build_pipeline

    cfg, capture = live
    pipe = build_pipeline(load_config(cfg), cfg, use_state=False)
    proc = pipe.processor
    assert proc.ground_speed is not None and proc.estimator.traction is not None
    # The frame path gets the live daemon's clock ticks too: a tick at each of its published
    # frames' instants, between the inputs as the kernel ordered them. Both then sample the
    # state on one output grid; otherwise the grids start at different instants (the daemon's
    # first tick, the first input) and a record that lives less than a cycle — a traction
    # verdict followed at once by a brake's — is seen by one of them only.
    replayed: list[RF] = []
    for t, i, d in capture:
        if i in INPUT_IDS:
            msg = can.Message(timestamp=t, arbitration_id=i, data=d, is_extended_id=False)
            replayed += [RF.decode(f.timestamp, bytes(f.data)) for f in proc.process(msg)]
        elif i == RF_ID:
            replayed += [RF.decode(f.timestamp, bytes(f.data)) for f in proc.tick(t)]
    live_frames = rf_frames(capture)
    say(f"observer: live maneuvers {maneuver_records(live_frames)}")
    assert maneuver_records(live_frames) == maneuver_records(replayed)
    assert class_sequence(live_frames) == class_sequence(replayed)
    assert len(maneuver_records(live_frames)) >= 2  # the brakes were seen through the observer
    assert proc.ground_speed.observer.updates > 100 and proc.ground_speed.observer.bias_learned
