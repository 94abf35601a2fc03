"""The command line under attack: tracebacks, Ctrl-C, silent success, misleading output.

Each test reproduces an attack that once went wrong (the docstring says how), and the classes
are closed as classes: every command under SIGINT, every output option of every command into
a directory, a missing directory and a full disk, every option of every command with help, every
exit code documented.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from conftest import REPO, default_sigint
from service.cli import build_parser, main
from service.errors import EX_CANTCREAT, EX_DATAERR, EX_INTERRUPTED, EX_NOINPUT, EX_USAGE

DRIVE = REPO / "examples" / "two_surfaces.log"
SAMPLES = REPO / "examples" / "two_surfaces.csv"
FULL = Path("/dev/full")
needs_dev_full = pytest.mark.skipif(not FULL.exists(), reason="no /dev/full")
PYTHON_NOISE = ("Traceback", "Exception in thread", "Exception ignored")


def cli(*args: str | Path, cwd: Path = REPO, env: dict[str, str] | None = None,
        timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout,
                          env=_env() if env is None else env)


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


def quiet(err: str) -> None:
    for noise in PYTHON_NOISE:
        assert noise not in err, err


def one_line(err: str, *names: str | Path) -> str:
    """The stderr of a failed command: one line, naming each of ``names``."""
    quiet(err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for name in names:
        assert str(name) in lines[0], (name, err)
    return lines[0]


def moved_config(folder: Path) -> Path:
    """A valid configuration for a car whose wheel speeds are on 0x1B0 and brake status on
    0x1D0: it maps none of the frames of the example drives (0x0B0, 0x0D0)."""
    text = (REPO / "dbc" / "roadfriction.dbc").read_text()
    (folder / "moved.dbc").write_text(text.replace(" 176 ", " 432 ").replace(" 208 ", " 464 "))
    cfg = folder / "moved.yaml"
    cfg.write_text("can:\n  dbc: moved.dbc\n")
    return cfg


# -- 10. tracebacks -------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["simulate", "demo"])
def test_negative_seed_is_a_usage_error(tmp_path: Path, command: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """``simulate/demo --seed -1`` ended in numpy's ValueError traceback."""
    argv = [command, "--scenario", "thesis", "--maneuvers", "1", "--seed", "-1"]
    if command == "simulate":
        argv += ["--out", str(tmp_path / "d.log")]
    assert main(argv) == EX_USAGE
    assert "--seed must be a whole number >= 0, not -1" in one_line(capsys.readouterr().err)
    assert not (tmp_path / "d.log").exists()


def test_simulate_truth_that_is_a_directory_is_refused_before_simulating(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``simulate --truth DIR`` simulated the whole drive, then IsADirectoryError."""
    start = time.monotonic()
    rc = main(["simulate", "--scenario", "thesis", "--maneuvers", "20", "--out",
               str(tmp_path / "d.log"), "--truth", str(tmp_path), "--no-progress"])
    assert rc == EX_CANTCREAT
    assert "Is a directory" in one_line(capsys.readouterr().err, "--truth", tmp_path)
    assert time.monotonic() - start < 1.0  # refused before 20 maneuvers were simulated
    assert not (tmp_path / "d.log").exists()


@needs_dev_full
def test_simulate_on_a_full_disk_is_73_and_leaves_no_partial_log(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``simulate --out`` on a full disk: OSError traceback from python-can's writer. A full
    disk for ``--truth`` after a complete log: the incomplete truth is removed (a regular file
    cannot be filled up here, so /dev/full stands for it and is left alone, being a device)."""
    out = tmp_path / "full.log"
    out.symlink_to(FULL)
    assert main(["simulate", "--scenario", "thesis", "--maneuvers", "1", "--out", str(out),
                 "--no-progress"]) == EX_CANTCREAT
    assert "No space left on device" in one_line(capsys.readouterr().err, "--out", out)
    assert FULL.is_char_device()
    truth = tmp_path / "full.json"
    truth.symlink_to(FULL)
    log = tmp_path / "d.log"
    assert main(["simulate", "--scenario", "thesis", "--maneuvers", "1", "--out", str(log),
                 "--truth", str(truth), "--no-progress"]) == EX_CANTCREAT
    assert "No space left on device" in one_line(capsys.readouterr().err, "--truth", truth)
    assert log.stat().st_size > 0  # complete before the truth was written: kept


def _design(*extra: str | Path) -> list[str]:
    return ["design-filter", "-m", "10", "--d2", "0.001", "--sigma2", "0.01", "--json",
            *map(str, extra)]


@pytest.mark.parametrize("name", ["x.txt", "x", "x.log"])
def test_design_filter_plot_needs_an_image_suffix(tmp_path: Path, name: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """``--plot x.txt`` ended in matplotlib's ValueError traceback; ``--plot x`` wrote
    ``x.png``, a file the user did not name (and the path guard had not checked)."""
    target = tmp_path / name
    assert main(_design("--plot", target)) == EX_USAGE
    err = capsys.readouterr().err
    assert "name the file with one of" in one_line(err, "--plot", target) and ".png" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_design_filter_plot_is_written_to_the_name_given(tmp_path: Path) -> None:
    for name, magic in (("ofd.png", b"\x89PNG"), ("ofd.svg", b"<?xml"), ("OFD.PDF", b"%PDF")):
        assert main(_design("--plot", tmp_path / name)) == 0
        assert (tmp_path / name).read_bytes().startswith(magic)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["OFD.PDF", "ofd.png", "ofd.svg"]


def test_design_filter_plot_into_a_directory_is_73_not_dir_png(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--plot DIR`` wrote ``DIR.png`` next to it and exited 0."""
    folder = tmp_path / "plots"
    folder.mkdir()
    assert main(_design("--plot", folder)) == EX_CANTCREAT
    assert "Is a directory" in one_line(capsys.readouterr().err, "--plot", folder)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plots"]


def test_design_filter_save_that_cannot_be_written_is_73(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--save`` into a missing directory, onto a directory or over a file that is not a tap
    file exited 65 (bad input), as if the design inputs were wrong."""
    notes = tmp_path / "notes.json"
    notes.write_text('{"format": 1, "designs": {"x": {}}}')
    for target, why in ((tmp_path / "nodir" / "t.json", "no such directory"),
                        (tmp_path, "Is a directory"), (notes, "not a tap file")):
        assert main(_design("--save", target)) == EX_CANTCREAT, target
        assert why in one_line(capsys.readouterr().err, "--save", target)
    assert notes.read_text() == '{"format": 1, "designs": {"x": {}}}'


def test_file_name_that_is_not_utf8_under_a_strict_stdout_encoding(tmp_path: Path) -> None:
    """``PYTHONIOENCODING=utf-8:strict roadfriction simulate --out $'\\xff.log'`` simulated,
    wrote the log, then died printing its name (UnicodeEncodeError, exit 1)."""
    name = os.fsdecode(b"\xff.log")
    env = _env(PYTHONIOENCODING="utf-8:strict")
    proc = cli("simulate", "--scenario", "thesis", "--maneuvers", "1", "--out", name,
               "--no-progress", cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    quiet(proc.stderr)
    assert "-> \\udcff.log" in proc.stdout  # escaped, readable, valid UTF-8
    assert (tmp_path / name).stat().st_size > 0
    proc = cli("replay", name, "--config", REPO / "config.yaml", "--no-progress", cwd=tmp_path,
               env=env)
    assert proc.returncode == 0, proc.stderr
    assert "maneuvers 1:" in proc.stdout


# -- the class: every output option of every command --------------------------------------

OUTPUTS: dict[str, tuple[list[str], str]] = {
    "simulate --out": (["simulate", "--scenario", "thesis", "--maneuvers", "1",
                        "--no-progress", "--out"], "log"),
    "simulate --truth": (["simulate", "--scenario", "thesis", "--maneuvers", "1",
                          "--no-progress", "--out", "{tmp}/d.log", "--truth"], "json"),
    "replay --output-log": (["replay", str(DRIVE), "--no-progress", "--output-log"], "log"),
    "replay --events": (["replay", str(DRIVE), "--no-progress", "--events"], "jsonl"),
    "replay --series": (["replay", str(DRIVE), "--no-progress", "--series"], "csv"),
    "replay --save-state": (["replay", str(DRIVE), "--no-progress", "--save-state"], "json"),
    "replay --report": (["replay", str(DRIVE), "--no-progress", "--report"], ""),
    "estimate --save-state": (["estimate", str(SAMPLES), "--save-state", "--factory",
                               "--state"], "json"),
    "design-filter --plot": (_design("--plot"), "png"),
    "design-filter --save": (_design("--save"), "json"),
    "replay --out": (["replay", "--manifest", "{tmp}/fleet.csv", "--no-progress", "--out"], "/"),
    "map --out": (["map", "{tmp}/events.jsonl", "--out"], "/"),
    "collect --out": (["collect", "--broker", "127.0.0.1:1", "--out"], "/"),
}
"""Every option that names a file a command writes, with the arguments before it and the
suffix its file takes ("/": a directory the command fills, an events dataset or a map)."""

NOT_OUTPUTS = {
    "help", "version", "verbose", "command", "scenario", "maneuvers", "seed", "speed",
    "config", "logs", "realtime", "state", "channel", "no_filter", "truth", "json",
    "no_progress", "file", "reset_state", "duration", "samples", "factory", "length", "d2",
    "sigma2", "delay", "from_log", "d2_window", "d2_quantile", "tire", "every",
    # the fleet: inputs (a manifest, a GNSS track, events, TLS files) and settings
    "vehicle", "track", "manifest", "jobs", "scheduler", "vehicles", "events", "resolution",
    "min_observations", "broker", "topic", "client_id", "tls_ca", "tls_cert", "tls_key", "count",
}
"""Every other option of every command (inputs and settings; ``simulate --truth`` is an output,
``replay --truth`` an input)."""


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("no subcommands")


def _options() -> Iterator[tuple[str, argparse.Action]]:
    parser = build_parser()
    for action in parser._actions:
        yield "", action
    for name, sub in _subparsers(parser).items():
        for action in sub._actions:
            yield name, action


def test_every_option_is_an_output_tested_below_or_not_an_output() -> None:
    """A new option is either added to OUTPUTS (and so to the matrix below) or named here."""
    seen = set()
    for command, action in _options():
        flag = f"{command} {action.option_strings[0]}" if action.option_strings else ""
        if flag in OUTPUTS:
            seen.add(flag)
            continue
        assert action.dest in NOT_OUTPUTS, (command, action.dest)
    assert seen == set(OUTPUTS)


def _output_argv(option: str, target: Path, tmp_path: Path) -> list[str]:
    before, _suffix = OUTPUTS[option]
    if "{tmp}/fleet.csv" in before:  # a manifest of one vehicle
        (tmp_path / "fleet.csv").write_text(f"vehicle,log,config\ncar,{DRIVE},"
                                            f"{REPO / 'config.yaml'}\n")
    if "{tmp}/events.jsonl" in before:
        (tmp_path / "events.jsonl").write_text("")
    return [a.replace("{tmp}", str(tmp_path)) for a in before] + [str(target)]


@pytest.mark.parametrize("where", ["missing directory", "directory", "full disk"])
@pytest.mark.parametrize("option", list(OUTPUTS))
def test_every_output_that_cannot_be_written_is_73_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str, where: str) -> None:
    """Each output option of each command, given a name it cannot write: 73 and one line that
    names the option and the path, before or instead of any traceback (``simulate --truth
    DIR``, ``simulate --out`` on a full disk and ``design-filter --save``/``--plot`` failed
    otherwise)."""
    suffix = OUTPUTS[option][1]
    name = f"out.{suffix}" if suffix not in ("", "/") else "report"
    if suffix == "/":  # a directory output: its missing parents are made, a file is no parent
        if where != "missing directory":
            pytest.skip("a directory output: an existing one is filled, its disk is the files'")
        (tmp_path / "a-file").write_text("x")
        target = tmp_path / "a-file" / "dataset"
    elif where == "missing directory" and option == "replay --report":
        (tmp_path / "a-file").write_text("x")  # a report creates its missing parents, but
        target = tmp_path / "a-file" / name     # not under a file
    elif where == "missing directory":
        target = tmp_path / "nodir" / name
    elif where == "directory":
        target = tmp_path / "adir"
        target.mkdir()
        if option == "replay --report":
            (target / "index.md").mkdir()  # a report directory whose index cannot be written
    else:
        if not FULL.exists():
            pytest.skip("no /dev/full")
        if option == "replay --report":
            pytest.skip("a report is a directory; its full disk is the --events case's")
        target = tmp_path / name
        target.symlink_to(FULL)
    rc = main(_output_argv(option, target, tmp_path))
    err = capsys.readouterr().err
    assert rc == EX_CANTCREAT, err
    line = one_line(err, tmp_path)
    if option != "replay --report":
        assert option.split()[1] in line, line


# -- 11. Ctrl-C ------------------------------------------------------------------------------


def _spawn(args: list[str | Path], cwd: Path = REPO) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "service", *map(str, args)], cwd=cwd,
                            env=_env(PYTHONUNBUFFERED="1", PYTHONFAULTHANDLER="1"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_sigint)


def _wait_for(check: Callable[[], bool], proc: subprocess.Popen[str], what: str,
              timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"ended before {what}: {proc.returncode}\n{out}\n{err}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"no {what} within {timeout} s")
        time.sleep(0.02)


def _reader_on(fifo: Path) -> Callable[[], bool]:
    """True once a process has the FIFO open for reading (a write end then opens); the write
    end is kept open so that the reader blocks in ``read`` rather than seeing end of file."""
    kept: list[int] = []

    def check() -> bool:
        if kept:
            return True
        try:
            kept.append(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        except OSError as exc:
            if exc.errno != errno.ENXIO:
                raise
            return False
        return True

    check.kept = kept  # type: ignore[attr-defined]
    return check


def _interrupt(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:  # say where it is stuck
        proc.send_signal(signal.SIGABRT)  # faulthandler (PYTHONFAULTHANDLER): every stack
        _, err = proc.communicate(timeout=30)
        raise AssertionError(f"still running 60 s after SIGINT; its threads:\n{err}") from None
    return proc.returncode, out, err


def _virtual_bus_config(tmp_path: Path) -> Path:
    cfg = tmp_path / "virtual.yaml"
    cfg.write_text(f"can:\n  dbc: {REPO / 'dbc' / 'roadfriction.dbc'}\n"
                   f"  bus: {{interface: virtual, channel: sigint-{os.getpid()}}}\n")
    return cfg


FIFO_COMMANDS: dict[str, list[str]] = {
    "replay": ["replay", "{fifo}.log", "--config", str(REPO / "config.yaml"), "--no-progress"],
    "estimate": ["estimate", "{fifo}.csv", "--config", str(REPO / "config.yaml"), "--factory"],
    "design-filter": ["design-filter", "--from-log", "{fifo}.log", "--config",
                      str(REPO / "config.yaml")],
}
"""Commands interrupted while they read an input that is a FIFO nobody writes to yet
(``check-config`` reads only bounded regular files: a FIFO as its configuration is refused
at once, ``tests/test_input_files.py::test_fifo_as_configuration``, so nothing blocks)."""


@pytest.mark.parametrize("name", list(FIFO_COMMANDS))
def test_ctrl_c_while_reading_an_input(tmp_path: Path, name: str) -> None:
    args = FIFO_COMMANDS[name]
    suffix = next(a for a in args if a.startswith("{fifo}")).removeprefix("{fifo}")
    fifo = tmp_path / f"input{suffix}"
    os.mkfifo(fifo)
    proc = _spawn([a.replace("{fifo}" + suffix, str(fifo)).replace("{tmp}", str(tmp_path))
                   for a in args])
    check = _reader_on(fifo)
    try:
        _wait_for(check, proc, "the input opened")
        time.sleep(0.1)  # into the read
        rc, _out, err = _interrupt(proc)
    finally:
        for fd in check.kept:  # type: ignore[attr-defined]
            os.close(fd)
    assert rc == EX_INTERRUPTED == 130, err
    quiet(err)
    assert err == ""


def test_ctrl_c_during_demo_stops_the_car_quietly() -> None:
    """Ctrl-C during ``demo`` printed the feeder thread's traceback (``Cannot operate on a
    closed bus``), then the summary, and exited 0."""
    proc = _spawn(["demo", "--maneuvers", "4", "--speed", "5"])
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:  # the first frame shown: the daemon and the car are running
        lines.append(line)
        if "RoadFriction:" in line:
            break
    time.sleep(0.5)
    rc, out, err = _interrupt(proc)
    assert rc == EX_INTERRUPTED, err
    quiet(err)
    assert "closed bus" not in err and "demo: 0 brakes" not in out
    assert lines[0].startswith("demo: 4 simulated brakes")


def test_ctrl_c_during_simulate_removes_the_partial_log(tmp_path: Path) -> None:
    out = tmp_path / "drive.log"
    truth = tmp_path / "truth.json"
    proc = _spawn(["simulate", "--scenario", "thesis", "--maneuvers", "200", "--out", out,
                   "--truth", truth, "--no-progress"])
    _wait_for(lambda: out.exists() and out.stat().st_size > 100_000, proc, "a growing log")
    rc, stdout, err = _interrupt(proc)
    assert rc == EX_INTERRUPTED, err
    assert one_line(err) == f"roadfriction: interrupted: removed the partial --out {out}"
    assert stdout == ""
    assert sorted(tmp_path.iterdir()) == []


def test_ctrl_c_during_replay_realtime(tmp_path: Path) -> None:
    events = tmp_path / "ev.jsonl"
    proc = _spawn(["replay", DRIVE, "--config", REPO / "config.yaml", "--realtime",
                   "--no-progress", "--events", events])
    _wait_for(lambda: events.exists(), proc, "the events file")
    time.sleep(0.5)
    rc, out, err = _interrupt(proc)
    assert rc == EX_INTERRUPTED, err
    assert err == "" and out == ""


def test_ctrl_c_stops_the_daemon_with_130(tmp_path: Path) -> None:
    """``run`` in a terminal: Ctrl-C is the same orderly stop as SIGTERM (state saved), and the
    exit status says it was interrupted; SIGTERM stays 0 (systemd's stop)."""
    cfg = _virtual_bus_config(tmp_path)
    for sig, code in ((signal.SIGINT, EX_INTERRUPTED), (signal.SIGTERM, 0)):
        state = tmp_path / f"state-{sig}.json"
        proc = _spawn(["run", "--config", cfg, "--state", state])
        assert proc.stderr is not None
        for line in proc.stderr:
            if "ready:" in line:
                break
        proc.send_signal(sig)
        _out, err = proc.communicate(timeout=30)
        assert proc.returncode == code, err
        quiet(err)
        assert "stopped:" in err and state.is_file()


def test_map_refuses_a_fifo_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                    ) -> None:
    """``map`` reads bounded regular files only: a FIFO as EVENTS is one line and 65 at once,
    so there is nothing for Ctrl-C to interrupt."""
    fifo = tmp_path / "events.jsonl"
    os.mkfifo(fifo)
    assert main(["map", str(fifo), "--out", str(tmp_path / "m")]) == 65
    assert "is a FIFO, not a regular file" in one_line(capsys.readouterr().err, fifo)


def test_every_command_has_a_ctrl_c_test() -> None:
    """The SIGINT tests above cover every command (``monitor``'s is
    ``tests/test_monitor.py::test_monitor_exits_130_quietly_on_ctrl_c``, ``collect``'s
    ``tests/test_mqtt.py::test_collect_ctrl_c_writes_what_it_has_and_exits_130``)."""
    covered = {*FIFO_COMMANDS, "demo", "simulate", "run", "monitor", "check-config", "collect",
               "map"}  # map: a FIFO is refused at once (below), a dataset is files
    assert covered == set(_subparsers(build_parser()))


def test_ctrl_c_handler_is_put_back_in_process(capsys: pytest.CaptureFixture[str]) -> None:
    before = signal.getsignal(signal.SIGINT)
    assert main(["check-config", str(REPO / "config.yaml")]) == 0
    assert signal.getsignal(signal.SIGINT) is before
    capsys.readouterr()


# -- 13. silent success with nothing done -----------------------------------------------------


def test_replay_with_a_config_that_maps_nothing_is_66_with_the_cause(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The example drive with another car's configuration printed a summary of zeros and
    exited 0, as if it had judged the road."""
    cfg = moved_config(tmp_path)
    events = tmp_path / "ev.jsonl"
    assert main(["replay", str(DRIVE), "--config", str(cfg), "--no-progress", "--events",
                 str(events)]) == EX_NOINPUT == 66
    captured = capsys.readouterr()
    line = one_line(captured.err, DRIVE, cfg)
    assert line.startswith("roadfriction: warning: ")
    assert "none of the 6,000 frames has an ID that" in line and "0x1B0 WheelSpeeds" in line
    assert f"is {cfg} the configuration of this car?" in line
    assert "mapped frames accepted 0" in captured.out  # the summary is still printed
    assert events.exists()  # and the outputs written


def test_replay_with_the_default_config_says_to_name_one(tmp_path: Path) -> None:
    cfg = moved_config(tmp_path)
    shutil.copy(cfg, tmp_path / "config.yaml")
    proc = cli("replay", DRIVE, "--no-progress", cwd=tmp_path)
    assert proc.returncode == EX_NOINPUT
    assert "no --config was given, so the default config.yaml was used: name this car's " \
           "configuration with --config CFG" in one_line(proc.stderr)


def test_replay_of_an_empty_log_is_66(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    empty = tmp_path / "empty.log"
    empty.write_text("")
    assert main(["replay", str(empty), "--config", str(REPO / "config.yaml"),
                 "--no-progress"]) == EX_NOINPUT
    assert "no CAN frame in the input (an empty log?)" in one_line(capsys.readouterr().err)


def test_replay_whose_mapped_frames_are_all_dropped_is_66(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Frames of the mapped IDs that the decoder drops, every one (2 bytes instead of 8)."""
    log = tmp_path / "short.log"
    log.write_text("".join(f"({1000 + i * 0.01:.6f}) can0 0B0#0102\n" for i in range(50)))
    assert main(["replay", str(log), "--config", str(REPO / "config.yaml"),
                 "--no-progress"]) == EX_NOINPUT
    line = one_line(capsys.readouterr().err, log)
    assert "all 50 frames of mapped IDs were dropped" in line


def test_estimate_of_a_header_only_csv_is_66(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    csv = tmp_path / "s.csv"
    csv.write_text("t_s,fl_mps,fr_mps,rl_mps,rr_mps\n")
    assert main(["estimate", str(csv), "--config", str(REPO / "config.yaml"),
                 "--factory"]) == EX_NOINPUT
    err = capsys.readouterr().err
    assert "no sample (a header and no data lines)" in one_line(err, csv)


def test_design_filter_from_a_log_it_cannot_map_is_66(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = moved_config(tmp_path)
    assert main(["design-filter", "--from-log", str(DRIVE), "--config", str(cfg)]) == 66
    assert "0x1B0 WheelSpeeds" in one_line(capsys.readouterr().err, DRIVE)


def test_demo_with_a_config_that_maps_nothing_is_66(tmp_path: Path) -> None:
    proc = cli("demo", "--config", moved_config(tmp_path), "--maneuvers", "1", "--speed", "100")
    assert proc.returncode == EX_NOINPUT, proc.stderr
    line = one_line(proc.stderr)
    assert "no mapped frame" in line and "0x1B0 WheelSpeeds" in line


def _exit_code_values() -> dict[int, str]:
    import service.errors as errors

    codes = {v: k for k, v in vars(errors).items() if k.startswith("EX_") and isinstance(v, int)}
    codes.pop(errors.EX_SOFTWARE)  # a defect, not a documented outcome
    codes[141] = "EXIT_BROKEN_PIPE"
    return codes


def test_every_exit_code_is_documented() -> None:
    """README's list, the command line's docstring and the exit table of docs/can.md name
    every exit code (66 was added for "no mapped frame")."""
    import service.cli as cli_module

    readme = (REPO / "README.md").read_text()
    listed = readme[readme.index("Exit codes:"):]
    listed = listed[:listed.index("\n\n")]
    table = (REPO / "docs" / "can.md").read_text()
    doc = cli_module.__doc__ or ""
    for code, name in _exit_code_values().items():
        assert re.search(rf"\b{code}\s", listed), (code, name, "README")
        assert re.search(rf"\b{code}\s", doc), (code, name, "service/cli docstring")
        assert f"| {code} |" in table, (code, name, "docs/can.md")


# -- 14. output that misleads -----------------------------------------------------------------


def _times(out: str) -> list[float]:
    return [float(m) for m in re.findall(r"^t=\s*(-?[0-9.]+)s", out, flags=re.MULTILINE)]


def test_demo_lines_are_in_time_order_and_end_on_the_last_frame(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """At 100x the car outran the daemon: NO_DATA frames stamped at the end of the drive were
    printed between the frames of its middle (t=273.0 s, then 185.7 s, 273.4 s, 190.8 s ...),
    and the daemon's last log line said "class REDUCED" under the last frame's NOT_AVAILABLE."""
    proc = cli("demo", "--scenario", "mixed", "--maneuvers", "12", "--speed", "100")
    assert proc.returncode == 0, proc.stderr
    times = _times(proc.stdout)
    assert len(times) > 20 and times == sorted(times), proc.stdout
    frames = [line for line in proc.stdout.splitlines() if "RoadFriction:" in line]
    assert "NOT_AVAILABLE qualifier NO_DATA" in frames[-1]
    assert "NO_DATA" not in "".join(frames[2:-1])  # no stale frame in the middle
    assert "stopped:" not in proc.stderr and "class REDUCED" not in proc.stderr
    # the score is replay --truth's for the same drive (10 verdicts, 1 wrong, 0 dangerous)
    summary = re.fullmatch(r"demo: (\d+) brakes classified \((\d+) without a verdict\), "
                           r"(\d+) wrong, (\d+) dangerous .*", proc.stdout.splitlines()[-1])
    assert summary is not None
    log, truth = tmp_path / "mixed.log", tmp_path / "mixed.json"
    assert main(["simulate", "--scenario", "mixed", "--maneuvers", "12", "--out", str(log),
                 "--truth", str(truth), "--no-progress"]) == 0
    assert main(["replay", str(log), "--config", str(REPO / "examples" /
                 "four_wheel_braking.yaml"), "--truth", str(truth), "--json",
                 "--no-progress"]) == 0
    scored = json.loads(capsys.readouterr().out.splitlines()[-1])["truth"]
    assert [int(x) for x in summary.groups()] == [
        scored["classified"], scored["maneuvers"] - scored["classified"],
        scored["misclassified"], scored["dangerous"]]


def test_demo_never_counts_a_brake_without_a_verdict_as_wrong() -> None:
    """The front-left configuration on the four-wheel mixed drive: every brake implausible,
    NOT_AVAILABLE; the demo counted such brakes as wrong ("8 wrong" on an all-dry drive)."""
    proc = cli("demo", "--scenario", "mixed", "--maneuvers", "6", "--speed", "100",
               "--config", REPO / "config.yaml")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("brake: NOT_AVAILABLE") == 6
    assert proc.stdout.splitlines()[-1] == ("demo: 0 brakes classified (6 without a verdict), "
                                           "0 wrong, 0 dangerous (a lubricated road called HIGH)")


def test_replay_of_a_file_that_is_not_a_log_by_name_is_65(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``replay README.md`` exited 2 where the README promises 65 for a file that is not a log;
    the logs before it are replayed and the outputs written, as for any file that is not one."""
    events = tmp_path / "ev.jsonl"
    rc = main(["replay", str(DRIVE), str(REPO / "README.md"), "--config",
               str(REPO / "config.yaml"), "--no-progress", "--events", str(events)])
    assert rc == EX_DATAERR
    assert "unknown CAN log format '.md'" in one_line(capsys.readouterr().err, "README.md")
    assert sum(1 for _ in events.open()) == 10  # 5 wheel + 5 vehicle events of the drive


@pytest.mark.parametrize("argv", [
    ["replay", str(DRIVE)], ["estimate", str(SAMPLES)],
    ["design-filter", "--from-log", str(DRIVE)],
])
def test_missing_default_config_names_the_option(tmp_path: Path, argv: list[str],
                                                 capsys: pytest.CaptureFixture[str],
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """In a directory without ``config.yaml``: "config.yaml: no such file", with no word of
    where that name came from or how to give another."""
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 78
    line = one_line(capsys.readouterr().err, "config.yaml")
    assert "the default when --config is not given" in line and "--config CFG" in line


def test_every_option_of_every_command_has_help() -> None:
    """``demo --help`` listed --scenario, --maneuvers and --seed without a word."""
    for command, action in _options():
        if action.help == argparse.SUPPRESS:  # run --duration: tests only, hidden on purpose
            assert action.dest == "duration"
            continue
        assert action.help and len(action.help) > 10, (command, action.dest)


def test_report_rerun_leaves_no_stale_figures(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """A report of 14 maneuvers (``mu_slip.png``, ``mu_slip_2.png``), then one of 5 into the
    same folder: ``mu_slip_2.png`` stayed, a figure of the other drive next to this one's."""
    pytest.importorskip("matplotlib")
    log = tmp_path / "long.log"
    assert main(["simulate", "--scenario", "thesis", "--maneuvers", "14", "--out", str(log),
                 "--no-progress"]) == 0
    report = tmp_path / "report"
    config = str(REPO / "config.yaml")
    assert main(["replay", str(log), "--config", config, "--no-progress", "--report",
                 str(report)]) == 0
    assert (report / "mu_slip_2.png").is_file()
    (report / "mine.png").write_bytes(b"not the report's")
    assert main(["replay", str(DRIVE), "--config", config, "--no-progress", "--report",
                 str(report)]) == 0
    capsys.readouterr()
    names = sorted(p.name for p in report.iterdir())
    assert names == ["class_timeline.png", "index.md", "mine.png", "mu_slip.png", "slopes.png",
                     "velocity.png"]
    index = (report / "index.md").read_text()
    assert "mu_slip_2" not in index


def test_report_tables_show_relative_times(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """The maneuver table showed epoch times (1767225607.520) while the figures' axes are
    seconds from the first timestamp."""
    pytest.importorskip("matplotlib")
    log = tmp_path / "d.log"
    assert main(["simulate", "--scenario", "thesis", "--maneuvers", "2", "--out", str(log),
                 "--no-progress"]) == 0
    report = tmp_path / "report"
    assert main(["replay", str(log), "--config", str(REPO / "config.yaml"), "--no-progress",
                 "--report", str(report)]) == 0
    capsys.readouterr()
    index = (report / "index.md").read_text()
    rows = [line for line in index.splitlines() if re.match(r"\| [0-9]+ \|", line)]
    assert len(rows) == 2
    for row in rows:
        t_start, t_end = (float(c) for c in row.split("|")[2:4])
        assert 0.0 <= t_start < t_end < 100.0, row
    assert "Times are seconds after 1767225600" in index


def test_replay_series_is_named_apart_from_estimate_samples(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``replay --csv samples.csv`` (the README's example) wrote a file that ``estimate
    samples.csv`` rejected as "not a sample CSV". The option is ``--series`` (``--csv`` still
    works), and estimate says what the file is."""
    config = str(REPO / "config.yaml")
    for option in ("--series", "--csv"):
        series = tmp_path / f"series{option}.csv"
        assert main(["replay", str(DRIVE), "--config", config, "--no-progress", option,
                     str(series)]) == 0
        assert series.read_text().startswith("t_s,v_mps,a_mps2,force_n,slip_fl")
        capsys.readouterr()
        assert main(["estimate", str(series), "--config", config, "--factory"]) == EX_DATAERR
        line = one_line(capsys.readouterr().err, series)
        assert "this is the per-sample series that replay --series writes" in line
    readme = (REPO / "README.md").read_text()
    assert "--csv samples.csv" not in readme and "--series /tmp/series.csv" in readme


def test_simulate_help_names_every_program() -> None:
    """The help's list of programs (kept apart so that --help imports no simulator) is the
    simulator's own."""
    from service.cli.simulate import SCENARIO_NAMES
    from service.sim.scenario import SCENARIOS

    # ``fleet`` is many cars' programs over a road network (service/sim/fleet.py), not one
    # program of SCENARIOS.
    assert tuple(sorted([*SCENARIOS, "fleet"])) == SCENARIO_NAMES
