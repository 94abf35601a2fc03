"""Every input file goes through one bounded reader (``service.io.input_file``): the attacks of
unbounded reads reproduced, for each kind of input and command (``docs/reliability.md``,
"Unbounded reads").

* a FIFO as the configuration, the DBC, ``--state`` or ``--truth`` blocked the command for ever
  (nothing ever writes to it); each runs here in a subprocess with a timeout, so that a
  regression fails instead of hanging the suite;
* ``/dev/zero`` as ``--state``, as estimate's CSV: read until memory ran out (``estimate
  /dev/zero``: MemoryError);
* ``estimate`` kept and printed every bad line (3 million: 743 MB), ``design-filter
  --from-log`` kept every unreadable log line;
* what still works: a FIFO or a character device streaming a log or a sample CSV.
"""

from __future__ import annotations

import os
import socket
import stat
import threading
import time
from pathlib import Path

import pytest

from conftest import REPO
from measured import measured
from service.io.config_file import load_config
from service.io.input_file import (
    InputFileError,
    InputProblem,
    open_input,
    read_input,
)
from service.io.velocity_log import MAX_PROBLEMS_KEPT, read_velocity_series

CONFIG = REPO / "config.yaml"
DRIVE = REPO / "examples" / "two_surfaces.log"
SAMPLES = REPO / "examples" / "two_surfaces.csv"


@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    path = tmp_path / "pipe"
    os.mkfifo(path)
    return path


def _estimate_baseline() -> int:
    rc, _, _, rss, _ = measured("estimate", SAMPLES, "--config", CONFIG, "--factory")
    assert rc == 0
    return rss


@pytest.fixture(scope="module")
def estimate_rss() -> int:
    """Peak RSS of ``estimate`` over the example CSV (imports included)."""
    return _estimate_baseline()


# -- a FIFO nobody writes to: refused at once, never waited on ------------------------------

def _one_line(err: list[str], path: Path, expected: str) -> None:
    assert len(err) == 1, err
    assert err[0].startswith("roadfriction: ") and str(path) in err[0] and expected in err[0], err


def test_fifo_as_configuration(fifo: Path) -> None:
    """Regression: ``check-config FIFO`` (and ``replay``/``estimate --config FIFO``) waited for
    a writer for ever."""
    for args in (["check-config", fifo], ["replay", DRIVE, "--config", fifo, "--no-progress"],
                 ["estimate", SAMPLES, "--config", fifo]):
        rc, err, out, _, secs = measured(*args, timeout=60)
        assert rc == 78 and out == "" and secs < 2
        _one_line(err, fifo, "is a FIFO, not a regular file")


def test_fifo_as_dbc(tmp_path: Path, fifo: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"can:\n  dbc: {fifo}\n")
    rc, err, _, _, secs = measured("check-config", cfg, timeout=60)
    assert rc == 78 and secs < 2
    _one_line(err, fifo, "can.dbc: cannot read DBC")
    assert "is a FIFO, not a regular file" in err[0]


def test_fifo_as_truth(fifo: Path) -> None:
    rc, err, _, _, secs = measured("replay", DRIVE, "--config", CONFIG, "--no-progress",
                                   "--truth", fifo, timeout=60)
    assert rc == 65 and secs < 2
    _one_line(err, fifo, "--truth")
    assert "is a FIFO, not a regular file" in err[0]


# -- endless and huge inputs: bounded -------------------------------------------------------

@pytest.mark.parametrize("command", ["replay", "estimate"])
@pytest.mark.parametrize(("state", "kind"), [("fifo", "a FIFO"),
                                             ("/dev/zero", "a character device")])
def test_fifo_or_dev_zero_as_state(fifo: Path, estimate_rss: int, command: str, state: str,
                                   kind: str) -> None:
    """``--state`` a FIFO or ``/dev/zero`` is refused unopened (an old version grew memory at
    0.6 GB/s on /dev/zero)."""
    path = fifo if state == "fifo" else Path(state)
    args = ([DRIVE, "--no-progress"] if command == "replay" else [SAMPLES])
    rc, err, _, rss, secs = measured(command, *args, "--config", CONFIG, "--state", path,
                                     timeout=60)
    assert rc == 65 and secs < 2 and rss < estimate_rss + 32 * 1024
    _one_line(err, path, f"calibration state is {kind}, not a regular file")


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_estimate_of_an_endless_device(device: str, estimate_rss: int) -> None:
    """Regression: ``estimate /dev/zero`` read one endless line until MemoryError. A
    character device may stream samples, so it is read, a line of at most 64 KiB at a time:
    no header in the first line, no sample CSV."""
    rc, err, out, rss, secs = measured("estimate", device, "--config", CONFIG, "--factory",
                                       timeout=60)
    assert rc == 65 and out == "" and secs < 5 and rss < estimate_rss + 32 * 1024
    _one_line(err, Path(device), "not a sample CSV")


def test_estimate_bad_lines_are_counted_not_kept(tmp_path: Path, estimate_rss: int) -> None:
    """Regression: ``estimate`` kept every bad line and printed each (3,000,000: 743 MB peak,
    3 million lines on stderr). Now the first 20 are listed, then one line counts the rest,
    as ``replay`` does; memory does not grow with them."""
    bad = tmp_path / "bad.csv"
    with bad.open("w") as fh:
        fh.write(SAMPLES.read_text())
        for i in range(300_000):
            fh.write(f"{i},x,1,1,1\n")
    rc, err, out, rss, _ = measured("estimate", bad, "--config", CONFIG, "--factory", "--json")
    assert rc == 0
    assert len(err) == 21 and err[-1] == "roadfriction: … 299,980 more skipped lines"
    assert all(": skipped: not a number" in line for line in err[:20])
    assert '"skipped": 300000' in out.splitlines()[-1]
    assert rss < estimate_rss + 16 * 1024


def test_estimate_skips_over_long_and_non_utf8_lines(tmp_path: Path) -> None:
    """A line that is not UTF-8 or longer than 64 KiB is one skipped line (a non-UTF-8 byte
    anywhere made the whole file "not UTF-8 text", exit 65); as the first line, no CSV."""
    lines = SAMPLES.read_bytes().splitlines(keepends=True)
    lines.insert(500, b"1.0,\xff\xfe,1,1,1\n")
    lines.insert(700, b"9" * 200_000 + b"\n")
    path = tmp_path / "mixed.csv"
    path.write_bytes(b"".join(lines))
    rc, err, _, _, _ = measured("estimate", path, "--config", CONFIG, "--factory")
    assert rc == 0 and len(err) == 2
    assert f"{path}:501: skipped: not UTF-8 text" in err[0]
    assert f"{path}:701: skipped: line longer than 65536 bytes" in err[1]
    head = tmp_path / "head.csv"
    head.write_bytes(b"9" * 200_000 + b"\n" + SAMPLES.read_bytes())
    rc, err, _, _, _ = measured("estimate", head, "--config", CONFIG, "--factory")
    assert rc == 65
    _one_line(err, head, ":1: not a sample CSV: line longer than 65536 bytes")


# -- streams where they mean something --------------------------------------------------------

def test_samples_from_a_fifo_are_streamed(tmp_path: Path, fifo: Path) -> None:
    reference = measured("estimate", SAMPLES, "--config", CONFIG, "--factory", "--json")

    def feed() -> None:
        with fifo.open("wb") as fh:
            fh.write(SAMPLES.read_bytes())

    writer = threading.Thread(target=feed, daemon=True)
    writer.start()
    rc, err, out, _, _ = measured("estimate", fifo, "--config", CONFIG, "--factory", "--json",
                                  timeout=60)
    writer.join(10)
    assert (rc, err) == (0, []) and out == reference[2]


# -- the reader itself ------------------------------------------------------------------------

def test_open_input_refuses_what_is_not_a_file(tmp_path: Path, fifo: Path) -> None:
    sock_path = tmp_path / "sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(str(sock_path))
    link = tmp_path / "link"
    link.symlink_to(DRIVE)
    try:
        cases = [
            (tmp_path, {}, "is a directory, not a regular file"),
            (fifo, {}, "is a FIFO, not a regular file"),
            (Path("/dev/null"), {}, "is a character device, not a regular file"),
            (sock_path, {}, "is a socket, not a regular file"),
            (sock_path, {"streams": True}, "is a socket, not a regular file"),
            (tmp_path, {"streams": True}, "is a directory, not a regular file"),
            (link, {"follow_symlinks": False}, "is a symbolic link, not a regular file"),
            (tmp_path / "absent", {}, "no such file"),
        ]
        for path, kwargs, detail in cases:
            start = time.perf_counter()
            with pytest.raises(InputFileError) as info:
                open_input(path, **kwargs)  # type: ignore[arg-type]
            assert time.perf_counter() - start < 15.0  # never waits (the FIFO has no writer)
            assert str(info.value) == f"{path}: {detail}"
            problem = info.value.problem
            assert problem is (InputProblem.MISSING if detail == "no such file"
                               else InputProblem.NOT_REGULAR)
    finally:
        server.close()
    with open_input(Path("/dev/null"), streams=True) as fh:
        assert fh.read() == b""
    with open_input(link) as fh:
        assert fh.read(5) == DRIVE.read_bytes()[:5]


def test_read_input_is_capped(tmp_path: Path) -> None:
    path = tmp_path / "x"
    path.write_bytes(b"a" * 100)
    assert read_input(path, 100, "a thing") == b"a" * 100
    with pytest.raises(InputFileError) as info:
        read_input(path, 99, "a thing")
    assert info.value.problem is InputProblem.TOO_LARGE
    assert str(info.value) == f"{path}: too large for a thing (over 99 bytes)"
    sparse = tmp_path / "sparse"
    with sparse.open("wb") as fh:
        fh.truncate(3 << 30)
    start = time.perf_counter()
    with pytest.raises(InputFileError, match=r"too large for a DBC file \(over 64 MiB\)"):
        read_input(sparse, 64 << 20, "a DBC file")
    assert time.perf_counter() - start < 10.0  # refused by its size: reading 3 GiB takes longer
    seen: list[int] = []
    read_input(path, 100, "a thing", check=lambda st: seen.append(stat.S_IFMT(st.st_mode)))
    assert seen == [stat.S_IFREG]


def test_read_input_of_a_file_growing_past_its_size(tmp_path: Path) -> None:
    """The size is not trusted: what is read is capped at ``limit + 1`` bytes whatever the
    file becomes (a regular file whose size says 0, like many in /proc, is read so)."""
    proc_file = Path("/proc/self/status")
    if not proc_file.exists():
        pytest.skip("no /proc")
    assert proc_file.stat().st_size == 0
    assert b"Name:" in read_input(proc_file, 1 << 20, "a status file")
    with pytest.raises(InputFileError, match="too large"):
        read_input(proc_file, 10, "a status file")


def test_velocity_log_problems_are_counted_not_kept(tmp_path: Path) -> None:
    """``design-filter --from-log`` kept every unreadable line of its logs (like ``estimate``):
    now the first 1,000, all counted."""
    log = tmp_path / "bad.log"
    log.write_text(DRIVE.read_text() + "(1040.5) can0 0B0#ZZ\n" * (MAX_PROBLEMS_KEPT + 500))
    series = read_velocity_series([log], load_config(CONFIG), CONFIG)
    assert series.problem_count == MAX_PROBLEMS_KEPT + 500
    assert len(series.problems) == MAX_PROBLEMS_KEPT
    assert series.problems[0].location == "line 6001"
