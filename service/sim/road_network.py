"""A synthetic road network for the fleet simulation: a grid of streets around a point, each
block-long segment with its road surface, and routes that cars drive over it.

Streets run north-south and east-west every ``block_m`` metres over ``nx`` × ``ny``
intersections; a segment joins two neighbouring intersections. Slippery stretches are patches:
every segment whose middle lies within a patch's radius of its centre has that patch's surface
(lubricated: a road that must never be called HIGH), the others are dry. Positions are WGS-84
degrees from a local flat-earth projection about the origin (metres north and east; exact to a
few centimetres over the network's few kilometres). A route is a random walk over segments
without U-turns; :meth:`Route.at` gives the segment and position at a distance along it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

M_PER_DEG_LAT = 111_320.0


@dataclass(frozen=True)
class Segment:
    """One street between two intersections: id, end points (metres east, north of the
    origin) and its road surface (a :data:`service.sim.surface.SURFACES` preset)."""

    id: int
    a: tuple[float, float]
    b: tuple[float, float]
    surface: str

    @property
    def length_m(self) -> float:
        return math.dist(self.a, self.b)


@dataclass(frozen=True)
class RoadNetwork:
    """The streets, their surfaces and the projection's origin."""

    origin: tuple[float, float]
    """(latitude, longitude) of intersection (0, 0), degrees."""
    block_m: float
    nx: int
    ny: int
    segments: tuple[Segment, ...]

    def to_degrees(self, east_m: float, north_m: float) -> tuple[float, float]:
        """(latitude, longitude) of a point given in metres east and north of the origin."""
        lat0, lon0 = self.origin
        return (lat0 + north_m / M_PER_DEG_LAT,
                lon0 + east_m / (M_PER_DEG_LAT * math.cos(math.radians(lat0))))

    @classmethod
    def generate(cls, rng: np.random.Generator, *, nx: int = 9, ny: int = 9,
                 block_m: float = 400.0, origin: tuple[float, float] = (48.137, 11.575),
                 patches: int = 4, patch_radius_m: tuple[float, float] = (350.0, 650.0),
                 slippery: str = "soapy") -> RoadNetwork:
        """A grid with ``patches`` slippery patches placed at random."""
        span = ((nx - 1) * block_m, (ny - 1) * block_m)
        centres = [(float(rng.uniform(0, span[0])), float(rng.uniform(0, span[1])),
                    float(rng.uniform(*patch_radius_m))) for _ in range(patches)]
        segs: list[Segment] = []
        for j in range(ny):
            for i in range(nx):
                p = (i * block_m, j * block_m)
                for q in ((p[0] + block_m, p[1]) if i + 1 < nx else None,
                          (p[0], p[1] + block_m) if j + 1 < ny else None):
                    if q is None:
                        continue
                    mid = (0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]))
                    wet = any(math.dist(mid, (cx, cy)) <= r for cx, cy, r in centres)
                    segs.append(Segment(len(segs), p, q, slippery if wet else "dry"))
        return cls(origin, block_m, nx, ny, tuple(segs))

    def neighbours(self, node: tuple[float, float]) -> list[tuple[Segment, tuple[float, float]]]:
        """The segments at an intersection and the intersection each leads to."""
        out = []
        for s in self.segments:
            if math.dist(s.a, node) < 1e-6:
                out.append((s, s.b))
            elif math.dist(s.b, node) < 1e-6:
                out.append((s, s.a))
        return out

    def route(self, rng: np.random.Generator, length_m: float) -> Route:
        """A random walk of at least ``length_m`` metres from a random intersection, never
        turning straight back (unless at a dead end)."""
        node = (float(rng.integers(0, self.nx)) * self.block_m,
                float(rng.integers(0, self.ny)) * self.block_m)
        legs: list[tuple[Segment, tuple[float, float], tuple[float, float]]] = []
        total = 0.0
        came: Segment | None = None
        adjacency: dict[tuple[float, float], list[tuple[Segment, tuple[float, float]]]] = {}
        while total < length_m:
            options = adjacency.setdefault(node, self.neighbours(node))
            choices = [o for o in options if o[0] is not came] or options
            seg, nxt = choices[int(rng.integers(0, len(choices)))]
            legs.append((seg, node, nxt))
            total += seg.length_m
            came, node = seg, nxt
        return Route(self, tuple(legs))

    def to_json(self) -> dict[str, Any]:
        """The network's truth: every segment with its surface and end points (degrees)."""
        from service.sim.surface import SURFACES

        return {
            "origin": list(self.origin), "block_m": self.block_m,
            "segments": [{"id": s.id, "surface": s.surface,
                          "lubricated": SURFACES[s.surface].lubricated,
                          "from": list(self.to_degrees(*s.a)), "to": list(self.to_degrees(*s.b))}
                         for s in self.segments],
        }


@dataclass(frozen=True)
class Route:
    """A car's way over the network: legs (segment, from, to) in driving order."""

    network: RoadNetwork
    legs: tuple[tuple[Segment, tuple[float, float], tuple[float, float]], ...]

    def __post_init__(self) -> None:
        starts = [0.0]
        for seg, _, _ in self.legs:
            starts.append(starts[-1] + seg.length_m)
        object.__setattr__(self, "_starts", starts)

    @property
    def length_m(self) -> float:
        return float(self._starts[-1])  # type: ignore[attr-defined]

    def at(self, x_m: float) -> tuple[Segment, float, float]:
        """(segment, latitude, longitude) at ``x_m`` metres along the route (the last leg is
        extended straight on beyond the route's end)."""
        starts: list[float] = self._starts  # type: ignore[attr-defined]
        k = min(max(bisect.bisect_right(starts, x_m) - 1, 0), len(self.legs) - 1)
        seg, p, q = self.legs[k]
        w = (x_m - starts[k]) / seg.length_m
        east = p[0] + w * (q[0] - p[0])
        north = p[1] + w * (q[1] - p[1])
        lat, lon = self.network.to_degrees(east, north)
        return seg, lat, lon
