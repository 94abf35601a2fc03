"""The simulator loop: a :class:`~service.sim.program.Program` driven by the car, measured by
its sensors, and put on the bus as CAN frames, with the truth of every maneuver.

Fixed-step integration (default 2 ms). The wheels are quasi-static: each braked wheel runs at
the slip its tire curve needs for the force demanded of it (the brush model's inverse), so the
friction demand is what the brake asks for. When the demand reaches the tire's peak an ABS-like
controller takes over and cycles the slip around the peak: the wheel leaves its stable range,
which the estimator must recognise. Nothing here is seen by the estimator except the frames.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import can
import numpy as np

from service.sim.frames import FrameBuilder
from service.sim.motion_sensors import (
    Accelerometer,
    AccelerometerConfig,
    GnssConfig,
    GnssReceiver,
    GradeProfile,
)
from service.sim.program import BrakeManeuver, Program
from service.sim.road_network import M_PER_DEG_LAT, Route
from service.sim.sensors import (
    FaultConfig,
    FaultInjector,
    GroundSpeedSensor,
    GroundSpeedSensorConfig,
    JitterConfig,
    ReceiveJitter,
    ToothedWheelSensor,
    WheelSensorConfig,
)
from service.sim.surface import SURFACES, SurfaceSample, TireModel, make_tire, sample_surface
from service.sim.tire import TireCurve, regression_slope
from service.sim.vehicle import G, LoadTransfer, VehicleParams, resistance_n

WHEEL_NAMES = ("fl", "fr", "rl", "rr")
DRIVEN = {"front": (0, 1), "rear": (2, 3), "all": (0, 1, 2, 3)}
PEDAL_FULL_MU = 0.35
POSITION_PERIOD_S = 0.1
"""``GnssPosition`` every 100 ms (a 10 Hz receiver)."""
POSITION_NOISE_M = 1.5
"""The receiver's position noise, m per axis (RMS): a consumer GNSS in the open."""
ROUTE_LOOKAHEAD_M = 150.0
"""Where along its route the car is taken to brake when its road is drawn (metres on)."""
"""Traction force (as a fraction of the car's weight) the pedal's full travel asks for."""
T0_DEFAULT = 1767225600.0  # 2026-01-01 00:00:00 UTC: log timestamps look like a real capture


@dataclass(frozen=True)
class SimulationConfig:
    """Everything about the simulation that is not the driving program."""

    step_s: float = 0.002
    t0: float = T0_DEFAULT
    tire_model: Literal["brush", "magic_formula"] = "brush"
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    wheel_sensor: WheelSensorConfig = field(default_factory=WheelSensorConfig)
    ground_sensor: GroundSpeedSensorConfig = field(default_factory=GroundSpeedSensorConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    jitter: JitterConfig = field(default_factory=JitterConfig)
    radius_error_rms: float = 0.001  # true rolling radius vs the ECU's nominal one (slip offset δ)
    abs_threshold: float = 0.97      # ABS engages at this fraction of the tire's peak µ
    abs_frequency_hz: float = 8.0
    wheel_period_s: float = 0.010
    slow_period_s: float = 0.020     # VehicleSpeed, BrakeStatus and Powertrain
    end_cruise_s: float = 2.0
    accelerometer: AccelerometerConfig = field(default_factory=AccelerometerConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    grade: GradeProfile = field(default_factory=GradeProfile)


@dataclass
class ManeuverTruth:
    """What really happened in one maneuver (the truth file's record)."""

    index: int
    surface: str
    lubricated: bool
    mu_max: float
    stiffness: float
    k_true: dict[str, float]
    t_start: float
    t_end: float = 0.0
    demand_reached: float = 0.0
    locked: bool = False
    peak_demand_target: float = 0.0
    braked_wheels: list[str] = field(default_factory=list)
    tyre_set: int = 0
    segment: int | None = None
    """The road segment the brake began on (fleet drives over a road network)."""
    position: tuple[float, float] | None = None
    """(latitude, longitude) of the brake's middle, degrees (fleet drives)."""

    def to_json(self) -> dict[str, Any]:
        """The JSON object of the truth file."""
        extra: dict[str, Any] = {}
        if self.segment is not None:
            extra["segment"] = self.segment
        if self.position is not None:
            extra["lat_deg"] = round(self.position[0], 7)
            extra["lon_deg"] = round(self.position[1], 7)
        return {**extra,
            "index": self.index,
            "t_start": round(self.t_start, 6),
            "t_end": round(self.t_end, 6),
            "surface": self.surface,
            "lubricated": self.lubricated,
            "mu_max": round(self.mu_max, 6),
            "stiffness": round(self.stiffness, 6),
            "k_true": {k: round(v, 4) for k, v in self.k_true.items()},
            "demand_reached": round(self.demand_reached, 6),
            "demand_target": round(self.peak_demand_target, 6),
            "locked": self.locked,
            "braked_wheels": [w.upper() for w in self.braked_wheels],
            "tyre_set": self.tyre_set,
        }


@dataclass
class AccelerationTruth:
    """One acceleration back to speed (the truth file's ``accelerations`` record)."""

    index: int
    surface: str
    lubricated: bool
    mu_max: float
    t_start: float
    t_end: float = 0.0
    demand_reached: float = 0.0
    """Largest µ of the driven wheels (F over their load)."""

    def to_json(self) -> dict[str, Any]:
        """The JSON object of the truth file."""
        return {"index": self.index, "t_start": round(self.t_start, 6),
                "t_end": round(self.t_end, 6), "surface": self.surface,
                "lubricated": self.lubricated, "mu_max": round(self.mu_max, 6),
                "demand_reached": round(self.demand_reached, 6)}


def _wheel_tires(surface: SurfaceSample, factors: tuple[float, ...], model: TireModel
                 ) -> list[TireCurve] | None:
    """Each wheel's slip curve on ``surface`` with its stiffness scaled by its factor, or
    ``None`` when every factor is 1 (all wheels share the one curve)."""
    if all(f == 1.0 for f in factors):
        return None
    return [make_tire(replace(surface, stiffness=surface.stiffness * f), model)
            for f in factors]


class _DriveRun:
    """One run of :meth:`Simulator.run`: the integrated state (time, speed, position), the
    sensors' next sampling instants, and the frames in flight, ordered by arrival time."""

    def __init__(self, sim: Simulator, on_frame: Callable[[can.Message], None]) -> None:
        self.sim = sim
        self.on_frame = on_frame
        cfg = sim.config
        self.t = 0.0
        self.v = sim.program.maneuvers[0].v_start_mps if sim.program.maneuvers else 20.0
        self.accel = 0.0
        self.omegas = [self.v / r for r in sim.true_radius]
        self.pending: list[tuple[float, int, can.Message]] = []
        self.seq = 0
        self.next_wheel = cfg.wheel_period_s
        self.next_slow = cfg.slow_period_s
        self.next_gnss = cfg.gnss.period_s
        self.next_accel = cfg.accelerometer.period_s
        self.next_position = POSITION_PERIOD_S
        self.x = 0.0
        self.grade = 0.0
        self.brake_state = (False, 0.0, False)  # pressed, pressure, ABS
        self.wheel_tires: list[TireCurve] | None = None  # per wheel, when stiffnesses differ
        self.t0 = cfg.t0

    def emit(self, t_send: float, msg: can.Message) -> None:
        """Queue ``msg``, sent at ``t_send`` (s into the drive), for its arrival time."""
        msg.timestamp = self.t0 + self.sim.jitter.stamp(t_send)
        heapq.heappush(self.pending, (msg.timestamp, self.seq, msg))
        self.seq += 1

    def flush(self, until: float) -> None:
        """Deliver every queued frame that has arrived by ``until`` (s into the drive)."""
        limit = self.t0 + until
        pending = self.pending
        while pending and pending[0][0] <= limit:
            self.on_frame(heapq.heappop(pending)[2])

    def advance(self, duration: float, demand_of: Callable[[float], float] | None,
                target_v: float | None, tire: TireCurve | None,
                truth: ManeuverTruth | None) -> None:
        """Integrate for ``duration`` s (braking with ``demand_of(tau)``, or driving)."""
        sim = self.sim
        cfg = sim.config
        p = cfg.vehicle
        dt = cfg.step_s
        motion = sim.program.motion_sensors
        hilly = sim.program.hilly
        route = sim.route
        next_position = self.next_position
        driven = DRIVEN[sim.program.drive]
        style = sim.program.style
        shares = sim.program.brake_share
        braked = [i for i in range(4) if shares[i] > 0.0]
        wheel_tires = self.wheel_tires
        emit = self.emit
        omegas = self.omegas
        t0 = self.t0
        # The loop runs on locals (the state is written back at the end): per step of 1 ms.
        t, v, accel, x, grade = self.t, self.v, self.accel, self.x, self.grade
        next_wheel, next_slow = self.next_wheel, self.next_slow
        next_gnss, next_accel = self.next_gnss, self.next_accel
        brake_state = self.brake_state
        tau = 0.0
        abs_phase = 0.0
        abs_on = False
        while tau < duration:
            loads = sim.load.step(accel, dt)
            slips = [0.0, 0.0, 0.0, 0.0]
            forces = [0.0, 0.0, 0.0, 0.0]
            demand = demand_of(tau) if demand_of is not None else 0.0
            pressure = 0.0
            if demand > 0.0 and tire is not None and truth is not None:
                # Brake force per wheel: the most utilised braked wheel (front-left) runs at
                # ``demand``; the others follow the brake distribution.
                total = demand * loads[0] / shares[0]
                abs_now = False
                for i in braked:
                    mu_i = -shares[i] * total / loads[i]
                    tire_i = wheel_tires[i] if wheel_tires is not None else tire
                    slip = tire_i.slip_for_mu(mu_i) if -mu_i < cfg.abs_threshold * (
                        tire_i.peak_mu) else None
                    if slip is None:  # ABS: slip cycles around the peak
                        abs_now = True
                        cyc = 0.5 - 0.5 * math.cos(2.0 * math.pi * abs_phase)
                        slip = -tire_i.peak_slip * (0.9 + 0.9 * cyc)
                        mu_i = tire_i.mu(slip)
                    slips[i] = slip
                    forces[i] = mu_i * loads[i]
                    if i == 0 and not abs_now and -mu_i > truth.demand_reached:
                        truth.demand_reached = -mu_i
                if abs_now:
                    truth.locked = True
                    abs_phase += cfg.abs_frequency_hz * dt
                abs_on = abs_now
                pressure = 120.0 * demand
                fx = sum(forces)
                sim._pedal = 0.0
                sim._torque = 0.0
            else:
                # Drive: traction on the driven axle(s) to reach / hold the target speed.
                res = resistance_n(p, v, grade)
                want = res
                if target_v is not None and v < target_v:
                    ramp = style.traction_ramp_s
                    gain = min(1.0, tau / ramp) if ramp > 0.0 else 1.0
                    want = res + gain * sim._traction_mu * p.mass_kg * G * 0.5
                mu_f = want / sum(loads[i] for i in driven)
                acc = sim._accel_truth
                if acc is not None and target_v is not None and mu_f > acc.demand_reached:
                    acc.demand_reached = mu_f
                # (no tire after the last maneuver: a nominal dry slope is close enough)
                s_f = (tire.slip_for_mu(mu_f) or 0.0) if tire is not None else mu_f / 30.0
                for i in driven:
                    slips[i] = s_f
                fx = want
                sim._pedal = 100.0 * max(0.0, want) / (PEDAL_FULL_MU * p.mass_kg * G)
                sim._torque = want * p.radius_m[0]
            accel = (fx - resistance_n(p, v, grade)) / p.mass_kg
            v_new = max(0.0, v + accel * dt)
            t_new = t + dt
            radius = sim.true_radius
            new_omegas = [v_new * (1.0 + slips[i]) / radius[i] for i in range(4)]
            for sensor, w0, w1 in zip(sim.sensors, omegas, new_omegas, strict=True):
                sensor.advance(t, t_new, w0, w1)
            omegas[:] = new_omegas
            if motion:
                xfer = sim.load.transfer_n
                a_eq = -xfer * p.wheelbase_m / (p.mass_kg * p.cg_height_m)
                sim.accelerometer.step(dt, accel, grade,
                                        sim.accelerometer.pitch_rad(a_eq))
                sim.gnss.step(v_new)
            if hilly or route is not None:
                x += 0.5 * (v + v_new) * dt
                if hilly:
                    grade = cfg.grade.grade(x, sim.grade_phases)
            t, v = t_new, v_new
            brake_state = (demand > 0.0, pressure, abs_on)
            while next_wheel <= t + 1e-12:
                if sim.series is not None:
                    sim.series.append((t0 + next_wheel, v, accel))
                sim._wheel_frame(next_wheel, emit)
                next_wheel += cfg.wheel_period_s
            while next_slow <= t + 1e-12:
                sim._slow_frames(next_slow, v, brake_state, emit)
                next_slow += cfg.slow_period_s
            if motion:
                while next_accel <= t + 1e-12:
                    emit(next_accel + 0.002,
                         sim.frames.vehicle_accel(0.0, sim.accelerometer.read()))
                    next_accel += cfg.accelerometer.period_s
                while next_gnss <= t + 1e-12:
                    emit(next_gnss + 0.003, sim.frames.gnss_speed(0.0, sim.gnss.read()))
                    next_gnss += cfg.gnss.period_s
            if route is not None:
                while next_position <= t + 1e-12:
                    emit(next_position + 0.004, sim.position_frame(route, x))
                    next_position += POSITION_PERIOD_S
            tau += dt
            if demand_of is not None and v < style.min_speed_after_brake_mps:
                break
            if target_v is not None and demand_of is None and v >= target_v:
                break
        self.t, self.v, self.accel, self.x, self.grade = t, v, accel, x, grade
        self.next_wheel, self.next_slow = next_wheel, next_slow
        self.next_gnss, self.next_accel = next_gnss, next_accel
        self.next_position = next_position
        self.brake_state = brake_state
        self.flush(t - 0.05)  # every frame sent before this has arrived, jitter included




class Simulator:
    """Runs a program; frames go to ``on_frame`` in timestamp order."""

    def __init__(self, program: Program, seed: int, config: SimulationConfig | None = None,
                 record_series: bool = False, route: Route | None = None) -> None:
        self.program = program
        self.route = route
        """A fleet car's way over a road network: each brake's road is the surface of the
        segment it begins on, and ``GnssPosition`` frames (10 Hz) give the position."""
        self._route_rng = np.random.default_rng([seed, 0x60AD])
        self.config = cfg = config or SimulationConfig()
        self.rng = np.random.default_rng([seed, 0x5EED])
        p = cfg.vehicle
        errors = self.rng.normal(0.0, cfg.radius_error_rms, 4)
        self.true_radius = tuple(r * (1.0 + e) for r, e in zip(p.radius_m, errors, strict=True))
        self.sensors = [ToothedWheelSensor(r, cfg.wheel_sensor, self.rng) for r in p.radius_m]
        self.ground = GroundSpeedSensor(cfg.ground_sensor, self.rng)
        self.faults = FaultInjector(cfg.faults, self.rng)
        self.jitter = ReceiveJitter(cfg.jitter, self.rng)
        self.frames = FrameBuilder()
        self.load = LoadTransfer(p)
        # The production car's sensors draw from a stream of their own: the other programs
        # keep exactly the numbers they always drew.
        motion_rng = np.random.default_rng([seed, 0xACCE1])
        self.accelerometer = Accelerometer(cfg.accelerometer, motion_rng)
        self.gnss = GnssReceiver(cfg.gnss, motion_rng, cfg.step_s)
        self.grade_phases = cfg.grade.phases(motion_rng)
        self._reported: list[float | str] = []
        self._pedal = 0.0
        self._torque = 0.0
        self.truth: list[ManeuverTruth] = []
        self.accelerations: list[AccelerationTruth] = []
        """Every acceleration back to speed, in order (the road of the brake after it)."""
        self._traction_mu = self.program.style.traction_mu
        self._accel_truth: AccelerationTruth | None = None
        self.sim_time_s = 0.0
        self.series: list[tuple[float, float, float]] | None = [] if record_series else None
        """With ``record_series``: (log time, true v in m/s, true a in m/s²) at every
        wheel-speed report, for judging differentiators against the truth."""

    # -- the loop ----------------------------------------------------------------------------

    def run(self, on_frame: Callable[[can.Message], None],
            progress: Callable[[int, int], None] | None = None) -> list[ManeuverTruth]:
        """Simulate the whole program; returns the truth of every maneuver."""
        cfg = self.config
        run = _DriveRun(self, on_frame)
        t0 = run.t0
        maneuvers = self.program.maneuvers
        factors = self.program.wheel_stiffness
        for n, m in enumerate(maneuvers):
            segment = None
            if self.route is not None:
                # The road of a network segment: drawn where the car will brake (it brakes
                # about 100-300 m on, after accelerating and cruising; the segment it is on
                # now is the best guess a driver's route gives).
                segment = self.route.at(run.x + ROUTE_LOOKAHEAD_M)[0]
                m = replace(m, surface=sample_surface(SURFACES[segment.surface],
                                                      self._route_rng))
            tire = make_tire(m.surface, cfg.tire_model)
            run.wheel_tires = _wheel_tires(m.surface, factors, cfg.tire_model)
            # Back up to speed, cruise, then brake.
            self._traction_mu = (m.traction_mu if m.traction_mu is not None
                                 else self.program.style.traction_mu)
            if run.v < m.v_start_mps - 0.5:
                self._accel_truth = AccelerationTruth(
                    n, m.surface.surface, SURFACES[m.surface.surface].lubricated,
                    m.surface.mu_max, t0 + run.t)
            run.advance(120.0, None, m.v_start_mps, tire, None)
            if self._accel_truth is not None:
                self._accel_truth.t_end = t0 + run.t
                self.accelerations.append(self._accel_truth)
                self._accel_truth = None
            run.advance(m.cruise_s, None, None, tire, None)
            if self.route is not None:
                here = self.route.at(run.x)[0]
                if segment is not None and here.surface != segment.surface:
                    # The brake begins on another road than the one drawn: it is that road's.
                    m = replace(m, surface=sample_surface(SURFACES[here.surface],
                                                          self._route_rng))
                    tire = make_tire(m.surface, cfg.tire_model)
                    run.wheel_tires = _wheel_tires(m.surface, factors, cfg.tire_model)
                segment = here
            truth = self._truth(m, t0 + run.t, tire)
            x_start = run.x
            run.advance(m.duration_s, m.demand, None, tire, truth)
            truth.t_end = t0 + run.t
            if self.route is not None and segment is not None:
                _, lat, lon = self.route.at(0.5 * (x_start + run.x))
                truth.segment = segment.id
                truth.position = (lat, lon)
            self.truth.append(truth)
            if progress is not None:
                progress(n + 1, len(maneuvers))
        run.advance(cfg.end_cruise_s, None, None, None, None)
        run.flush(math.inf)
        self.sim_time_s = run.t
        return self.truth

    # -- frames ------------------------------------------------------------------------------

    def position_frame(self, route: Route, x_m: float) -> can.Message:
        """``GnssPosition`` at ``x_m`` along the route, with the receiver's noise (σ
        :data:`POSITION_NOISE_M` per axis)."""
        _, lat, lon = route.at(x_m)
        east, north = self._route_rng.normal(0.0, POSITION_NOISE_M, 2)
        lat += north / M_PER_DEG_LAT
        lon += east / (M_PER_DEG_LAT * math.cos(math.radians(lat)))
        return self.frames.gnss_position(0.0, lat, lon, 2)

    def _wheel_frame(self, t: float, emit: Callable[[float, can.Message], None]) -> None:
        speeds: list[float | str] = []
        for name, sensor in zip(WHEEL_NAMES, self.sensors, strict=True):
            out = self.faults.apply(t, "WheelSpeed" + name.upper(), sensor.report(t))
            if out is None:
                return  # the whole frame is lost
            speeds.append(out)
        self._reported = speeds
        emit(t, self.frames.wheel_speeds(0.0, speeds))

    def _slow_frames(self, t: float, v: float, brake: tuple[bool, float, bool],
                     emit: Callable[[float, can.Message], None]) -> None:
        if self.program.abs_reference_speed:
            # The ABS unit's reference speed: the mean of the wheel speeds it last reported.
            values = [w for w in self._reported if not isinstance(w, str)]
            if values:
                emit(t, self.frames.vehicle_speed(0.0, sum(values) / len(values)))
        elif self.program.ground_speed_sensor:
            out = self.faults.apply(t, "VehicleSpeed", self.ground.measure(v))
            if out is not None:
                emit(t, self.frames.vehicle_speed(0.0, out))
        pressed, pressure, abs_active = brake
        emit(t + 0.0005, self.frames.brake_status(0.0, pressed, pressure, abs_active))
        if self.program.motion_sensors:
            emit(t + 0.001, self.frames.powertrain(0.0, self._pedal, self._torque))

    def _truth(self, m: BrakeManeuver, t_start: float, tire: TireCurve) -> ManeuverTruth:
        wheels = [WHEEL_NAMES[i] for i in range(4) if self.program.brake_share[i] > 0.0]
        return ManeuverTruth(
            index=m.index,
            surface=m.surface.surface,
            lubricated=SURFACES[m.surface.surface].lubricated,
            mu_max=m.surface.mu_max,
            stiffness=m.surface.stiffness,
            # The tire curve's own slope at µcut (none on roads that cannot reach µcut).
            k_true={f"{cut:.1f}": regression_slope(tire, cut)[0] for cut in (0.3, 0.4)
                    if cut < tire.peak_mu},
            t_start=t_start,
            peak_demand_target=m.peak_demand,
            braked_wheels=wheels,
            tyre_set=m.tyre_set,
        )

