"""The production car's other speed evidence: a body-fixed longitudinal accelerometer and a
GNSS receiver, and the road grade both of them see.

A body-fixed accelerometer measures specific force along the body's x axis, not the car's
acceleration: with road grade θ_g (uphill positive) and body pitch θ_p (nose up positive)

    a_m = a + g·sin(θ_g + θ_p) + b + n,

b a per-drive offset that wanders slowly, n white noise; the reading passes a first-order
low-pass (the sensor cluster's filter) and is quantised. Body pitch follows the load transfer
(:class:`service.sim.vehicle.LoadTransfer`, a damped second-order lag): θ_p = κ·a_eq with
a_eq = −ΔN·L/(m·h), the acceleration whose quasi-static transfer ΔN is, and κ the pitch
gradient (nose down under braking). The GNSS speed is the true speed ``latency_s`` earlier,
plus white noise, every ``period_s``.

All randomness comes from the generator passed in (a stream of its own, so that programs
without these sensors draw exactly the numbers they always drew).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from service.sim.sensors import BATCH, quantise
from service.sim.vehicle import G


@dataclass(frozen=True)
class AccelerometerConfig:
    """The ESC cluster's longitudinal accelerometer."""

    noise_rms_mps2: float = 0.03
    """White noise per value, m/s² (RMS)."""
    bias_rms_mps2: float = 0.1
    """Spread of the per-drive offset, m/s² (the offset is drawn once per drive)."""
    bias_walk_mps2_per_sqrt_s: float = 0.002
    """Random walk of the offset (temperature drift), m/s²/√s."""
    filter_time_constant_s: float = 0.02
    """First-order low-pass of the sensor cluster, s."""
    resolution_mps2: float = 0.001
    """Quantisation of the sent value (the project DBC's 0.001 m/s²)."""
    period_s: float = 0.010
    pitch_gradient_deg_per_g: float = 1.2
    """The simulated body's true pitch per g (the estimator is configured with 1.0)."""

    def __post_init__(self) -> None:
        for name in ("noise_rms_mps2", "bias_rms_mps2", "bias_walk_mps2_per_sqrt_s",
                     "filter_time_constant_s", "resolution_mps2", "pitch_gradient_deg_per_g"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")


class Accelerometer:
    """Integrates the true specific force each simulation step; :meth:`read` gives the value
    sent in a frame."""

    def __init__(self, cfg: AccelerometerConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self._rng = rng
        self.bias = float(rng.normal(0.0, cfg.bias_rms_mps2))
        self._kappa = math.radians(cfg.pitch_gradient_deg_per_g) / G
        self._filtered: float | None = None
        self._buf: list[float] = []
        self._i = 0

    def _normal(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(BATCH).tolist()
            self._i = 0
        self._i += 1
        return self._buf[self._i - 1]

    def pitch_rad(self, equivalent_accel_mps2: float) -> float:
        """Body pitch (nose up positive) for the load transfer of ``equivalent_accel_mps2``."""
        return self._kappa * equivalent_accel_mps2

    def step(self, dt: float, accel_mps2: float, grade_rad: float, pitch_rad: float) -> None:
        """Advance by ``dt`` with the car's true acceleration, the grade and the body pitch."""
        cfg = self.cfg
        self.bias += cfg.bias_walk_mps2_per_sqrt_s * math.sqrt(dt) * self._normal()
        force = accel_mps2 + G * math.sin(grade_rad + pitch_rad) + self.bias
        f = self._filtered
        if f is None or cfg.filter_time_constant_s == 0.0:
            self._filtered = force
        else:
            self._filtered = f + (force - f) * min(1.0, dt / cfg.filter_time_constant_s)

    def read(self) -> float:
        """The value of one frame, m/s² (forward positive)."""
        f = self._filtered or 0.0
        return quantise(f + self.cfg.noise_rms_mps2 * self._normal(), self.cfg.resolution_mps2)


@dataclass(frozen=True)
class GnssConfig:
    """A GNSS receiver's Doppler speed over ground."""

    period_s: float = 0.1
    latency_s: float = 0.1
    noise_rms_mps: float = 0.05
    resolution_mps: float = 0.01

    def __post_init__(self) -> None:
        if not self.period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")
        if not 0.0 <= self.latency_s <= 2.0:
            raise ValueError(f"latency_s must be in [0, 2], got {self.latency_s}")


class GnssReceiver:
    """Keeps the true speed's recent history; :meth:`read` gives the latency-old speed."""

    def __init__(self, cfg: GnssConfig, rng: np.random.Generator, step_s: float) -> None:
        self.cfg = cfg
        self._rng = rng
        self._history: deque[float] = deque(maxlen=max(1, round(cfg.latency_s / step_s)) + 1)

    def step(self, v_mps: float) -> None:
        """Record the speed of one simulation step."""
        self._history.append(v_mps)

    def read(self) -> float:
        """The value of one frame, m/s (≥ 0)."""
        v = self._history[0] if self._history else 0.0
        out = quantise(v + self.cfg.noise_rms_mps * float(self._rng.standard_normal()),
                       self.cfg.resolution_mps)
        return max(0.0, out)


@dataclass(frozen=True)
class GradeProfile:
    """A rolling road: grade (rad, uphill positive) as a sum of sinusoids of the distance.

    The defaults give grades within ±2.5 % that change by at most 0.73 % per 100 m, a
    gentle road by highway design (crest curves of 100 km/h roads change grade by up to
    about 1.5 % per 100 m). A grade change during a brake is a change of the accelerometer's
    offset that nothing on the bus but a GNSS speed can see: at the bound, 0.04 m/s of
    speed error after 2 s of braking at 25 m/s."""

    amplitudes_rad: tuple[float, ...] = (0.02, 0.005)
    wavelengths_m: tuple[float, ...] = (3000.0, 1000.0)

    def phases(self, rng: np.random.Generator) -> tuple[float, ...]:
        """Random phases, one per component."""
        return tuple(float(p) for p in rng.uniform(0.0, 2.0 * math.pi, len(self.amplitudes_rad)))

    def grade(self, x_m: float, phases: tuple[float, ...]) -> float:
        """Grade at distance ``x_m``, rad."""
        return sum(a * math.sin(2.0 * math.pi * x_m / w + p) for a, w, p in
                   zip(self.amplitudes_rad, self.wavelengths_m, phases, strict=True))
