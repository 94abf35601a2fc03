"""``index.md`` of the replay report, and :func:`write_report`, which writes everything."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from service.errors import OutputError
from service.report import figures
from service.report.figures import FigureFile

if TYPE_CHECKING:
    from service.replay import Recording

MISSING = "–"

MANEUVER_COLUMNS: tuple[tuple[str, str], ...] = (
    ("t_start", "t_start"),
    ("t_end", "t_end"),
    ("wheel", "wheel"),
    ("demand", "friction_demand"),
    ("k", "k"),
    ("k_ref", "k_ref"),
    ("ratio", "ratio"),
    ("class", "friction_class"),
    ("qualifier", "qualifier"),
    ("admitted", "calibration_admitted"),
    ("n_points", "n_points"),
)
"""Columns of the maneuver table: (heading, key of the event object)."""

_DECIMALS = {"t_start": 3, "t_end": 3, "friction_demand": 3, "k": 2, "k_ref": 2, "ratio": 3}


def write_report(
    directory: Path, recording: Recording, summary: dict[str, Any],
    title: str = "roadfriction replay",
) -> Path:
    """Write the figures and ``index.md`` of ``recording`` into ``directory``.

    The directory is created with its parents if needed; an existing one is reused: the
    report's files in it are overwritten, and figures of an earlier report that this one does
    not have (``mu_slip_3.png`` of a longer log; :data:`figures.FIGURE_NAME`) are removed, so
    that the directory holds one report. Other files are left alone. Returns the path of
    ``index.md``.

    Raises:
        UsageError: matplotlib is not installed.
        OutputError: the directory cannot be created or written.
    """
    figures.require_matplotlib()
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"report directory {directory}: cannot create ({exc.strerror or exc})"
        ) from None
    origin = figures.time_origin(recording)
    index = directory / "index.md"
    try:
        written = figures.write_figures(directory, recording, origin)
        index.write_text(render_index(title, recording, summary, written, origin),
                         encoding="utf-8")
        remove_stale_figures(directory, {f.name for f in written})
    except OSError as exc:
        raise OutputError(
            f"report directory {directory}: cannot write ({exc.strerror or exc})"
        ) from None
    return index


def remove_stale_figures(directory: Path, keep: set[str]) -> list[str]:
    """Delete the regular files in ``directory`` named like a report figure but not in
    ``keep``; returns their names."""
    removed = []
    for entry in sorted(directory.iterdir()):
        if (figures.FIGURE_NAME.fullmatch(entry.name) and entry.name not in keep
                and entry.is_file() and not entry.is_symlink()):
            entry.unlink()
            removed.append(entry.name)
    return removed


# -- markdown ---------------------------------------------------------------------------------


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return text.replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def format_value(value: Any) -> str:
    """A summary or event value as table text; mappings become ``a: 1, b: 2``."""
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        if value == 0.0 or abs(value) >= 1e-4:
            return f"{value:.6f}".rstrip("0").rstrip(".")
        return f"{value:.4g}"
    if isinstance(value, Mapping):
        parts = []
        for k, v in value.items():
            inner = format_value(v)
            parts.append(f"{k}: ({inner})" if isinstance(v, Mapping) and v else f"{k}: {inner}")
        return ", ".join(parts) if parts else "none"
    if isinstance(value, list | tuple):
        return ", ".join(format_value(v) for v in value) if value else "none"
    return str(value)


def _table(headings: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(_cell(h) for h in headings) + " |",
             "| " + " | ".join("---" for _ in headings) + " |"]
    lines.extend("| " + " | ".join(_cell(c) for c in row) + " |" for row in rows)
    return lines


def summary_table(summary: Mapping[str, Any]) -> list[str]:
    """The summary dict as a two-column table, keys and values as given."""
    if not summary:
        return ["No summary values."]
    return _table(("item", "value"), ((str(k), format_value(v)) for k, v in summary.items()))


def truth_section(score: Mapping[str, Any]) -> list[str]:
    """``replay --truth``: the score against the simulator's truth (``service/scoring.py``)."""
    rate = score.get("misclassified_rate")
    cov = score.get("coverage")
    lines = [
        "## Against the truth",
        "",
        f"{score.get('maneuvers')} true maneuvers, {score.get('classified')} with a verdict; "
        f"misclassified {score.get('misclassified')} "
        f"({MISSING if rate is None else f'{100 * rate:.1f} %'}), dangerous (a lubricated road "
        f"called HIGH) {score.get('dangerous')}, coverage (true demand ≥ 0.25 with a verdict) "
        f"{MISSING if cov is None else f'{100 * cov:.1f} %'}; wrong after each change of tyre: "
        f"{format_value(score.get('wrong_after_change') or MISSING)}.",
        "",
    ]
    by_basis = score.get("by_basis") or {}
    lines += _table(("basis", "verdicts", "wrong", "dangerous"),
                    ((str(b), str(r["verdicts"]), str(r["wrong"]), str(r["dangerous"]))
                     for b, r in by_basis.items())) if by_basis else ["No verdicts."]
    lines.append("")
    confusion = score.get("confusion") or {}
    if confusion:
        classes = ("high", "reduced", "low", "not_available")
        lines += _table(("surface", *classes),
                        ((str(surf), *(str(row.get(c, 0)) for c in classes))
                         for surf, row in sorted(confusion.items())))
        lines.append("")
    rows = score.get("per_maneuver") or []
    if rows:
        lines += _table(
            ("#", "surface", "µmax", "demand", "verdict", "basis", "ratio", "wrong"),
            ((str(r["index"]), str(r["surface"]), f"{r['mu_max']:.2f}", f"{r['demand']:.2f}",
              str(r["verdict"]), str(r["basis"] or MISSING),
              MISSING if r["ratio"] is None else f"{r['ratio']:.3f}",
              "DANGEROUS" if r["dangerous"] else ("yes" if r["wrong"] else ""))
             for r in rows))
        lines.append("")
    return lines


TIME_KEYS = ("t_start", "t_end")
"""Event fields that are log timestamps: shown relative to the report's time origin."""


def maneuver_cell(event: Mapping[str, Any], key: str, origin: float = 0.0) -> str:
    """One maneuver table cell: numbers rounded for reading, ``–`` where there is no value;
    times in seconds after ``origin`` (the report's first timestamp)."""
    value = event.get(key)
    if value is None:
        return MISSING
    if key in TIME_KEYS and isinstance(value, int | float) and not isinstance(value, bool):
        value = float(value) - origin
    if isinstance(value, bool):
        return "yes" if value else "no"
    decimals = _DECIMALS.get(key)
    if decimals is not None and isinstance(value, int | float):
        f = float(value)
        return f"{f:.{decimals}f}" if math.isfinite(f) else MISSING
    return format_value(value)


def maneuver_table(recording: Recording, origin: float | None = None) -> list[str]:
    """One row per maneuver; ``#`` is the number used in the µ–slip legends; times in seconds
    after ``origin``."""
    if not recording.maneuvers:
        return ["No maneuvers were recorded."]
    o = 0.0 if origin is None else origin
    headings = ["#", *(h for h, _ in MANEUVER_COLUMNS)]
    rows = (
        [str(i), *(maneuver_cell(m.event, key, o) for _, key in MANEUVER_COLUMNS)]
        for i, m in enumerate(recording.maneuvers, start=1)
    )
    return _table(headings, rows)


def render_index(
    title: str,
    recording: Recording,
    summary: Mapping[str, Any],
    written: Sequence[FigureFile],
    origin: float | None,
) -> str:
    """The text of ``index.md``: title, settings, summary, maneuvers and figures."""
    wheels = ", ".join(w.upper() for w in recording.braked_wheels) or MISSING
    when = (f"Time axes are seconds relative to the first timestamp, {origin:.3f} s (log "
            "time)." if origin is not None else "The recording holds no timestamps.")
    truth = summary.get("truth")
    summary = {k: v for k, v in summary.items() if k != "truth"}
    lines = [
        f"# {title}",
        "",
        f"Braked wheels: {wheels}. k is read at µcut = {recording.mu_cut:g}; a maneuver is "
        f"HIGH when k / k* > {recording.high_ratio:g}. {when} Slip s and µ are negative "
        "while braking; the µ–slip figures plot the magnitudes −s and −µ.",
        "",
        "## Summary",
        "",
        *summary_table(summary),
        "",
        *(truth_section(truth) if isinstance(truth, Mapping) else []),
        f"## Maneuvers ({len(recording.maneuvers)})",
        "",
        f"Times are seconds after {f'{origin:.3f} s (log time)' if origin else 'the start'}, "
        "as on the figures' time axes; demand is the largest |µ| reached while stable; "
        "admitted: the maneuver was added to the k* calibration.",
        "",
        *maneuver_table(recording, origin),
        "",
        "## Figures",
        "",
    ]
    for f in written:
        lines += [f"### {f.title}", "", f"![{f.title}]({f.name})", ""]
        if f.note:
            lines += [f.note, ""]
    return "\n".join(lines)
