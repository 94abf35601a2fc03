"""The map's picture: hexagons coloured by status over the events' positions (matplotlib)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from service.fleet.road_map import Cell

COLOURS = {"high": "#2e8b57", "slippery": "#d7301f", "unconfirmed": "#bdbdbd"}


def write_map_figure(path: Path, cells: Mapping[str, Cell],
                     points: Sequence[tuple[float, float, str]], title: str,
                     **status_args: Any) -> None:
    """Write ``path`` (PNG): each cell's hexagon filled by its status, each positioned
    observation (lat, lon, class) as a dot."""
    import h3
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Polygon

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    for key, c in cells.items():
        ring = [(lon, lat) for lat, lon in h3.cell_to_boundary(key)]
        status = c.status(**status_args)
        ax.add_patch(Polygon(ring, closed=True, facecolor=COLOURS[status], alpha=0.55,
                             edgecolor="white", linewidth=0.6))
    if points:
        dots = {"high": "#1b5e20", "reduced": "#7f0000", "low": "#7f0000"}
        ax.scatter([p[1] for p in points], [p[0] for p in points], s=4,
                   c=[dots.get(p[2], "#555555") for p in points], linewidths=0, zorder=3)
    ax.autoscale_view()
    ax.set_aspect(1.0 / max(0.2, __import__("math").cos(__import__("math").radians(
        sum(p[0] for p in points) / len(points) if points else 45.0))))
    ax.set_xlabel("longitude, °")
    ax.set_ylabel("latitude, °")
    ax.set_title(title, fontsize=10)
    counts = {s: sum(1 for c in cells.values() if c.status(**status_args) == s)
              for s in COLOURS}
    ax.legend(handles=[Patch(facecolor=COLOURS[s], alpha=0.55, label=f"{s} ({counts[s]})")
                       for s in COLOURS], loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
