"""Hostile inputs to the command line: damaged and disguised logs for ``replay``, broken and
malicious configurations for ``check-config`` and ``replay --config``.

The contract checked for every case: a defined exit code (0 with skipped-line reports, 65 not a
log / cannot be read, 73 an output cannot be created or written, 78 bad configuration, 2 usage),
one line per problem on stderr, starting ``roadfriction:`` and naming the file (or the config
field), never a traceback; and for a log damaged part-way, every output written up to the
damage (the events, the published frames). Figures and the reasons are in
``docs/reliability.md``.
"""

from __future__ import annotations

import gzip
import json
import os
import shutil
import threading
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from conftest import REPO
from measured import baseline_rss as replay_baseline_rss
from measured import measured
from service.cli import main
from synthetic_can import write_log

DRIVE = REPO / "examples" / "two_surfaces.log"
CONFIG = REPO / "config.yaml"
ROOT = os.geteuid() == 0
ROOT_REASON = ("running as root: permission bits do not stop root from reading, and the "
               "venv's interpreter lives under /root, so the check cannot run as another user")


def _cli(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, list[str], str]:
    """``roadfriction ARGS`` in-process: (exit code, stderr lines, stdout)."""
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    return rc, out.err.strip().splitlines(), out.out


def _replay(capsys: pytest.CaptureFixture[str], *args: str | Path
            ) -> tuple[int, list[str], str]:
    return _cli(capsys, "replay", *args, "--config", CONFIG, "--no-progress")


LOG_PROVENANCE = ("log", "event_id")
"""Event fields that name the log file read (its name differs from the clean run's)."""


def _events(path: Path) -> list[dict[str, object]]:
    """The events of a replay, without the fields that name its log."""
    return [{k: v for k, v in json.loads(line).items() if k not in LOG_PROVENANCE}
            for line in path.read_text().splitlines()]


def _one_line_naming(err: list[str], path: Path | str) -> str:
    assert len(err) == 1, err
    assert err[0].startswith("roadfriction: ") and str(path) in err[0], err
    return err[0]


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[dict[str, object]],
                                                             list[can.Message]]:
    """Events and published frames of the undamaged drive."""
    out = tmp_path_factory.mktemp("clean")
    assert main(["replay", str(DRIVE), "--config", str(CONFIG), "--no-progress", "--events",
                 str(out / "ev.jsonl"), "--output-log", str(out / "out.log")]) == 0
    return _events(out / "ev.jsonl"), list(can.LogReader(str(out / "out.log")))


def _assert_prefix_of_clean(clean: tuple[list[dict[str, object]], list[can.Message]],
                            events_path: Path, out_path: Path | None, last_t: float) -> int:
    """The outputs of a damaged replay are exactly the clean run's up to the damage."""
    ref_events, ref_frames = clean
    events = _events(events_path)
    assert events == [e for e in ref_events if float(e["t_end"]) < last_t][: len(events)]
    assert events == ref_events[: len(events)]
    if out_path is not None:
        frames = list(can.LogReader(str(out_path)))
        assert frames, "nothing published before the damage"
        shift = ref_frames[0].timestamp - frames[0].timestamp  # .blf: relative to its start
        assert all(f.timestamp + shift <= last_t + 1e-6 for f in frames)
        for ours, ref in zip(frames, ref_frames, strict=False):
            assert ours.timestamp + shift == pytest.approx(ref.timestamp, abs=1e-5)
            assert bytes(ours.data) == bytes(ref.data)
    return len(events)


# -- 2. hostile logs ----------------------------------------------------------------------------

LOG_BYTES = DRIVE.read_bytes()


def _cut_at(marker: bytes, after: int) -> int:
    """Offset ``after`` bytes into the first line, past 60 % of the log, that has ``marker``."""
    start = LOG_BYTES.index(b"\n", int(len(LOG_BYTES) * 0.6)) + 1
    line = LOG_BYTES.index(marker, start)
    return LOG_BYTES.rindex(b"\n", 0, line) + 1 + after


@pytest.mark.parametrize(("where", "offset", "problem"), [
    ("inside the timestamp", 8, "unparseable candump line"),
    ("inside the channel", 17, "unparseable candump line"),
    ("right after '#'", 23, None),                           # a 0-byte frame: short_frame
    ("an odd number of data digits", 28, "odd number of data digits"),
    ("before the direction flag", 40, None),                 # a complete frame
])
def test_candump_log_cut_mid_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                  clean: tuple[list[dict[str, object]], list[can.Message]],
                                  where: str, offset: int, problem: str | None) -> None:
    """A .log cut mid-line: the torn last line is reported and skipped, or (if python-can can
    read it) dropped as a short frame; exit 0; the outputs hold everything before it."""
    cut = _cut_at(b"0B0#", offset)
    log = tmp_path / "cut.log"
    log.write_bytes(LOG_BYTES[:cut])
    rc, err, _ = _replay(capsys, log, "--events", tmp_path / "ev.jsonl", "--output-log",
                         tmp_path / "out.log", "--json")
    assert rc == 0
    if problem is None:
        assert err == []
    else:
        line = _one_line_naming(err, log)
        assert problem in line and line.endswith(": skipped")
    last_t = float(LOG_BYTES[:cut].rsplit(b"\n(", 1)[0].rsplit(b"(", 1)[1].split(b")")[0])
    assert _assert_prefix_of_clean(clean, tmp_path / "ev.jsonl", tmp_path / "out.log",
                                   last_t) >= 2


def test_odd_data_digits_are_a_bad_line_not_a_wrong_frame(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    """Regression: python-can reads ``0B0#DC1CDC1CDE1CDC1`` (a line cut one digit short) as
    8 bytes whose last one is 0x01, a wheel speed of 4.76 km/h instead of 73; it was used."""
    log = tmp_path / "odd.log"
    log.write_text("(1.00) can0 0B0#DC1CDC1CDE1CDC1C\n(1.01) can0 0B0#DC1CDC1CDE1CDC1\n"
                   "(1.02) can0 0B0#R\n(1.03) can0 0D0#0C0D000\n")
    rc, err, out = _replay(capsys, log, "--json")
    assert rc == 0 and len(err) == 2
    assert f"{log}:line 2: " in err[0] and f"{log}:line 4: " in err[1]
    summary = json.loads(out)
    assert summary["log_problems"] == 2 and summary["dropped"] == {"remote_frame": 1}


@pytest.mark.parametrize("kind", ["blf", "log.gz", "blf.gz"])
def test_binary_and_compressed_logs_cut_mid_object(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        clean: tuple[list[dict[str, object]], list[can.Message]], kind: str) -> None:
    """A .blf cut mid-object, a .log.gz cut: exit 65, one line naming the file and where,
    the events and the published frames (a .blf output log, finalised) up to the cut."""
    frames = list(can.LogReader(str(DRIVE)))
    if kind == "log.gz":
        whole = gzip.compress(LOG_BYTES)
    else:
        blf = write_log(tmp_path / "whole.blf", frames).read_bytes()
        whole = gzip.compress(blf) if kind.endswith(".gz") else blf
    log = tmp_path / f"cut.{kind}"
    log.write_bytes(whole[: int(len(whole) * 0.55)])
    rc, err, out = _replay(capsys, log, "--events", tmp_path / "ev.jsonl", "--output-log",
                           tmp_path / "out.blf", "--json")
    assert rc == 65
    line = _one_line_naming(err, log)
    assert "skipped" not in line  # regression: the damage was also listed as "skipped"
    assert any(w in line for w in ("truncated", "cut short", "ends early", "unreadable"))
    summary = json.loads(out)
    published = list(can.LogReader(str(tmp_path / "out.blf")))
    assert len(published) == summary["published_frames"] > 100
    last_t = max(f.timestamp for f in frames[: summary["frames_read"]])
    events = _events(tmp_path / "ev.jsonl")
    if kind == "log.gz":
        _assert_prefix_of_clean(clean, tmp_path / "ev.jsonl", tmp_path / "out.blf", last_t)
    # (BLF timestamps are relative to the file's start: compare what does not depend on it)
    assert 1 <= len(events) < len(clean[0])
    assert [(e["friction_class"], e["k"]) for e in events] == [
        (e["friction_class"], e["k"]) for e in clean[0][: len(events)]]


def test_a_damaged_file_among_several(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      clean: tuple[list[dict[str, object]], list[can.Message]]
                                      ) -> None:
    """Files are one stream in order: the good one before the damage is processed and
    written; the replay stops at the damage (65); a file after it is not read."""
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(gzip.compress(LOG_BYTES.replace(b"(10", b"(20"))[:20000])
    rc, err, out = _replay(capsys, DRIVE, cut, DRIVE, "--events", tmp_path / "ev.jsonl",
                           "--json")
    assert rc == 65
    _one_line_naming(err, cut)
    assert json.loads(out)["files"] == 2
    assert _events(tmp_path / "ev.jsonl")[: len(clean[0])] == clean[0]


def test_garbage_lines_are_reported_and_change_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        clean: tuple[list[dict[str, object]], list[can.Message]]) -> None:
    lines = LOG_BYTES.split(b"\n")
    garbage = [b"garbage here", b"\x00\x01\x02binary", b"(1000.5) can0 XYZ#00",
               "\u00e9 unicode".encode(), b"\xff\xfe not utf8", b"(nan) can0 0B0#", b"#" * 70000]
    for i, g in enumerate(garbage):
        lines.insert(300 + 500 * i, g)
    log = tmp_path / "garbled.log"
    log.write_bytes(b"\n".join(lines))
    rc, err, out = _replay(capsys, log, "--events", tmp_path / "ev.jsonl", "--json")
    assert rc == 0
    # "(nan) can0 0B0#" is a frame to python-can (dropped: bad_timestamp). "XYZ#00" is not an
    # ID python-can reads, so the ID filter leaves the line to python-can, which rejects it:
    # a bad line with the filter as without (the filter used to count it as an unmapped
    # frame, silently).
    assert len(err) == 6, err
    assert all(e.startswith(f"roadfriction: {log}:line ") and e.endswith(": skipped")
               for e in err)
    assert "'(1000.5) can0 XYZ#00'" in err[2]
    summary = json.loads(out)
    assert summary["log_problems"] == 6 and summary["dropped"] == {"bad_timestamp": 1}
    assert summary["ignored_unmapped"] == 0
    assert _events(tmp_path / "ev.jsonl") == clean[0]
    rc, no_filter, out = _replay(capsys, log, "--json", "--no-filter")
    assert rc == 0 and no_filter == err


def _written(suffix: str) -> Callable[[Path], bytes]:
    def build(folder: Path) -> bytes:
        frames = list(can.LogReader(str(DRIVE)))[:300]
        return write_log(folder / f"source{suffix}", frames).read_bytes()
    return build


WRONG_FORMAT: dict[str, tuple[str, Callable[[Path], bytes], str]] = {
    "random bytes named .log": ("x.log", lambda _: os.urandom(100_000), "not a candump log"),
    "an ASC file named .log": ("x.log", _written(".asc"), "not a candump log"),
    "a CSV file named .log": ("x.log", _written(".csv"), "not a candump log"),
    "a BLF file named .log": ("x.log", _written(".blf"), "not a candump log"),
    "a CSV file named .asc": ("x.asc", _written(".csv"), "not an ASC log"),
    "a candump log named .asc": ("x.asc", lambda _: LOG_BYTES, "not an ASC log"),
    "one line of text named .asc": ("x.asc", lambda _: b"hello\n", "not an ASC log"),
    "a candump log named .blf": ("x.blf", lambda _: LOG_BYTES, "not a BLF log"),
    "a candump log named .trc": ("x.trc", lambda _: LOG_BYTES, "not a TRC log"),
    "a candump log named .csv": ("x.csv", lambda _: LOG_BYTES, "not a CSV log"),
    "a candump log named .log.gz": ("x.log.gz", lambda _: LOG_BYTES, "not gzip-compressed"),
    "a PNG named .log": ("x.log", lambda _: b"\x89PNG\r\n\x1a\n" + os.urandom(4000),
                         "not a candump log"),
}


@pytest.mark.parametrize("case", WRONG_FORMAT)
def test_wrong_format_content(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                              case: str) -> None:
    """Content that is not what the suffix says: exit 65, one line naming the file.
    Regression: a CSV or candump file named .asc read as an empty log (exit 0, 0 frames)."""
    name, content, expected = WRONG_FORMAT[case]
    log = tmp_path / name
    log.write_bytes(content(tmp_path))
    rc, err, _ = _replay(capsys, log)
    assert rc == 65
    assert expected in _one_line_naming(err, log)


def test_an_empty_asc_file_written_by_python_can_is_still_a_log(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "none.asc", [])
    rc, err, _ = _replay(capsys, log)
    assert rc == 66 and "no CAN frame" in _one_line_naming(err, log)  # a log, with nothing


def test_mixed_channels_are_one_stream(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       clean: tuple[list[dict[str, object]], list[can.Message]]
                                       ) -> None:
    """Without ``--channel`` the frames of every channel are one stream (the daemon reads one
    interface): a second channel carrying the same IDs changes the result, and replay says so
    in one warning line that suggests ``--channel``: mirrored frames make every BrakeStatus a
    repeated counter (NOT_WITHIN_SPEC throughout); another car's WheelSpeeds on can1 restart
    the filters on every sample (no maneuver). ``--channel can0`` gives the clean result
    (tests/test_replay_channel.py)."""
    frames = list(can.LogReader(str(DRIVE)))

    def copy(m: can.Message, dt: float, data: bytes | None = None) -> can.Message:
        return can.Message(timestamp=m.timestamp + dt, arbitration_id=m.arbitration_id,
                           data=m.data if data is None else data, channel="can1",
                           is_extended_id=False)

    mirrored = write_log(tmp_path / "mirror.log", sorted(
        [*frames, *(copy(m, 0.0005) for m in frames)], key=lambda m: m.timestamp))
    rc, err, out = _replay(capsys, mirrored, "--events", tmp_path / "ev1.jsonl", "--json")
    s = json.loads(out)
    assert rc == 0 and len(err) == 1
    assert err[0].startswith("roadfriction: warning: mapped frames came on 2 channels")
    assert "can0 6,000" in err[0] and "can1 6,000" in err[0] and "--channel can0" in err[0]
    assert s["dropped"] == {"counter_repeated": 2000}
    assert s["published_qualifiers"] == {"NOT_WITHIN_SPEC": 401, "NO_DATA": 1}
    assert [e["friction_class"] for e in _events(tmp_path / "ev1.jsonl")] == [
        e["friction_class"] for e in clean[0]]
    other = write_log(tmp_path / "other.log", sorted(
        [*frames, *(copy(m, 0.003, bytes(8)) for m in frames if m.arbitration_id == 0xB0)],
        key=lambda m: m.timestamp))
    rc, err, out = _replay(capsys, other, "--events", tmp_path / "ev2.jsonl", "--json")
    s = json.loads(out)
    assert rc == 0 and len(err) == 1 and "(can0 6,000, can1 4,000)" in err[0]
    assert s["maneuvers"] == 0 and s["filter_restarts"]["implausible_velocity_step"] == 4000
    assert s["published_qualifiers"]["OK"] > 390  # the frame says OK: nothing looks wrong


def test_empty_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for suffix in (".log", ".blf", ".asc", ".log.gz"):
        log = tmp_path / f"empty{suffix}"
        log.write_bytes(b"")
        rc, err, out = _replay(capsys, log, "--json", "--events", tmp_path / "ev.jsonl")
        assert rc == 66  # nothing estimated: said loudly (it was 0, silently)
        assert "no CAN frame in the input (an empty log?)" in _one_line_naming(err, log)
        s = json.loads(out)
        assert s["frames_read"] == s["published_frames"] == 0
        assert _events(tmp_path / "ev.jsonl") == []


def test_directory_and_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "logs.log"
    folder.mkdir()
    rc, err, _ = _replay(capsys, folder)
    assert rc == 65 and "is a directory, not a regular file" in _one_line_naming(err, folder)
    rc, err, _ = _replay(capsys, tmp_path / "absent.log")
    assert rc == 65 and "no such file" in _one_line_naming(err, tmp_path / "absent.log")


def test_a_fifo_is_streamed(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                            clean: tuple[list[dict[str, object]], list[can.Message]]) -> None:
    fifo = tmp_path / "live.log"
    os.mkfifo(fifo)

    def feed() -> None:
        with fifo.open("wb") as fh:
            for i in range(0, len(LOG_BYTES), 4096):
                fh.write(LOG_BYTES[i : i + 4096])

    writer = threading.Thread(target=feed, daemon=True)
    writer.start()
    rc, err, _ = _replay(capsys, fifo, "--events", tmp_path / "ev.jsonl")
    writer.join(10)
    assert (rc, err) == (0, [])
    assert _events(tmp_path / "ev.jsonl") == clean[0]


@pytest.mark.skipif(ROOT, reason=ROOT_REASON)
def test_unreadable_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "secret.log"
    shutil.copy(DRIVE, log)
    log.chmod(0)
    rc, err, _ = _replay(capsys, log)
    assert rc == 65 and "Permission denied" in _one_line_naming(err, log)


@pytest.mark.parametrize(("option", "target", "expected"), [
    ("--output-log", "missing/out.log", "cannot create"),
    ("--events", "missing/ev.jsonl", "cannot create"),
    ("--events", ".", "cannot create (Is a directory)"),
    ("--csv", "missing/s.csv", "cannot create"),
    ("--report", "a-file", "cannot create (File exists)"),
    ("--save-state", "missing/state.json", "cannot create (no such directory"),
])
def test_outputs_that_cannot_be_created(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        option: str, target: str, expected: str) -> None:
    (tmp_path / "a-file").write_text("x")
    path = tmp_path / target
    rc, err, _ = _replay(capsys, DRIVE, option, path)
    assert rc == 73
    assert expected in _one_line_naming(err, path)


def test_state_that_is_not_a_calibration(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """``--state`` is an input: not a calibration is bad input data (65), the file stays (it
    was a usage error, 2, and the file was renamed to ``state.json.corrupt-1``)."""
    state = tmp_path / "state.json"
    state.write_text("{}")
    rc, err, _ = _replay(capsys, DRIVE, "--state", state)
    assert rc == 65 and "invalid calibration state" in _one_line_naming(err, state)
    assert state.read_text() == "{}"


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
@pytest.mark.parametrize(("option", "name"), [
    ("--events", "ev.jsonl"), ("--csv", "s.csv"), ("--output-log", "out.log"),
    ("--output-log", "out.blf"),
])
def test_outputs_failing_while_written(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       option: str, name: str) -> None:
    """Regression: a full disk while writing (/dev/full) ended in an OSError traceback,
    exit 1. Now one line naming the output, exit 73."""
    path = tmp_path / name
    path.symlink_to("/dev/full")
    rc, err, _ = _replay(capsys, DRIVE, option, path)
    assert rc == 73
    assert "No space left on device" in _one_line_naming(err, path)


def test_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err, _ = _replay(capsys, tmp_path / "drive.pcap")
    assert rc == 65 and "unknown CAN log format '.pcap'" in _one_line_naming(
        err, tmp_path / "drive.pcap")
    with pytest.raises(SystemExit) as info:
        main(["replay", str(DRIVE), "--no-such-option"])
    assert info.value.code == 2


# -- huge files: bounded memory, measured in a subprocess ---------------------------------------

_measured = measured


@pytest.fixture(scope="module")
def baseline_rss() -> int:
    """Peak RSS of replaying the 250 kB example log (imports included)."""
    return replay_baseline_rss(CONFIG)


def test_three_gigabyte_sparse_log(tmp_path: Path, baseline_rss: int) -> None:
    """f.truncate(3 GiB) named .log: no newline in 3 GiB, so no log: refused after reading
    its first 64 KiB line, in bounded memory."""
    log = tmp_path / "sparse.log"
    with log.open("wb") as f:
        f.truncate(3 * 1024**3)
    rc, err, _, rss, secs = _measured("replay", log, "--config", CONFIG, "--no-progress")
    assert rc == 65
    assert "not a candump log (line 1 is longer than 65536 bytes" in _one_line_naming(err, log)
    assert secs < 5.0 and rss < baseline_rss + 32 * 1024


@pytest.mark.slow  # reads 3 GiB: about 9 s
def test_three_gigabyte_hole_after_a_log(tmp_path: Path, baseline_rss: int,
                                         clean: tuple[list[dict[str, object]],
                                                      list[can.Message]]) -> None:
    """The drive, then a 3 GiB zero-filled tail (a crashed writer): the drive is replayed, the
    hole is one skipped line, streamed in 64 KiB chunks (memory as for the drive alone)."""
    log = tmp_path / "hole.log"
    with log.open("wb") as f:
        f.write(LOG_BYTES)
        f.truncate(3 * 1024**3)
    rc, err, out, rss, _ = _measured("replay", log, "--config", CONFIG, "--no-progress",
                                     "--json", "--events", tmp_path / "ev.jsonl")
    assert rc == 0
    assert "line 6001: line longer than 65536 bytes" in _one_line_naming(err, log)
    assert json.loads(out)["frames_read"] == 6000
    assert _events(tmp_path / "ev.jsonl") == clean[0]
    assert rss < baseline_rss + 32 * 1024


def test_gzip_bomb_log(tmp_path: Path, baseline_rss: int) -> None:
    """The drive then 1 GiB of zeros, gzip-compressed to 5 MB: decompressed as a stream."""
    log = tmp_path / "bomb.log.gz"
    comp = zlib.compressobj(1, zlib.DEFLATED, 31)
    zeros = bytes(1 << 24)
    with log.open("wb") as f:
        f.write(comp.compress(LOG_BYTES))
        for _ in range(64):
            f.write(comp.compress(zeros))
        f.write(comp.flush())
    rc, err, out, rss, secs = _measured("replay", log, "--config", CONFIG, "--no-progress",
                                        "--json")
    assert rc == 0 and len(err) == 1 and "longer than 65536 bytes" in err[0]
    assert json.loads(out)["frames_read"] == 6000
    assert rss < baseline_rss + 32 * 1024 and secs < 30


# -- 3. hostile configurations ------------------------------------------------------------------

BOMB = "".join(
    f"l{i}: &l{i} [{', '.join([f'*l{i - 1}' if i else 'lol'] * 9)}]\n" for i in range(9))
"""Billion laughs: nine levels of nine aliases, 9⁹ = 387,420,489 strings when expanded."""

DBC_OTHER = ('VERSION ""\nNS_ :\nBS_:\nBU_: A\nBO_ 100 Other: 8 A\n'
             ' SG_ Sig : 0|8@1+ (1,0) [0|255] "" A\n')
WHEELS_TYPO = ("can:\n  wheels:\n    fl: {message: WheelSpeeds, signal: WheelSpeedLF}\n"
               "    fr: {message: WheelSpeeds, signal: WheelSpeedFR}\n"
               "    rl: {message: WheelSpeeds, signal: WheelSpeedRL}\n"
               "    rr: {message: WheelSpeeds, signal: WheelSpeedRR}\n")

# name -> (config text or bytes, extra files {name: content}, expected fragment of a line)
BAD_CONFIGS: dict[str, tuple[str | bytes, dict[str, str | bytes], str]] = {
    "tabs": ("estimator:\n\tvehicle:\n\t\tmass_kg: 1500\n", {}, ":2: invalid YAML: found "
             "character '\\t'"),
    "unclosed bracket": ("estimator: {vehicle: [1, 2\n", {}, "invalid YAML: expected ','"),
    "unclosed quote": ('estimator: "abc\n', {}, "invalid YAML"),
    "wrong type": ("estimator:\n  vehicle:\n    mass_kg: heavy\n", {},
                   ":3: estimator.vehicle.mass_kg: Input should be a valid number"),
    "section is a number": ("estimator:\n  sampling: 5\n", {}, ":2: estimator.sampling:"),
    "unknown key": ("estimator:\n  vehicle:\n    mass: 1500\n", {},
                    ":3: estimator.vehicle.mass: unknown key"),
    "out of range": ("estimator:\n  maneuver:\n    mu_cut: 7\n", {},
                     ":3: estimator.maneuver.mu_cut: Input should be less than"),
    "nan": ("estimator:\n  vehicle:\n    mass_kg: .nan\n", {}, "estimator.vehicle.mass_kg"),
    "top level a list": ("- 1\n- 2\n", {}, ":1: the top level must be a mapping"),
    "python object tag": ("estimator: !!python/object/apply:os.system ['true']\n", {},
                          "could not determine a constructor"),
    "DBC missing": ("can:\n  dbc: nope.dbc\n", {}, "can.dbc: cannot read DBC"),
    "DBC is a directory": ("can:\n  dbc: sub\n", {"sub/": ""}, "can.dbc: cannot read DBC"),
    "DBC not a DBC (text)": ("can:\n  dbc: x.dbc\n", {"x.dbc": "this is not a dbc {}\n"},
                             "is not a valid DBC file"),
    "DBC not a DBC (binary)": ("can:\n  dbc: x.dbc\n",
                               {"x.dbc": bytes(range(256)) * 20},
                               "is not a DBC file (not Windows-1252 or UTF-8 text"),
    "DBC without the mapped messages": ("can:\n  dbc: o.dbc\n", {"o.dbc": DBC_OTHER},
                                        "can.wheels.fl.message: no message 'WheelSpeeds'"),
    "signal name typo": (WHEELS_TYPO, {}, "can.wheels.fl.signal: no signal 'WheelSpeedLF' in "
                         "message WheelSpeeds (did you mean WheelSpeedFL?)"),
    "output DBC missing": ("can:\n  output: {dbc: none.dbc}\n", {}, "can.output.dbc:"),
    "billion laughs": (BOMB, {}, ":1: l0: unknown key"),
    "billion laughs in a field": (BOMB + "estimator:\n  braking:\n    braked_wheels: *l8\n",
                                  {}, "estimator.braking.braked_wheels.0: Input should be"),
    "recursive alias": ("a: &x [*x]\n", {}, "a recursive alias"),
    "nested 5000 deep": ("a: " + "[" * 5000 + "]" * 5000 + "\n", {}, "nested too deeply"),
    "NUL byte": (b"estimator: {}\x00\n", {}, "unacceptable character #x0000"),
    "non-UTF-8": ("# caf\xe9\n".encode("latin-1"), {}, "not UTF-8 text"),
    "a key given twice": ("estimator:\n  vehicle: {mass_kg: 1500}\nestimator: {}\n", {},
                          ":3: estimator: given twice (first at line 1)"),
    "10 MB": ("# padding\n" * 1_000_000, {}, "too large for a configuration file"),
    "many unknown keys": ("".join(f"k{i}: {i}\n" for i in range(200)), {},
                          "... and 150 more problems"),
}


def _write_case(tmp_path: Path, case: str) -> Path:
    text, files, _ = BAD_CONFIGS[case]
    for name, content in files.items():
        target = tmp_path / name
        if name.endswith("/"):
            target.mkdir()
        elif isinstance(content, bytes):
            target.write_bytes(content)
        else:
            target.write_text(content, encoding="cp1252")
    cfg = tmp_path / "bad.yaml"
    if isinstance(text, bytes):
        cfg.write_bytes(text)
    else:
        cfg.write_text(text)
    return cfg


@pytest.mark.parametrize("command", ["check-config", "replay"])
@pytest.mark.parametrize("case", BAD_CONFIGS)
def test_bad_configuration(tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str,
                           command: str) -> None:
    """Exit 78, one line per problem, each naming the file or the config field, no
    traceback, within a second or two whatever the file holds."""
    cfg = _write_case(tmp_path, case)
    args = (["check-config", cfg] if command == "check-config" else
            ["replay", DRIVE, "--config", cfg, "--no-progress"])
    start = time.perf_counter()
    rc, err, out = _cli(capsys, *args)
    # A hang guard, not a speed test (the machine is shared): a second or two when quiet.
    assert time.perf_counter() - start < 60.0
    assert rc == 78, err
    assert out == ""
    assert err and all(line.startswith(("roadfriction: can.", f"roadfriction: {cfg}"))
                       for line in err), err
    assert any(BAD_CONFIGS[case][2] in line for line in err), err
    assert len(err) <= 51


def test_billion_laughs_is_bounded_in_a_subprocess(tmp_path: Path, baseline_rss: int) -> None:
    """Regression: the line-number walk visited 9⁹ alias paths (hours, gigabytes)."""
    cfg = tmp_path / "bomb.yaml"
    cfg.write_text(BOMB + "estimator:\n  braking:\n    braked_wheels: *l8\n")
    rc, err, _, rss, secs = _measured("check-config", cfg)
    assert rc == 78 and secs < 2.0 and rss < baseline_rss + 32 * 1024
    assert all(len(line) < 300 for line in err)


@pytest.mark.parametrize("path", ["/dev/zero", "/dev/urandom"])
def test_endless_config_and_dbc(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                path: str) -> None:
    """A config or a DBC named /dev/zero is refused unread (it was read until memory ran
    out, then after a bounded read); a regular file over the cap is refused by its size."""
    if not Path(path).exists():
        pytest.skip(f"no {path}")
    rc, err, _ = _cli(capsys, "check-config", path)
    assert rc == 78 and "is a character device, not a regular file" in _one_line_naming(
        err, path)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"can:\n  dbc: {path}\n")
    rc, err, _ = _cli(capsys, "check-config", cfg)
    line = _one_line_naming(err, path)
    assert rc == 78 and "can.dbc: cannot read DBC" in line and "character device" in line
    big = tmp_path / "big.yaml"
    with big.open("wb") as f:
        f.truncate(2 << 20)
    rc, err, _ = _cli(capsys, "check-config", big)
    assert rc == 78 and "too large for a configuration file (over 1 MiB)" in _one_line_naming(
        err, big)
    big_dbc = tmp_path / "big.dbc"
    with big_dbc.open("wb") as f:
        f.truncate(65 << 20)
    cfg.write_text(f"can:\n  dbc: {big_dbc}\n")
    rc, err, _ = _cli(capsys, "check-config", cfg)
    assert rc == 78 and "too large for a DBC file (over 1 MiB)" in _one_line_naming(
        err, big_dbc)


def test_utf8_dbc_with_bytes_windows_1252_lacks(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Regression: a UTF-8 DBC whose comments hold Á (C3 81) or Ý (C3 9D) — bytes that
    Windows-1252 does not define — ended in a UnicodeDecodeError traceback."""
    text = (REPO / "dbc" / "roadfriction.dbc").read_text(encoding="cp1252")
    (tmp_path / "utf8.dbc").write_bytes(text.replace("Wheel speed FL", "Rad vorne links ÁÝ")
                                        .encode("utf-8"))
    cfg = tmp_path / "c.yaml"
    cfg.write_text("can:\n  dbc: utf8.dbc\n")
    rc, err, out = _cli(capsys, "check-config", cfg)
    assert (rc, err) == (0, []) and "valid" in out


@pytest.mark.parametrize("text", ["", "# only a comment\n", "---\n"])
def test_empty_config_is_the_defaults(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      text: str) -> None:
    cfg = tmp_path / "empty.yaml"
    cfg.write_text(text)
    rc, err, out = _cli(capsys, "check-config", cfg)
    assert (rc, err) == (0, []) and out.startswith(f"# {cfg}: valid")
    rc, err, _ = _cli(capsys, "replay", DRIVE, "--config", cfg, "--no-progress")
    assert (rc, err) == (0, [])


def test_missing_config_and_directory_exit_78_everywhere(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    """Consistent: a missing or unreadable config is a configuration error (78) for every
    command, not a usage error (2); a missing *log* is bad input (65)."""
    for path, expected in [(tmp_path / "absent.yaml", "no such file"),
                           (tmp_path, "is a directory, not a regular file")]:
        for args in (["check-config", path], ["replay", DRIVE, "--config", path,
                                              "--no-progress"],
                     ["estimate", REPO / "examples" / "two_surfaces.csv", "--config", path]):
            rc, err, _ = _cli(capsys, *args)
            assert rc == 78 and expected in _one_line_naming(err, path), (args, err)


@pytest.mark.skipif(ROOT, reason=ROOT_REASON)
def test_unreadable_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "secret.yaml"
    cfg.write_text("estimator: {}\n")
    cfg.chmod(0)
    rc, err, _ = _cli(capsys, "check-config", cfg)
    assert rc == 78 and "Permission denied" in _one_line_naming(err, cfg)
