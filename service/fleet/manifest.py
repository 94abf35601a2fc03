"""A fleet's archive as a manifest: which logs each vehicle recorded, with which configuration.

``FLEET.csv`` has a header line naming at least ``vehicle``, ``log`` and ``config`` (any order;
``track``, a GNSS position track beside the log, is optional), then one line per log. Relative
paths are taken from the manifest's own directory, so an archive and its manifest move
together. A vehicle may have many lines (one per log) but one configuration; its logs are
replayed in time order whatever the manifest's order. A vehicle name is 1-64 letters, digits,
``-``, ``_`` or ``.``: it names a partition of the events dataset and an MQTT topic level.

Every problem is one located line (``FLEET.csv:line 4: ...``): a malformed manifest is bad
input (:class:`ManifestError`, exit 65), a log or configuration that does not exist is
missing input (:class:`ManifestMissingError`, exit 66); both before any log is replayed.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

from service.errors import EX_NOINPUT, InputDataError
from service.io.input_file import InputFileError, read_input

MAX_MANIFEST_BYTES = 64 * 1024 * 1024
_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")
REQUIRED = ("vehicle", "log", "config")


def vehicle_name_ok(name: str) -> bool:
    """1-64 letters, digits, ``-``, ``_`` or ``.``, and not only dots."""
    return bool(_NAME.fullmatch(name)) and set(name) != {"."}


def vehicle_from_config(path: Path) -> str:
    """A vehicle name from a configuration file's name (``examples/toyota_rav4.yaml`` gives
    ``toyota_rav4``), for a replay without ``--vehicle``."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem)[:64]
    return name if vehicle_name_ok(name) else "vehicle"


class ManifestError(InputDataError):
    """The manifest is not one (exit 65)."""


class ManifestMissingError(ManifestError):
    """The manifest names a log or configuration that does not exist (exit 66)."""

    exit_code = EX_NOINPUT


@dataclass
class VehicleLogs:
    """One vehicle of the archive: its configuration, its logs (manifest order; the replay
    sorts them by time) and their position tracks (``None`` where the manifest has none)."""

    vehicle: str
    config: Path
    logs: list[Path] = field(default_factory=list)
    tracks: list[Path | None] = field(default_factory=list)


def read_manifest(path: Path) -> list[VehicleLogs]:
    """The vehicles of the manifest ``path``, in order of first appearance."""
    try:
        data = read_input(path, MAX_MANIFEST_BYTES, "a manifest")
    except InputFileError as exc:
        cls = ManifestMissingError if exc.problem.name == "MISSING" else ManifestError
        raise cls(f"--manifest {exc}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ManifestError(f"--manifest {path}: not a CSV text file ({exc.reason})") from None
    rows = csv.reader(io.StringIO(text))
    header = [h.strip().lower() for h in next(rows, [])]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise ManifestError(f"{path}:line 1: the header must name the columns vehicle, log, "
                            f"config (missing: {', '.join(missing)})")
    col = {name: header.index(name) for name in (*REQUIRED, "track") if name in header}
    base = path.parent
    vehicles: dict[str, VehicleLogs] = {}
    seen: dict[Path, int] = {}
    for row in rows:
        line = rows.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < len(header):
            raise ManifestError(f"{path}:line {line}: {len(row)} columns, the header names "
                                f"{len(header)}")
        vehicle = row[col["vehicle"]].strip()
        if not vehicle_name_ok(vehicle):
            raise ManifestError(f"{path}:line {line}: not a vehicle name: {vehicle!r} (1-64 "
                                "letters, digits, '-', '_', '.')")
        paths: dict[str, Path | None] = {}
        for name in ("log", "config", "track"):
            if name not in col or not row[col[name]].strip():
                if name != "track":
                    raise ManifestError(f"{path}:line {line}: no {name} given")
                paths[name] = None
                continue
            p = Path(row[col[name]].strip())
            p = p if p.is_absolute() else base / p
            if not p.is_file():
                what = "no such file" if not p.exists() else "not a regular file"
                raise ManifestMissingError(f"{path}:line {line}: {name} {p}: {what}")
            paths[name] = p
        log, config = paths["log"], paths["config"]
        assert log is not None and config is not None
        key = log.resolve()
        if key in seen:
            raise ManifestError(f"{path}:line {line}: log {log} is already on line "
                                f"{seen[key]} (each log once: its events would count twice)")
        seen[key] = line
        entry = vehicles.get(vehicle)
        if entry is None:
            entry = vehicles[vehicle] = VehicleLogs(vehicle, config)
        elif entry.config.resolve() != config.resolve():
            raise ManifestError(f"{path}:line {line}: vehicle {vehicle} has configuration "
                                f"{entry.config} on an earlier line, {config} here (one "
                                "configuration per vehicle)")
        entry.logs.append(log)
        entry.tracks.append(paths["track"])
    if not vehicles:
        raise ManifestError(f"{path}: no log listed (a header and no lines)")
    return list(vehicles.values())
