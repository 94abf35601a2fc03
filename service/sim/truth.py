"""The truth file of a simulated drive (``simulate --truth``): JSON, one record per maneuver.

Top level: ``scenario``, ``seed``, ``maneuver_count``, ``brake_mode``, ``replay_config`` (the
configuration to replay the log with), ``t0`` and ``simulated_s``, and ``maneuvers``: a list
whose records hold at least ``t_start``, ``t_end`` (log timestamps, s), ``mu_max``,
``stiffness`` (initial slope dµ/ds), ``demand_reached`` (|µ| of the front-left wheel while
stable), ``locked`` (ABS engaged: the wheel left its stable range), ``surface`` and
``lubricated``, plus ``k_true`` (the tire curve's own regression slope at µcut 0.3 and 0.4).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from service.sim.drive import ManeuverTruth
from service.sim.maneuver import Program

REPLAY_CONFIGS = {"front_left": "config.yaml", "four_wheel": "examples/four_wheel_braking.yaml"}


def truth_document(program: Program, seed: int, truth: list[ManeuverTruth], t0: float,
                   simulated_s: float) -> dict[str, Any]:
    """The truth file's content."""
    return {
        "scenario": program.name,
        "seed": seed,
        "maneuver_count": len(truth),
        "brake_mode": program.brake_mode,
        "replay_config": REPLAY_CONFIGS[program.brake_mode],
        "t0": t0,
        "simulated_s": round(simulated_s, 3),
        "maneuvers": [m.to_json() for m in truth],
    }


def write_truth(path: Path, document: dict[str, Any]) -> None:
    """Write the truth file (pretty-printed JSON)."""
    path.write_text(json.dumps(document, indent=1, allow_nan=False) + "\n", encoding="utf-8")
