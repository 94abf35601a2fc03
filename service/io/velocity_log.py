"""Recorded CAN logs as the velocity series the estimator differentiates.

The frames go through the daemon's own role mapping and :class:`InputDecoder` (every check of
``replay``: lengths, checksums, counters, "not available" values), reading only the mapped IDs
as the daemon's kernel filter does. Each decoded sample gives the estimator's input velocity:
the mean of ``estimator.velocity.reference_wheels`` or, with none configured, the mapped
ground-speed signal (the decoder's latest fresh value, held between its frames). The *source*
values are the velocity as the sensor produced it: one per sample with reference wheels, one
per received ground-speed frame otherwise; :mod:`service.core.noise` measures the noise on
those and converts it to the estimator's grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from service.can.decoder import BRAKE_ON_PRESSURE_BAR, DecodeStats, InputDecoder
from service.can.mapping import build_input_mapping
from service.config import WHEELS, Config
from service.core.noise import BoolArray, FloatArray, IntArray
from service.io.can_log import IdFilter, LogProblem, read_log

MAX_PROBLEMS_KEPT = 1000
"""Skipped pieces of the logs kept with their reason; the rest are counted."""


@dataclass(frozen=True)
class VelocitySeries:
    """What a log says about the velocity (times in s, speeds in m/s).

    ``t``/``v``/``braking``/``source``: one entry per decoded sample (the estimator's input; v is
    NaN where the estimator would reject it for a missing value), ``source`` the index of the
    source value each sample carries (−1: none). ``source_t``/``source_v``/``source_braking``:
    one entry per source value. ``resolution`` is the velocity signal's resolution in m/s and
    ``averaged`` how many independently rounded signals its mean takes (1 for a ground speed).
    ``velocity_from`` says where the velocity comes from, for the report.
    """

    t: FloatArray
    v: FloatArray
    braking: BoolArray
    source: IntArray
    source_t: FloatArray
    source_v: FloatArray
    source_braking: BoolArray
    resolution: float
    averaged: int
    velocity_from: str
    brake_signal: str | None
    frames: int
    stats: DecodeStats
    problems: list[LogProblem] = field(default_factory=list)
    """The first :data:`MAX_PROBLEMS_KEPT` skipped pieces of the logs (all are counted)."""
    problem_count: int = 0


def read_velocity_series(
    paths: Sequence[Path], config: Config, config_path: Path | None = None
) -> VelocitySeries:
    """Decode the logs, in order as one stream, into a :class:`VelocitySeries`.

    Raises:
        ConfigError: the role mapping does not match the DBC.
        UsageError / InputDataError / LogFormatError: as :func:`service.io.can_log.read_log`.
    """
    mapping = build_input_mapping(config, config_path)
    decoder = InputDecoder(mapping)
    refs = tuple(WHEELS.index(w) for w in config.estimator.velocity.reference_wheels)
    vel_key = mapping.velocity_message
    if refs:
        layouts = [sig for spec in mapping.messages.values() for i, sig in spec.wheels
                   if i in refs]
        resolution = max(abs(s.layout.scale) * s.to_si for s in layouts)
        averaged = len(refs)
        velocity_from = "mean of " + ", ".join(config.estimator.velocity.reference_wheels)
    else:
        assert vel_key is not None  # build_input_mapping requires it without reference wheels
        sig = mapping.messages[vel_key].velocity
        assert sig is not None
        resolution = abs(sig.layout.scale) * sig.to_si
        averaged = 1
        velocity_from = f"{mapping.messages[vel_key].name}.{sig.layout.name}"
    brake_key = mapping.brake_message
    brake_spec = mapping.messages[brake_key] if brake_key is not None else None
    brake_signal: str | None = None
    if brake_spec is not None:
        parts = [lay.name for lay in (brake_spec.brake_switch, brake_spec.abs_active)
                 if lay is not None]
        if brake_spec.brake_switch is None and brake_spec.brake_pressure is not None:
            parts.append(f"{brake_spec.brake_pressure.name} > {BRAKE_ON_PRESSURE_BAR:g} bar")
        brake_signal = f"{brake_spec.name}: " + ", ".join(parts) if parts else None

    def braking(now: float) -> bool:
        return bool(decoder.braking_at(now))  # the observer's rule: one definition

    t: list[float] = []
    v: list[float] = []
    brk: list[bool] = []
    src: list[int] = []
    st: list[float] = []
    sv: list[float] = []
    sb: list[bool] = []
    problems: list[LogProblem] = []
    problem_count = 0

    def on_problem(problem: LogProblem) -> None:
        nonlocal problem_count
        problem_count += 1  # kept only so many: a log of bad lines must not fill memory
        if len(problems) < MAX_PROBLEMS_KEPT:
            problems.append(problem)

    frames = 0
    flt = IdFilter(mapping.mapped_ids)
    for path in paths:
        for msg in read_log(path, on_problem, flt):
            frames += 1
            if msg.is_error_frame:
                continue
            ts = msg.timestamp
            sample = decoder.on_frame(msg.arbitration_id, msg.is_extended_id, msg.data, ts,
                                      msg.is_remote_frame)
            if not refs and (msg.arbitration_id, msg.is_extended_id) == vel_key:
                value = decoder.velocity_at(ts)
                if value is not None and math.isfinite(ts):
                    st.append(ts)
                    sv.append(value)
                    sb.append(braking(ts))
            if sample is None:
                continue
            if refs:
                w = sample.wheels_mps
                value = sum(w[i] for i in refs) / len(refs)  # NaN if one is missing
                st.append(sample.t_s)
                sv.append(value)
                sb.append(braking(sample.t_s))
                index = len(st) - 1
            else:
                value = math.nan if sample.velocity_mps is None else sample.velocity_mps
                index = len(st) - 1 if sample.velocity_mps is not None and st else -1
            t.append(sample.t_s)
            v.append(value)
            brk.append(braking(sample.t_s))
            src.append(index)
    frames += flt.skipped
    decoder.count_unmapped(flt.skipped)
    return VelocitySeries(
        t=np.asarray(t, dtype=np.float64),
        v=np.asarray(v, dtype=np.float64),
        braking=np.asarray(brk, dtype=np.bool_),
        source=np.asarray(src, dtype=np.intp),
        source_t=np.asarray(st, dtype=np.float64),
        source_v=np.asarray(sv, dtype=np.float64),
        source_braking=np.asarray(sb, dtype=np.bool_),
        resolution=float(resolution),
        averaged=averaged,
        velocity_from=velocity_from,
        brake_signal=brake_signal,
        frames=frames,
        stats=decoder.stats,
        problems=problems,
        problem_count=problem_count,
    )
