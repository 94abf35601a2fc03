"""Maneuver events as a Parquet dataset partitioned by vehicle (the ``fleet`` extra: pyarrow).

Layout (Hive partitioning, as pyarrow, DuckDB, Spark and pandas read it)::

    DATASET/vehicle=<name>/archive.parquet    the events of the archive replay
    DATASET/vehicle=<name>/_summary.json      that vehicle's replay summary
    DATASET/vehicle=<name>/live-*.parquet     events collected from MQTT (``collect``)

Readers skip files whose names begin with ``_``. One fixed schema (:data:`SCHEMA`): the fields
a fleet query needs as typed columns, and the whole event object as JSON in ``event``, so that
nothing of it is lost. ``vehicle`` is not a column of the files: the partition gives it.
Writing a vehicle's partition again replaces its file as a whole (written beside it, then
renamed over it), so a re-run never duplicates an event and a crash leaves the old file or the
new one, never half of one.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from service.errors import OutputError
from service.extras import require_extra

ARCHIVE_FILE = "archive.parquet"
SUMMARY_FILE = "_summary.json"


def _pa() -> Any:
    require_extra("the events dataset", "pyarrow")
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa, pq


def schema() -> Any:
    """The files' schema (pyarrow)."""
    pa, _ = _pa()
    return pa.schema([
        ("event_id", pa.string()), ("log", pa.string()), ("kind", pa.string()),
        ("phase", pa.string()), ("wheel", pa.string()),
        ("t_start", pa.float64()), ("t_end", pa.float64()),
        ("friction_class", pa.string()), ("basis", pa.string()),
        ("ratio", pa.float64()), ("k", pa.float64()), ("k_ref", pa.float64()),
        ("friction_demand", pa.float64()), ("plausible", pa.bool_()),
        ("qualifier", pa.string()),
        ("lat_deg", pa.float64()), ("lon_deg", pa.float64()), ("fix", pa.int32()),
        ("event", pa.string()),
    ])


def _row(e: dict[str, Any]) -> dict[str, Any]:
    pos = e.get("position") or {}
    return {
        "event_id": e.get("event_id"), "log": e.get("log"), "kind": e.get("kind"),
        "phase": e.get("phase"), "wheel": e.get("wheel"),
        "t_start": e.get("t_start"), "t_end": e.get("t_end"),
        "friction_class": e.get("friction_class"), "basis": e.get("basis"),
        "ratio": e.get("ratio"), "k": e.get("k"), "k_ref": e.get("k_ref"),
        "friction_demand": e.get("friction_demand"),
        "plausible": e.get("plausible", True), "qualifier": e.get("qualifier"),
        "lat_deg": pos.get("lat_deg"), "lon_deg": pos.get("lon_deg"), "fix": pos.get("fix"),
        "event": json.dumps(e, allow_nan=False, sort_keys=True),
    }


def _replace(target: Path, write: Any) -> None:
    """Write through ``write(tmp_path)`` beside ``target``, then rename over it."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_vehicle(dataset: Path, vehicle: str, events: Sequence[dict[str, Any]],
                  summary: dict[str, Any]) -> Path:
    """Write (or replace) ``vehicle``'s partition: its events and its summary."""
    pa, pq = _pa()
    part = dataset / f"vehicle={vehicle}"
    table = pa.Table.from_pylist([_row(e) for e in events], schema=schema())
    try:
        _replace(part / ARCHIVE_FILE, lambda p: pq.write_table(table, p))
        _replace(part / SUMMARY_FILE,
                 lambda p: p.write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n"))
    except OSError as exc:
        raise OutputError(f"--out {dataset}: cannot write {part} ({exc.strerror or exc})"
                          ) from None
    return part / ARCHIVE_FILE


def append_events(dataset: Path, vehicle: str, events: Sequence[dict[str, Any]],
                  name: str) -> Path:
    """Add ``events`` to ``vehicle``'s partition as a new file ``name`` (``collect``: one file
    per batch; the caller keeps ids unique across files)."""
    pa, pq = _pa()
    target = dataset / f"vehicle={vehicle}" / name
    table = pa.Table.from_pylist([_row(e) for e in events], schema=schema())
    try:
        _replace(target, lambda p: pq.write_table(table, p))
    except OSError as exc:
        raise OutputError(f"--out {dataset}: cannot write {target} ({exc.strerror or exc})"
                          ) from None
    return target


def read_event_ids(dataset: Path) -> set[str]:
    """The ids already in the dataset (empty when there is none yet)."""
    if not dataset.is_dir() or not any(dataset.glob("vehicle=*/*.parquet")):
        return set()
    _pa()
    import pyarrow.dataset as ds

    table = ds.dataset(dataset, format="parquet", partitioning="hive").to_table(
        columns=["event_id"])
    return {str(x) for x in table.column("event_id").to_pylist()}


def read_events(dataset: Path) -> list[dict[str, Any]]:
    """Every event object of the dataset (its ``event`` column, with ``vehicle``)."""
    _pa()
    import pyarrow.dataset as ds

    table = ds.dataset(dataset, format="parquet", partitioning="hive").to_table(
        columns=["event", "vehicle"])
    out = []
    for ev, veh in zip(table.column("event").to_pylist(), table.column("vehicle").to_pylist(),
                       strict=True):
        obj = json.loads(ev)
        obj["vehicle"] = str(veh)
        out.append(obj)
    return out
