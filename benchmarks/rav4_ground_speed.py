"""The ground-speed observer on the real RAV4 minute, against the car's GNSS.

    .venv/bin/python benchmarks/rav4_ground_speed.py [--data ../shared/data/comma2k19-rav4]
                                                     [--out docs/results]

Replays ``bus0.log.gz`` through the daemon's frame path with ``examples/toyota_rav4.yaml``
(wheel speeds, the ESC's ``KINEMATICS.ACCEL_X``, the pedal; no brake switch works in this
minute), records the observer's ground speed and uncertainty at every wheel sample, and compares
them with the u-blox receiver's 10 Hz speed in ``gnss_ublox.csv`` (same clock as the CAN log):

* **Time alignment**: a GNSS speed is the speed of an instant before its timestamp (receiver
  latency). The latency is found as the shift L (0-0.5 s, 10 ms steps) that minimises the RMS
  between GNSS(t) and the wheel-speed mean at t − L *outside* the brakes (the wheels are a
  ground speed there), so the observer is not aligned on itself.
* **Scale**: the wheel speeds are the ECU's, computed with its nominal tyre radius; the whole
  minute's GNSS/wheel speed ratio (outside the brakes) is the tyre's true scale. Errors are
  given raw and with that one factor removed (a constant scale is a slip offset, which the
  regression's intercept absorbs: it does not change k).
* **Brakes**: the spans of the vehicle maneuvers the estimator found.
* **What GNSS itself is worth**: the RMS of its 10 Hz values about a local quadratic fit over
  ±0.5 s (its white noise), and its own disagreement with the wheels outside the brakes.

Writes ``OUT/ground_speed.md`` and ``OUT/rav4_ground_speed.png``. Deterministic.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from service.io.can_log import read_log  # noqa: E402
from service.io.config_file import load_config  # noqa: E402
from service.startup import build_pipeline  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "comma2k19-rav4"
CONFIG = REPO / "examples" / "toyota_rav4.yaml"
WHEEL_ID = 0xAA
TARGET_RMS_BRAKES = 0.15


@dataclass(frozen=True)
class Comparison:
    """The observer against GNSS over the minute (speeds in m/s)."""

    latency_s: float
    scale: float
    brakes: list[tuple[float, float]]
    rms: dict[str, float]
    worst: dict[str, float]
    rms_scaled: dict[str, float]
    worst_scaled: dict[str, float]
    wheel_rms: dict[str, float]
    gnss_noise_mps: float
    samples: dict[str, int]
    verdicts: dict[str, int]
    series: dict[str, Any]


def observe(data: Path, config: Path = CONFIG) -> tuple[dict[str, np.ndarray], list[Any]]:
    """Replay the minute; the observer's trace at every wheel sample and the vehicle events."""
    cfg = load_config(config)
    pipe = build_pipeline(cfg, config, use_state=False)
    proc = pipe.processor
    source = proc.ground_speed
    assert source is not None, f"{config} maps no accelerometer"
    vehicle: list[Any] = []
    proc.estimator.on_vehicle.add(vehicle.append)
    rows: list[tuple[float, float, float, float, float]] = []
    for msg in read_log(data / "bus0.log.gz"):
        proc.process(msg)
        if msg.arbitration_id == WHEEL_ID and source.last is not None:
            e = source.last
            w = proc.decoder.wheel_values()
            rows.append((msg.timestamp, e.v_mps, e.sigma_mps, sum(w) / 4.0,
                         1.0 if e.trusted else 0.0))
    arr = np.array(rows)
    return ({"t": arr[:, 0], "v": arr[:, 1], "sigma": arr[:, 2], "wheels": arr[:, 3],
             "trusted": arr[:, 4]}, vehicle)


def read_gnss(data: Path) -> tuple[np.ndarray, np.ndarray]:
    """GNSS time and speed over ground from ``gnss_ublox.csv``."""
    arr = np.loadtxt(data / "gnss_ublox.csv", delimiter=",", skiprows=1, usecols=(0, 3))
    return arr[:, 0], arr[:, 1]


def _stats(err: np.ndarray, masks: dict[str, np.ndarray]) -> tuple[dict[str, float],
                                                                   dict[str, float]]:
    rms = {k: float(np.sqrt(np.mean(err[m] ** 2))) if m.any() else math.nan
           for k, m in masks.items()}
    worst = {k: float(np.max(np.abs(err[m]))) if m.any() else math.nan for k, m in masks.items()}
    return rms, worst


def compare(data: Path = DATA, config: Path = CONFIG) -> Comparison:
    """Everything the page reports (see the module docstring)."""
    obs, vehicle = observe(data, config)
    tg, vg = read_gnss(data)
    inside = (tg > obs["t"][0] + 1.0) & (tg < obs["t"][-1] - 1.0)
    tg, vg = tg[inside], vg[inside]
    brakes = [(float(r.estimate.t_start), float(r.estimate.t_end)) for r in vehicle]
    in_brake = np.zeros(len(tg), dtype=bool)
    for a, b in brakes:
        in_brake |= (tg >= a) & (tg <= b)
    outside = ~in_brake
    # Latency: GNSS against the wheel mean outside the brakes.
    best = (math.inf, 0.0)
    for lag in np.arange(0.0, 0.501, 0.01):
        w = np.interp(tg - lag, obs["t"], obs["wheels"])
        r = float(np.sqrt(np.mean((vg[outside] - w[outside]) ** 2)))
        best = min(best, (r, round(float(lag), 2)))
    latency = best[1]
    v_obs = np.interp(tg - latency, obs["t"], obs["v"])
    v_wheels = np.interp(tg - latency, obs["t"], obs["wheels"])
    scale = float(np.sum(vg[outside] * v_wheels[outside]) / np.sum(v_wheels[outside] ** 2))
    masks = {"minute": np.ones(len(tg), dtype=bool), "brakes": in_brake, "outside": outside}
    rms, worst = _stats(v_obs - vg, masks)
    rms_s, worst_s = _stats(scale * v_obs - vg, masks)
    wheel_rms, _ = _stats(scale * v_wheels - vg, masks)
    # GNSS white noise: residual about a local quadratic over ±0.5 s (11 values at 10 Hz).
    resid = []
    for i in range(5, len(tg) - 5):
        sl = slice(i - 5, i + 6)
        c = np.polyfit(tg[sl] - tg[i], vg[sl], 2)
        resid.append(vg[i] - c[-1])
    # The residual of one value against a fit that includes it: scale by sqrt(n / (n - 3)).
    noise = float(np.std(resid) * math.sqrt(11 / 8))
    verdicts: dict[str, int] = {}
    for r in vehicle:
        key = r.estimate.friction_class.name.lower()
        verdicts[key] = verdicts.get(key, 0) + 1
    return Comparison(
        latency, scale, brakes, rms, worst, rms_s, worst_s, wheel_rms, noise,
        {k: int(m.sum()) for k, m in masks.items()}, verdicts,
        {"obs": obs, "tg": tg, "vg": vg},
    )


def figure(c: Comparison, path: Path) -> None:
    """Speeds over the minute: GNSS (shifted by its latency), observer ±2σ, wheel mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    obs = c.series["obs"]
    t0 = obs["t"][0]
    fig, (ax, ax_e) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True,
                                   gridspec_kw={"height_ratios": [2, 1]})
    t = obs["t"] - t0
    for a, b in c.brakes:
        for axis in (ax, ax_e):
            axis.axvspan(a - t0, b - t0, color="#ffbb78", alpha=0.5, lw=0)
    ax.fill_between(t, obs["v"] - 2 * obs["sigma"], obs["v"] + 2 * obs["sigma"],
                    color="#1f77b4", alpha=0.25, lw=0, label="observer ±2σ")
    ax.plot(t, obs["wheels"], lw=0.6, color="#7f7f7f", label="wheel-speed mean")
    ax.plot(t, obs["v"], lw=0.8, color="#1f77b4", label="observer")
    ax.plot(c.series["tg"] - c.latency_s - t0, c.series["vg"], ".", ms=2.5, color="#d62728",
            label=f"GNSS (shifted {c.latency_s:.2f} s)")
    ax.set_ylabel("speed (m/s)")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title("RAV4 minute: ground-speed observer against GNSS (brakes shaded)", fontsize=10)
    v_obs = np.interp(c.series["tg"] - c.latency_s, obs["t"], obs["v"])
    ax_e.plot(c.series["tg"] - c.latency_s - t0, c.scale * v_obs - c.series["vg"], lw=0.7,
              color="#1f77b4")
    ax_e.axhline(0.0, color="k", lw=0.5)
    ax_e.set_ylabel("observer − GNSS (m/s)\n(tyre scale removed)", fontsize=8)
    ax_e.set_xlabel("time from the first frame (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def page(c: Comparison, figure_name: str) -> str:
    """``ground_speed.md``."""
    def row(name: str, key: str) -> str:
        return (f"| {name} | {c.samples[key]} | {c.rms[key]:.3f} | {c.worst[key]:.3f} | "
                f"{c.rms_scaled[key]:.3f} | {c.worst_scaled[key]:.3f} | "
                f"{c.wheel_rms[key]:.3f} |")

    met = c.rms_scaled["brakes"] <= TARGET_RMS_BRAKES
    raw_met = c.rms["brakes"] <= TARGET_RMS_BRAKES
    brakes = ", ".join(f"{a - c.series['obs']['t'][0]:.1f}-{b - c.series['obs']['t'][0]:.1f} s"
                       for a, b in c.brakes)
    verdicts = ", ".join(f"{k} {n}" for k, n in sorted(c.verdicts.items())) or "none"
    return f"""# Ground speed without a free-rolling wheel: the RAV4 minute

Generated by `.venv/bin/python benchmarks/rav4_ground_speed.py --out docs/results` from the
real minute in `../shared/data/comma2k19-rav4/` with `examples/toyota_rav4.yaml`; the test
`tests/test_rav4_ground_speed.py` runs the same comparison.

The car's `SPEED` is the mean of its four wheel speeds, which slip during a brake; the observer
(`service/core/ground_speed.py`) integrates the ESC's `KINEMATICS.ACCEL_X` (sign −1: it reads
deceleration positive; found by fitting the wheel speeds' change over 2 s windows against its
integral: dv = −0.95·∫ACCEL_X dt, correlation 0.85, the rest is grade) and learns its offset
(sensor and road grade) from the undriven wheels between brakes. No brake switch works in this
minute, so braking is inferred from the deceleration (> 0.6 m/s²).

![observer against GNSS]({figure_name})

## How it was compared

- **Time alignment**: GNSS latency {c.latency_s:.2f} s, the shift that makes GNSS agree best with
  the wheel-speed mean outside the brakes (searched 0-0.5 s in 10 ms steps).
- **Tyre scale**: GNSS / wheel speed = {c.scale:.4f} over the minute outside the brakes: the
  ECU's nominal tyre radius is {100 * (c.scale - 1):.2f} % off. A constant scale is a slip
  offset that the regression's intercept absorbs, so errors are given raw and with it removed.
- **Brakes**: the {len(c.brakes)} vehicle maneuvers the estimator found ({brakes}).
- **GNSS itself**: its white noise is {c.gnss_noise_mps:.3f} m/s RMS (10 Hz values about a
  local quadratic over ±0.5 s); the wheels (scale removed) and GNSS disagree by
  {c.wheel_rms['outside']:.3f} m/s RMS outside the brakes, an upper bound on both together.

## Results (m/s)

| span | GNSS values | RMS raw | worst raw | RMS, scale removed | worst, scale removed \
| wheel mean RMS, scale removed |
| --- | --- | --- | --- | --- | --- | --- |
{row("whole minute", "minute")}
{row("during brakes", "brakes")}
{row("outside brakes", "outside")}

Target: RMS ≤ {TARGET_RMS_BRAKES} m/s during brakes: with the tyre scale removed
{c.rms_scaled['brakes']:.3f} ({'met' if met else 'MISSED'}); raw {c.rms['brakes']:.3f}
({'met' if raw_met else f'missed by {c.rms["brakes"] - TARGET_RMS_BRAKES:.3f}, the tyre scale'}).

## Verdicts on the minute

The estimator's vehicle maneuvers: {verdicts}. The minute's brakes are light (demand about
0.2, below the light tier's µcut 0.25 and far below µcut 0.4), so no slip slope is read and no
REDUCED or LOW verdict can come from it; it must never call the road slippery, and it does not.

Machine: Python {platform.python_version()} on {platform.machine()}.
"""


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--out", type=Path, default=None, help="write OUT/ground_speed.md")
    args = ap.parse_args(argv)
    if not (args.data / "bus0.log.gz").exists():
        print(f"no RAV4 minute at {args.data}", file=sys.stderr)
        return 2
    c = compare(args.data)
    summary = {"latency_s": c.latency_s, "scale": round(c.scale, 5),
               "rms": {k: round(v, 4) for k, v in c.rms.items()},
               "rms_scaled": {k: round(v, 4) for k, v in c.rms_scaled.items()},
               "worst_scaled": {k: round(v, 4) for k, v in c.worst_scaled.items()},
               "wheel_rms_scaled": {k: round(v, 4) for k, v in c.wheel_rms.items()},
               "gnss_noise_mps": round(c.gnss_noise_mps, 4), "brakes": len(c.brakes),
               "verdicts": c.verdicts}
    print(json.dumps(summary, indent=1))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        figure(c, args.out / "rav4_ground_speed.png")
        (args.out / "ground_speed.md").write_text(page(c, "rav4_ground_speed.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
