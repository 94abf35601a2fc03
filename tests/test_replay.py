"""``roadfriction replay`` end to end: the simulated example drive, every log format, bad
logs, missing inputs, and the real Toyota RAV4 minute (skipped when its folder is absent)."""

from __future__ import annotations

import csv
import gzip
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import pytest
from real_rav4 import RAV4

from conftest import REPO
from service.can.checksums import e2e_crc8
from service.cli import main
from synthetic_can import frames_from_rows, read_rows, write_log

DRIVE = REPO / "examples" / "two_surfaces.log"
CONFIG = REPO / "config.yaml"
PROJECT_DB = cantools.database.load_file(str(REPO / "dbc" / "roadfriction.dbc"))
ROAD_FRICTION = PROJECT_DB.get_message_by_name("RoadFriction")


def _replay(*args: str | Path) -> int:
    return main(["replay", *map(str, args), "--no-progress"])


def _events(path: Path) -> list[dict[str, object]]:
    """The wheel events of an events file (each maneuver's vehicle event follows them)."""
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    return [e for e in lines if e["kind"] == "wheel"]


def _check_published(frames: list[can.Message]) -> list[dict[str, object]]:
    """Every published frame: right ID, valid CRC, counter stepping 0..14, decodes."""
    assert frames, "nothing was published"
    data_id = ROAD_FRICTION.dbc.attributes["E2EDataID"].value
    decoded = []
    for i, f in enumerate(frames):
        assert f.arbitration_id == ROAD_FRICTION.frame_id and len(f.data) == 8
        assert f.data[0] == e2e_crc8(f.arbitration_id, f.data, 0, data_id)
        assert f.data[1] & 0x0F == i % 15
        decoded.append({k: str(v) for k, v in ROAD_FRICTION.decode(f.data).items()})
    return decoded


@pytest.fixture(scope="module")
def drive_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("drive")
    rc = _replay(DRIVE, "--config", CONFIG, "--events", out / "ev.jsonl", "--csv",
                 out / "series.csv", "--output-log", out / "out.log", "--report", out / "rep")
    assert rc == 0
    return out


def test_simulated_drive_events_follow_the_contract(drive_run: Path) -> None:
    events = _events(drive_run / "ev.jsonl")
    assert [e["friction_class"] for e in events] == ["high"] * 3 + ["reduced"] * 2
    keys = {"t_start", "t_end", "wheel", "friction_demand", "k", "k_ref", "ratio",
            "friction_class", "qualifier", "calibration_admitted", "n_points"}
    for e in events:
        assert keys <= e.keys()
        assert e["wheel"] == "FL" and e["qualifier"] == "OK"
        assert 1000.0 < e["t_start"] < e["t_end"] < 1045.0  # log time base (t0 = 1000 s)
        assert e["n_points"] > 10
    dry, wet = events[:3], events[3:]
    assert all(25.0 < e["k"] < 36.0 for e in dry)
    assert all(e["ratio"] < 0.94 for e in wet)
    assert events[0]["calibration_admitted"] is True  # first brake reached |µ| ≥ 0.6


def test_simulated_drive_csv_has_every_sample(drive_run: Path) -> None:
    with (drive_run / "series.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t_s", "v_mps", "a_mps2", "force_n", "slip_fl", "mu_fl", "k_fl",
                             "v_sigma_mps", "wheel_fl_mps"]
    assert all(r["v_sigma_mps"] == "" for r in rows)  # reference wheels: no observer
    # One row per wheel-speed frame, except while the 40-tap OFD warms up after each of the
    # drive's 5 filter (re)starts (its synthetic brakes start with a velocity step).
    assert 4000 - 5 * 40 <= len(rows) <= 4000 - 5 * 38
    braking = [r for r in rows if r["mu_fl"] and float(r["mu_fl"]) < -0.3]
    # Only the front-left wheel brakes: |µ_fl| > 0.3 on it decelerates the car by > 0.8 m/s².
    assert braking and all(float(r["a_mps2"]) < -0.8 for r in braking)
    assert all(float(r["slip_fl"]) < 0 for r in braking if r["slip_fl"])


def test_output_log_is_read_by_python_can_and_cantools(drive_run: Path) -> None:
    frames = list(can.LogReader(str(drive_run / "out.log")))
    decoded = _check_published(frames)
    span = frames[-1].timestamp - frames[0].timestamp
    cyclic = round(span / 0.1) + 1
    assert cyclic <= len(frames) <= cyclic + 10  # 100 ms cycle plus class-change frames
    assert {d["FrictionClass"] for d in decoded} >= {"NOT_AVAILABLE", "HIGH", "REDUCED"}
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(REPO / "dbc" / "roadfriction.dbc")],
        input=(drive_run / "out.log").read_text(), capture_output=True, text=True, check=True,
    )
    assert proc.stdout.count("RoadFriction(") == len(frames)
    assert "FrictionClass: REDUCED" in proc.stdout


def test_report_links_existing_figures(drive_run: Path) -> None:
    index = (drive_run / "rep" / "index.md").read_text()
    pngs = [p for p in (drive_run / "rep").glob("*.png")]
    assert pngs and all(p.name in index for p in pngs)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".log.gz",
                                    ".asc.gz", ".blf.gz"])
def test_every_log_format_gives_the_same_events(tmp_path: Path, suffix: str) -> None:
    if suffix == ".mf4":
        pytest.importorskip("asammdf")
    frames = list(can.LogReader(str(DRIVE)))
    if suffix.endswith(".gz"):
        plain = write_log(tmp_path / f"drive{suffix[:-3]}", frames)
        log = tmp_path / f"drive{suffix}"
        with plain.open("rb") as src, gzip.open(log, "wb") as dst:
            shutil.copyfileobj(src, dst)
    else:
        log = write_log(tmp_path / f"drive{suffix}", frames)
    assert _replay(log, "--config", CONFIG, "--events", tmp_path / "ev.jsonl") == 0
    events = _events(tmp_path / "ev.jsonl")
    assert [e["friction_class"] for e in events] == ["high"] * 3 + ["reduced"] * 2
    reference = tmp_path / "ref.jsonl"
    assert _replay(DRIVE, "--config", CONFIG, "--events", reference) == 0
    # Some formats keep timestamps relative to the file's start (.asc, .blf): compare times
    # relative to the first event.
    refs = _events(reference)
    for ours, ref in zip(events, refs, strict=True):
        assert ours["k"] == pytest.approx(ref["k"], rel=1e-4)
        assert ours["t_end"] - events[0]["t_start"] == pytest.approx(
            ref["t_end"] - refs[0]["t_start"], abs=1e-4)


def test_missing_inputs_still_publish_no_data(tmp_path: Path) -> None:
    rows = read_rows(REPO / "examples" / "two_surfaces.csv")[:1500]
    frames = frames_from_rows(rows)
    # Wheel speeds stop after 8 s; only brake frames keep coming for 4 s more.
    cut = frames[0].timestamp + 8.0
    kept = [f for f in frames if f.timestamp < cut or f.arbitration_id != 0xB0]
    log = write_log(tmp_path / "gap.log", kept)
    assert _replay(log, "--config", CONFIG, "--output-log", tmp_path / "out.log") == 0
    decoded = _check_published(list(can.LogReader(str(tmp_path / "out.log"))))
    late = decoded[-30:]  # the last 3 s
    assert all(d["FrictionQualifier"] == "NO_DATA" for d in late)
    assert all(d["FrictionClass"] == "NOT_AVAILABLE" for d in late)
    assert all(d["SlipSlope"] == "SNA" for d in late)
    assert any(d["FrictionQualifier"] == "OK" for d in decoded)


def test_garbled_lines_are_located_and_skipped(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    lines = DRIVE.read_text().splitlines()
    lines.insert(100, "this is not a frame")
    lines.insert(2000, "(1000.5) can0 0B0#ZZ")
    log = tmp_path / "garbled.log"
    log.write_text("\n".join(lines) + "\n")
    assert _replay(log, "--config", CONFIG, "--events", tmp_path / "ev.jsonl") == 0
    err = capsys.readouterr().err
    assert f"{log}:line 101" in err and f"{log}:line 2001" in err
    assert len(_events(tmp_path / "ev.jsonl")) == 5


def test_not_a_log_exits_65_and_keeps_earlier_results(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    bogus = tmp_path / "photo.log"
    bogus.write_bytes(bytes(range(256)) * 64)
    rc = _replay(DRIVE, bogus, "--config", CONFIG, "--events", tmp_path / "ev.jsonl")
    assert rc == 65
    err = capsys.readouterr().err.strip().splitlines()
    assert any(str(bogus) in line for line in err)
    assert "Traceback" not in "\n".join(err)
    assert len(_events(tmp_path / "ev.jsonl")) == 5  # the good file before it was processed


def test_timestamps_going_backwards_restart_cleanly(tmp_path: Path) -> None:
    rows = read_rows(REPO / "examples" / "two_surfaces.csv")
    frames = frames_from_rows(rows)
    half = len(frames) // 2
    for f in frames[half:]:
        f.timestamp -= 15.0  # the second half jumps 15 s back
    log = write_log(tmp_path / "back.log", frames)
    assert _replay(log, "--config", CONFIG, "--output-log", tmp_path / "out.log", "--json",
                   "--events", tmp_path / "ev.jsonl") == 0
    _check_published(list(can.LogReader(str(tmp_path / "out.log"))))
    events = _events(tmp_path / "ev.jsonl")
    # The jump cuts one brake in two: its second part restarts mid-ramp, and an untrusted fit
    # must not be classified. The others are unaffected.
    for e in events:
        assert e["friction_class"] in {"high", "reduced"} if e["k_trusted"] else (
            e["friction_class"] == "not_available" and e["ratio"] is None)
    assert sum(e["friction_class"] != "not_available" for e in events) >= 4


def test_unknown_suffix_and_missing_file_are_one_line(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    assert _replay(tmp_path / "x.pcap", "--config", CONFIG) == 65  # not a log, by its name
    assert _replay(tmp_path / "missing.log", "--config", CONFIG) == 65
    err = capsys.readouterr().err
    assert "Traceback" not in err and ".pcap" in err and "missing.log" in err


# -- the real Toyota RAV4 minute ------------------------------------------------------------

@pytest.fixture(scope="module")
def rav4_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    if not (RAV4 / "bus0.log.gz").exists():
        pytest.skip(f"{RAV4} not present")
    out = tmp_path_factory.mktemp("rav4")
    cfg = REPO / "examples" / "toyota_rav4.yaml"
    proc = subprocess.run(
        [sys.executable, "-m", "service", "replay", str(RAV4 / "bus0.log.gz"), "--config",
         str(cfg), "--events", str(out / "ev.jsonl"), "--output-log", str(out / "out.log"),
         "--csv", str(out / "s.csv"), "--json", "--no-progress"],
        capture_output=True, text=True, cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("strict=False") == 1  # the lenient DBC load warns once
    return out, json.loads(proc.stdout)


def test_rav4_minute_decodes_without_errors(rav4_run: tuple[Path, dict[str, object]]) -> None:
    _, summary = rav4_run
    assert summary["frames_read"] == 53800
    assert summary["dropped"] == {} and summary["invalid_values"] == {}
    assert summary["log_problems"] == 0
    # + every SPEED, KINEMATICS (accelerometer) and GAS_PEDAL frame
    assert summary["mapped_accepted"] == summary["samples"] + 2487 + 4974 + 1890


def test_rav4_minute_never_calls_the_road_slippery(
    rav4_run: tuple[Path, dict[str, object]]
) -> None:
    out, _summary = rav4_run
    for e in _events(out / "ev.jsonl"):
        assert e["friction_class"] not in {"reduced", "low"}
    decoded = _check_published(list(can.LogReader(str(out / "out.log"))))
    assert {d["FrictionClass"] for d in decoded} <= {"NOT_AVAILABLE", "HIGH"}
    assert len(decoded) >= 590  # 60 s at 100 ms


@pytest.mark.parametrize("log", ["drive", "rav4"])
def test_id_filter_changes_nothing_but_speed(tmp_path: Path, log: str) -> None:
    # Replay reads only the mapped IDs, as the daemon's kernel filter does: the published
    # frames, the events and the counts must be exactly those of a pass over every frame.
    if log == "rav4":
        if not (RAV4 / "bus0.log.gz").exists():
            pytest.skip(f"{RAV4} not present")
        path, cfg = RAV4 / "bus0.log.gz", REPO / "examples" / "toyota_rav4.yaml"
    else:
        frames = list(can.LogReader(str(DRIVE)))
        noise = [can.Message(timestamp=f.timestamp + 0.003, arbitration_id=0x123 + i % 50,
                             data=bytes(8)) for i, f in enumerate(frames)]
        tail = [can.Message(timestamp=frames[-1].timestamp + 0.5 * i, arbitration_id=0x7FF,
                            data=b"") for i in range(1, 20)]  # the log ends with 9.5 s of noise
        path = write_log(tmp_path / "mixed.log",
                         sorted(frames + noise, key=lambda m: m.timestamp) + tail)
        cfg = CONFIG
    outs = []
    for extra in ([], ["--no-filter"]):
        out = tmp_path / f"out{len(extra)}.log"
        assert _replay(path, "--config", cfg, "--output-log", out, "--events",
                       tmp_path / f"ev{len(extra)}.jsonl", *extra) == 0
        outs.append(out.read_text())
    assert outs[0] == outs[1]
    assert (tmp_path / "ev0.jsonl").read_text() == (tmp_path / "ev1.jsonl").read_text()


def test_realtime_paces_frames_by_their_timestamps(tmp_path: Path) -> None:
    frames = [f for f in can.LogReader(str(DRIVE)) if f.timestamp < 1001.0]  # 1 s of log
    log = write_log(tmp_path / "one_second.log", frames)
    start = time.monotonic()
    assert _replay(log, "--config", CONFIG, "--realtime") == 0
    assert time.monotonic() - start >= 0.95
    start = time.monotonic()
    assert _replay(log, "--config", CONFIG) == 0
    assert time.monotonic() - start < 0.9  # as fast as possible without --realtime


def test_progress_line_shows_frames_per_second() -> None:
    import io

    from service.cli.progress import Progress

    out = io.StringIO()
    p = Progress("replay", stream=out, force=True)
    p._last = -1.0  # draw at once
    p.update(12_345, "drive.log")
    p.close()
    text = out.getvalue()
    assert "12,345 frames" in text and "frames/s" in text and "drive.log" in text
    assert text.endswith("\r\033[K")
