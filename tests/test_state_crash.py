"""Crash-safe calibration state, tested with real faults: SIGKILL while the state is written, a
full disk and a read-only state directory (the reliability requirement: the file is always
loadable and either the previous or the new version, never torn; the service keeps running on a
full or read-only disk and says so).

Nothing is mocked: kills are real SIGKILLs of forked writers (the campaign of
``benchmarks/kill_state_writes.py``, 1,000 kills by default, ``ROADFRICTION_STATE_KILLS=N`` for
more or fewer) and of forked daemons in the middle of a save; the full disk and the read-only
directory are a real 1 MiB tmpfs (root only: the tests skip, saying why, where mounting is not
permitted), filled with a real file or remounted read-only, under the daemon running on
python-can's virtual bus and fed a simulated drive.

Measured figures are printed as ``[state-crash] ...`` lines (``pytest -rA`` or ``-s``).
"""

from __future__ import annotations

import bisect
import collections
import contextlib
import errno
import itertools
import json
import logging
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from conftest import REPO
from service.config import BusConfig, Config
from service.daemon import loop as daemon_loop
from service.daemon.loop import Daemon
from service.daemon.notify import Notifier
from service.io.config_file import load_config
from service.io.state_file import load_state, write_state

sys.path.insert(0, str(REPO / "benchmarks"))

from kill_state_writes import (
    CONFIG,
    STATE_NAME,
    DirWatch,
    calibrating_drive,
    real_calibration_payload,
    run_campaign,
    strays,
)

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="fork, flock, inotify and tmpfs: Linux only")

KILLS = int(os.environ.get("ROADFRICTION_STATE_KILLS", "1000"))
SEED = int(os.environ.get("ROADFRICTION_STATE_SEED", "1"))
DAEMON_KILLS = int(os.environ.get("ROADFRICTION_DAEMON_KILLS", "12"))
TMPFS_SIZE = "1m"
SAVE_RETRY_S = 0.3   # STATE_SAVE_MIN_INTERVAL_S for the disk tests (5 s in service)


def say(text: str) -> None:
    """A measured figure, for the test report."""
    print(f"[state-crash] {text}")


def _no_other_threads() -> None:
    """A fork copies only the calling thread: a lock another thread holds (logging's, say)
    would stay locked in the child for good."""
    others = [t.name for t in threading.enumerate() if t is not threading.current_thread()]
    assert not others, f"threads alive before fork: {others}"


def _kill(pid: int) -> int:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)
    return os.waitpid(pid, 0)[1]


def _spin_until(when: float) -> None:
    while time.monotonic() < when:
        pass


@pytest.fixture(scope="module")
def payload() -> dict[str, Any]:
    """The real calibration the daemon writes once its buffer is full (~155 kB on disk)."""
    return real_calibration_payload()


# -- SIGKILL while writing ---------------------------------------------------------------------


def test_sigkill_during_state_writes_never_tears_the_file(
    tmp_path: Path, payload: dict[str, Any]
) -> None:
    """The campaign of benchmarks/kill_state_writes.py (seeded; ROADFRICTION_STATE_KILLS
    kills): after every SIGKILL the file loads, checksum valid, holding the version the writer
    had completed or the one it was writing; strays are ignored and do not pile up."""
    _no_other_threads()
    res = run_campaign(tmp_path / "state", payload, KILLS, SEED)
    say(res.summary())
    assert res.violations == []
    assert res.kills == KILLS
    assert res.torn == res.quarantined == res.unexpected_exits == 0
    assert res.old_version + res.new_version + res.missing == KILLS
    # Regression: stray temporary files used to stay for good (311, 416 of 1,000 kills).
    assert res.strays_max <= 1
    assert res.strays_after_clean_write == 0
    if KILLS >= 200:  # the kills did reach the file operations, not only the encoding
        assert res.temp_not_renamed >= KILLS // 50
        assert res.mid_write >= KILLS // 2


def _windows(frames: list[can.Message], truth: list[Any]) -> list[list[can.Message]]:
    """The drive cut after each maneuver (1 s of driving on): one calibrating maneuver each."""
    stamps = [f.timestamp for f in frames]
    cuts = [bisect.bisect_left(stamps, t.t_end + 1.0) for t in truth]
    return [frames[a:b] for a, b in itertools.pairwise([0, *cuts])]


def _virtual_config(tmp: Path, state_path: Path, channel: str) -> Config:
    """``config.yaml`` (the shipped defaults) on python-can's virtual bus, with the state and the
    tap cache in the test's directories."""
    base = load_config(CONFIG)
    return base.model_copy(update={
        "can": base.can.model_copy(
            update={"bus": BusConfig(interface="virtual", channel=channel)}),
        "files": base.files.model_copy(
            update={"state_file": str(state_path), "tap_cache_dir": str(tmp / "cache")}),
    })


def _daemon_child(report_fd: int, config: Config, path: Path, frames: list[can.Message]
                  ) -> None:
    """In a forked child: the daemon restoring ``path``, one calibrating maneuver processed,
    a JSON report to the parent (what it restored, the calibration it will save), then its
    loop, whose first pass starts the save on the writer thread; until SIGKILL."""
    try:
        end, mono0 = frames[-1].timestamp, time.monotonic()
        daemon = Daemon(CONFIG, config=config, state_path=path, notifier=Notifier({}),
                        clock=lambda: end + (time.monotonic() - mono0))
        daemon.pipeline.processor.process_all(frames)
        report = {
            "restored": daemon.pipeline.startup.state_restored,
            "warnings": list(daemon.pipeline.startup.warnings),
            "payload": daemon.pipeline.processor.estimator.calibration_payload(),
        }
        with os.fdopen(report_fd, "wb") as out:
            out.write(json.dumps(report).encode() + b"\n")
        daemon.run()
    finally:
        os._exit(1)


def test_daemon_sigkilled_while_saving_restarts_on_a_complete_version(
    tmp_path: Path, payload: dict[str, Any]
) -> None:
    """The daemon itself, killed while its writer thread saves after a calibrating maneuver
    (as on a power cut, or systemd's SIGKILL when a stop hangs): every restart restores the
    old or the new calibration, without a warning."""
    frames, truth = calibrating_drive(DAEMON_KILLS, 11)
    windows = _windows(frames, truth)
    state_dir = tmp_path / "state"
    state_dir.mkdir()
    path = state_dir / STATE_NAME
    write_state(path, payload)  # a full buffer, as a daemon that has run for a while has it
    config = _virtual_config(tmp_path, path, f"rf-state-kill-{os.getpid()}")
    rng = random.Random(SEED)
    modes = (["any", "created", "renamed"] * len(windows))[: len(windows)]
    rng.shuffle(modes)
    watch = DirWatch(state_dir)
    outcomes: collections.Counter[str] = collections.Counter()
    latest_kill_ms = 0.0
    try:
        for i, window in enumerate(windows):
            old = load_state(path)
            assert old.payload is not None and old.warning is None, f"run {i}: {old.warning}"
            before = strays(state_dir)
            mode, u = modes[i], rng.random()
            _no_other_threads()
            read_fd, write_fd = os.pipe()
            watch.drain()
            pid = os.fork()
            if pid == 0:  # pragma: no cover - the child
                os.close(read_fd)
                _daemon_child(write_fd, config, path, window)
            os.close(write_fd)
            try:
                with os.fdopen(read_fd, "rb") as inp:
                    line = inp.readline()
                assert line.endswith(b"\n"), f"run {i}: the daemon child died before its report"
                report = json.loads(line)
                go = time.monotonic()
                # The save's file operations take about a millisecond here, the encoding
                # before them tens: kill anywhere, or just after the temporary file appears
                # (writing, fsync), or just after the rename (directory fsync).
                if mode == "any":
                    time.sleep(u * 0.08)
                else:
                    mask = DirWatch.IN_CREATE if mode == "created" else DirWatch.IN_MOVED_FROM
                    seen = watch.wait(mask, 10.0)
                    assert seen is not None, f"run {i}: the daemon did not save within 10 s"
                    _spin_until(seen + u * (0.002 if mode == "created" else 0.001))
                killed_after = time.monotonic() - go
            finally:
                status = _kill(pid)
            assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
            assert report["restored"] and report["warnings"] == [], (
                f"run {i}: restored {report['restored']}, warnings {report['warnings']}")
            new = report["payload"]
            assert new != old.payload, f"run {i}: the maneuver did not change the calibration"
            result = load_state(path)
            assert result.warning is None and result.quarantined is None, (
                f"run {i} ({mode}): {result.warning}")
            own = strays(state_dir) - before
            if result.payload == old.payload:
                outcomes["old, temp file left" if own else "old"] += 1
            else:
                assert result.payload == new, f"run {i} ({mode}): neither old nor new version"
                outcomes["new"] += 1
            assert len(strays(state_dir)) <= 1
            outcomes[f"aimed {mode}"] += 1
            latest_kill_ms = max(latest_kill_ms, killed_after * 1e3)
    finally:
        watch.close()
    say(f"daemon killed while saving, {len(windows)} runs: " + ", ".join(
        f"{k} {v}" for k, v in sorted(outcomes.items()))
        + f"; latest kill {latest_kill_ms:.0f} ms after the maneuver was processed")
    assert not list(state_dir.glob(f"{STATE_NAME}.corrupt-*"))


# -- a small tmpfs as the state directory -------------------------------------------------------


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=False)


@pytest.fixture
def small_tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A fresh 1 MiB tmpfs; unmounted afterwards whatever happened."""
    if not sys.platform.startswith("linux"):
        pytest.skip("needs Linux: mounts a tmpfs")
    if os.geteuid() != 0:
        pytest.skip("needs root: mounts a 1 MiB tmpfs as the state directory")
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("no mount/umount command")
    directory = tmp_path / "state"
    directory.mkdir()
    done = _run("mount", "-t", "tmpfs", "-o", f"size={TMPFS_SIZE},mode=0700", "tmpfs",
                str(directory))
    if done.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here: {done.stderr.strip()}")
    try:
        yield directory
    finally:
        _run("mount", "-o", "remount,rw", str(directory))
        if _run("umount", str(directory)).returncode != 0:
            _run("umount", "-l", str(directory))
        assert not os.path.ismount(directory)


def _fill(directory: Path) -> Path:
    """Fill the file system to its last byte with a real file."""
    filler = directory / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        for size in (1 << 16, 4096, 1):
            chunk = b"\xa5" * size
            with contextlib.suppress(OSError):
                while os.write(fd, chunk):
                    pass
    finally:
        os.close(fd)
    assert os.statvfs(directory).f_bavail == 0
    return filler


def test_strays_of_killed_writers_do_not_fill_the_disk(
    small_tmpfs: Path, payload: dict[str, Any]
) -> None:
    """Regression: the temporary files killed writers left stayed for good; on a small state
    partition they ended up taking all its space, and then no save succeeded any more. A
    dead writer's file is unlocked (its lock died with it), like these."""
    path = small_tmpfs / STATE_NAME
    write_state(path, payload)
    size = path.stat().st_size
    n = 0
    with contextlib.suppress(OSError):
        while True:  # full-size strays (and a partial last one) until the disk is full
            name = small_tmpfs / f".{STATE_NAME}.dead{n:04d}.tmp"
            n += 1
            with name.open("wb") as f:
                f.write(b"x" * size)
    assert os.statvfs(small_tmpfs).f_bavail == 0 and len(strays(small_tmpfs)) == n >= 5
    write_state(path, {**payload, "after": "a full disk of strays"})
    assert load_state(path).payload == {**payload, "after": "a full disk of strays"}
    assert sorted(os.listdir(small_tmpfs)) == [STATE_NAME]
    say(f"{n} stray temp files filled the 1 MiB tmpfs; the next write removed them and "
        "succeeded")


class DaemonOnVirtualBus:
    """The daemon as ``roadfriction run`` builds it, on python-can's virtual bus, in a thread;
    a feeder thread plays a simulated drive onto the bus at ``speed`` times real time (the
    clock follows the simulated car, as in ``roadfriction demo``) and the clock runs on after
    it, so the daemon keeps publishing its cyclic frames. STATUS= arrives on a real
    ``NOTIFY_SOCKET``."""

    _channels = itertools.count()

    def __init__(self, tmp: Path, state_path: Path, frames: list[can.Message],
                 speed: float = 20.0) -> None:
        self.channel = f"rf-state-disk-{os.getpid()}-{next(self._channels)}"
        self.sock_path = tmp / "notify.sock"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.sock_path))
        self.frames = frames
        self.speed = speed
        self.t0 = frames[0].timestamp
        self.progress = self.t0 - 0.5
        self.feeding = True
        self.end_mono = 0.0
        self.status: list[str] = []
        self.errors: list[BaseException] = []
        self.daemon = Daemon(
            CONFIG, config=_virtual_config(tmp, state_path, self.channel),
            state_path=state_path, clock=self.clock,
            notifier=Notifier({"NOTIFY_SOCKET": str(self.sock_path)}),
        )
        self.decoder = self.daemon.pipeline.processor.decoder
        self.threads = [threading.Thread(target=self._guard, args=(self._feed,), name="feeder"),
                        threading.Thread(target=self._guard, args=(self.daemon.run,),
                                         name="daemon")]

    def clock(self) -> float:
        """The simulated car's time; while feeding never ahead of what the daemon has read (a
        clock ahead of the queue would call queued frames stale)."""
        if self.feeding:
            last = self.decoder.last_t
            return self.progress if last is None else min(self.progress, last + 0.02)
        return self.progress + (time.monotonic() - self.end_mono) * self.speed

    def _guard(self, target: Callable[[], object]) -> None:
        try:
            target()
        except BaseException as exc:
            self.errors.append(exc)

    def _feed(self) -> None:
        bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False,
                      preserve_timestamps=True)
        try:
            wall0 = time.monotonic() + 0.1
            for msg in self.frames:
                wait = wall0 + (msg.timestamp - self.t0) / self.speed - time.monotonic()
                if wait > 0.0005:
                    time.sleep(wait)
                bus.send(msg)
                self.progress = msg.timestamp
        finally:
            self.end_mono = time.monotonic()
            self.feeding = False
            bus.shutdown()

    def __enter__(self) -> DaemonOnVirtualBus:
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.daemon.stop()
        for t in self.threads:
            t.join(timeout=30)
        self.sock.close()

    @property
    def alive(self) -> bool:
        """The daemon's loop is still running."""
        return self.threads[1].is_alive()

    def statuses(self) -> list[str]:
        """Every STATUS= text received so far."""
        self.sock.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            while True:
                for line in self.sock.recv(65536).decode().splitlines():
                    if line.startswith("STATUS="):
                        self.status.append(line[len("STATUS="):])
        return self.status


def _wait_for(what: str, predicate: Callable[[], bool], timeout: float = 60.0) -> float:
    """Seconds until ``predicate`` held (polling); fails naming ``what`` after ``timeout``."""
    start = time.monotonic()
    while not predicate():
        assert time.monotonic() - start < timeout, f"no {what} within {timeout} s"
        time.sleep(0.02)
    return time.monotonic() - start


@pytest.mark.parametrize("fault", ["ENOSPC", "EROFS"], ids=["full-disk", "read-only"])
def test_daemon_rides_through_an_unwritable_state_directory_and_says_so(
    small_tmpfs: Path, payload: dict[str, Any], fault: str,
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
) -> None:
    monkeypatch.setattr(daemon_loop, "STATE_SAVE_MIN_INTERVAL_S", SAVE_RETRY_S)
    caplog.set_level(logging.INFO, logger="service.daemon.loop")
    path = small_tmpfs / STATE_NAME
    write_state(path, payload)  # the previous version: a full buffer
    previous = path.read_bytes()
    frames, _ = calibrating_drive(2, 21)  # two proving brakes: each one wants a save
    filler: Path | None = None
    if fault == "ENOSPC":
        filler = _fill(small_tmpfs)
    else:
        done = _run("mount", "-o", "remount,ro", str(small_tmpfs))
        assert done.returncode == 0, done.stderr
    reason = os.strerror(getattr(errno, fault))
    marker = f"state NOT SAVED ({fault})"

    with DaemonOnVirtualBus(small_tmpfs.parent, path, frames) as run:
        stats = run.daemon.stats
        assert run.daemon.pipeline.startup.state_restored
        took = _wait_for("failed save", lambda: stats.state_save_failures >= 1)
        published = stats.published
        _wait_for("retries", lambda: stats.state_save_failures >= 3, timeout=30)
        assert run.alive and not run.errors
        assert stats.published > published  # the cyclic frames keep going out
        assert stats.state_saves == 0 and stats.state_save_error == fault
        _wait_for("STATUS= saying so", lambda: any(marker in s for s in run.statuses()), 10)
        warnings = [r.getMessage() for r in caplog.records
                    if r.levelno == logging.WARNING and "calibration not saved" in r.getMessage()]
        assert len(warnings) == 1, warnings  # once, not once per retry
        assert str(path) in warnings[0] and reason in warnings[0] and "\n" not in warnings[0]
        assert path.read_bytes() == previous  # the previous version, whole
        assert strays(small_tmpfs) == set()  # the failed write took its temp file with it
        assert sorted(os.listdir(small_tmpfs)) == sorted(
            [STATE_NAME] + (["filler"] if filler else []))
        failures = stats.state_save_failures

        if filler is not None:
            filler.unlink()
        else:
            done = _run("mount", "-o", "remount,rw", str(small_tmpfs))
            assert done.returncode == 0, done.stderr
        recovered = _wait_for("save after the fault was cleared", lambda: stats.state_saves >= 1,
                              timeout=30)
        assert stats.state_save_error is None
        saved = load_state(path)
        assert saved.warning is None and saved.payload is not None
        assert saved.payload != payload  # the new calibration
        _wait_for("STATUS= without the marker",
                  lambda: marker not in run.statuses()[-1], timeout=10)
        assert any("saved to" in r.getMessage() and "again" in r.getMessage()
                   for r in caplog.records)
        assert run.alive and not run.errors
        last_status = run.statuses()[-1]
    assert not run.errors
    final = load_state(path)  # the save at exit
    assert final.warning is None
    assert final.payload == json.loads(json.dumps(
        run.daemon.pipeline.processor.estimator.calibration_payload()))
    assert strays(small_tmpfs) == set()
    say(f"{fault}: first save failed {took:.1f} s into the drive, {failures} failures while "
        f"the fault lasted, 1 warning: {warnings[0]!r}; STATUS= said {marker!r}; saved "
        f"{recovered:.1f} s after the fault was cleared; STATUS= then: {last_status!r}")
