"""``roadfriction map EVENTS --out DIR``: a road-friction map from maneuver events.

EVENTS is the Parquet dataset of ``replay --manifest`` (or a JSONL events file of ``replay
--events``). Vehicle events with a position and a verdict are aggregated per H3 cell
(:mod:`service.fleet.road_map`): ``DIR/map.geojson`` (one hexagon per cell with its status,
observations, vehicles, share REDUCED/LOW, confidence and newest observation) and, with
matplotlib, ``DIR/map.png`` (hexagons coloured by status over the observations). A cell seen
fewer than ``--min-observations`` times is ``unconfirmed``, not a fact.

Exit status: 0; 65 when EVENTS is not an events dataset or file; 66 when it holds no event with
a position (nothing to map: replay with ``--track`` or a ``can.position`` role); 73 when an
output cannot be written; 2 for usage errors (the fleet extra not installed).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from service.errors import EX_NOINPUT, InputDataError, OutputError, UsageError
from service.extras import require_extra

MAX_JSONL_BYTES = 1024 * 1024 * 1024


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser("map", help="aggregate maneuver events per H3 cell into a road-friction "
                       "map (GeoJSON and a picture)",
                       description=__doc__.split("\n\n")[1] if __doc__ else None)
    p.add_argument("events", type=Path, metavar="EVENTS",
                   help="the events dataset of replay --manifest, or an events .jsonl file")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="directory for map.geojson and map.png")
    p.add_argument("--resolution", type=int, default=9, choices=range(5, 13), metavar="R",
                   help="H3 resolution, 5-12 (default 9: cells of about 0.1 km²)")
    p.add_argument("--min-observations", type=int, default=3, metavar="N",
                   help="verdicts a cell needs to be more than unconfirmed (default 3)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=run)


def read_any_events(path: Path) -> list[dict[str, Any]]:
    """The event objects of a dataset directory or a JSONL file."""
    if path.is_dir():
        from service.io.events_parquet import read_events

        try:
            return read_events(path)
        except UsageError:
            raise
        except Exception as exc:  # pyarrow's errors: no common base worth naming
            raise InputDataError(f"{path}: not an events dataset ({type(exc).__name__}: "
                                 f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    from service.io.input_file import InputFileError, read_input

    try:
        data = read_input(path, MAX_JSONL_BYTES, "an events file")
    except InputFileError as exc:
        raise InputDataError(str(exc)) from None
    out = []
    for n, line in enumerate(data.decode("utf-8", "replace").splitlines(), 1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
            if not isinstance(obj, dict):
                raise ValueError("not an object")
        except ValueError as exc:
            raise InputDataError(f"{path}:line {n}: not an event ({exc})") from None
        out.append(obj)
    return out


def run(args: argparse.Namespace) -> int:
    """Aggregate and write the map."""
    require_extra("map", "h3")
    from service.fleet.road_map import aggregate, geojson
    from service.io.paths import prepare_output_directory

    prepare_output_directory(args.out, "--out")
    events = read_any_events(args.events)
    cells = aggregate(events, args.resolution)
    status_args = {"min_observations": args.min_observations}
    if not cells:
        print(f"roadfriction: {args.events}: no vehicle event with a position and a verdict "
              "(replay with --track, or map can.position)", file=sys.stderr)
        return EX_NOINPUT
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "map.geojson").write_text(json.dumps(geojson(cells, **status_args)) + "\n")
    except OSError as exc:
        raise OutputError(f"--out {args.out}: {exc.strerror or exc}") from None
    picture = None
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        pass
    else:
        from service.report.map_figure import write_map_figure

        points = [(float(e["position"]["lat_deg"]), float(e["position"]["lon_deg"]),
                   str(e["friction_class"]).lower()) for e in events
                  if e.get("kind") == "vehicle" and e.get("position")
                  and str(e.get("friction_class", "")).lower() in ("high", "reduced", "low")]
        picture = args.out / "map.png"
        try:
            write_map_figure(picture, cells, points,
                             f"road friction per H3 cell (resolution {args.resolution}), "
                             f"{len(points)} verdicts", **status_args)
        except OSError as exc:
            raise OutputError(f"--out {args.out}: {exc.strerror or exc}") from None
    by_status: dict[str, int] = {}
    for c in cells.values():
        s = c.status(**status_args)
        by_status[s] = by_status.get(s, 0) + 1
    summary: dict[str, Any] = {"cells": len(cells), "by_status": dict(sorted(by_status.items())),
               "observations": sum(c.observations for c in cells.values()),
               "geojson": str(args.out / "map.geojson"),
               "picture": None if picture is None else str(picture)}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"mapped {summary['observations']:,} verdicts into {len(cells):,} cells "
              f"(resolution {args.resolution}): "
              + ", ".join(f"{k} {v:,}" for k, v in sorted(by_status.items())))
        print(f"  {summary['geojson']}" + (f", {picture}" if picture else ""))
    return 0
