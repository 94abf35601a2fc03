"""Standard output that cannot be written: real subprocesses writing to ``/dev/full`` and to a
pipe whose reader has gone, buffered and unbuffered.

Regression: ``roadfriction ... > /dev/full`` ended in an ``OSError`` traceback (exit 1), and a
closed pipe in "Exception ignored ... BrokenPipeError" at interpreter shutdown (exit 120).
Now: one line ``roadfriction: standard output: cannot write (No space left on device)``, exit
74; a closed pipe exits 141 without a word.
"""

from __future__ import annotations

import errno
import io
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from conftest import REPO
from service.cli import EXIT_BROKEN_PIPE, main
from service.errors import EX_IOERR

FULL = Path("/dev/full")
needs_dev_full = pytest.mark.skipif(not FULL.exists(), reason="no /dev/full")
ENOSPC_LINE = "roadfriction: standard output: cannot write (No space left on device)\n"

COMMANDS: dict[str, list[str]] = {
    "check-config": ["check-config", "config.yaml"],
    "check-config-json": ["check-config", "--json", "config.yaml"],
    "design-filter-json": ["design-filter", "--json", "-m", "20", "--d2", "0.2",
                           "--sigma2", "0.08"],
    "replay": ["replay", "examples/two_surfaces.log", "--no-progress"],
    "replay-json": ["replay", "examples/two_surfaces.log", "--no-progress", "--json"],
    "help": ["--help"],
    "version": ["--version"],
}


def _env(buffered: bool) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONUNBUFFERED", None)
    if not buffered:
        env["PYTHONUNBUFFERED"] = "1"
    return env


def _run(args: list[str], buffered: bool, stdout: Any, stderr: Any = subprocess.PIPE
         ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service", *args], cwd=REPO, env=_env(buffered),
                          stdout=stdout, stderr=stderr, text=True, timeout=120)


def _closed_pipe() -> int:
    """The write end of a pipe whose read end is already closed (every write: EPIPE)."""
    r, w = os.pipe()
    os.close(r)
    return w


def _no_python_noise(err: str) -> None:
    assert "Traceback" not in err and "Exception ignored" not in err, err


@needs_dev_full
@pytest.mark.parametrize("buffered", [True, False], ids=["buffered", "unbuffered"])
@pytest.mark.parametrize("name", list(COMMANDS))
def test_full_stdout_is_one_line_and_exit_74(name: str, buffered: bool) -> None:
    with FULL.open("w") as full:
        proc = _run(COMMANDS[name], buffered, full)
    _no_python_noise(proc.stderr)
    assert proc.returncode == EX_IOERR == 74
    assert proc.stderr.endswith(ENOSPC_LINE) and proc.stderr.count("\n") == 1, proc.stderr


@pytest.mark.parametrize("buffered", [True, False], ids=["buffered", "unbuffered"])
@pytest.mark.parametrize("name", ["check-config", "design-filter-json", "replay", "help"])
def test_closed_pipe_is_quiet_and_exit_141(name: str, buffered: bool) -> None:
    w = _closed_pipe()
    try:
        proc = _run(COMMANDS[name], buffered, w)
    finally:
        os.close(w)
    assert proc.stderr == ""
    assert proc.returncode == EXIT_BROKEN_PIPE == 141


def test_head_closing_the_pipe_early() -> None:
    """``roadfriction check-config config.yaml | head -1`` as a shell runs it. Whether the
    first line is still being read when the rest is written is a race: exit 0 or 141, never
    a word on stderr."""
    cmd = f"{sys.executable} -m service check-config config.yaml | head -1"
    for _ in range(3):
        proc = subprocess.run(["bash", "-c", f"set -o pipefail; {cmd}"], cwd=REPO,
                              env=_env(True), capture_output=True, text=True, timeout=120)
        assert proc.stdout == "# config.yaml: valid\n"
        assert proc.stderr == ""
        assert proc.returncode in (0, EXIT_BROKEN_PIPE)


@needs_dev_full
@pytest.mark.parametrize("buffered", [True, False], ids=["buffered", "unbuffered"])
def test_full_stderr_does_not_stop_the_command(tmp_path: Path, buffered: bool) -> None:
    """Diagnostics that cannot be shown are given up; the work and the exit status are not
    (a replay with a warning and a skipped line, stderr on /dev/full)."""
    lines = (REPO / "examples" / "two_surfaces.log").read_text().splitlines()
    lines.insert(50, "garbage here")
    log = tmp_path / "garbled.log"
    log.write_text("\n".join(lines) + "\n")
    with FULL.open("w") as full:
        proc = _run(["replay", str(log), "--no-progress", "--json", "--events",
                     str(tmp_path / "ev.jsonl")], buffered, subprocess.PIPE, full)
    assert proc.returncode == 0
    summary = json.loads(proc.stdout)
    assert summary["log_problems"] == 1 and summary["maneuvers"] == 5
    lines = [json.loads(x) for x in (tmp_path / "ev.jsonl").read_text().splitlines()]
    assert sum(1 for e in lines if e["kind"] == "wheel") == 5
    assert sum(1 for e in lines if e["kind"] == "vehicle") == 5


@needs_dev_full
def test_full_stdout_and_stderr_still_exit_74() -> None:
    with FULL.open("w") as full:
        proc = _run(COMMANDS["replay"], True, full, full)
    assert proc.returncode == EX_IOERR


@needs_dev_full
def test_errors_keep_their_own_exit_code() -> None:
    """A bad configuration with stdout on /dev/full: nothing was written to stdout, so the
    configuration error (78) is what the user hears about."""
    with FULL.open("w") as full:
        proc = _run(["check-config", "/nonexistent/config.yaml"], True, full)
    assert proc.returncode == 78
    assert proc.stderr.startswith("roadfriction: /nonexistent/config.yaml")
    _no_python_noise(proc.stderr)


# -- in-process: streams that fail -----------------------------------------------------------

class _Failing(io.TextIOBase):
    """A text stream whose writes fail with ``error`` (no file descriptor)."""

    def __init__(self, error: OSError) -> None:
        self.error = error

    def write(self, text: str) -> int:
        raise self.error


def test_in_process_stdout_error_is_caught_and_streams_restored(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    failing = _Failing(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
    monkeypatch.setattr(sys, "stdout", failing)
    assert main(["check-config", "config.yaml"]) == EX_IOERR
    assert sys.stdout is failing  # put back as found
    assert capsys.readouterr().err == ENOSPC_LINE
    monkeypatch.setattr(sys, "stdout", _Failing(BrokenPipeError(errno.EPIPE, "Broken pipe")))
    assert main(["check-config", "config.yaml"]) == EXIT_BROKEN_PIPE
    assert capsys.readouterr().err == ""


def test_in_process_stderr_error_is_given_up(monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    failing = _Failing(OSError(errno.EIO, os.strerror(errno.EIO)))
    monkeypatch.setattr(sys, "stderr", failing)
    assert main(["check-config", "/nonexistent/config.yaml"]) == 78  # its own code
    assert sys.stderr is failing
    assert main(["check-config", "config.yaml"]) == 0
    assert capsys.readouterr().out.startswith("# config.yaml: valid")


def test_output_file_errors_are_still_73(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """An OSError of a named output is that output's error (73), not a stdout error."""
    if not FULL.exists():
        pytest.skip("no /dev/full")
    events = tmp_path / "ev.jsonl"
    events.symlink_to(FULL)
    assert main(["replay", str(REPO / "examples" / "two_surfaces.log"), "--config",
                 str(REPO / "config.yaml"), "--no-progress", "--events", str(events)]) == 73
    assert f"--events {events}: cannot write" in capsys.readouterr().err
