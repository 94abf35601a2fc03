"""Scoring vehicle events against the simulator's truth (``replay --truth TRUTH.json``).

Pure functions over the events' and the truth file's JSON objects. Each true maneuver gets the
vehicle event that overlaps it most in time (an event overlapping no maneuver is *spurious*;
further events of one maneuver are counted as *split*, and on a lubricated road a HIGH in any
of them makes the maneuver HIGH).
A verdict is wrong when it is HIGH on a lubricated road (*dangerous*: the frame promised grip
that is not there) or REDUCED/LOW on a high-friction road, µmax ≥ ``HIGH_FRICTION``
(*cautious*). Wet road (µmax 0.72-0.90) keeps the HIGH promise but is not clearly high, so
HIGH and REDUCED are both accepted there (see :mod:`service.sim.surface`). *Coverage* is the
share of brakes whose true demand reached ``COVERAGE_DEMAND`` that got a verdict. After a
change of tyre (a new ``tyre_set`` in the truth) the errors of the next ``AFTER_CHANGE``
brakes are counted apart.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

COVERAGE_DEMAND = 0.25
"""True demand from which a brake should get a verdict."""
AFTER_CHANGE = 20
"""Brakes after a change of tyre whose errors are reported apart."""
SLACK_S = 0.5
"""A maneuver's events may end this long after the truth's brake-off (release hold)."""
CLASSES = ("high", "reduced", "low", "not_available")
HIGH_FRICTION = 0.9
"""µmax from which REDUCED/LOW is a (cautious) error."""


@dataclass(frozen=True)
class ScoredManeuver:
    """One true maneuver and the verdict it got."""

    index: int
    surface: str
    lubricated: bool
    mu_max: float
    demand: float
    verdict: str
    basis: str | None
    ratio: float | None
    wrong: bool
    dangerous: bool
    tyre_set: int


@dataclass
class Score:
    """Totals of one scored drive (see the module docstring for the definitions)."""

    maneuvers: list[ScoredManeuver] = field(default_factory=list)
    spurious: int = 0
    split: int = 0
    """Events beyond the first assigned to one maneuver (a maneuver the estimator split)."""

    @property
    def n(self) -> int:
        """True maneuvers."""
        return len(self.maneuvers)

    @property
    def classified(self) -> int:
        """Maneuvers with a verdict."""
        return sum(1 for m in self.maneuvers if m.verdict != "not_available")

    @property
    def wrong(self) -> int:
        """Misclassified maneuvers."""
        return sum(1 for m in self.maneuvers if m.wrong)

    @property
    def dangerous(self) -> int:
        """Lubricated roads called HIGH."""
        return sum(1 for m in self.maneuvers if m.dangerous)

    @property
    def error_rate(self) -> float | None:
        """Misclassified over classified (``None`` without any verdict)."""
        return self.wrong / self.classified if self.classified else None

    @property
    def coverage(self) -> float | None:
        """Share of brakes with a true demand ≥ ``COVERAGE_DEMAND`` that got a verdict."""
        return self.coverage_from(COVERAGE_DEMAND)

    def coverage_from(self, demand: float) -> float | None:
        """Share of brakes with a true demand ≥ ``demand`` that got a verdict (``None``
        without such a brake)."""
        eligible = [m for m in self.maneuvers if m.demand >= demand]
        if not eligible:
            return None
        return sum(1 for m in eligible if m.verdict != "not_available") / len(eligible)

    def wrong_after_change(self) -> list[int]:
        """Errors in the ``AFTER_CHANGE`` brakes after each change of tyre set."""
        out = []
        ms = self.maneuvers
        for i in range(1, len(ms)):
            if ms[i].tyre_set != ms[i - 1].tyre_set:
                out.append(sum(1 for m in ms[i : i + AFTER_CHANGE] if m.wrong))
        return out

    def by_basis(self) -> dict[str, tuple[int, int, int]]:
        """basis → (verdicts, wrong, dangerous)."""
        out: dict[str, list[int]] = {}
        for m in self.maneuvers:
            if m.verdict == "not_available":
                continue
            row = out.setdefault(m.basis or "none", [0, 0, 0])
            row[0] += 1
            row[1] += m.wrong
            row[2] += m.dangerous
        return {k: (v[0], v[1], v[2]) for k, v in sorted(out.items())}

    def confusion(self) -> dict[str, dict[str, int]]:
        """surface → verdict → count."""
        out: dict[str, dict[str, int]] = {}
        for m in self.maneuvers:
            row = out.setdefault(m.surface, dict.fromkeys(CLASSES, 0))
            row[m.verdict] = row.get(m.verdict, 0) + 1
        return out

    def to_json_dict(self) -> dict[str, Any]:
        """The score for ``--json`` and the report."""
        rate = self.error_rate
        cov = self.coverage
        return {
            "maneuvers": self.n,
            "classified": self.classified,
            "misclassified": self.wrong,
            "misclassified_rate": None if rate is None else round(rate, 4),
            "dangerous": self.dangerous,
            "coverage": None if cov is None else round(cov, 4),
            "spurious_events": self.spurious,
            "split_events": self.split,
            "wrong_after_change": self.wrong_after_change(),
            "by_basis": {k: {"verdicts": a, "wrong": b, "dangerous": c}
                         for k, (a, b, c) in self.by_basis().items()},
            "confusion": self.confusion(),
            "per_maneuver": [
                {"index": m.index, "surface": m.surface, "mu_max": round(m.mu_max, 3),
                 "demand": round(m.demand, 3), "verdict": m.verdict, "basis": m.basis,
                 "ratio": None if m.ratio is None else round(m.ratio, 4), "wrong": m.wrong,
                 "dangerous": m.dangerous, "tyre_set": m.tyre_set}
                for m in self.maneuvers
            ],
        }


def is_wrong(verdict: str, lubricated: bool, mu_max: float) -> bool:
    """HIGH on a lubricated road, or REDUCED/LOW on a high-friction one."""
    if verdict == "not_available":
        return False
    if lubricated:
        return verdict == "high"
    return verdict in ("reduced", "low") and mu_max >= HIGH_FRICTION


def score(truth: Sequence[Mapping[str, Any]], events: Iterable[Mapping[str, Any]]) -> Score:
    """Score vehicle events (``kind`` "vehicle"; other kinds are ignored) against the truth's
    maneuver records (``t_start``, ``t_end``, ``surface``, ``lubricated``, ``mu_max``,
    ``demand_reached``, optional ``tyre_set``), both ordered by time."""
    assigned: list[Mapping[str, Any] | None] = [None] * len(truth)
    overlap_of = [0.0] * len(truth)
    any_high = [False] * len(truth)
    extra = 0
    spurious = 0
    starts = [float(t["t_start"]) for t in truth]
    for ev in events:
        if ev.get("kind") != "vehicle" or ev.get("t_start") is None or ev.get("t_end") is None:
            continue
        if ev.get("phase", "braking") != "braking":  # accelerations: score_traction
            continue
        a, b = float(ev["t_start"]), float(ev["t_end"])
        best, best_overlap = -1, 0.0
        # The maneuvers around the event's start (truth is ordered).
        lo = max(0, _bisect(starts, a) - 2)
        for j in range(lo, min(len(truth), lo + 5)):
            ov = min(b, float(truth[j]["t_end"]) + SLACK_S) - max(a, starts[j])
            if ov > best_overlap:
                best, best_overlap = j, ov
        if best < 0:
            spurious += 1
            continue
        if assigned[best] is not None:
            extra += 1  # a maneuver split in two: the larger part is its verdict
        if ev.get("friction_class") == "high":
            any_high[best] = True
        if best_overlap > overlap_of[best]:
            assigned[best] = ev
            overlap_of[best] = best_overlap
    result = Score(spurious=spurious, split=extra)
    for t, match, high in zip(truth, assigned, any_high, strict=True):
        verdict = str(match["friction_class"]) if match is not None else "not_available"
        lubricated = bool(t["lubricated"])
        if lubricated and high:
            verdict = "high"  # any part of a split maneuver that promised grip counts
        wrong = is_wrong(verdict, lubricated, float(t["mu_max"]))
        result.maneuvers.append(ScoredManeuver(
            index=int(t.get("index", len(result.maneuvers))),
            surface=str(t["surface"]),
            lubricated=lubricated,
            mu_max=float(t["mu_max"]),
            demand=float(t.get("demand_reached", 0.0)),
            verdict=verdict,
            basis=match.get("basis") if match is not None else None,
            ratio=match.get("ratio") if match is not None else None,
            wrong=wrong,
            dangerous=wrong and lubricated,
            tyre_set=int(t.get("tyre_set", 0)),
        ))
    return result


def _bisect(xs: Sequence[float], x: float) -> int:
    lo, hi = 0, len(xs)
    while lo < hi:
        mid = (lo + hi) // 2
        if xs[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class TractionScore:
    """Accelerations against the truth's ``accelerations`` records.

    Attributes:
        accelerations: true accelerations scored (demand reached ≥ ``min_demand``).
        verdicts: those with a traction verdict (an acceleration event overlapping them).
        dry_reduced: dry accelerations (µmax ≥ ``HIGH_FRICTION``) called REDUCED/LOW, and
            dry_total: the dry accelerations.
        dangerous: lubricated accelerations called HIGH.
        to_first: per lubricated block (consecutive lubricated accelerations), how many
            accelerations it took until the first REDUCED/LOW traction verdict (``None``: none
            in the block); the first acceleration of a block counts 1.
    """

    accelerations: int
    verdicts: int
    dry_reduced: int
    dry_total: int
    dangerous: int
    to_first: list[int | None]


def score_traction(accelerations: Sequence[Mapping[str, Any]],
                   events: Iterable[Mapping[str, Any]], min_demand: float = 0.1
                   ) -> TractionScore:
    """Score the traction events (``phase`` "traction") against true accelerations
    (``t_start``, ``t_end``, ``lubricated``, ``mu_max``, ``demand_reached``)."""
    evs = [e for e in events if e.get("kind") == "vehicle" and e.get("phase") == "traction"
           and e.get("t_start") is not None and e.get("t_end") is not None]
    verdict_of: list[str] = []
    for acc in accelerations:
        a, b = float(acc["t_start"]), float(acc["t_end"]) + SLACK_S
        best, best_ov = "not_available", 0.0
        for e in evs:
            ov = min(b, float(e["t_end"])) - max(a, float(e["t_start"]))
            if ov > best_ov:
                best, best_ov = str(e["friction_class"]), ov
        verdict_of.append(best)
    keep = [i for i, acc in enumerate(accelerations)
            if float(acc.get("demand_reached", 0.0)) >= min_demand]
    dry = [i for i in keep if not accelerations[i]["lubricated"]
           and float(accelerations[i]["mu_max"]) >= HIGH_FRICTION]
    to_first: list[int | None] = []
    i = 0
    while i < len(accelerations):
        if not accelerations[i]["lubricated"]:
            i += 1
            continue
        n, found = 0, None
        while i < len(accelerations) and accelerations[i]["lubricated"]:
            n += 1
            if found is None and verdict_of[i] in ("reduced", "low"):
                found = n
            i += 1
        to_first.append(found)
    return TractionScore(
        accelerations=len(keep),
        verdicts=sum(1 for i in keep if verdict_of[i] != "not_available"),
        dry_reduced=sum(1 for i in dry if verdict_of[i] in ("reduced", "low")),
        dry_total=len(dry),
        dangerous=sum(1 for i in keep if accelerations[i]["lubricated"]
                      and verdict_of[i] == "high"),
        to_first=to_first,
    )
