"""A simulated fleet: N cars driving routes over one road network with slippery patches.

Each car has its own mass (±20 %), tyres (stiffness ±8 %), driver (how hard and how fast it
brakes) and route (:class:`service.sim.road_network.Route`); each brake's road is the surface
of the segment it begins on, and the car's bus carries ``GnssPosition`` at 10 Hz besides the
thesis car's frames (front-left braking, free-rolling rear wheels). :func:`simulate_fleet`
writes, into one directory:

- ``<car>.log``: the car's CAN log (candump -L), ``<car>.yaml``: its configuration (the
  thesis car's defaults with its mass and loads, and the ``can.position`` role),
  ``<car>.truth.json``: the truth of each of its brakes (with ``segment``, ``lat_deg``,
  ``lon_deg``);
- ``fleet.csv``: the manifest (``roadfriction replay --manifest``);
- ``network.json``: the truth per road segment (surface, lubricated, end points).

Every car's logs start at its own time (cars drive one after another in simulated time, an
hour apart), so that event ids and positions never collide between cars.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from service.sim.drive import SimulationConfig, Simulator
from service.sim.program import BrakeManeuver, DrivingStyle, Program
from service.sim.road_network import RoadNetwork
from service.sim.surface import SURFACES, sample_surface
from service.sim.truth import truth_document, truth_text
from service.sim.vehicle import VehicleParams

FRONT_LEFT_SHARE = (1.0, 0.0, 0.0, 0.0)
CAR_SPACING_S = 3600.0
"""Simulated start of car i: t0 + i hours."""
POSITION_ROLE = {"message": "GnssPosition", "latitude": "GnssLatitude",
                 "longitude": "GnssLongitude", "fix": "GnssFixQuality"}


@dataclass(frozen=True)
class FleetCar:
    """One car of the fleet."""

    name: str
    mass_factor: float
    tyre_factor: float
    demand: tuple[float, float]
    """The driver's brakes: peak |µ| drawn uniformly from this range."""
    speed_mps: tuple[float, float]
    seed: int


def fleet_cars(n: int, rng: np.random.Generator) -> list[FleetCar]:
    """``n`` cars of different masses, tyres and drivers."""
    cars = []
    for i in range(n):
        hard = float(rng.uniform(0.55, 0.8))
        cars.append(FleetCar(
            name=f"car{i + 1:03d}", mass_factor=float(rng.uniform(0.8, 1.2)),
            tyre_factor=float(rng.uniform(0.92, 1.08)),
            demand=(float(rng.uniform(0.35, 0.45)), hard),
            speed_mps=(float(rng.uniform(12.0, 16.0)), float(rng.uniform(18.0, 24.0))),
            seed=int(rng.integers(0, 2**31 - 1))))
    return cars


def car_vehicle(car: FleetCar) -> VehicleParams:
    """The simulated car: the thesis car with its mass, loads and rolling resistance scaled."""
    base = VehicleParams()
    f = car.mass_factor
    return replace(base, mass_kg=base.mass_kg * f,
                   static_load_n=tuple(n * f for n in base.static_load_n),  # type: ignore[arg-type]
                   rolling_resistance_n=base.rolling_resistance_n * f)


def car_program(car: FleetCar, brakes: int, rng: np.random.Generator) -> Program:
    """The car's brakes (their roads are drawn from its route as it drives)."""
    maneuvers = []
    for i in range(brakes):
        maneuvers.append(BrakeManeuver(
            index=i, surface=sample_surface(SURFACES["dry"], rng),
            peak_demand=float(rng.uniform(*car.demand)),
            ramp_s=float(rng.uniform(2.5, 4.0)), hold_s=float(rng.uniform(0.3, 0.8)),
            release_s=0.6, v_start_mps=float(rng.uniform(*car.speed_mps)),
            cruise_s=float(rng.uniform(2.0, 6.0))))
    f = car.tyre_factor
    return Program("fleet", tuple(maneuvers), "front_left", FRONT_LEFT_SHARE, False,
                   style=DrivingStyle(), wheel_stiffness=(f, f, f, f))


def car_config(car: FleetCar) -> dict[str, Any]:
    """The car's configuration: the thesis car's defaults with its mass, loads and rolling
    resistance, the project DBC's brake frame, and the position role."""
    sim = car_vehicle(car)
    return {
        "schema_version": 1,
        "estimator": {"vehicle": {
            "mass_kg": round(sim.mass_kg, 3),
            "rolling_resistance_n": round(sim.rolling_resistance_n, 3),
            "pitch_inertia_kgm2": round(2549.0 * car.mass_factor, 3),
            "static_load_n": {w: round(n, 3) for w, n in zip(("fl", "fr", "rl", "rr"),
                                                             sim.static_load_n, strict=True)},
        }},
        "can": {
            "brake": {"message": "BrakeStatus", "switch": "BrakeSwitch",
                      "pressure": "BrakePressure", "abs_active": "AbsActive"},
            "position": dict(POSITION_ROLE),
            "messages": {"BrakeStatus": {
                "counter": {"signal": "BrakeStatusCounter", "modulus": 15},
                "checksum": {"signal": "BrakeStatusCrc", "algorithm": "e2e_crc8_j1850"}}},
        },
    }


@dataclass
class FleetSummary:
    """What :func:`simulate_fleet` wrote."""

    cars: list[FleetCar]
    network: RoadNetwork
    manifest: Path
    brakes: int
    frames: int
    simulated_s: float


def _simulate_car(out: Path, network: RoadNetwork, car: FleetCar, index: int,
                  brakes: int) -> tuple[int, float]:
    """One car of the fleet into ``out``: (frames written, simulated s). Deterministic by the
    car's own seed, whichever process runs it."""
    from service.io.can_log import open_log_writer

    car_rng = np.random.default_rng(car.seed)
    program = car_program(car, brakes, car_rng)
    # Long enough for the brakes: about 300 m each (accelerate, cruise, brake).
    route = network.route(car_rng, 400.0 * brakes + 2000.0)
    config = SimulationConfig(vehicle=car_vehicle(car))
    config = replace(config, t0=config.t0 + index * CAR_SPACING_S)
    sim = Simulator(program, car.seed, config, route=route)
    writer = open_log_writer(out / f"{car.name}.log")
    received = [0]

    def on_frame(msg: Any) -> None:
        received[0] += 1
        writer.on_message_received(msg)

    try:
        truth = sim.run(on_frame)
    finally:
        writer.stop()
    (out / f"{car.name}.yaml").write_text(
        "# A simulated fleet car (roadfriction simulate --scenario fleet).\n"
        + yaml.safe_dump(car_config(car), sort_keys=False), encoding="utf-8")
    doc = truth_document(program, car.seed, truth, config.t0, sim.sim_time_s)
    doc["vehicle"] = car.name
    doc["replay_config"] = f"{car.name}.yaml"
    (out / f"{car.name}.truth.json").write_text(truth_text(doc), encoding="utf-8")
    return received[0], sim.sim_time_s


def simulate_fleet(out: Path, vehicles: int, brakes: int, seed: int,
                   on_car: Callable[[int, int], None] | None = None,
                   jobs: int = 1) -> FleetSummary:
    """Simulate the fleet into the directory ``out`` (module docstring); ``jobs`` cars at a
    time in worker processes (the files are the same for any ``jobs``)."""
    rng = np.random.default_rng([seed, 0xF1EE7])
    network = RoadNetwork.generate(rng)
    cars = fleet_cars(vehicles, rng)
    out.mkdir(parents=True, exist_ok=True)
    frames = 0
    simulated = 0.0
    done = 0
    if jobs <= 1:
        for i, car in enumerate(cars):
            n, secs = _simulate_car(out, network, car, i, brakes)
            frames += n
            simulated += secs
            done += 1
            if on_car is not None:
                on_car(done, len(cars))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(_simulate_car, out, network, car, i, brakes)
                       for i, car in enumerate(cars)]
            for fut in as_completed(futures):
                n, secs = fut.result()
                frames += n
                simulated += secs
                done += 1
                if on_car is not None:
                    on_car(done, len(cars))
    rows = ["vehicle,log,config"] + [f"{c.name},{c.name}.log,{c.name}.yaml" for c in cars]
    manifest = out / "fleet.csv"
    manifest.write_text("\n".join(rows) + "\n", encoding="utf-8")
    (out / "network.json").write_text(json.dumps(network.to_json(), indent=1) + "\n",
                                      encoding="utf-8")
    return FleetSummary(cars, network, manifest, brakes * len(cars), frames, simulated)
