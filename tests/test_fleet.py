"""Fleet scale (service/fleet/, service/io/track_csv.py, service/io/events_parquet.py): position
tracks, stable event ids, and the archive replay on local processes and on a real Dask
cluster (distributed.LocalCluster with worker processes), against sequential replays."""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from real_rav4 import RAV4, TOYOTA_LOG, need_rav4

from conftest import REPO
from service.cli import main
from service.fleet import archive
from service.fleet.archive import run_archive
from service.fleet.event_id import event_id
from service.fleet.manifest import ManifestError, ManifestMissingError, read_manifest
from service.fleet.position import Fix, PositionTrack
from service.io.track_csv import TrackError, read_track

CONFIG = REPO / "config.yaml"
RAV4_CONFIG = REPO / "examples" / "toyota_rav4.yaml"


# -- positions ---------------------------------------------------------------------------------

def test_position_is_interpolated_between_fixes_and_absent_outside_or_across_a_gap() -> None:
    track = PositionTrack([Fix(0.0, 10.0, 20.0, 3), Fix(1.0, 10.001, 20.002, 3),
                           Fix(10.0, 11.0, 21.0, 3)])
    mid = track.at(0.25)
    assert mid is not None
    assert mid.lat_deg == pytest.approx(10.00025) and mid.lon_deg == pytest.approx(20.0005)
    assert mid.quality == 3
    assert track.at(1.0) == track.fixes[1]
    assert track.at(-0.1) is None and track.at(10.1) is None
    assert track.at(5.0) is None  # 9 s between fixes: no position rather than a far one


def test_position_across_the_antimeridian_goes_the_short_way() -> None:
    track = PositionTrack([Fix(0.0, 0.0, 179.9), Fix(1.0, 0.0, -179.9)])
    fix = track.at(0.5)
    assert fix is not None and abs(abs(fix.lon_deg) - 180.0) < 1e-9


def test_a_track_file_skips_bad_lines_with_their_location(tmp_path: Path) -> None:
    p = tmp_path / "track.csv"
    p.write_text("t,lat_deg,lon_deg,fix\n0.0,37.7,-122.4,3\nx,1,2,3\n1.0,95.0,-122.4,3\n"
                 "0.0,37.7,-122.4,3\n2.0,37.71,-122.41,\n")
    track, problems = read_track(p)
    assert [f.t_s for f in track.fixes] == [0.0, 2.0]
    assert track.fixes[1].quality is None
    assert [q.split(": ")[0] for q in problems] == [f"{p}:line 3", f"{p}:line 4",
                                                    f"{p}:line 5"]
    assert "latitude 95.0 outside" in problems[1] and "not after" in problems[2]


@pytest.mark.parametrize(("text", "needle"), [
    ("", "empty"),
    ("time,lat_deg,lon_deg\n1,2,3\n", "no t column"),
    ("t,lat_deg,lon_deg\nx,y,z\n", "no usable fix"),
    (b"\xff\xfe\x00t", "not a CSV text file"),
])
def test_a_file_that_is_no_track_is_refused_in_one_line(tmp_path: Path, text: str | bytes,
                                                        needle: str) -> None:
    p = tmp_path / "track.csv"
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    with pytest.raises(TrackError, match=needle) as exc:
        read_track(p)
    assert "\n" not in str(exc.value) and exc.value.exit_code == 65


def test_event_ids_are_stable_and_distinguish_vehicle_log_kind_and_start() -> None:
    a = event_id("car-a", "drive.log", "vehicle:braking", 12.5)
    assert a == event_id("car-a", "drive.log", "vehicle:braking", 12.5)
    others = {event_id("car-b", "drive.log", "vehicle:braking", 12.5),
              event_id("car-a", "other.log", "vehicle:braking", 12.5),
              event_id("car-a", "drive.log", "wheel:FL", 12.5),
              event_id("car-a", "drive.log", "vehicle:braking", 12.500001)}
    assert a not in others and len(others) == 4 and len(a) == 16
    # A file name that is not UTF-8 (os.fsdecode of b"\xff.log") has an id, its bytes' own.
    odd = os.fsdecode(b"\xff.log")
    assert event_id("car-a", odd, "vehicle:braking", 12.5) == event_id(
        "car-a", odd, "vehicle:braking", 12.5) != event_id("car-a", os.fsdecode(b"\xfe.log"),
                                                            "vehicle:braking", 12.5)


def test_rav4_events_carry_their_gnss_position_and_ids_that_repeat(tmp_path: Path) -> None:
    need_rav4()
    gnss = RAV4 / "gnss_ublox.csv"
    runs = []
    for i in range(2):
        out = tmp_path / f"ev{i}.jsonl"
        rc = main(["replay", str(TOYOTA_LOG), "--config", str(RAV4_CONFIG), "--track",
                   str(gnss), "--vehicle", "rav4", "--events", str(out), "--no-progress"])
        assert rc == 0
        runs.append([json.loads(line) for line in out.read_text().splitlines()])
    events = runs[0]
    assert events and runs[0] == runs[1]
    assert len({e["event_id"] for e in events}) == len(events)
    track, _ = read_track(gnss)
    for e in events:
        assert e["vehicle"] == "rav4" and e["log"] == "bus0.log.gz"
        pos = e["position"]
        assert pos is not None  # every maneuver of the minute lies inside the GNSS track
        expect = track.at(0.5 * (e["t_start"] + e["t_end"]))
        assert expect is not None and pos["lat_deg"] == pytest.approx(expect.lat_deg, abs=1e-7)
        assert 37.6 < pos["lat_deg"] < 37.8 and -122.6 < pos["lon_deg"] < -122.3  # San Francisco


def test_without_a_track_events_have_no_position_and_the_config_names_the_vehicle(
        tmp_path: Path) -> None:
    out = tmp_path / "ev.jsonl"
    assert main(["replay", str(REPO / "examples" / "two_surfaces.log"), "--config", str(CONFIG),
                 "--events", str(out), "--no-progress"]) == 0
    events = [json.loads(line) for line in out.read_text().splitlines()]
    assert events and all(e["position"] is None and e["vehicle"] == "config" for e in events)


# -- the archive ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three simulated vehicles (one with two logs) and their manifest."""
    d = tmp_path_factory.mktemp("fleet")
    for seed in (1, 2, 3, 4):
        assert main(["simulate", "--scenario", "thesis", "--maneuvers", "4", "--seed",
                     str(seed), "--out", str(d / f"drive{seed}.log"), "--no-progress"]) == 0
    shutil.copy(CONFIG, d / "car.yaml")
    (d / "fleet.csv").write_text("vehicle,log,config\ncar-a,drive1.log,car.yaml\n"
                                 "car-b,drive2.log,car.yaml\ncar-a,drive3.log,car.yaml\n"
                                 "car-c,drive4.log,car.yaml\n")
    return d


def _dataset_events(dataset: Path) -> dict[str, dict[str, object]]:
    from service.io.events_parquet import read_events

    events = read_events(dataset)
    ids = [e["event_id"] for e in events]
    assert len(ids) == len(set(ids))  # every event once
    return {str(e["event_id"]): e for e in events}


def test_manifest_groups_logs_by_vehicle_relative_to_itself(fleet: Path) -> None:
    vehicles = read_manifest(fleet / "fleet.csv")
    assert [v.vehicle for v in vehicles] == ["car-a", "car-b", "car-c"]
    assert vehicles[0].logs == [fleet / "drive1.log", fleet / "drive3.log"]


def test_archive_events_equal_sequential_replays_for_every_runner(fleet: Path,
                                                                 tmp_path: Path) -> None:
    pytest.importorskip("pyarrow")
    # The sequential reference: roadfriction replay of each vehicle's logs, in time order.
    expected: dict[str, dict[str, object]] = {}
    for vehicle, logs in (("car-a", ["drive1.log", "drive3.log"]), ("car-b", ["drive2.log"]),
                          ("car-c", ["drive4.log"])):
        out = tmp_path / f"{vehicle}.jsonl"
        assert main(["replay", *(str(fleet / log) for log in logs), "--config",
                     str(fleet / "car.yaml"), "--vehicle", vehicle, "--events", str(out),
                     "--no-progress"]) == 0
        for line in out.read_text().splitlines():
            e = json.loads(line)
            expected[e["event_id"]] = e
    assert len(expected) > 10
    for runner in (["--jobs", "1"], ["--jobs", "2"]):
        ds = tmp_path / f"ds{runner[1]}"
        assert main(["replay", "--manifest", str(fleet / "fleet.csv"), "--out", str(ds),
                     *runner, "--no-progress"]) == 0
        assert _dataset_events(ds) == expected
        summary = json.loads((ds / "vehicle=car-a" / "_summary.json").read_text())
        assert summary["error"] is None and summary["files"] == 2
    # Again into the same dataset: replaced, not duplicated.
    assert main(["replay", "--manifest", str(fleet / "fleet.csv"), "--out", str(tmp_path / "ds1"),
                 "--no-progress"]) == 0
    assert _dataset_events(tmp_path / "ds1") == expected


def in_fresh_process(target: Callable[..., None], *args: object) -> None:
    """Run ``target(*args)`` in a new interpreter and fail if it fails (its traceback is in
    the captured stderr). A Dask client leaves its IO-loop threads running in the process for
    good, and the tests that fork (``test_state_crash.py``) need a process with one thread."""
    proc = multiprocessing.get_context("spawn").Process(target=target, args=args)
    proc.start()
    proc.join(600)
    if proc.exitcode is None:
        proc.kill()
        proc.join()
    assert proc.exitcode == 0, f"{target.__name__} failed in its process: exit {proc.exitcode}"


def _archive_on_a_local_cluster(fleet: Path, tmp_path: Path) -> None:
    import distributed

    ref = tmp_path / "ref"
    assert main(["replay", "--manifest", str(fleet / "fleet.csv"), "--out", str(ref),
                 "--jobs", "1", "--no-progress"]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        ds = tmp_path / "dask"
        assert main(["replay", "--manifest", str(fleet / "fleet.csv"), "--out", str(ds),
                     "--scheduler", cluster.scheduler_address, "--no-progress"]) == 0
    assert _dataset_events(ds) == _dataset_events(ref)


def test_archive_on_a_dask_cluster_of_worker_processes(fleet: Path, tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    pytest.importorskip("pyarrow")
    in_fresh_process(_archive_on_a_local_cluster, fleet, tmp_path)


def test_a_bad_log_stops_its_vehicle_only(fleet: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pyarrow")
    bad = tmp_path / "bad.blf"
    bad.write_bytes(b"LOGG" + b"\x00" * 12 + b"not a binary log at all" * 10)
    manifest = tmp_path / "fleet.csv"
    manifest.write_text(f"vehicle,log,config\ncar-a,{fleet / 'drive1.log'},{fleet / 'car.yaml'}\n"
                        f"car-x,{bad},{fleet / 'car.yaml'}\n")
    ds = tmp_path / "ds"
    assert main(["replay", "--manifest", str(manifest), "--out", str(ds), "--jobs", "2",
                 "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "vehicle car-x:" in err and "car-a" not in err
    good = json.loads((ds / "vehicle=car-a" / "_summary.json").read_text())
    failed = json.loads((ds / "vehicle=car-x" / "_summary.json").read_text())
    assert good["error"] is None and good["maneuvers"] > 0
    assert failed["error"] and str(bad) in failed["error"]


@pytest.mark.parametrize(("body", "error", "needle"), [
    ("vehicle,log\ncar,a.log\n", ManifestError, "line 1: the header must name"),
    ("vehicle,log,config\ncar a,drive1.log,car.yaml\n", ManifestError, "line 2: not a vehicle"),
    ("vehicle,log,config\ncar,missing.log,car.yaml\n", ManifestMissingError,
     "line 2: log .*missing.log: no such file"),
    ("vehicle,log,config\ncar,drive1.log,car.yaml\ncar,drive1.log,car.yaml\n", ManifestError,
     "line 3: log .* is already on line 2"),
    ("vehicle,log,config\n", ManifestError, "no log listed"),
])
def test_a_bad_manifest_is_one_located_line(fleet: Path, tmp_path: Path, body: str,
                                            error: type[Exception], needle: str) -> None:
    manifest = fleet / f"bad-{abs(hash(body))}.csv"
    manifest.write_text(body)
    with pytest.raises(error, match=needle) as exc:
        read_manifest(manifest)
    assert "\n" not in str(exc.value)
    code = 66 if error is ManifestMissingError else 65
    assert exc.value.exit_code == code  # type: ignore[attr-defined]
    assert main(["replay", "--manifest", str(manifest), "--out", str(tmp_path / "ds"),
                 "--no-progress"]) == code


def test_an_unreachable_scheduler_is_exit_69(fleet: Path, tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    pytest.importorskip("pyarrow")
    # The command itself, in its own process (the client's IO loop outlives a failed connect).
    proc = subprocess.run(
        [sys.executable, "-m", "service", "replay", "--manifest", str(fleet / "fleet.csv"),
         "--out", str(tmp_path / "d"), "--scheduler", "tcp://127.0.0.1:9", "--no-progress"],
        capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 69, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "no Dask scheduler reachable" in err[0], err
    assert f"{archive.SCHEDULER_TIMEOUT_S:.0f} s" in err[0]


@pytest.mark.parametrize("args", [
    ["--manifest", "M.csv", "--out", "D", "x.log"],
    ["--manifest", "M.csv", "--out", "D", "--events", "e.jsonl"],
    ["x.log", "--jobs", "2"],
    [],
])
def test_archive_options_are_checked(args: list[str]) -> None:
    assert main(["replay", *args, "--no-progress"]) == 2


def test_run_archive_keeps_the_manifest_order(fleet: Path) -> None:
    results = run_archive(read_manifest(fleet / "fleet.csv"), jobs=2)
    assert [r.vehicle for r in results] == ["car-a", "car-b", "car-c"]


# -- the simulated fleet, its positions and the map ---------------------------------------------

@pytest.fixture(scope="module")
def sim_fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated fleet of 3 cars, 8 brakes each, replayed into a dataset."""
    pytest.importorskip("pyarrow")
    d = tmp_path_factory.mktemp("simfleet")
    assert main(["simulate", "--scenario", "fleet", "--vehicles", "3", "--maneuvers", "8",
                 "--seed", "5", "--out", str(d / "fleet"), "--no-progress"]) == 0
    assert main(["replay", "--manifest", str(d / "fleet" / "fleet.csv"), "--out",
                 str(d / "events"), "--no-progress"]) == 0
    return d


def test_fleet_cars_carry_their_gnss_position_into_every_event(sim_fleet: Path) -> None:
    events = [e for e in _dataset_events(sim_fleet / "events").values()
              if e["kind"] == "vehicle"]
    assert len(events) == 24
    network = json.loads((sim_fleet / "fleet" / "network.json").read_text())
    assert any(s["lubricated"] for s in network["segments"])
    for car in ("car001", "car002", "car003"):
        truth = json.loads((sim_fleet / "fleet" / f"{car}.truth.json").read_text())
        mine = sorted((e for e in events if e["vehicle"] == car), key=lambda e: e["t_start"])
        assert len(mine) == len(truth["maneuvers"]) == 8
        for e, m in zip(mine, truth["maneuvers"], strict=True):
            pos = e["position"]
            assert pos is not None and pos["fix"] == 2  # from the car's own GnssPosition frames
            # Within 10 m of the truth (1.5 m receiver noise, 0.1 s between fixes).
            assert abs(pos["lat_deg"] - m["lat_deg"]) * 111_320 < 10.0
            assert m["surface"] == network["segments"][m["segment"]]["surface"]


def test_the_map_of_a_fleet_is_geojson_with_a_picture(sim_fleet: Path, tmp_path: Path) -> None:
    pytest.importorskip("h3")
    out = tmp_path / "map"
    assert main(["map", str(sim_fleet / "events"), "--out", str(out), "--min-observations",
                 "1", "--json"]) == 0
    doc = json.loads((out / "map.geojson").read_text())
    feats = doc["features"]
    assert doc["type"] == "FeatureCollection" and feats
    assert sum(f["properties"]["observations"] for f in feats) == 24
    for f in feats:
        ring = f["geometry"]["coordinates"][0]
        assert len(ring) == 7 and ring[0] == ring[-1]  # a closed hexagon
        assert f["properties"]["status"] in ("high", "slippery")
    assert (out / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The same events with a higher bar: a cell seen once is unconfirmed, not a fact.
    assert main(["map", str(sim_fleet / "events"), "--out", str(tmp_path / "m2"),
                 "--min-observations", "100"]) == 0
    doc2 = json.loads((tmp_path / "m2" / "map.geojson").read_text())
    assert {f["properties"]["status"] for f in doc2["features"]} == {"unconfirmed"}


def test_map_refuses_what_it_cannot_map(fleet: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("h3")
    pytest.importorskip("pyarrow")
    ds = tmp_path / "nopos"
    assert main(["replay", "--manifest", str(fleet / "fleet.csv"), "--out", str(ds),
                 "--no-progress"]) == 0
    assert main(["map", str(ds), "--out", str(tmp_path / "m")]) == 66  # no positions
    assert "no vehicle event with a position" in capsys.readouterr().err
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "x.parquet").write_bytes(b"not parquet")
    assert main(["map", str(junk), "--out", str(tmp_path / "m")]) == 65
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"kind": "vehicle"}\nnot json\n')
    assert main(["map", str(bad), "--out", str(tmp_path / "m")]) == 65
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("bad.jsonl:line 2: not an event (Expecting value: line 1 column 1 "
                            "(char 0))")


def test_the_position_role_is_checked_against_the_dbc(tmp_path: Path) -> None:
    from service.can.mapping import build_input_mapping
    from service.config import Config
    from service.errors import ConfigError

    ok = Config.model_validate({"can": {"position": {
        "message": "GnssPosition", "latitude": "GnssLatitude", "longitude": "GnssLongitude",
        "fix": "GnssFixQuality"}}})
    mapping = build_input_mapping(ok)
    assert mapping.position_message == (0xF4, False)
    with pytest.raises(ValueError, match=r"both name GnssSpeed\.GnssSpeed"):
        Config.model_validate({"can": {"position": {
            "message": "GnssSpeed", "latitude": "GnssSpeed", "longitude": "GnssSpeed"}}})
    bad = Config.model_validate({"can": {"position": {
        "message": "VehicleAccel", "latitude": "LongAccel", "longitude": "NoSuchSignal"}}})
    with pytest.raises(ConfigError) as exc:
        build_input_mapping(bad)
    text = str(exc.value)
    assert "can.position.latitude: LongAccel is in 'm/s^2': a position must be in degrees" in text
    assert "can.position.latitude: LongAccel reaches only ±32°, a latitude needs ±90°" in text
    assert "can.position.longitude" in text and "NoSuchSignal" in text


def _kill_a_worker_mid_archive(fleet: Path, tmp_path: Path) -> None:
    import signal

    import distributed

    from service.io.events_parquet import write_vehicle

    ref = tmp_path / "ref"
    assert main(["replay", "--manifest", str(fleet / "fleet.csv"), "--out", str(ref),
                 "--jobs", "1", "--no-progress"]) == 0
    vehicles = read_manifest(fleet / "fleet.csv")
    ds = tmp_path / "killed"
    killed: list[int] = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        pids = sorted(client.run(os.getpid).values())

        def on_result(result: archive.VehicleResult) -> None:
            write_vehicle(ds, result.vehicle, result.events, result.summary)
            if not killed:  # the first vehicle is in: kill a worker while others run
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        results = run_archive(vehicles, scheduler=client, on_result=on_result)
    assert killed and all(r.error is None for r in results)
    assert _dataset_events(ds) == _dataset_events(ref)


def test_a_dask_worker_killed_mid_archive_loses_and_duplicates_nothing(
        fleet: Path, tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    pytest.importorskip("pyarrow")
    in_fresh_process(_kill_a_worker_mid_archive, fleet, tmp_path)
