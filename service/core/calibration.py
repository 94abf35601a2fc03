"""Self-calibrating dry-road reference slope k* (thesis section 5.5.3).

The buffer keeps the raw (µ, s) points of the most recent maneuvers that proved a high-friction
road by reaching a friction demand of at least µcal (default 0.6: impossible on a road whose
µmax is below 0.6). k* is k_µcut of all buffered points pooled; until the pooled fit is
trusted, the factory value applies.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from service.core.regression import fit_slip_line


@dataclass(frozen=True)
class ReferenceSlope:
    """k* with where it came from: ``"factory"`` or ``"adaptive"`` (the pooled buffer)."""

    k_star: float
    source: str
    delta: float | None
    n_maneuvers: int
    n_points: int


class CalibrationBuffer:
    """FIFO of the last ``capacity`` proving maneuvers' points and the k* they give."""

    def __init__(
        self, capacity: int, k_star_factory: float, min_points: int = 10, min_mu_span: float = 0.1
    ) -> None:
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        self.capacity = capacity
        self.k_star_factory = k_star_factory
        self._min_points = min_points
        self._min_span = min_mu_span
        self._maneuvers: deque[tuple[tuple[float, float], ...]] = deque(maxlen=capacity)
        self._reference = self._compute()

    @property
    def reference(self) -> ReferenceSlope:
        """The k* in force."""
        return self._reference

    @property
    def fill(self) -> float:
        """Fraction of the buffer holding maneuvers, 0-1."""
        return len(self._maneuvers) / self.capacity

    @property
    def maneuvers(self) -> tuple[tuple[tuple[float, float], ...], ...]:
        """The buffered maneuvers' points, oldest first."""
        return tuple(self._maneuvers)

    def add(self, points: Iterable[tuple[float, float]]) -> ReferenceSlope:
        """Admit one proving maneuver's points (those up to µcut) and recompute k*."""
        pts = tuple((float(mu), float(s)) for mu, s in points)
        if pts:
            self._maneuvers.append(pts)
            self._reference = self._compute()
        return self._reference

    def _compute(self) -> ReferenceSlope:
        pooled = [p for m in self._maneuvers for p in m]
        fit = fit_slip_line(pooled, self._min_points, self._min_span)
        if fit.trusted and fit.k is not None:
            return ReferenceSlope(fit.k, "adaptive", fit.delta, len(self._maneuvers), len(pooled))
        return ReferenceSlope(self.k_star_factory, "factory", None, len(self._maneuvers), 0)

    def to_json_dict(self) -> dict[str, Any]:
        """State for persistence (see :mod:`service.io.state_file`)."""
        return {
            "k_star": self._reference.k_star,
            "source": self._reference.source,
            "delta": self._reference.delta,
            "maneuvers": [[list(p) for p in m] for m in self._maneuvers],
        }

    def load_json_dict(self, data: dict[str, Any]) -> None:
        """Restore buffered maneuvers from :meth:`to_json_dict` output and recompute k*.

        Raises ``ValueError``/``TypeError``/``KeyError`` on malformed data; the buffer is
        unchanged then.
        """
        maneuvers = []
        for m in data["maneuvers"]:
            pts = []
            for mu, s in m:
                mu_f, s_f = float(mu), float(s)
                if not (abs(mu_f) < 10 and abs(s_f) <= 1):
                    raise ValueError(f"point ({mu!r}, {s!r}) is out of range")
                pts.append((mu_f, s_f))
            if pts:  # as in add(): an empty maneuver carries nothing
                maneuvers.append(tuple(pts))
        self._maneuvers = deque(maneuvers[-self.capacity :], maxlen=self.capacity)
        self._reference = self._compute()
