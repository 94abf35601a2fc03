"""The report's figures, drawn on matplotlib's Agg canvas (no display, no pyplot state).

matplotlib is imported inside the functions, never at module level, so that importing
:mod:`service.report` works without it; :func:`require_matplotlib` turns its absence into a
:class:`service.errors.UsageError`.

Sign convention of the µ–slip figures: braking slip s and µ are negative (``docs/
architecture.md``); the figures plot the braking magnitudes −s and −µ so that the curve lies in
the first quadrant as in the thesis. The per-maneuver fit s = µ/k + δ becomes −s = (−µ)/k − δ.
Every other figure keeps the real signs. Time axes are seconds relative to one origin (the first
timestamp of the recording), noted in the axis label.
"""

from __future__ import annotations

import importlib
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from service.core.classifier import FrictionClass
from service.core.qualifier import Qualifier
from service.errors import UsageError

if TYPE_CHECKING:
    from service.replay import ManeuverTrace, Recording

MATPLOTLIB_MISSING = "the report needs matplotlib: pip install 'roadfriction[plot]'"

DPI = 100
WIDTH_IN = 9.0
MANEUVERS_PER_FIGURE = 12
SLIP_VIEW = 0.25
"""Right edge of the µ–slip figures' slip axis when points go further (a locked wheel has
−s = 1 and would squash the linear part into a sliver)."""

PALETTE = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
    "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "#393b79", "#637939",
)
"""One colour per maneuver of a µ–slip figure (as many as :data:`MANEUVERS_PER_FIGURE`)."""

CLASS_COLOURS = {
    "not_available": "#9e9e9e",
    "high": "#2ca02c",
    "reduced": "#ff7f0e",
    "low": "#d62728",
    "error": "#7f007f",
}
"""Colour of each friction class, keyed by the lower-case name used in the events file."""

QUALIFIER_COLOURS = {
    Qualifier.OK: "#2ca02c",
    Qualifier.NO_DATA: "#9e9e9e",
    Qualifier.NOT_WITHIN_SPEC: "#ff7f0e",
    Qualifier.FAULTY: "#7f007f",
}


FIGURE_NAME = re.compile(r"(?:mu_slip(?:_[0-9]+)?|slopes|class_timeline|velocity)\.png")
"""The names :func:`write_figures` may write: a file of such a name in a report directory that
the latest run did not write is stale (its ``mu_slip_3.png`` from a longer log) and removed."""


@dataclass(frozen=True)
class FigureFile:
    """One written figure: its file name inside the report directory, a heading for
    ``index.md`` and an optional note (e.g. that there was nothing to plot)."""

    name: str
    title: str
    note: str | None = None


def require_matplotlib() -> None:
    """Import the parts of matplotlib the report uses; :class:`UsageError` if missing."""
    try:
        for name in ("matplotlib.figure", "matplotlib.backends.backend_agg"):
            importlib.import_module(name)
    except ImportError as exc:
        raise UsageError(MATPLOTLIB_MISSING) from exc


# -- helpers ----------------------------------------------------------------------------------


def time_origin(rec: Recording) -> float | None:
    """The first timestamp of the recording (samples, published frames, maneuvers), or
    ``None`` when it holds none."""
    firsts: list[float] = []
    if len(rec.t):
        firsts.append(rec.t[0])
    if len(rec.out_t):
        firsts.append(rec.out_t[0])
    for m in rec.maneuvers:
        ts = _finite(m.event.get("t_start"))
        if ts is not None:
            firsts.append(ts)
        if m.points:
            firsts.append(m.points[0][0])
        break  # maneuvers arrive in time order: the first one suffices
    finite = [x for x in firsts if math.isfinite(x)]
    return min(finite) if finite else None


def time_label(origin: float | None) -> str:
    """The time axis label, naming the absolute origin."""
    if origin is None or origin == 0.0:
        return "t (s)"
    return f"t − {origin:.2f} s"


def _finite(x: Any) -> float | None:
    """``x`` as a float when it is a finite number, else ``None``."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    f = float(x)
    return f if math.isfinite(f) else None


def class_key(event: dict[str, Any]) -> str:
    """The event's class name (lower case), ``not_available`` when missing."""
    c = event.get("friction_class")
    return c.lower() if isinstance(c, str) else "not_available"


def _series(values: Any, n: int) -> Any:
    """The first ``n`` values of an ``array`` as a float64 numpy array."""
    return np.asarray(values, dtype=float)[:n]


def _new_figure(
    nrows: int = 1,
    *,
    height: float = 4.0,
    height_ratios: Sequence[float] | None = None,
    left_in: float = 0.8,
) -> tuple[Any, list[Any]]:
    """A figure on its own Agg canvas with ``nrows`` axes sharing x.

    Margins are fixed (``left_in`` inches for the y labels) rather than computed by a layout
    engine: constrained layout costs an extra draw per figure, which dominates a report with
    many µ–slip figures.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH_IN, height), dpi=DPI)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=left_in / WIDTH_IN, right=0.98, top=1.0 - 0.35 / height,
                        bottom=0.55 / height, hspace=0.12)
    kw: dict[str, Any] = {}
    if height_ratios is not None:
        kw["gridspec_kw"] = {"height_ratios": list(height_ratios)}
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False, **kw)[:, 0]
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.5)
    return fig, list(axes)


def _no_data(ax: Any, text: str) -> None:
    """Write a centred grey note into an empty axes."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes,
            color="0.35", fontsize=12)
    ax.set_xticks([])
    ax.set_yticks([])


def _save(fig: Any, path: Path) -> None:
    fig.savefig(path, dpi=DPI)


# -- µ–slip -----------------------------------------------------------------------------------


def fit_line(trace: ManeuverTrace, mu_cut: float) -> tuple[Any, Any] | None:
    """The fit s = µ/k + δ as (−s, −µ) end points over the braking |µ| range of the
    maneuver's points up to µcut (0 … µcut when it has none); ``None`` without k or δ."""
    k = _finite(trace.event.get("k"))
    delta = _finite(trace.delta)
    if k is None or delta is None or k <= 0.0:
        return None
    mu_mag = -np.asarray([p[1] for p in trace.points], dtype=float)
    mu_mag = mu_mag[np.isfinite(mu_mag)]
    lo, hi = 0.0, mu_cut
    if mu_mag.size:
        lo = max(0.0, float(mu_mag.min()))
        hi = min(float(mu_mag.max()), mu_cut)
        if hi <= lo:
            lo, hi = 0.0, mu_cut
    m = np.array([lo, hi])
    return m / k - delta, m


def _legend_label(number: int, trace: ManeuverTrace, origin: float) -> str:
    ev = trace.event
    wheel = ev.get("wheel") or "?"
    t_end = _finite(ev.get("t_end"))
    when = f" t={t_end - origin:.1f} s" if t_end is not None else ""
    k = _finite(ev.get("k"))
    ks = f"k={k:.1f}" if k is not None else "k –"
    extra = "" if trace.points else " (no points)"
    return f"#{number} {wheel}{when} {class_key(ev)}, {ks}{extra}"


def mu_slip_figure(
    path: Path,
    chunk: Sequence[tuple[int, ManeuverTrace]],
    total: int,
    mu_cut: float,
    origin: float,
) -> None:
    """One µ–slip figure for ``chunk`` (pairs of 1-based maneuver number and trace)."""
    fig, (ax,) = _new_figure(height=5.5)
    x_max = 0.0
    for j, (number, trace) in enumerate(chunk):
        colour = PALETTE[j % len(PALETTE)]
        pts = np.asarray(trace.points, dtype=float).reshape(-1, 3)
        x, y = -pts[:, 2], -pts[:, 1]
        ok = np.isfinite(x) & np.isfinite(y)
        x, y = x[ok], y[ok]
        if x.size:
            x_max = max(x_max, float(x.max()))
        ax.plot(x, y, ".", ms=2.5, color=colour, alpha=0.7, rasterized=True,
                label=_legend_label(number, trace, origin))
        line = fit_line(trace, mu_cut)
        if line is not None:
            ax.plot(line[0], line[1], "-", lw=1.2, color=colour)
    ax.axhline(mu_cut, color="k", ls="--", lw=0.8, label=f"µcut = {mu_cut:g} (k read here)")
    if x_max > SLIP_VIEW:
        ax.set_xlim(right=SLIP_VIEW)
        ax.text(0.99, 0.99, f"points beyond −s = {SLIP_VIEW:g} not shown",
                ha="right", va="top", transform=ax.transAxes, fontsize=7, color="0.35")
    first, last = chunk[0][0], chunk[-1][0]
    ax.set_title(f"µ–slip, maneuvers {first}–{last} of {total}; lines: fit s = µ/k + δ "
                 "up to µcut", fontsize=10)
    ax.set_xlabel("braking slip −s (–)")
    ax.set_ylabel("braking friction −µ (–)")
    ax.legend(loc="lower right", fontsize=7, ncol=2, markerscale=3)
    _save(fig, path)


def mu_slip_figures(directory: Path, rec: Recording, origin: float) -> list[FigureFile]:
    """``mu_slip.png``, ``mu_slip_2.png``, …: up to :data:`MANEUVERS_PER_FIGURE` maneuvers
    each."""
    numbered = list(enumerate(rec.maneuvers, start=1))
    total = len(numbered)
    if not numbered:
        fig, (ax,) = _new_figure(height=5.5)
        _no_data(ax, "no maneuvers recorded")
        ax.set_title("µ–slip", fontsize=10)
        _save(fig, directory / "mu_slip.png")
        return [FigureFile("mu_slip.png", "µ–slip", "No maneuvers were recorded.")]
    out: list[FigureFile] = []
    for i in range(0, total, MANEUVERS_PER_FIGURE):
        chunk = numbered[i:i + MANEUVERS_PER_FIGURE]
        part = i // MANEUVERS_PER_FIGURE + 1
        name = "mu_slip.png" if part == 1 else f"mu_slip_{part}.png"
        mu_slip_figure(directory / name, chunk, total, rec.mu_cut, origin)
        out.append(FigureFile(name, f"µ–slip, maneuvers {chunk[0][0]}–{chunk[-1][0]}"))
    return out


# -- slopes -----------------------------------------------------------------------------------


def slopes_figure(directory: Path, rec: Recording, origin: float) -> FigureFile:
    """``slopes.png``: k per maneuver at its end (coloured by class), k* and the HIGH
    threshold ``high_ratio``·k* over time; NaN (not available) values are left out."""
    name, title = "slopes.png", "Slip slope k and reference k*"
    fig, (ax,) = _new_figure()
    n = min(len(rec.out_t), len(rec.out_k), len(rec.out_k_star))
    drawn = False
    if n:
        t = _series(rec.out_t, n) - origin
        k_star = _series(rec.out_k_star, n)
        k_pub = _series(rec.out_k, n)
        if np.isfinite(k_pub).any():
            ax.plot(t, k_pub, lw=0.6, color="0.6", drawstyle="steps-post",
                    label="published k")
            drawn = True
        if np.isfinite(k_star).any():
            ax.plot(t, k_star, lw=1.2, color="k", drawstyle="steps-post", label="k*")
            ax.plot(t, rec.high_ratio * k_star, lw=1.0, color="k", ls="--",
                    drawstyle="steps-post", label=f"{rec.high_ratio:g}·k* (HIGH above)")
            drawn = True
    by_class: dict[str, tuple[list[float], list[float]]] = {}
    for m in rec.maneuvers:
        k = _finite(m.event.get("k"))
        t_end = _finite(m.event.get("t_end"))
        if k is None or t_end is None:
            continue
        xs, ys = by_class.setdefault(class_key(m.event), ([], []))
        xs.append(t_end - origin)
        ys.append(k)
    for cls, (xs, ys) in sorted(by_class.items()):
        ax.plot(xs, ys, "o", ms=4, color=CLASS_COLOURS.get(cls, "k"), ls="none",
                label=f"maneuver k ({cls})")
        drawn = True
    note = None
    if drawn:
        ax.set_xlabel(time_label(origin))
        ax.set_ylabel("k (µ per unit slip)")
        ax.legend(loc="best" if n < 2000 else "upper right", fontsize=7)
    else:
        note = "No slope values were available (no maneuver reached µcut, k* not published)."
        _no_data(ax, "no slope data")
    ax.set_title(title, fontsize=10)
    _save(fig, directory / name)
    return FigureFile(name, title, note)


# -- class timeline ---------------------------------------------------------------------------


def class_timeline_figure(directory: Path, rec: Recording, origin: float) -> FigureFile:
    """``class_timeline.png``: the published class as a step plot over coloured class bands,
    the qualifier underneath."""
    name, title = "class_timeline.png", "Published friction class and qualifier"
    fig, (ax_c, ax_q) = _new_figure(
        2, height=4.5, height_ratios=(2.0, 1.0), left_in=1.3
    )
    n = min(len(rec.out_t), len(rec.out_class), len(rec.out_qualifier))
    note = None
    if n:
        t = _series(rec.out_t, n) - origin
        for fc in FrictionClass:
            ax_c.axhspan(fc - 0.4, fc + 0.4, color=CLASS_COLOURS.get(fc.name.lower(), "k"),
                         alpha=0.15, lw=0)
        for q in Qualifier:
            ax_q.axhspan(q - 0.4, q + 0.4, color=QUALIFIER_COLOURS[q], alpha=0.15, lw=0)
        ax_c.plot(t, _series(rec.out_class, n), lw=1.0, color="k", drawstyle="steps-post")
        ax_q.plot(t, _series(rec.out_qualifier, n), lw=1.0, color="k", drawstyle="steps-post")
        ax_c.set_yticks([int(c) for c in FrictionClass], [c.name for c in FrictionClass])
        ax_q.set_yticks([int(q) for q in Qualifier], [q.name for q in Qualifier])
        ax_c.set_ylim(-0.6, max(FrictionClass) + 0.6)
        ax_q.set_ylim(-0.6, max(Qualifier) + 0.6)
        ax_c.tick_params(axis="y", labelsize=7)
        ax_q.tick_params(axis="y", labelsize=7)
        ax_q.set_xlabel(time_label(origin))
    else:
        note = "No RoadFriction frames were published."
        _no_data(ax_c, "no published frames")
        _no_data(ax_q, "")
    ax_c.set_title(title, fontsize=10)
    _save(fig, directory / name)
    return FigureFile(name, title, note)


# -- velocity ---------------------------------------------------------------------------------


def velocity_figure(directory: Path, rec: Recording, origin: float) -> FigureFile:
    """``velocity.png``: ground speed v (with the observer's ±2σ band where there is one)
    against the braked wheels' speeds, and the estimated acceleration a, over time."""
    name, title = "velocity.png", "Ground speed, wheel speeds and estimated acceleration"
    fig, (ax_v, ax_a) = _new_figure(2, height=4.5)
    n = min(len(rec.t), len(rec.v), len(rec.a))
    note = None
    if n:
        t = _series(rec.t, n) - origin
        v = _series(rec.v, n)
        if len(rec.wheel_min) >= n:
            ax_v.fill_between(t, _series(rec.wheel_min, n), _series(rec.wheel_max, n),
                              color="#7f7f7f", alpha=0.35, lw=0, label="braked wheels")
        if len(rec.v_sigma) >= n:
            sig = _series(rec.v_sigma, n)
            if (sig == sig).any():
                ax_v.fill_between(t, v - 2 * sig, v + 2 * sig, color="#1f77b4", alpha=0.25,
                                  lw=0, label="ground speed ±2σ")
        ax_v.plot(t, v, lw=0.7, color="#1f77b4", label="ground speed")
        ax_v.legend(fontsize=7, loc="best")
        ax_a.plot(t, _series(rec.a, n), lw=0.7, color="#d62728")
        ax_v.set_ylabel("v (m/s)")
        ax_a.set_ylabel("a (m/s²)")
        ax_a.set_xlabel(time_label(origin))
    else:
        note = "No samples were recorded."
        _no_data(ax_v, "no samples")
        _no_data(ax_a, "")
    ax_v.set_title(title, fontsize=10)
    _save(fig, directory / name)
    return FigureFile(name, title, note)


def write_figures(directory: Path, rec: Recording, origin: float | None) -> list[FigureFile]:
    """Write every figure into ``directory``; returns them in the order of ``index.md``."""
    o = origin if origin is not None else 0.0
    return [
        *mu_slip_figures(directory, rec, o),
        slopes_figure(directory, rec, o),
        class_timeline_figure(directory, rec, o),
        velocity_figure(directory, rec, o),
    ]
