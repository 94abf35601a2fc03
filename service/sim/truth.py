"""The truth file of a simulated drive (``simulate --truth``): JSON, one record per maneuver.

Top level: ``scenario``, ``seed``, ``maneuver_count``, ``brake_mode``, ``replay_config`` (the
configuration to replay the log with), ``t0`` and ``simulated_s``, and ``maneuvers``: a list
whose records hold at least ``t_start``, ``t_end`` (log timestamps, s), ``mu_max``,
``stiffness`` (initial slope dµ/ds), ``demand_reached`` (|µ| of the front-left wheel while
stable), ``locked`` (ABS engaged: the wheel left its stable range), ``surface`` and
``lubricated``, plus ``k_true`` (the tire curve's own regression slope at µcut 0.3 and 0.4).
``accelerations`` lists every acceleration back to speed (``t_start``, ``t_end``, ``surface``,
``lubricated``, ``mu_max``, ``demand_reached``: the driven wheels' largest µ).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from service.sim.drive import AccelerationTruth, ManeuverTruth
from service.sim.program import Program

REPLAY_CONFIGS = {"front_left": "config.yaml", "four_wheel": "examples/four_wheel_braking.yaml"}
"""The configuration to replay a program with, by brake mode (a car with a speed sensor)."""
PRODUCTION_CONFIG = "examples/production_car.yaml"
"""The configuration of a car without an independent speed sensor (the observer's)."""


def replay_config(program: Program) -> str:
    """The configuration (relative to the repository) that replays ``program``'s log."""
    if program.motion_sensors and not program.ground_speed_sensor:
        return PRODUCTION_CONFIG
    return REPLAY_CONFIGS[program.brake_mode]


def truth_document(program: Program, seed: int, truth: list[ManeuverTruth], t0: float,
                   simulated_s: float,
                   accelerations: list[AccelerationTruth] | None = None) -> dict[str, Any]:
    """The truth file's content."""
    return {
        "scenario": program.name,
        "seed": seed,
        "maneuver_count": len(truth),
        "brake_mode": program.brake_mode,
        "replay_config": replay_config(program),
        "t0": t0,
        "simulated_s": round(simulated_s, 3),
        "maneuvers": [m.to_json() for m in truth],
        "accelerations": [a.to_json() for a in accelerations or []],
    }


def truth_text(document: dict[str, Any]) -> str:
    """The truth file's text (pretty-printed JSON)."""
    return json.dumps(document, indent=1, allow_nan=False) + "\n"


def write_truth(path: Path, document: dict[str, Any]) -> None:
    """Write the truth file."""
    path.write_text(truth_text(document), encoding="utf-8")
