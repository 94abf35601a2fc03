"""Reproduce the thesis's results (Uchanski 2001, chapters 2, 4 and 5) on the simulator.

    .venv/bin/python benchmarks/reproduce_thesis.py [--maneuvers 200] [--seed 1]
                                          [--out docs/results]
                                          [--quick]

Simulates the thesis's test program (``service.sim``, scenario ``thesis``: dry and soapy
crescendo brakes of the front-left wheel), the tire-drift drive (``drift``) and four-wheel braking
on dry, wet and soapy road (``mixed``), runs the estimator on the frames exactly as ``replay``
would (:func:`service.startup.build_pipeline` and :class:`service.replay.Replayer`, frames fed
in memory instead of through a log file), and writes ``OUT/thesis.md`` with its PNG figures:

1. µ–slip clouds, dry vs soapy (thesis figure 2.3);
2. k_µcut against µcut (figure 5.4), estimated and from the truth tire curves;
3. µmax against k_0.4 with the 94 % line (figure 5.5), ranges against the thesis's;
4. the drift drive: k* adapting (figure 5.8) and misclassification with and without
   self-calibration (figure 5.7);
5. confusion matrices at µcut 0.4 and 0.3 (thesis and mixed programs);
6. the differentiators of chapter 4 side by side;
7. seed, command and machine, and (only there) wall-clock timing.

Deterministic: the same arguments give byte-identical markdown outside the final "Machine and
timing" section, and the figures carry no software/date metadata. ``--quick`` (CI) runs the same
code paths on fewer maneuvers and fewer differentiator variants.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import tempfile
import time
import warnings
from array import array
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import can  # noqa: E402

from service.can.mapping import build_input_mapping, build_output_spec  # noqa: E402
from service.config import Config  # noqa: E402
from service.core.estimator import FrictionEstimator  # noqa: E402
from service.core.fir import StreamingDifferentiator, StreamingFIR  # noqa: E402
from service.core.ofd import design_ofd  # noqa: E402
from service.core.regression import fit_slip_line  # noqa: E402
from service.io.config_file import load_config  # noqa: E402
from service.io.tap_cache import TapCache  # noqa: E402
from service.processor import FrameProcessor  # noqa: E402
from service.replay import Replayer  # noqa: E402
from service.research import differentiators as diffs  # noqa: E402
from service.sim.drive import ManeuverTruth, SimulationConfig, Simulator  # noqa: E402
from service.sim.program import BrakeManeuver, Program  # noqa: E402
from service.sim.scenario import FRONT_LEFT_SHARE, build_program  # noqa: E402
from service.sim.surface import SurfaceSample, make_tire  # noqa: E402
from service.sim.tire import regression_slope  # noqa: E402
from service.startup import build_pipeline  # noqa: E402

FloatArray = npt.NDArray[np.float64]

PAGE = "thesis.md"
TIMING_HEADING = "## Machine and timing"
FRONT_CONFIG = Path("config.yaml")
FOUR_WHEEL_CONFIG = Path("examples/four_wheel_braking.yaml")
NO_CALIBRATION_MU = 1.99
"""µcal that no maneuver reaches (the config allows < 2): the factory k* stays in force."""
CLASS_ORDER = ("high", "reduced", "low", "not_available")
CAUTION = {"not_available": 0, "high": 1, "reduced": 2, "low": 3, "error": 4}
SURFACE_COLOURS = {"dry": "#1f77b4", "wet": "#2ca02c", "soapy": "#d62728"}
CUTS = (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6)
THESIS_RANGES = {"dry": ((23.0, 40.0), (0.85, 1.15)), "soapy": ((17.0, 28.0), (0.45, 0.75))}
"""Thesis figure 5.5 / section 5.5.1: k_0.4 and µmax ranges per surface."""
DPI = 100


# -- small helpers ------------------------------------------------------------------------------


def fmt(x: float | None, digits: int = 2) -> str:
    """A number for the page (``–`` for none)."""
    if x is None or not math.isfinite(x):
        return "–"
    return f"{x:.{digits}f}"


def pct(num: int, den: int) -> str:
    """``num/den`` as a percentage with one decimal (``–`` when den is 0)."""
    return "–" if den == 0 else f"{100.0 * num / den:.1f} %"


def derive(config: Config, **sections: dict[str, Any]) -> Config:
    """A validated copy of ``config`` with estimator sections updated, e.g.
    ``derive(c, maneuver={"mu_cut": 0.3})``."""
    data = config.model_dump()
    for name, fields in sections.items():
        data["estimator"][name].update(fields)
    return Config.model_validate(data)


class Clock:
    """Wall-clock time per phase (reported only in the timing section)."""

    def __init__(self) -> None:
        self.phases: dict[str, float] = {}
        self._start = time.perf_counter()

    def add(self, name: str, seconds: float) -> None:
        self.phases[name] = self.phases.get(name, 0.0) + seconds

    def total(self) -> float:
        return time.perf_counter() - self._start


# -- simulation ---------------------------------------------------------------------------------


@dataclass
class Drive:
    """One simulated drive: its frames in timestamp order and the truth."""

    program: Program
    seed: int
    frames: list[can.Message]
    truth: list[ManeuverTruth]
    series: FloatArray
    """(log time, true v, true a) at every wheel report."""
    sim_s: float
    wall_s: float
    sim_config: SimulationConfig


def simulate(program: Program, seed: int) -> Drive:
    """Run the simulator on ``program`` (default sensors), keeping every frame in memory."""
    sim_config = SimulationConfig()
    sim = Simulator(program, seed, sim_config, record_series=True)
    frames: list[can.Message] = []
    start = time.perf_counter()
    truth = sim.run(frames.append)
    wall = time.perf_counter() - start
    series = np.asarray(sim.series if sim.series is not None else [], dtype=np.float64)
    return Drive(program, seed, frames, truth, series, sim.sim_time_s, wall, sim_config)


def identical_program(n: int) -> Program:
    """``n`` identical dry crescendo brakes (fixed road, tire and profile): only the sensors'
    noise differs from one maneuver to the next."""
    surface = SurfaceSample("dry", 1.0, 36.0)
    maneuvers = tuple(
        BrakeManeuver(index=i, surface=surface, peak_demand=0.5, ramp_s=3.0, hold_s=0.5,
                      release_s=0.6, v_start_mps=25.0, cruise_s=2.0)
        for i in range(n)
    )
    return Program("identical", maneuvers, "front_left", FRONT_LEFT_SHARE, False)


# -- estimator runs -----------------------------------------------------------------------------


class GridRecorder(FrictionEstimator):
    """The estimator, also keeping the uniform-grid velocity its differentiator receives."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.grid_t: array[float] = array("d")
        self.grid_v: array[float] = array("d")

    def _step(self, t_s: float, v: float, braked: list[float], v_age: float = 0.0) -> Any:
        self.grid_t.append(t_s)
        self.grid_v.append(v)
        return super()._step(t_s, v, braked, v_age)


@dataclass
class EstimatorRun:
    """What one pass of the estimator over a drive produced."""

    events: list[dict[str, Any]]
    points: dict[int, list[tuple[float, float, float]]]
    """id(event) → the maneuver's (t, µ, s) points (only for recorded runs)."""
    lag_samples: float | None
    grid: tuple[FloatArray, FloatArray] | None
    wall_s: float
    vehicle_events: list[dict[str, Any]] = field(default_factory=list)


def _feed(processor: FrameProcessor, frames: Sequence[can.Message], record: bool
          ) -> tuple[Replayer, float]:
    replayer = Replayer(processor, record=record)
    start = time.perf_counter()
    processor.process_all(frames)
    if frames:
        processor.tick(frames[-1].timestamp)
    return replayer, time.perf_counter() - start


def _collect(replayer: Replayer, wall: float, lag: float | None,
             grid: tuple[FloatArray, FloatArray] | None = None) -> EstimatorRun:
    points: dict[int, list[tuple[float, float, float]]] = {}
    rec = replayer.recording
    if rec is not None:
        for m in rec.maneuvers:
            points[id(m.event)] = m.points
    run = EstimatorRun(list(replayer.result.events), points, lag, grid, wall)
    run.vehicle_events = list(replayer.result.vehicle_events)
    return run


def run_pipeline(drive: Drive, config: Config, config_path: Path, *, record: bool = False
                 ) -> EstimatorRun:
    """The estimator exactly as ``replay`` builds it (taps from the cache or the package,
    factory calibration), over the drive's frames."""
    with tempfile.TemporaryDirectory(prefix="roadfriction-taps-") as cache:
        pipeline = build_pipeline(config, REPO / config_path, use_state=False,
                                  tap_cache_dir=Path(cache))
    estimator = pipeline.processor.estimator
    lag = estimator.lag_samples
    replayer, wall = _feed(pipeline.processor, drive.frames, record)
    return _collect(replayer, wall, lag)


def run_with(drive: Drive, config: Config, config_path: Path,
             differentiator: StreamingDifferentiator, *, record_grid: bool = False
             ) -> EstimatorRun:
    """The same frame path with another differentiator in the estimator."""
    path = REPO / config_path
    mapping = build_input_mapping(config, path)
    output = build_output_spec(config, path)
    cls = GridRecorder if record_grid else FrictionEstimator
    estimator = cls(config.estimator, differentiator=differentiator)
    processor = FrameProcessor(estimator, mapping, output, fault_hold_s=config.can.fault_hold_s)
    replayer, wall = _feed(processor, drive.frames, False)
    grid = None
    if isinstance(estimator, GridRecorder):
        grid = (np.asarray(estimator.grid_t), np.asarray(estimator.grid_v))
    return _collect(replayer, wall, differentiator.lag_samples, grid)


# -- maneuver outcomes --------------------------------------------------------------------------


@dataclass
class Outcome:
    """The estimator's result for one true maneuver."""

    truth: ManeuverTruth
    events: list[dict[str, Any]] = field(default_factory=list)

    @property
    def cls(self) -> str:
        """The vehicle verdict: the fused vehicle event's class (the most cautious wheel's for
        runs without vehicle events)."""
        vehicle = [ev for ev in self.events if ev.get("kind") == "vehicle"]
        if vehicle:
            return str(vehicle[0]["friction_class"])
        best = "not_available"
        for ev in self.events:
            c = str(ev["friction_class"])
            if CAUTION.get(c, 0) > CAUTION[best]:
                best = c
        return best

    def first_wheel(self, wheel: str = "FL") -> dict[str, Any] | None:
        """The first event of ``wheel`` (with a trusted k if there is one)."""
        mine = [e for e in self.events if e["wheel"] == wheel]
        trusted = [e for e in mine if e["k_trusted"]]
        return trusted[0] if trusted else (mine[0] if mine else None)

    @property
    def k(self) -> float | None:
        ev = self.first_wheel()
        return float(ev["k"]) if ev is not None and ev["k_trusted"] else None

    @property
    def k_ref(self) -> float | None:
        ev = self.first_wheel()
        return float(ev["k_ref"]) if ev is not None and ev["k_ref"] is not None else None

    @property
    def error(self) -> bool:
        c = self.cls
        if self.truth.lubricated:
            return c == "high"
        return c in ("reduced", "low")


def match(truth: Sequence[ManeuverTruth], events: Iterable[dict[str, Any]]
          ) -> tuple[list[Outcome], int]:
    """Assign every event to the true maneuver it overlaps most; returns the outcomes and the
    number of events that overlap none (spurious maneuvers)."""
    outcomes = [Outcome(t) for t in truth]
    starts = np.array([t.t_start for t in truth])
    spurious = 0
    for ev in events:
        a, b = float(ev["t_start"]), float(ev["t_end"])
        i = int(np.searchsorted(starts, a))
        best, best_overlap = -1, 0.0
        for j in (i - 2, i - 1, i, i + 1):
            if 0 <= j < len(truth):
                lo = max(a, truth[j].t_start)
                hi = min(b, truth[j].t_end + 0.5)
                if hi - lo > best_overlap:
                    best, best_overlap = j, hi - lo
        if best < 0:
            spurious += 1
        else:
            outcomes[best].events.append(ev)
    return outcomes, spurious


@dataclass
class Scores:
    """Classification scores of one run."""

    n: int
    classified: int
    errors: int
    dangerous: int
    cautious: int
    wet_reduced: int
    admitted_lubricated: int
    admitted_abs: int
    """Of those, maneuvers in which the simulator's ABS engaged (the wheel reached its peak)."""
    spurious: int
    matrix: dict[str, dict[str, int]]

    @property
    def none(self) -> int:
        return self.n - self.classified

    @property
    def rate(self) -> float:
        return self.errors / self.classified if self.classified else math.nan


def score(outcomes: Sequence[Outcome], spurious: int = 0) -> Scores:
    matrix: dict[str, dict[str, int]] = {}
    classified = errors = dangerous = cautious = wet_reduced = admitted_lub = admitted_abs = 0
    for o in outcomes:
        c = o.cls
        row = matrix.setdefault(o.truth.surface, dict.fromkeys(CLASS_ORDER, 0))
        row[c] = row.get(c, 0) + 1
        if c != "not_available":
            classified += 1
        if o.error:
            errors += 1
            if o.truth.lubricated:
                dangerous += 1
            else:
                cautious += 1
                if o.truth.surface == "wet":
                    wet_reduced += 1
        if o.truth.lubricated and any(e["calibration_admitted"] for e in o.events
                                      if e.get("kind") == "vehicle"):
            admitted_lub += 1
            admitted_abs += o.truth.locked
    return Scores(len(outcomes), classified, errors, dangerous, cautious, wet_reduced,
                  admitted_lub, admitted_abs, spurious, matrix)


def score_run(drive: Drive, run: EstimatorRun) -> tuple[list[Outcome], Scores]:
    outcomes, spurious = match(drive.truth, [*run.events, *run.vehicle_events])
    return outcomes, score(outcomes, spurious)


# -- k at µcut from the recorded points ---------------------------------------------------------


def k_at_cut(points: Sequence[tuple[float, float, float]], demand: float, cut: float
             ) -> float | None:
    """The tracker's rule applied to recorded points: fit s = µ/k + δ on the points up to and
    including the first with |µ| ≥ µcut (only if the stable demand reached µcut)."""
    if demand < cut:
        return None
    pts: list[tuple[float, float]] = []
    for _, mu, s in points:
        pts.append((mu, s))
        if -mu >= cut:
            break
    else:
        return None
    fit = fit_slip_line(pts, 10, 0.04)
    return fit.k if fit.trusted else None


def truth_k(program: Program, index: int, cut: float) -> float | None:
    tire = make_tire(program.maneuvers[index].surface)
    if cut >= tire.peak_mu:
        return None
    return regression_slope(tire, cut)[0]


def quantiles(values: Sequence[float]) -> tuple[float, float, float]:
    """(25 %, median, 75 %), NaN when empty."""
    if not values:
        return math.nan, math.nan, math.nan
    q = np.percentile(np.asarray(values), [25.0, 50.0, 75.0])
    return float(q[0]), float(q[1]), float(q[2])


# -- differentiators ----------------------------------------------------------------------------


@dataclass
class Candidate:
    """One differentiator of the comparison."""

    key: str
    name: str
    params: str
    make: Callable[[], StreamingDifferentiator]
    lag: float
    """The instant the estimator aligns slip to (its ``lag_samples``)."""
    dc_lag: float
    """Low-frequency group delay: for a steadily changing acceleration the estimate refers to
    n − dc_lag."""
    group: str
    taps: FloatArray | None = None
    rms: float = math.nan
    worst: float = math.nan
    rms_ramp: float = math.nan
    worst_ramp: float = math.nan
    k_mean: float = math.nan
    k_std: float = math.nan
    k_min: float = math.nan
    k_max: float = math.nan
    k_n: int = 0
    scores: Scores | None = None


@dataclass
class GridData:
    """The uniform-grid velocity and where to judge the acceleration."""

    t: FloatArray
    v: FloatArray
    segments: list[npt.NDArray[np.int64]]
    series: FloatArray
    windows_brake: list[tuple[float, float]]
    windows_ramp: list[tuple[float, float]]
    period: float
    sensor_delay: float


def grid_data(drive: Drive, grid: tuple[FloatArray, FloatArray], period: float,
              mu_cut: float) -> GridData:
    t, v = grid
    steps = np.diff(t)
    breaks = np.nonzero(np.abs(steps - period) > 0.25 * period)[0] + 1  # t ≈ 1.8e9: ulp 2e-7
    segments = [s for s in np.split(np.arange(t.size), breaks) if s.size > 0]
    brake = [(m.t_start, m.t_end) for m in drive.truth]
    ramp = []
    for m, man in zip(drive.truth, drive.program.maneuvers, strict=True):
        frac = min(1.0, mu_cut / man.peak_demand)
        ramp.append((m.t_start, min(m.t_end, m.t_start + frac * man.ramp_s)))
    # A report is the mean speed over the last period (the speed half a period earlier), and
    # the receive timestamp adds the bus latency (uniform, mean max_delay/2).
    delay = 0.5 * drive.sim_config.wheel_period_s + 0.5 * drive.sim_config.jitter.max_delay_s
    return GridData(t, v, segments, drive.series, brake, ramp, period, delay)


def estimates(cand: Candidate, g: GridData) -> tuple[FloatArray, FloatArray]:
    """(time each estimate refers to, acceleration estimate in m/s²) over the whole grid."""
    ts: list[FloatArray] = []
    ys: list[FloatArray] = []
    for seg in g.segments:
        x = g.v[seg]
        tt = g.t[seg]
        if cand.taps is not None:
            m = cand.taps.size
            if x.size < m:
                continue
            y = np.convolve(x, cand.taps, mode="valid")
            ts.append(tt[m - 1:])
            ys.append(y)
        else:
            f = cand.make()
            out_t: list[float] = []
            out_y: list[float] = []
            for ti, xi in zip(tt.tolist(), x.tolist(), strict=True):
                yi = f.push(xi)
                if yi is not None:
                    out_t.append(ti)
                    out_y.append(yi)
            ts.append(np.asarray(out_t))
            ys.append(np.asarray(out_y))
    t_all = np.concatenate(ts) if ts else np.zeros(0)
    y_all = np.concatenate(ys) if ys else np.zeros(0)
    return t_all - cand.lag * g.period, y_all / g.period


def _in_windows(t: FloatArray, windows: Sequence[tuple[float, float]]) -> npt.NDArray[np.bool_]:
    lo = np.array([w[0] for w in windows])
    hi = np.array([w[1] for w in windows])
    i = np.searchsorted(lo, t, side="right") - 1
    ok = i >= 0
    out = np.zeros(t.size, dtype=bool)
    out[ok] = t[ok] <= hi[i[ok]]
    return out


def accel_errors(cand: Candidate, g: GridData) -> tuple[float, float, float, float]:
    """RMS and worst |error| of the acceleration over the brakes, and over the ramps up to µcut
    (the part k is fitted from); each estimate compared with the true acceleration at the
    instant the estimator assigns to it."""
    t, a = estimates(cand, g)
    truth = np.interp(t - g.sensor_delay, g.series[:, 0], g.series[:, 2])
    err = a - truth
    out = []
    for windows in (g.windows_brake, g.windows_ramp):
        e = err[_in_windows(t, windows)]
        out += [float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))] if e.size else [
            math.nan, math.nan]
    return out[0], out[1], out[2], out[3]


def fir_candidate(key: str, name: str, params: str, taps: npt.ArrayLike, group: str,
                  lag: float | None = None) -> Candidate:
    w = np.asarray(taps, dtype=np.float64)
    dc = diffs.fir_lag(w)
    align = dc if lag is None else lag
    return Candidate(key, name, params, lambda: StreamingFIR(w.tolist(), align), align, dc, group,
                     taps=w)


def quiet_design(length: int, d2: float, sigma2: float, delay: int) -> FloatArray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(design_ofd(length, d2, sigma2, delay).taps, dtype=np.float64)


def k_spread(cand: Candidate, run: EstimatorRun) -> None:
    ks = [float(e["k"]) for e in run.events if e["wheel"] == "FL" and e["k_trusted"]]
    cand.k_n = len(ks)
    if ks:
        arr = np.asarray(ks)
        cand.k_mean = float(arr.mean())
        cand.k_std = float(arr.std(ddof=1)) if arr.size > 1 else math.nan
        cand.k_min = float(arr.min())
        cand.k_max = float(arr.max())


# -- figures ------------------------------------------------------------------------------------


def new_figure(width: float, height: float, ncols: int = 1, nrows: int = 1) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def save(fig: Any, out: Path, name: str) -> str:
    fig.tight_layout()
    fig.savefig(out / name, dpi=DPI, metadata={"Software": None})
    return name


def fig_mu_slip(out: Path, outcomes: Sequence[Outcome], run: EstimatorRun) -> str:
    fig, axes = new_figure(11.0, 4.6, ncols=2)
    raw, binned = axes[0]
    bins = np.arange(0.0, 0.8001, 0.025)
    for surface in ("dry", "soapy"):
        mus: list[float] = []
        slips: list[float] = []
        ramp_mu: list[float] = []
        ramp_s: list[float] = []
        for o in outcomes:
            if o.truth.surface != surface:
                continue
            ev = o.first_wheel()
            if ev is None:
                continue
            pts = run.points.get(id(ev), [])
            # The ramp up to the stable demand (the ABS cycling beyond it is not binned).
            peak = int(np.argmax([-p[1] for p in pts])) if pts else 0
            for i, (_, mu, sl) in enumerate(pts):
                mus.append(-mu)
                slips.append(-sl)
                if i <= peak and -mu <= float(ev["friction_demand"]) + 1e-9:
                    ramp_mu.append(-mu)
                    ramp_s.append(-sl)
        if not mus:
            continue
        colour = SURFACE_COLOURS[surface]
        n_man = sum(1 for o in outcomes if o.truth.surface == surface)
        raw.plot(slips, mus, ".", ms=1.0, alpha=0.25, color=colour, rasterized=True)
        raw.plot([], [], ".", color=colour, label=f"{surface} ({n_man} maneuvers)")
        m = np.asarray(ramp_mu)
        s = np.asarray(ramp_s)
        idx = np.digitize(m, bins)
        centres, means = [], []
        for b in range(1, bins.size):
            sel = idx == b
            if np.count_nonzero(sel) >= 20:
                centres.append(0.5 * (bins[b - 1] + bins[b]))
                means.append(float(np.mean(s[sel])))
        binned.plot(means, centres, "o-", ms=3, color=colour, label=f"{surface}: bin means")
    for ax in (raw, binned):
        ax.set_xlim(-0.005, 0.05)
        ax.set_ylim(0.0, 0.8)
        ax.set_xlabel("slip −s")
        ax.set_ylabel("friction demand −µ")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    raw.set_title("Estimated (µ, s) points of the braked wheel")
    binned.set_title("Mean slip per µ bin (0.025), ramps up to the stable demand")
    return save(fig, out, "thesis_mu_slip.png")


def fig_k_cut(out: Path, table: dict[str, dict[float, tuple[list[float], list[float]]]]) -> str:
    fig, axes = new_figure(10.0, 7.0, nrows=2)
    for row, (label, which) in enumerate((("truth tire curve (regression_slope)", 1),
                                          ("estimated (µ, s) points", 0))):
        ax = axes[row][0]
        for surface, per_cut in table.items():
            cuts = [c for c in CUTS if per_cut[c][which]]
            q = [quantiles(per_cut[c][which]) for c in cuts]
            colour = SURFACE_COLOURS[surface]
            ax.plot(cuts, [x[1] for x in q], "o-", color=colour, label=f"{surface}: median")
            ax.fill_between(cuts, [x[0] for x in q], [x[2] for x in q], color=colour,
                            alpha=0.2, label=f"{surface}: 25–75 %")
        ax.set_title(f"k_µcut against µcut — {label}")
        ax.set_xlabel("µcut")
        ax.set_ylabel("k_µcut")
        ax.set_ylim(0.0, 50.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    return save(fig, out, "thesis_k_mucut.png")


def fig_mumax_k(out: Path, outcomes: Sequence[Outcome], k_star: float, ratio: float) -> str:
    fig, axes = new_figure(11.0, 4.6, ncols=2)
    ax_k, ax_r = axes[0]
    for surface, colour in SURFACE_COLOURS.items():
        sel = [o for o in outcomes if o.truth.surface == surface and o.k is not None]
        if not sel:
            continue
        ks = [o.k for o in sel]
        rs = [o.k / o.k_ref for o in sel if o.k is not None and o.k_ref]
        mu = [o.truth.mu_max for o in sel]
        ax_k.plot(ks, mu, "D", ms=4, color=colour, alpha=0.7, label=surface)
        ax_r.plot(rs, mu, "D", ms=4, color=colour, alpha=0.7, label=surface)
    ax_k.axvline(ratio * k_star, color="k", ls="--",
                 label=f"{ratio:.0%} of k* = {k_star:.1f} (final)")
    ax_r.axvline(ratio, color="k", ls="--", label=f"k_0.4 / k* = {ratio}")
    ax_k.set_xlabel("k_0.4 (estimated)")
    ax_r.set_xlabel("k_0.4 / k* in force at the maneuver")
    for ax in (ax_k, ax_r):
        ax.set_ylabel("µmax (truth)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    ax_k.set_title("µmax against k_0.4 (figure 5.5)")
    ax_r.set_title("The classification: ratio to k*")
    return save(fig, out, "thesis_mumax_k04.png")


def fig_drift_k(out: Path, cal: Sequence[Outcome], nocal: Sequence[Outcome], ratio: float
                ) -> str:
    fig, axes = new_figure(10.0, 4.6)
    ax = axes[0][0]
    idx = [o.truth.index for o in cal]
    ax.plot(idx, [o.truth.k_true.get("0.4", math.nan) for o in cal], ":", color="k",
            label="true k_0.4 of the tire")
    ax.plot([o.truth.index for o in cal if o.k is not None],
            [o.k for o in cal if o.k is not None], "D", ms=3, color="#1f77b4",
            label="each maneuver's k_0.4")
    ax.plot(idx, [o.k_ref if o.k_ref is not None else math.nan for o in cal], "-",
            color="#ff7f0e", label="k* (self-calibrated)")
    ax.plot(idx, [o.k_ref if o.k_ref is not None else math.nan for o in nocal], "-",
            color="#7f7f7f", label="k* without self-calibration (factory)")
    ax.plot(idx, [ratio * o.k_ref if o.k_ref is not None else math.nan for o in cal], "--",
            color="#ff7f0e", lw=0.8, label=f"{ratio:.0%} of self-calibrated k*")
    ax.set_xlabel("maneuver")
    ax.set_ylabel("k")
    ax.set_title("Drift drive: the tire's slope falls to half (figure 5.8)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save(fig, out, "thesis_drift_kstar.png")


def running_rate(outcomes: Sequence[Outcome], window: int) -> list[float]:
    rates = []
    for i in range(len(outcomes)):
        sel = [o for o in outcomes[max(0, i - window + 1): i + 1] if o.cls != "not_available"]
        rates.append(100.0 * sum(o.error for o in sel) / len(sel) if sel else math.nan)
    return rates


def fig_drift_rate(out: Path, cal: Sequence[Outcome], nocal: Sequence[Outcome], window: int
                   ) -> str:
    fig, axes = new_figure(10.0, 3.8)
    ax = axes[0][0]
    idx = [o.truth.index for o in cal]
    ax.plot(idx, running_rate(cal, window), "-", color="#ff7f0e", label="self-calibrated k*")
    ax.plot(idx, running_rate(nocal, window), "-", color="#7f7f7f", label="factory k* = 30")
    ax.set_xlabel("maneuver")
    ax.set_ylabel(f"misclassified, % of the last {window}")
    ax.set_ylim(-2.0, 102.0)
    ax.set_title("Drift drive: misclassification over time (figure 5.7)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save(fig, out, "thesis_drift_misclassification.png")


def fig_differentiators(out: Path, g: GridData, shown: Sequence[Candidate],
                        sg_scan: Sequence[tuple[int, float]],
                        ofd_scan: Sequence[tuple[int, float]],
                        ofd_scan_dc: Sequence[tuple[int, float]], drive: Drive) -> str:
    fig, axes = new_figure(11.0, 7.5, nrows=2, ncols=2)
    # One dry maneuver that reaches 0.6: the estimates against the truth.
    pick = next((i for i, m in enumerate(drive.program.maneuvers)
                 if m.surface.surface == "dry" and m.peak_demand >= 0.6), 0)
    tr = drive.truth[pick]
    lo, hi = tr.t_start - 1.0, tr.t_end + 0.5
    for col, (lo_i, hi_i, title) in enumerate(((lo, hi, "whole brake"),
                                               (tr.t_end - 1.2, tr.t_end + 0.3, "release"))):
        ax = axes[0][col]
        sel = (g.series[:, 0] >= lo_i) & (g.series[:, 0] <= hi_i)
        ax.plot(g.series[sel, 0] - tr.t_start, g.series[sel, 2], "k-", lw=2.5, zorder=2,
                label="truth")
        for cand in shown:
            t, a = estimates(cand, g)
            t = t - g.sensor_delay
            s = (t >= lo_i) & (t <= hi_i)
            noisy = cand.rms > 0.5
            ax.plot(t[s] - tr.t_start, a[s], "-", lw=0.5 if noisy else 1.3,
                    alpha=0.35 if noisy else 1.0, zorder=1 if noisy else 3, label=cand.name)
        ax.set_xlabel(f"time from brake start, s (maneuver {pick})")
        ax.set_ylabel("acceleration, m/s²")
        ax.set_title(f"Estimates at the instants the estimator assigns — {title}")
        ax.grid(alpha=0.3)
        if col == 0:
            ax.legend(fontsize=7, loc="lower left")
        sel_a = g.series[sel, 2]
        if sel_a.size:
            ax.set_ylim(float(sel_a.min()) - 0.6, float(sel_a.max()) + 0.6)
    ax = axes[1][0]
    ax.plot([w for w, _ in sg_scan], [r for _, r in sg_scan], "o-", ms=3)
    ax.set_xlabel("Savitzky–Golay window (polyorder 2, delay 1)")
    ax.set_ylabel("acceleration RMS error, m/s²")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.set_title("Choosing the Savitzky–Golay window")
    ax = axes[1][1]
    ax.plot([d for d, _ in ofd_scan], [r for _, r in ofd_scan], "o-", ms=4,
            label="slip aligned at d − ½ (thesis)")
    ax.plot([d for d, _ in ofd_scan_dc], [r for _, r in ofd_scan_dc], "s-", ms=4,
            label="slip aligned at the group delay")
    ax.set_xlabel("OFD design delay d (40 taps, Δ2 2e-4, σ² 0.04)")
    ax.set_ylabel("acceleration RMS error, m/s²")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Choosing the OFD delay")
    return save(fig, out, "thesis_differentiators.png")


# -- page sections ------------------------------------------------------------------------------


def confusion_table(s: Scores, surfaces: Sequence[str], lubricated: dict[str, bool]) -> list[str]:
    head = "| truth \\ estimate | HIGH | REDUCED | LOW | not available | total |"
    lines = [head, "|---|---:|---:|---:|---:|---:|"]
    totals = dict.fromkeys(CLASS_ORDER, 0)
    for surface in surfaces:
        row = s.matrix.get(surface)
        if row is None:
            continue
        tag = "lubricated" if lubricated[surface] else "not lubricated"
        cells = [row.get(c, 0) for c in CLASS_ORDER]
        for c, v in zip(CLASS_ORDER, cells, strict=True):
            totals[c] += v
        lines.append(f"| {surface} ({tag}) | " + " | ".join(str(v) for v in cells)
                     + f" | {sum(cells)} |")
    lines.append("| **all** | " + " | ".join(str(totals[c]) for c in CLASS_ORDER)
                 + f" | {sum(totals.values())} |")
    return lines


def score_lines(s: Scores, label: str) -> list[str]:
    out = [
        f"- **Dangerous errors (lubricated road called HIGH): {s.dangerous}**",
        f"- Misclassification ({label}): **{pct(s.errors, s.classified)}** = {s.errors} of "
        f"{s.classified} maneuvers that got a class ({s.cautious} not-lubricated roads called "
        f"REDUCED/LOW, {s.dangerous} lubricated roads called HIGH); {s.none} of {s.n} got no "
        "class (not available).",
    ]
    if s.wet_reduced:
        out.append(f"- Of the cautious errors, {s.wet_reduced} are wet roads called REDUCED "
                   "(wet µmax 0.72–0.90; `service/sim/surface.py` calls that acceptable); "
                   f"without them the rate is {pct(s.errors - s.wet_reduced, s.classified)}.")
    if s.admitted_lubricated:
        out.append(f"- {s.admitted_lubricated} lubricated maneuver(s) entered the k* calibration "
                   "buffer (their estimated stable demand reached µcal)"
                   + (f", {s.admitted_abs} of them with the ABS engaged — the tracker's slip "
                      "checks did not flag the wheel unstable, and the AbsActive signal only "
                      "changes the output qualifier." if s.admitted_abs else "."))
    if s.spurious:
        out.append(f"- {s.spurious} estimator maneuver(s) matched no simulated brake.")
    return out


def wheel_lines(outcomes: Sequence[Outcome]) -> list[str]:
    """Per braked wheel on the not-lubricated roads: how its own verdicts went."""
    wheels = sorted({str(e["wheel"]) for o in outcomes for e in o.events if e["wheel"]},
                    key=lambda w: ("FL", "FR", "RL", "RR").index(w))
    lines = [
        "| wheel | not-lubricated maneuvers it classified | of them REDUCED | median k_0.4 / "
        "true k_0.4 | median k_0.4 / k* | maneuvers admitted to its calibration | last k* |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for w in wheels:
        evs = [(o, e) for o in outcomes for e in o.events if e["wheel"] == w]
        dry = [(o, e) for o, e in evs if not o.truth.lubricated
               and e["friction_class"] != "not_available"]
        reduced = sum(1 for _, e in dry if e["friction_class"] in ("reduced", "low"))
        rel = [float(e["k"]) / o.truth.k_true["0.4"] for o, e in evs
               if not o.truth.lubricated and e["k_trusted"] and "0.4" in o.truth.k_true]
        rat = [float(e["ratio"]) for o, e in evs
               if not o.truth.lubricated and e["ratio"] is not None]
        admitted = sum(1 for _, e in evs if e["calibration_admitted"])
        last = evs[-1][1]["k_ref"] if evs else None
        lines.append(
            f"| {w} | {len(dry)} | {reduced} | "
            f"{fmt(float(np.median(rel)) if rel else None, 3)} | "
            f"{fmt(float(np.median(rat)) if rat else None, 3)} | {admitted} | "
            f"{fmt(float(last) if last is not None else None, 1)} |"
        )
    return lines


def lubricated_map(drives: Iterable[Drive]) -> dict[str, bool]:
    out: dict[str, bool] = {}
    for d in drives:
        for t in d.truth:
            out[t.surface] = t.lubricated
    return out


# -- main ---------------------------------------------------------------------------------------


@dataclass
class Settings:
    maneuvers: int
    mixed: int
    drift: int
    identical: int
    seed: int
    quick: bool
    out: Path
    command: str


def parse(argv: Sequence[str] | None) -> Settings:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--maneuvers", type=int, default=None,
                   help="thesis-program brakes (default 200; --quick 14)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=REPO / "docs" / "results")
    p.add_argument("--quick", action="store_true",
                   help="CI: fewer maneuvers and differentiator variants, same code paths")
    a = p.parse_args(argv)
    n = a.maneuvers if a.maneuvers is not None else (14 if a.quick else 200)
    if n < 14:
        p.error("--maneuvers must be at least 14 (one block of 9 dry and 5 soapy brakes)")
    parts = [".venv/bin/python benchmarks/reproduce_thesis.py"]
    if a.maneuvers is not None:
        parts.append(f"--maneuvers {a.maneuvers}")
    parts.append(f"--seed {a.seed}")
    if a.quick:
        parts.append("--quick")
    return Settings(
        maneuvers=n,
        mixed=14 if a.quick else n,
        drift=20 if a.quick else 100,
        identical=10 if a.quick else 20,
        seed=a.seed,
        quick=a.quick,
        out=a.out,
        command=" ".join(parts) + " --out OUT",
    )


def main(argv: Sequence[str] | None = None) -> int:
    st = parse(argv)
    st.out.mkdir(parents=True, exist_ok=True)
    clock = Clock()
    front = load_config(REPO / FRONT_CONFIG)
    four = load_config(REPO / FOUR_WHEEL_CONFIG)
    ecfg = front.estimator
    period = ecfg.sampling.period_s
    ratio = ecfg.classifier.high_ratio
    lines: list[str] = []
    sims: dict[str, Drive] = {}

    def sim(name: str, program: Program) -> Drive:
        d = simulate(program, st.seed)
        clock.add(f"simulate {name}", d.wall_s)
        sims[name] = d
        return d

    thesis = sim("thesis", build_program("thesis", st.maneuvers, st.seed))
    n_dry = sum(1 for t in thesis.truth if t.surface == "dry")
    n_soapy = len(thesis.truth) - n_dry

    # -- thesis program through the replay pipeline, µcut 0.4 (recorded) and 0.3 -----------
    base = run_pipeline(thesis, front, FRONT_CONFIG, record=True)
    clock.add("estimator runs", base.wall_s)
    out4, sc4 = score_run(thesis, base)
    cfg3 = derive(front, maneuver={"mu_cut": 0.3})
    run3 = run_pipeline(thesis, cfg3, FRONT_CONFIG)
    clock.add("estimator runs", run3.wall_s)
    _, sc3 = score_run(thesis, run3)
    lag_used = base.lag_samples

    lines += [
        "# The thesis's results on the simulator",
        "",
        "Generated by `benchmarks/reproduce_thesis.py` (command and machine at the end). "
        "Every number below comes from simulated CAN frames run through the estimator exactly "
        "as `roadfriction replay` runs a log (`service.startup.build_pipeline` + "
        "`service.replay.Replayer`, factory calibration, no state file), with the configuration "
        f"`{FRONT_CONFIG}` (front-left braking, rear wheels as the velocity reference) unless "
        "stated otherwise. Truth comes from the simulator (`service.sim`): brush tire per "
        "maneuver, µmax and stiffness drawn from the surface presets.",
        "",
        f"Thesis program: {len(thesis.truth)} crescendo brakes of the front-left wheel in blocks "
        f"of 9 dry and 5 soapy ({n_dry} dry, {n_soapy} soapy; the thesis had 18 and 10), seed "
        f"{st.seed}, {thesis.sim_s:.0f} s of driving.",
        "",
    ]

    # -- 1. µ–slip clouds -------------------------------------------------------------------
    t0 = time.perf_counter()
    fig1 = fig_mu_slip(st.out, out4, base)
    clock.add("figures", time.perf_counter() - t0)
    n_points = sum(len(p) for p in base.points.values())
    lines += [
        "## 1. µ–slip data, dry against soapy (thesis figure 2.3)",
        "",
        f"![µ–slip clouds]({fig1})",
        "",
        f"Left: every estimated (µ, s) point of the braked wheel during its maneuvers "
        f"({n_points} points at 100 Hz, magnitudes −µ and −s as in the thesis; "
        "beyond 5 % slip — ABS cycling on soapy road — is cut off). Right: the slip averaged "
        "in µ bins of 0.025 (bins with at least 20 points). As in the thesis the two surfaces "
        "share the origin and the initial slope and separate from µ ≈ 0.2–0.3 on, where the "
        "soapy tire curve bends towards its lower peak (secant effect). The common slip offset "
        "δ is the static radius error of the braked against the reference wheels.",
        "",
    ]

    # -- 2. k_µcut against µcut ---------------------------------------------------------------
    t0 = time.perf_counter()
    kcut: dict[str, dict[float, tuple[list[float], list[float]]]] = {}
    for o in out4:
        surface = o.truth.surface
        per = kcut.setdefault(surface, {cut: ([], []) for cut in CUTS})
        ev = o.first_wheel()
        pts = base.points.get(id(ev), []) if ev is not None else []
        demand = float(ev["friction_demand"]) if ev is not None else 0.0
        for cut in CUTS:
            k_est = k_at_cut(pts, demand, cut)
            if k_est is not None:
                per[cut][0].append(k_est)
            k_tr = truth_k(thesis.program, o.truth.index, cut)
            if k_tr is not None:
                per[cut][1].append(k_tr)
    fig2 = fig_k_cut(st.out, kcut)
    clock.add("k_µcut fits and figures", time.perf_counter() - t0)
    lines += [
        "## 2. k_µcut against µcut (thesis figure 5.4)",
        "",
        f"![k against µcut]({fig2})",
        "",
        "Per maneuver, s = µ/k + δ fitted (least squares, `service.core.regression`) to the "
        "estimator's points from the start of the brake up to the first with |µ| ≥ µcut — the "
        "tracker's own rule — if the stable demand reached µcut (at least 10 points spanning "
        "0.04 in µ). Truth: `service.sim.tire.regression_slope` of that maneuver's tire curve "
        "(noise-free, uniform in µ, with δ). Median and interquartile range (n = maneuvers "
        "reaching µcut):",
        "",
        "| µcut | dry estimated | dry truth | soapy estimated | soapy truth |",
        "|---:|---|---|---|---|",
    ]
    for cut in CUTS:
        cells = []
        for surface in ("dry", "soapy"):
            for which in (0, 1):
                kvals = kcut.get(surface, {}).get(cut, ([], []))[which]
                q = quantiles(kvals)
                cells.append(f"{fmt(q[1], 1)} ({fmt(q[0], 1)}–{fmt(q[2], 1)}, n {len(kvals)})"
                             if kvals else "–")
        lines.append(f"| {cut:.2f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "As in the thesis: at small µcut k fluctuates (little excitation against the noise); "
        "from µcut ≈ 0.2 the dry slope stays put while the soapy one falls as its curve breaks "
        "towards µmax — the secant effect that makes k_0.4 informative.",
        "",
    ]

    # -- 3. µmax against k_0.4 ------------------------------------------------------------------
    k_final = next((o.k_ref for o in reversed(out4) if o.k_ref is not None), None)
    k_star_plot = k_final if k_final is not None else ecfg.classifier.k_star_factory
    t0 = time.perf_counter()
    fig3 = fig_mumax_k(st.out, out4, k_star_plot, ratio)
    clock.add("figures", time.perf_counter() - t0)
    lines += [
        "## 3. µmax against k_0.4 with the 94 % line (thesis figure 5.5)",
        "",
        f"![µmax against k_0.4]({fig3})",
        "",
        "Left: each maneuver's estimated k_0.4 (front-left wheel, trusted fits) against the "
        f"road's true µmax, with the line at {ratio:.0%} of the final self-calibrated k* "
        f"({fmt(k_star_plot, 1)}). Right: what is actually classified — k_0.4 over the k* in "
        "force when the maneuver ended (factory 30 until the calibration buffer has proving "
        "maneuvers).",
        "",
        "| surface | thesis k_0.4 | estimated k_0.4: min–max (median, n) | simulator's true "
        "k_0.4: min–max | thesis µmax | simulated µmax: min–max |",
        "|---|---|---|---|---|---|",
    ]
    for surface in ("dry", "soapy"):
        ks = [o.k for o in out4 if o.truth.surface == surface and o.k is not None]
        kt = [o.truth.k_true["0.4"] for o in out4
              if o.truth.surface == surface and "0.4" in o.truth.k_true]
        mus = [o.truth.mu_max for o in out4 if o.truth.surface == surface]
        (k_lo, k_hi), (m_lo, m_hi) = THESIS_RANGES[surface]
        lines.append(
            f"| {surface} | [{k_lo:.0f}, {k_hi:.0f}] | "
            + (f"{min(ks):.1f}–{max(ks):.1f} ({float(np.median(ks)):.1f}, {len(ks)})"
               if ks else "–")
            + f" | {fmt(min(kt) if kt else None, 1)}–{fmt(max(kt) if kt else None, 1)} | "
            f"[{m_lo:.2f}, {m_hi:.2f}] | {min(mus):.2f}–{max(mus):.2f} |"
        )
    dry_k = [o.k for o in out4 if o.truth.surface == "dry" and o.k is not None]
    soapy_k = [o.k for o in out4 if o.truth.surface == "soapy" and o.k is not None]
    dry_r = [o.k / o.k_ref for o in out4
             if o.truth.surface == "dry" and o.k is not None and o.k_ref]
    soapy_r = [o.k / o.k_ref for o in out4
               if o.truth.surface == "soapy" and o.k is not None and o.k_ref]
    lines += [
        "",
        f"Separation: the highest soapy k_0.4 is {fmt(max(soapy_k) if soapy_k else None, 1)}, "
        f"the lowest dry one {fmt(min(dry_k) if dry_k else None, 1)}; as ratios to k* the "
        f"highest soapy is {fmt(max(soapy_r) if soapy_r else None, 3)} and "
        f"{sum(r <= ratio for r in dry_r)} of {len(dry_r)} dry ratios fall at or below "
        f"{ratio}. The simulated ranges are narrower than the thesis's because one simulated "
        "drive has one tire at one temperature (the thesis's ranges span days and tires; see "
        "`service/sim/surface.py`); the ordering and the overlap-free gap at the 94 % line are "
        "what the figure reproduces.",
        "",
    ]

    # -- 4. drift ---------------------------------------------------------------------------
    drift = sim("drift", build_program("drift", st.drift, st.seed))
    run_cal = run_pipeline(drift, front, FRONT_CONFIG)
    nocal_cfg = derive(front, calibration={"mu_cal": NO_CALIBRATION_MU})
    run_nocal = run_pipeline(drift, nocal_cfg, FRONT_CONFIG)
    clock.add("estimator runs", run_cal.wall_s + run_nocal.wall_s)
    d_cal, s_cal = score_run(drift, run_cal)
    d_nocal, s_nocal = score_run(drift, run_nocal)
    window = 10
    t0 = time.perf_counter()
    fig4a = fig_drift_k(st.out, d_cal, d_nocal, ratio)
    fig4b = fig_drift_rate(st.out, d_cal, d_nocal, window)
    clock.add("figures", time.perf_counter() - t0)
    k_true = [o.truth.k_true.get("0.4", math.nan) for o in d_cal]
    lines += [
        "## 4. Tire drift and self-calibration (thesis figures 5.7 and 5.8)",
        "",
        f"Scenario `drift`, {len(drift.truth)} dry brakes (demand 0.45–0.75) while the tire's "
        f"stiffness falls linearly to half: true k_0.4 from {k_true[0]:.1f} to "
        f"{k_true[-1]:.1f}. Self-calibration: the 10 latest maneuvers with a stable demand of at "
        f"least µcal = {ecfg.calibration.mu_cal} pooled into k*. Without it: "
        f"µcal = {NO_CALIBRATION_MU} (never reached), so k* stays at the factory "
        f"{ecfg.classifier.k_star_factory:.0f}.",
        "",
        f"![k* over the drive]({fig4a})",
        "",
        f"![misclassification over the drive]({fig4b})",
        "",
        f"Misclassification (a dry road called REDUCED) per block of {window} maneuvers:",
        "",
        "| maneuvers | true k_0.4 | k* (self-calibrated) | misclassified, self-calibrated | "
        "misclassified, factory k* |",
        "|---|---|---|---|---|",
    ]
    for b in range(0, len(d_cal), window):
        blk_c = d_cal[b: b + window]
        blk_n = d_nocal[b: b + window]
        k_blk = [o.truth.k_true.get("0.4", math.nan) for o in blk_c]
        kr = [o.k_ref for o in blk_c if o.k_ref is not None]
        cls_c = [o for o in blk_c if o.cls != "not_available"]
        cls_n = [o for o in blk_n if o.cls != "not_available"]
        lines.append(
            f"| {b}–{b + len(blk_c) - 1} | {min(k_blk):.1f}–{max(k_blk):.1f} | "
            + (f"{min(kr):.1f}–{max(kr):.1f}" if kr else "–")
            + f" | {sum(o.error for o in cls_c)} of {len(cls_c)} | "
            f"{sum(o.error for o in cls_n)} of {len(cls_n)} |"
        )
    # How fast k* can follow the tire: the calibration buffer's size, on the drift and on the
    # thesis program (where a small buffer makes k* noisier).
    sens: list[tuple[int, Scores, Scores]] = []
    for buf in (10, 3) if st.quick else (10, 5, 3):
        if buf == ecfg.calibration.buffer_maneuvers:
            sens.append((buf, s_cal, sc4))
            continue
        cfg_b = derive(front, calibration={"buffer_maneuvers": buf})
        r_d = run_pipeline(drift, cfg_b, FRONT_CONFIG)
        r_t = run_pipeline(thesis, cfg_b, FRONT_CONFIG)
        clock.add("estimator runs", r_d.wall_s + r_t.wall_s)
        sens.append((buf, score_run(drift, r_d)[1], score_run(thesis, r_t)[1]))
    half = d_cal[len(d_cal) // 2:]
    lag_ratio = [o.k_ref / o.truth.k_true["0.4"] for o in half
                 if o.k_ref is not None and "0.4" in o.truth.k_true]
    lag_med = float(np.median(lag_ratio)) if lag_ratio else None
    admitted = sum(1 for o in d_cal if any(e["calibration_admitted"] for e in o.events
                                           if e.get("kind") == "vehicle"))
    span = ecfg.calibration.buffer_maneuvers * len(d_cal) / max(1, admitted)
    lines += [
        "",
        f"Whole drive: self-calibrated {pct(s_cal.errors, s_cal.classified)} "
        f"({s_cal.errors} of {s_cal.classified}), factory k* "
        f"{pct(s_nocal.errors, s_nocal.classified)} ({s_nocal.errors} of "
        f"{s_nocal.classified}). Without calibration the 94 % line stays at "
        f"{ratio * ecfg.classifier.k_star_factory:.1f} while the tire's slope falls below it, "
        "and dry roads are called REDUCED once the falling k_0.4 crosses that line (only "
        "brakes beyond the 0.71 HIGH bound still say HIGH, on demand alone); the calibrated k* "
        "follows the tire, as in figure 5.8, but behind it: over the second half of the drive "
        f"the median k* is {fmt(lag_med, 3)} × the tire's true k_0.4, against a margin of "
        f"{100 * (1 - ratio):.0f} % below k* for HIGH. The buffer pools the last "
        f"{ecfg.calibration.buffer_maneuvers} proving maneuvers and {admitted} of the "
        f"{len(d_cal)} brakes proved the road (stable demand ≥ µcal), so k* pools about the last "
        f"{span:.0f} brakes while the slope falls by "
        f"{abs(k_true[-1] - k_true[0]) / max(1, len(k_true) - 1):.2f} per brake; the "
        "maneuver-to-maneuver scatter of k_0.4 (±5.5 % stiffness, ±10 % µmax per draw) "
        "comes on top.",
        "",
        "Calibration buffer size (`calibration.buffer_maneuvers`), misclassification at µcut "
        "0.4:",
        "",
        "| buffer | drift drive | thesis program (dangerous) |",
        "|---:|---|---|",
        *[f"| {b} | {pct(sd.errors, sd.classified)} ({sd.errors} of {sd.classified}) | "
          f"{pct(stt.errors, stt.classified)} ({stt.errors} of {stt.classified}; "
          f"{stt.dangerous}) |" for b, sd, stt in sens],
        "",
        "A shorter buffer follows the drift faster but makes k* noisier on a steady tire: no "
        "buffer size fixes both at this drift rate (half the slope in "
        f"{len(drift.truth)} brakes; figure 5.8: in 100).",
        "",
    ]

    # -- 5. confusion matrices --------------------------------------------------------------
    mixed = sim("mixed", build_program("mixed", st.mixed, st.seed))
    mix4 = run_pipeline(mixed, four, FOUR_WHEEL_CONFIG)
    four3 = derive(four, maneuver={"mu_cut": 0.3})
    mix3 = run_pipeline(mixed, four3, FOUR_WHEEL_CONFIG)
    clock.add("estimator runs", mix4.wall_s + mix3.wall_s)
    mixed_out4, sm4 = score_run(mixed, mix4)
    _, sm3 = score_run(mixed, mix3)
    lub = lubricated_map([thesis, mixed])
    mixed_counts = {s: sum(1 for t in mixed.truth if t.surface == s) for s in ("dry", "wet",
                                                                             "soapy")}
    lines += [
        "## 5. Confusion matrices",
        "",
        "Truth per simulated maneuver: lubricated (soapy) or not (dry, wet). The estimate of a "
        "maneuver is its vehicle verdict, fused over the braked wheels (`service/core/fusion.py`; "
        "`docs/results/production.md` scores it with the production programs); a maneuver "
        "that gives no class (demand below µcut without instability, or "
        "too little excitation) is *not available*. Misclassification = not-lubricated roads "
        "called REDUCED/LOW plus lubricated roads called HIGH, over the maneuvers that got a "
        "class. DANGEROUS = a lubricated road called HIGH. "
        "LOW needs `classifier.low_ratio`, which the configurations leave unset.",
        "",
        f"### Thesis program, µcut 0.4 ({len(thesis.truth)} maneuvers, `{FRONT_CONFIG}`)",
        "",
        *confusion_table(sc4, ("dry", "soapy"), lub),
        "",
        *score_lines(sc4, "µcut 0.4"),
        "",
        "### Thesis program, µcut 0.3",
        "",
        *confusion_table(sc3, ("dry", "soapy"), lub),
        "",
        *score_lines(sc3, "µcut 0.3"),
        "",
        f"### Mixed program, four-wheel braking, µcut 0.4 ({len(mixed.truth)} maneuvers: "
        f"{mixed_counts['dry']} dry, {mixed_counts['wet']} wet, {mixed_counts['soapy']} soapy; "
        f"`{FOUR_WHEEL_CONFIG}`, ground-speed sensor, demands 0.25–0.8)",
        "",
        *confusion_table(sm4, ("dry", "wet", "soapy"), lub),
        "",
        *score_lines(sm4, "µcut 0.4"),
        "",
        "Per wheel (µcut 0.4; each wheel has its own tracker and is compared with k*·e^{bᵢ}, "
        "its factor against the front axle; the vehicle verdict fuses them):",
        "",
        *wheel_lines(mixed_out4),
        "",
        *(["µcal = 0.6 proves only µmax ≥ 0.6, and the soapy preset reaches µmax 0.70 (the "
        "thesis's soapy road 0.75); in the mixed program soapy brakes are driven into the "
        "ABS, where the front wheels are held at their peak while the rear ones take more than "
        "their configured share, so the fixed brake shares overstate the front µ. Such "
        "maneuvers pass as proving a dry road and pull the front wheels' k* down (compare "
        "the last k* with the true dry k_0.4 of about 30), which narrows the gap between "
        "soapy k_0.4 and the 94 % line.", ""] if sm4.admitted_lubricated else []),
        "### Mixed program, µcut 0.3",
        "",
        *confusion_table(sm3, ("dry", "wet", "soapy"), lub),
        "",
        *score_lines(sm3, "µcut 0.3"),
        "",
    ]
    target_ok = sc4.dangerous == 0 and sc4.classified > 0 and sc4.rate <= 0.05
    lines += [
        f"Target on the thesis program at µcut 0.4 (≤ 5 % misclassified, no dangerous error): "
        f"**{'met' if target_ok else 'NOT met'}** ({pct(sc4.errors, sc4.classified)}, "
        f"{sc4.dangerous} dangerous"
        + ("" if len(thesis.truth) >= 200 else f"; on {len(thesis.truth)} maneuvers, the target "
           "is stated for at least 200") + ").",
        "",
    ]

    # -- 6. differentiators -------------------------------------------------------------------
    t_diff = time.perf_counter()
    # The default design as the estimator gets it (shipped with the package).
    design, _ = TapCache(None).get_or_design(ecfg.differentiator)
    ofd_taps = np.asarray(design.taps, dtype=np.float64)
    est_wall = 0.0
    nominal = 0.5
    dc1 = diffs.fir_lag(ofd_taps)
    ofd_dc = fir_candidate("ofddc", "OFD d = 1 aligned at its group delay",
                           f"the default taps, slip aligned at {dc1:.2f} samples", ofd_taps, "C")
    # This run also records the uniform-grid velocity every differentiator is judged on.
    grid_run = run_with(thesis, front, FRONT_CONFIG, ofd_dc.make(), record_grid=True)
    est_wall += grid_run.wall_s
    assert grid_run.grid is not None
    g = grid_data(thesis, grid_run.grid, period, ecfg.maneuver.mu_cut)
    v_all = g.v
    sigma2_meas = float(np.var(np.concatenate([np.diff(v_all[s], 3) for s in g.segments
                                               if s.size > 3])) / 20.0)

    fd = fir_candidate("fd", "finite difference", "x[n] − x[n−1]",
                       diffs.finite_difference(3, 1), "A")
    cands: list[Candidate] = [fd]
    if not st.quick:  # at lag ½ it is the finite difference (τ = 0)
        dirty0 = diffs.dirty_derivative_for_lag(nominal)
        cands.append(Candidate("dirty", "dirty derivative", "τ = 0 (the only τ with lag ½)",
                               lambda: diffs.dirty_derivative_for_lag(nominal), nominal,
                               dirty0.lag_samples, "A"))
    sg_windows = list(range(3, 81)) if not st.quick else [3, 5, 8, 12, 16, 20, 25, 30, 40, 50,
                                                           60]
    sg_scan: list[tuple[int, float]] = []
    for w in sg_windows:
        c = fir_candidate("sg", "Savitzky–Golay", "", diffs.savitzky_golay(w, 1, 2), "A")
        sg_scan.append((w, accel_errors(c, g)[0]))
    sg_best = min(sg_scan, key=lambda x: (x[1], x[0]))[0]
    sg = fir_candidate("sg", "causal Savitzky–Golay",
                       f"polyorder 2, delay 1, window {sg_best} (best of {sg_windows[0]}–"
                       f"{sg_windows[-1]})", diffs.savitzky_golay(sg_best, 1, 2), "A")
    cands.append(sg)
    kal = diffs.kalman_for_lag(nominal)
    cands.append(Candidate("kalman", "steady-state Kalman (constant velocity)",
                           f"lag ½: α = {kal.gains[0]:.3f}, β = {kal.gains[1]:.3f}",
                           lambda: diffs.kalman_for_lag(nominal), kal.lag_samples,
                           kal.lag_samples, "A"))
    ofd1 = fir_candidate("ofd1", "OFD d = 1 (default design)",
                         "40 taps, Δ2 2e-4, σ² 0.04, aligned at d − ½", ofd_taps, "A",
                         lag=nominal)
    cands.append(ofd1)
    ofd_scan: list[tuple[int, float]] = []
    ofd_scan_dc: list[tuple[int, float]] = []
    ofd_taps_by_d = {1: ofd_taps}
    for d in range(1, 6):
        if d > 1:
            ofd_taps_by_d[d] = quiet_design(40, 2e-4, 0.04, d)
        c = fir_candidate("ofd", "", "", ofd_taps_by_d[d], "B", lag=d - 0.5)
        ofd_scan.append((d, accel_errors(c, g)[0]))
        c = fir_candidate("ofd", "", "", ofd_taps_by_d[d], "B")
        ofd_scan_dc.append((d, accel_errors(c, g)[0]))
    d_best = min(ofd_scan, key=lambda x: (x[1], x[0]))[0]
    ofd_best = fir_candidate("ofdbest", f"OFD best delay (d = {d_best})",
                             f"40 taps, Δ2 2e-4, σ² 0.04, best of d = 1–5, aligned at "
                             f"d − ½ = {d_best - 0.5}", ofd_taps_by_d[d_best], "B",
                             lag=d_best - 0.5)
    cands.append(ofd_best)
    cands.append(ofd_dc)
    if not st.quick:
        dd = diffs.dirty_derivative_for_lag(dc1)
        cands.append(Candidate("dirtydc", "dirty derivative", f"τ = {dd.tau:.2f} (lag "
                               f"{dc1:.2f})", lambda: diffs.dirty_derivative_for_lag(dc1),
                               dc1, dc1, "C"))
        kal_dc = diffs.kalman_for_lag(dc1)
        cands.append(Candidate("kalmandc", "steady-state Kalman (constant velocity)",
                               f"lag {dc1:.2f}: α = {kal_dc.gains[0]:.4f}, "
                               f"β = {kal_dc.gains[1]:.5f}",
                               lambda: diffs.kalman_for_lag(dc1), dc1, dc1, "C"))
        # The OFD designed for the noise actually measured, Δ2 chosen by the same error.
        best_rt: tuple[float, float, FloatArray] | None = None
        for d2 in (5e-5, 1e-4, 2e-4, 5e-4, 1e-3):
            taps = quiet_design(40, d2, sigma2_meas, 1)
            c = fir_candidate("ofd", "", "", taps, "D")
            r = accel_errors(c, g)[0]
            if best_rt is None or r < best_rt[0]:
                best_rt = (r, d2, taps)
        assert best_rt is not None
        cands.append(fir_candidate(
            "ofdrt", "OFD d = 1 re-designed for the measured noise",
            f"40 taps, σ² {sigma2_meas:.2g} (measured), Δ2 {best_rt[1]:g} (best of 5e-5–1e-3), "
            "aligned at its group delay", best_rt[2], "D"))

    ident = sim("identical", identical_program(st.identical))
    ident_truth_k = ident.truth[0].k_true.get("0.4", math.nan)
    for c in cands:
        c.rms, c.worst, c.rms_ramp, c.worst_ramp = accel_errors(c, g)
        run_i = run_with(ident, front, FRONT_CONFIG, c.make())
        k_spread(c, run_i)
        run_t = grid_run if c is ofd_dc else run_with(thesis, front, FRONT_CONFIG, c.make())
        est_wall += run_i.wall_s + (0.0 if c is ofd_dc else run_t.wall_s)
        c.scores = score_run(thesis, run_t)[1]
    t0 = time.perf_counter()
    shown = [x for x in cands if x.key in ("fd", "sg", "kalman", "ofd1", "ofddc")]
    fig6 = fig_differentiators(st.out, g, shown, sg_scan, ofd_scan, ofd_scan_dc, thesis)
    clock.add("figures", time.perf_counter() - t0)
    clock.add("estimator runs", est_wall)
    clock.add("differentiators: designs and offline errors",
              time.perf_counter() - t_diff - est_wall - ident.wall_s)

    lines += [
        "## 6. Differentiators side by side (thesis chapter 4)",
        "",
        "The velocity (mean of the rear wheels, resampled onto the estimator's 10 ms grid) "
        "differentiated by each method, every one inside the same estimator "
        "(`FrictionEstimator(config, differentiator=...)`, same frames, same frame path), which "
        "aligns slip and velocity to the method's `lag_samples`. Columns:",
        "",
        "- *lag*: the instant, in samples before the newest, that the estimator pairs the "
        "estimate with; *group delay*: the low-frequency group delay (for FIR taps "
        "`differentiators.fir_lag` = −½·Σ i²·wᵢ) — for a steadily changing acceleration the "
        "estimate really refers to n − group delay.",
        "- *accel RMS / worst*: error against the simulator's true acceleration at the "
        "instant the estimator assigns to the estimate (minus the sensor's own "
        f"{1000 * g.sensor_delay:.1f} ms: a report is the mean speed over the last 10 ms, plus "
        f"the mean bus latency), over all {len(thesis.truth)} brakes of the thesis program "
        "(ABS cycling included) and over the ramps up to |µ| = 0.4 (what k_0.4 is fitted from).",
        f"- *k_0.4 on identical maneuvers*: {st.identical} identical dry brakes (µmax 1.0, "
        f"stiffness 36, demand 0.5 over 3 s; true k_0.4 {ident_truth_k:.2f}): mean, standard "
        "deviation and range of the estimated k_0.4; only the sensor noise differs.",
        "- *misclassified*: on the thesis program at µcut 0.4 with self-calibration "
        "(dangerous errors in brackets).",
        "",
        "| group | method | parameters | lag | group delay | accel RMS / worst, m/s² (brakes) "
        "| accel RMS / worst (ramps to 0.4) | k_0.4 mean ± std [min, max] | misclassified "
        "(dangerous) |",
        "|---|---|---|---:|---:|---|---|---|---|",
    ]
    for c in cands:
        sco = c.scores
        assert sco is not None
        lines.append(
            f"| {c.group} | {c.name} | {c.params} | {c.lag:.2f} | {c.dc_lag:.2f} | "
            f"{fmt(c.rms, 3)} / {fmt(c.worst, 2)} | {fmt(c.rms_ramp, 3)} / "
            f"{fmt(c.worst_ramp, 2)} | {fmt(c.k_mean, 2)} ± {fmt(c.k_std, 2)} "
            f"[{fmt(c.k_min, 1)}, {fmt(c.k_max, 1)}] (n {c.k_n}) | "
            f"{pct(sco.errors, sco.classified)} ({sco.dangerous}) |"
        )
    ofd_rows = [c for c in cands if c.key in ("ofd1", "ofddc")]
    used = min(ofd_rows, key=lambda c: abs(c.lag - (lag_used if lag_used is not None else 0.5)))
    noisy = [c for c in cands if c.rms > 0.5]
    best_std = min(cands, key=lambda c: c.k_std if math.isfinite(c.k_std) else math.inf)
    metrics: list[tuple[str, Callable[[Candidate], float], int]] = [
        ("acceleration RMS over the brakes, m/s²", lambda c: c.rms, 3),
        ("acceleration RMS on the ramps to 0.4, m/s²", lambda c: c.rms_ramp, 3),
        ("worst acceleration error over the brakes, m/s²", lambda c: c.worst, 2),
        ("k_0.4 std on identical brakes", lambda c: c.k_std, 2),
        (f"k_0.4 bias on identical brakes (true {ident_truth_k:.2f})",
         lambda c: abs(c.k_mean - ident_truth_k), 2),
        ("misclassified on the thesis program, %",
         lambda c: 100.0 * c.scores.rate if c.scores is not None else math.nan, 1),
    ]
    verdict_rows = []
    ofd_best_everywhere = True
    for label, value, digits in metrics:
        scored = [(value(c), c) for c in cands if math.isfinite(value(c))]
        low = min(v for v, _ in scored)
        tol = 0.5 * 10.0 ** -digits  # equal as printed: a tie
        winners = [c for v, c in scored if v <= low + tol or fmt(v, digits) == fmt(low, digits)]
        mine = value(used)
        is_best = used in winners
        ofd_best_everywhere &= is_best
        names = "; ".join(f"{c.group}: {c.name}" for c in winners)
        verdict_rows.append(f"| {label} | {fmt(mine, digits)} | "
                            f"{'yes' if is_best else 'no'} | {names} ({fmt(low, digits)}) |")
    lines += [
        "",
        "Groups: **A** — at the OFD d = 1's nominal delay, ½ sample (5 ms), as the thesis "
        "states it: the finite difference, Savitzky–Golay with polyorder ≥ 2 and the Kalman "
        "filter reach it exactly; the dirty derivative only with τ = 0, where it *is* the "
        "finite difference (it cannot smooth at this delay); the OFD reaches it only "
        "nominally — its estimate of a steadily changing acceleration refers to "
        f"{dc1:.1f} samples back whatever d is. **B** — the OFD's best design delay d ≤ 5 "
        "(≤ 50 ms) by acceleration RMS, slip aligned at d − ½. "
        f"**C** — equal *true* delay: the default OFD's group delay, {dc1:.2f} samples "
        f"({10 * dc1:.0f} ms)"
        + (", with the dirty derivative and the Kalman filter tuned to the same delay. "
           if not st.quick else " (the dirty derivative and Kalman filter at this delay, and "
           "group D, only in the full run). ")
        + ("**D** — the OFD designed for the noise this sensor really has. " if not st.quick
           else "")
        + f"The estimator currently aligns the default OFD at {fmt(lag_used, 2)} samples "
        f"(row “{used.group}: {used.name}”).",
        "",
        "**Is the OFD the best?** The OFD as the estimator uses it (row "
        f"“{used.group}: {used.name}”) against the best row of the table, per column:",
        "",
        "| column | OFD as used | best? | best row (value) |",
        "|---|---:|---|---|",
        *verdict_rows,
        "",
        ("It is best (or tied) in every column. " if ofd_best_everywhere else
         "It is not the best in every column, honestly: ")
        + "why the columns come out as they do —",
        "",
        f"- The OFD minimises the *worst-case* error over all signals whose second difference "
        f"is bounded (problem 4.11), designed with the thesis's σ² = 0.04 (m/s)². This "
        f"simulator's rear-wheel velocity noise is σ² ≈ {sigma2_meas:.2g} (m/s)² (third "
        f"differences), about {0.04 / sigma2_meas:.0f}× smaller, so the default design "
        f"smooths far more than the noise needs: {dc1:.1f} samples of true delay instead of "
        f"the nominal ½. Judged at ½ sample, where the thesis places it, its acceleration RMS "
        f"error is {fmt(ofd1.rms, 3)} m/s²; judged at its group delay, {fmt(used.rms, 3)}.",
        "- Savitzky–Golay with polyorder 2 is exact on parabolas — constant jerk, which is "
        "what a crescendo ramp is — so it keeps its ½-sample delay on the ramps and pays only "
        "noise; the minimax OFD is exact on ramps only. On these smooth test signals the "
        "polynomial fit therefore wins on acceleration error at a truly equal ½-sample "
        "delay; the OFD's guarantee is for the worst signal of its class, not the typical one.",
        "- k_0.4, not the acceleration, is what is classified: noise in µ (the regressor) "
        "biases a least-squares slope and spreads it, so heavy smoothing pays once slip is "
        "aligned to the instant the estimate really refers to: the tightest k_0.4 comes from "
        f"{best_std.group}: {best_std.name} ({best_std.params}; std {fmt(best_std.k_std, 2)}), "
        f"while {sg.name} at ½ sample spreads it to {fmt(sg.k_std, 2)} despite its small "
        "acceleration error."
        + ("" if st.quick else " At equal true delay the Kalman filter and the OFD are "
           "practically the same filter; the single-pole dirty derivative is noisier and "
           "biases k up."),
    ]
    redesigned = next((c for c in cands if c.key == "ofdrt"), None)
    if redesigned is not None and redesigned.scores is not None and used.scores is not None:
        lines.append(
            f"- Designed for the noise this sensor really has (group D: {redesigned.params}) "
            f"the OFD smooths less (group delay {redesigned.dc_lag:.1f} samples instead of "
            f"{used.dc_lag:.1f}): acceleration RMS {fmt(redesigned.rms, 3)} against "
            f"{fmt(used.rms, 3)}, k_0.4 {fmt(redesigned.k_mean, 2)} ± "
            f"{fmt(redesigned.k_std, 2)} against {fmt(used.k_mean, 2)} ± {fmt(used.k_std, 2)}, "
            f"misclassified {pct(redesigned.scores.errors, redesigned.scores.classified)} "
            f"against {pct(used.scores.errors, used.scores.classified)} — the configured "
            "σ² = 0.04 is the thesis's sensor, not this one; tuning the OFD's design inputs "
            "to the installation is part of \"tuning it as well as it can be\".")
    lines.append(
        f"- One maneuver is {100.0 / len(thesis.truth):.1f} % of the thesis program: "
        "misclassification differences of a few maneuvers between rows are within chance.")
    if noisy:
        lines.append(
            "- " + ", ".join(sorted({c.name for c in noisy}))
            + f" at ½ sample: µ noise of about ±{max(c.rms for c in noisy) / 9.81:.2f} "
            "breaks the maneuver segmentation (few or no trusted k on the identical brakes) "
            "and lets noise spikes \"prove\" a stable demand above the 0.71 HIGH bound — hence "
            "the dangerous errors: no usable estimate at 5 ms delay without smoothing.")
    lines += [
        "",
        f"![differentiators]({fig6})",
        "",
    ]

    # -- 7. reproduction ------------------------------------------------------------------
    lines += [
        "## 7. Reproduction",
        "",
        f"- Command: `{st.command}`, where `OUT` is the output directory (the page in the "
        "repository is `docs/results/thesis.md`); `--quick` is the CI variant.",
        f"- Seed {st.seed} for every drive (thesis {len(thesis.truth)}, drift {len(drift.truth)}, "
        f"mixed {len(mixed.truth)}, identical block {len(ident.truth)} maneuvers); the same "
        "arguments regenerate this page byte for byte above the timing section.",
        "- Simulator defaults (`SimulationConfig()`): 2 ms integration, 50-tooth wheel "
        "sensors reporting every 10 ms, 0.2 % tooth spacing error, 0.01 km/h resolution, "
        "0.1 % radius errors, receive jitter up to 0.8 ms, brush tire.",
        f"- Estimator configuration: `{FRONT_CONFIG}` (thesis, drift, differentiators) and "
        f"`{FOUR_WHEEL_CONFIG}` (mixed); µcut 0.3 and \"no self-calibration\" (µcal "
        f"{NO_CALIBRATION_MU}) are validated copies of them.",
        "",
    ]

    # -- timing (the only part that may differ between runs) --------------------------------
    sim_s = sum(d.sim_s for d in sims.values())
    sim_wall = sum(d.wall_s for d in sims.values())
    total = clock.total()
    lines += [
        TIMING_HEADING,
        "",
        "This section alone changes from run to run.",
        "",
        f"- Machine: {platform.platform()}, {platform.machine()}, "
        f"{os.cpu_count()} logical CPUs, Python {platform.python_version()} "
        f"({platform.python_implementation()}).",
        f"- Simulation: {sim_s:.0f} s of driving in {sim_wall:.1f} s wall: "
        f"**{sim_s / sim_wall:.0f}× real time** (target ≥ 50×).",
        f"- Estimator: {len(thesis.frames)} frames of the thesis program in "
        f"{base.wall_s:.2f} s with recording "
        f"({thesis.sim_s / base.wall_s:.0f}× real time), {run3.wall_s:.2f} s without.",
        f"- Total run time: {total:.1f} s.",
        "",
        "| phase | wall, s |",
        "|---|---:|",
        *[f"| {k} | {v:.1f} |" for k, v in clock.phases.items()],
        "",
    ]
    (st.out / PAGE).write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {st.out / PAGE} in {total:.1f} s "
          f"(thesis µcut 0.4: {pct(sc4.errors, sc4.classified)}, {sc4.dangerous} dangerous)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
