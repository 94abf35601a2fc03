"""The road-friction map: maneuver events aggregated per H3 cell (pure: rows in, cells out).

Each vehicle event with a position and a verdict (HIGH, REDUCED or LOW) is one observation of
the cell holding its position (H3, ``resolution`` 9 by default: cells of about 0.1 km², edges
of about 200 m). Per cell: the observations, the vehicles, the share REDUCED or LOW, the newest
observation, and a confidence from the count and the agreement,

    confidence = agreement · n / (n + PRIOR_N),   agreement = max(share, 1 − share),

so that one observation is worth 1/3 and a cell's confidence approaches its agreement as the
observations grow. A cell's ``status``:

- ``slippery``: at least :data:`MIN_OBSERVATIONS` observations from at least
  :data:`MIN_VEHICLES` vehicles, and at least ``slippery_share`` of them REDUCED or LOW;
- ``high``: as many observations, fewer REDUCED/LOW;
- ``unconfirmed``: fewer observations or vehicles — a cell one car saw once is marked as that,
  not as a fact (its share is still given).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

MIN_OBSERVATIONS = 3
MIN_VEHICLES = 1
PRIOR_N = 2.0
SLIPPERY_SHARE = 0.5
VERDICTS = ("high", "reduced", "low")


@dataclass
class Cell:
    """One H3 cell of the map."""

    cell: str
    observations: int = 0
    reduced: int = 0
    vehicles: frozenset[str] = frozenset()
    newest_t: float = float("-inf")
    lat_sum: float = 0.0
    lon_sum: float = 0.0

    @property
    def share_reduced(self) -> float:
        """Share of the observations that said REDUCED or LOW."""
        return self.reduced / self.observations if self.observations else 0.0

    @property
    def confidence(self) -> float:
        share = self.share_reduced
        return max(share, 1.0 - share) * self.observations / (self.observations + PRIOR_N)

    def status(self, min_observations: int = MIN_OBSERVATIONS,
               min_vehicles: int = MIN_VEHICLES, slippery_share: float = SLIPPERY_SHARE) -> str:
        if self.observations < min_observations or len(self.vehicles) < min_vehicles:
            return "unconfirmed"
        return "slippery" if self.share_reduced >= slippery_share else "high"


def aggregate(events: Iterable[Mapping[str, Any]], resolution: int = 9) -> dict[str, Cell]:
    """The cells of the vehicle events that have a position and a verdict."""
    import h3

    cells: dict[str, Cell] = {}
    for e in events:
        if e.get("kind") != "vehicle":
            continue
        cls = str(e.get("friction_class", "")).lower()
        pos = e.get("position")
        if cls not in VERDICTS or not pos:
            continue
        lat, lon = float(pos["lat_deg"]), float(pos["lon_deg"])
        key = h3.latlng_to_cell(lat, lon, resolution)
        c = cells.get(key)
        if c is None:
            c = cells[key] = Cell(key)
        c.observations += 1
        c.reduced += cls != "high"
        c.vehicles = c.vehicles | {str(e.get("vehicle", ""))}
        t = e.get("t_end")
        if t is not None and float(t) > c.newest_t:
            c.newest_t = float(t)
        c.lat_sum += lat
        c.lon_sum += lon
    return cells


def geojson(cells: Mapping[str, Cell], **status_args: Any) -> dict[str, Any]:
    """The map as a GeoJSON FeatureCollection: one hexagon polygon per cell."""
    import h3

    features = []
    for key in sorted(cells):
        c = cells[key]
        ring = [[lon, lat] for lat, lon in h3.cell_to_boundary(key)]
        ring.append(ring[0])
        features.append({
            "type": "Feature",
            "geometry": {"type": "Polygon", "coordinates": [ring]},
            "properties": {
                "h3": key, "status": c.status(**status_args), "observations": c.observations,
                "vehicles": len(c.vehicles), "share_reduced": round(c.share_reduced, 4),
                "confidence": round(c.confidence, 4), "newest_t": c.newest_t,
            },
        })
    return {"type": "FeatureCollection", "features": features}
