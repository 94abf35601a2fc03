"""Replaying a fleet's archive: each vehicle's logs in time order in one task (so that its
calibration carries across its logs, as it would in the car), vehicles in parallel.

Runners (:func:`run_archive`): in this process (``jobs=1``), a local process pool (``jobs=N``),
or an existing Dask distributed cluster (``scheduler="tcp://HOST:8786"``, the ``fleet`` extra).
A task returns its vehicle's events to the caller, which alone writes them: a task that a
dead worker leaves unfinished is run again by Dask from the start, and its events reach the
dataset once. A vehicle whose log or configuration is bad gets the error in its summary; the
others go on.

Each task replays as ``roadfriction replay`` does (factory calibration, the daemon's frame path,
the mapped-ID filter), so its events are those of a sequential replay of the same logs.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.errors import RoadFrictionError, ServiceUnavailableError
from service.extras import require_extra
from service.fleet.manifest import VehicleLogs
from service.fleet.position import Fix, PositionTrack
from service.io.can_log import LogFormatError, read_log
from service.io.config_file import load_config
from service.io.track_csv import read_track
from service.replay import Replayer
from service.startup import build_pipeline

SCHEDULER_TIMEOUT_S = 10.0
"""How long to try to reach a Dask scheduler before giving up (exit 69)."""


@dataclass
class VehicleResult:
    """One vehicle's replay: its events (wheel and vehicle events, in the order produced) and
    its summary (``error``: why it stopped, ``None`` when every log was replayed)."""

    vehicle: str
    events: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def error(self) -> str | None:
        """The error that stopped this vehicle, or ``None``."""
        err = self.summary.get("error")
        return None if err is None else str(err)


def _first_timestamp(path: Path) -> float:
    """The first frame's timestamp of a log (its place in the vehicle's time order)."""
    for msg in read_log(path, lambda _problem: None):
        return float(msg.timestamp)
    return float("inf")  # no frame: last, where it changes nothing


def _merged_track(paths: Sequence[Path | None]) -> tuple[PositionTrack | None, int]:
    """The fixes of every track given, in time order (a fix not after the previous dropped),
    and how many track lines were skipped."""
    fixes: list[Fix] = []
    skipped = 0
    for p in paths:
        if p is None:
            continue
        track, problems = read_track(p)
        fixes.extend(track.fixes)
        skipped += len(problems)
    if not fixes:
        return None, skipped
    fixes.sort(key=lambda f: f.t_s)
    kept = [fixes[0]]
    for f in fixes[1:]:
        if f.t_s > kept[-1].t_s:
            kept.append(f)
    return PositionTrack(kept), skipped


def replay_vehicle(job: VehicleLogs) -> VehicleResult:
    """Replay one vehicle's logs (the task; runs in a worker process). Never raises for bad
    input: the error goes into the summary."""
    start = time.perf_counter()
    out = VehicleResult(job.vehicle)
    summary: dict[str, Any] = {"vehicle": job.vehicle, "config": str(job.config),
                               "logs": [str(p) for p in job.logs], "error": None}
    out.summary = summary
    try:
        config = load_config(job.config)
        pipe = build_pipeline(config, job.config, use_state=False)
        order = sorted(range(len(job.logs)), key=lambda i: (_first_timestamp(job.logs[i]), i))
        logs = [job.logs[i] for i in order]
        summary["logs"] = [str(p) for p in logs]
        track, skipped = _merged_track(job.tracks)
        summary["track_lines_skipped"] = skipped
        replayer = Replayer(pipe.processor, vehicle=job.vehicle, track=track)
        res = replayer.run(logs)
        out.events = [*res.events, *res.vehicle_events]
        classes: dict[str, int] = {}
        for e in res.vehicle_events:
            classes[e["friction_class"]] = classes.get(e["friction_class"], 0) + 1
        summary.update({
            "files": res.files, "frames": res.frames, "log_problems": res.problem_count,
            "maneuvers": len(res.vehicle_events), "wheel_maneuvers": len(res.events),
            "maneuver_classes": dict(sorted(classes.items())),
            "positioned": sum(1 for e in res.vehicle_events if e.get("position")),
            "mapped_accepted": pipe.processor.decoder.stats.accepted,
            "k_star": round(pipe.processor.estimator.verdict().k_star, 3),
        })
        if res.fatal is not None:
            summary["error"] = str(res.fatal)
    except (RoadFrictionError, LogFormatError) as exc:
        summary["error"] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    except Exception as exc:  # a worker must report, never take the archive down
        summary["error"] = f"internal error: {type(exc).__name__}: {exc}"
    summary["elapsed_s"] = round(time.perf_counter() - start, 3)
    return out


def _log_bytes(job: VehicleLogs) -> int:
    total = 0
    for path in job.logs:
        # A missing log counts 0 here: it fails fast in its task and reports there.
        with contextlib.suppress(OSError):
            total += Path(path).stat().st_size
    return total


def _largest_first(vehicles: Sequence[VehicleLogs]) -> list[VehicleLogs]:
    """The vehicles in the order their tasks are started: the most log bytes first, so that
    the last task to finish is a short one and no worker idles at the end (the longest-
    processing-time rule; results are reported in the vehicles' order regardless)."""
    return sorted(vehicles, key=lambda v: -_log_bytes(v))


def _local(vehicles: Sequence[VehicleLogs], jobs: int) -> Iterator[VehicleResult]:
    if jobs <= 1 or len(vehicles) <= 1:
        for v in vehicles:
            yield replay_vehicle(v)
        return
    with ProcessPoolExecutor(max_workers=min(jobs, len(vehicles))) as pool:
        futures = [pool.submit(replay_vehicle, v) for v in _largest_first(vehicles)]
        for fut in as_completed(futures):
            yield fut.result()


def _dask(vehicles: Sequence[VehicleLogs], scheduler: Any) -> Iterator[VehicleResult]:
    require_extra("--scheduler", "distributed")
    from distributed import Client
    from distributed import as_completed as dask_completed

    if isinstance(scheduler, str):
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise ServiceUnavailableError(
                f"--scheduler {scheduler}: no Dask scheduler reachable within "
                f"{SCHEDULER_TIMEOUT_S:.0f} s ({type(exc).__name__}: {exc})") from None
        owned = True
    else:  # a Client already connected (tests, notebooks)
        client, owned = scheduler, False
    try:
        # pure=False: two runs are two computations (a log may have changed on disk).
        futures = client.map(replay_vehicle, _largest_first(vehicles), pure=False)
        for fut in dask_completed(futures):
            yield fut.result()
    finally:
        if owned:
            client.close()


def run_archive(vehicles: Sequence[VehicleLogs], *, jobs: int = 1, scheduler: Any = None,
                on_result: Callable[[VehicleResult], None] | None = None
                ) -> list[VehicleResult]:
    """Replay every vehicle; results in the vehicles' order. ``on_result`` is called as each
    vehicle finishes (in completion order: progress, and writing its partition at once)."""
    runner = _dask(vehicles, scheduler) if scheduler is not None else _local(vehicles, jobs)
    done: dict[str, VehicleResult] = {}
    for result in runner:
        done[result.vehicle] = result
        if on_result is not None:
            on_result(result)
    return [done[v.vehicle] for v in vehicles]
