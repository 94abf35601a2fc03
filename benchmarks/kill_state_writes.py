"""SIGKILL campaign against the calibration state writer, the long run.

    .venv/bin/python benchmarks/kill_state_writes.py --kills 10000 --seed 1 [--dir DIR] [--json]

Why: :func:`service.io.state_file.write_state` promises that a crash at any moment leaves the
state file holding either the complete previous version or the complete new one. A handful of
kills (``tests/test_state_file.py``) says little about the few milliseconds between the
temporary file's creation and the rename; this campaign kills a real writer process thousands of
times, with delays spread over the whole write, and checks the file after every kill with the
real :func:`~service.io.state_file.load_state`.

How: the parent ``os.fork()``\\ s a child that calls the real ``write_state`` in a loop on the
real calibration payload the daemon writes (a full ten-maneuver buffer from a simulated drive
through the daemon's pipeline, ~155 kB on disk), with a version counter added to the payload.
Before each write the child reports the version it is writing on a pipe, after it the version
it completed (a pipe, not shared memory: on the development VM a shared anonymous ``mmap``
page read back as zeros where the parent had written before the fork, twice in 6,000 kills,
whatever the cause; a pipe's records are kernel-buffered and written whole or not at all).
The parent sends SIGKILL at a seeded random moment, reaps the child and checks the file. Of
the kills (``AIMED_SHARE``), 40 % come a uniform delay after the
fork, anywhere from the clean-up and the encoding (most of a write's time) into the second
write; 60 % are aimed at the file operations, which take about a millisecond on a fast disk:
the parent waits on inotify for the child's temporary file to appear (or to be renamed away)
and kills a seeded fraction of the measured creation-to-rename time later, so that they land
in the write, the ``fsync``, around ``os.replace`` and in the directory ``fsync``. The checks:

* the file loads without a warning and without being quarantined (``*.corrupt-N``), i.e. it
  is complete and its checksum is valid;
* its payload is exactly the version the child had last completed, or the one it was writing:
  never an older one, never a mixture, never missing once a version exists;
* stray temporary files (``.<name>.XXXXXXXX.tmp``, left by a writer killed between creating
  and renaming its temporary file) are ignored by the loader, and do not accumulate: a write
  removes those whose writer is gone, so at most one is ever present.

Where each kill landed is told from what it left: the reports say whether the child was inside
``write_state``; a temporary file of its own means between ``mkstemp`` and
``os.replace``; the new version in place while the child had not returned means after the
rename (the directory ``fsync``).

The campaign is the one ``tests/test_state_crash.py`` runs (1,000 kills by default there); a
violation is listed with its kill number. ``--seed`` reproduces the sequence of choices and
delays; where exactly they land also depends on the machine's timing, which the measured
first write and the inotify events absorb. Linux only (fork, flock, inotify).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import random
import re
import select
import shutil
import signal
import statistics
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from service.io.state_file import load_state, write_state  # noqa: E402

STATE_NAME = "calibration.json"
CONFIG = REPO / "config.yaml"


def stray_pattern(name: str = STATE_NAME) -> re.Pattern[str]:
    """Names :func:`write_state` gives its temporary files (``tempfile.mkstemp``'s 8 random
    characters between ``.<name>.`` and ``.tmp``)."""
    return re.compile(rf"^\.{re.escape(name)}\.[a-z0-9_]{{8}}\.tmp$")


def strays(directory: Path, name: str = STATE_NAME) -> set[str]:
    """The temporary files of ``name``'s writers present in ``directory``."""
    pattern = stray_pattern(name)
    return {n for n in os.listdir(directory) if pattern.match(n)}


# -- the payload: what the daemon really writes ----------------------------------------------


def calibrating_drive(maneuvers: int, seed: int) -> tuple[list[Any], list[Any]]:
    """Frames and truth of a simulated drive of ``maneuvers`` dry crescendo brakes to a demand
    of 0.7, front-left braked: every one proves a high-friction road (µcal 0.6), so every one
    is admitted to the calibration buffer and makes the daemon save its state."""
    import numpy as np

    from service.sim.drive import Simulator
    from service.sim.program import Program
    from service.sim.scenario import FRONT_LEFT_SHARE, _maneuver

    rng = np.random.default_rng(seed)
    program = Program(
        "calibrating",
        tuple(_maneuver(i, "dry", 0.7, rng) for i in range(maneuvers)),
        "front_left", FRONT_LEFT_SHARE, False,
    )
    frames: list[Any] = []
    truth = Simulator(program, seed).run(frames.append)
    return frames, truth


def real_calibration_payload(seed: int = 3) -> dict[str, Any]:
    """The estimator's :meth:`calibration_payload` after a simulated drive that fills the
    calibration buffer (ten proving maneuvers, ``config.yaml``), through the pipeline the
    daemon builds: the payload size and shape of a real save, not a toy dict."""
    from service.io.config_file import load_config
    from service.startup import build_pipeline

    config = load_config(CONFIG)
    frames, _ = calibrating_drive(config.estimator.calibration.buffer_maneuvers, seed)
    with tempfile.TemporaryDirectory(prefix="rf-payload-") as tmp:
        pipe = build_pipeline(config, CONFIG, state_path=Path(tmp) / STATE_NAME,
                              use_state=False, tap_cache_dir=Path(tmp))
        pipe.processor.process_all(frames)
    payload = pipe.processor.estimator.calibration_payload()
    fill = len(payload["main"]["values"])
    if fill < config.estimator.calibration.buffer_maneuvers:
        raise RuntimeError(f"simulated drive did not fill the calibration buffer: {fill}")
    return payload


def real_calibration_payload_lean(seed: int = 3) -> dict[str, Any]:
    """:func:`real_calibration_payload` computed in a forked child and handed back as JSON, so
    that this process does not import the simulator's and the estimator's stack: every kill
    forks this process, and a lean one forks and exits faster (here ~1.5 ms instead of ~4)."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        code = 1
        try:
            os.close(read_fd)
            data = json.dumps(real_calibration_payload(seed)).encode()
            with os.fdopen(write_fd, "wb") as out:
                out.write(data)
            code = 0
        finally:
            os._exit(code)
    os.close(write_fd)
    with os.fdopen(read_fd, "rb") as inp:
        data = inp.read()
    _, status = os.waitpid(pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"computing the calibration payload failed (wait status {status})")
    payload: dict[str, Any] = json.loads(data)
    return payload


def versioned(payload: dict[str, Any], version: int) -> dict[str, Any]:
    """``payload`` with the campaign's version counter (the checksum covers it)."""
    return {**payload, "campaign": {"version": version}}


# -- the campaign ----------------------------------------------------------------------------


@dataclass
class CampaignResult:
    """What the campaign counted; ``violations`` lists the first broken promises."""

    kills: int = 0
    seed: int = 0
    temp_created_ms: float = 0.0     # a forked writer's first write (medians): temp file
    temp_renamed_ms: float = 0.0     # created after the fork, renamed after its creation,
    first_write_ms: float = 0.0      # write_state returned after the fork
    aimed: int = 0                   # kills aimed at the file operations
    aim_missed: int = 0              # ... whose temporary file was not seen in time
    between_writes: int = 0          # the child was not inside write_state (or not started)
    mid_write: int = 0               # the child was inside write_state
    before_temp: int = 0             # ... before its temp file existed (clean-up, encoding)
    temp_not_renamed: int = 0        # ... its temp file existed: mkstemp .. os.replace
    after_rename: int = 0            # ... new version in place (directory fsync, return)
    old_version: int = 0             # the file held the last completed version
    new_version: int = 0             # the file held the version being written
    missing: int = 0                 # no file yet (before any version was complete)
    torn: int = 0                    # unloadable, checksum-invalid or a wrong version
    quarantined: int = 0             # load_state moved the file aside
    unexpected_exits: int = 0        # a child ended other than by our SIGKILL
    writes_completed: int = 0        # versions the children completed in all
    after_a_write: int = 0           # kills of a child that had completed a write
    strays_created: int = 0          # temporary files killed writers left
    strays_max: int = 0              # most present at once
    strays_left: int = 0             # present after the last kill
    strays_after_clean_write: int = 0  # present after one more (unkilled) write
    file_bytes: int = 0              # size of the state file
    wall_s: float = 0.0
    violations: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No promise broken."""
        return not self.violations

    def summary(self) -> str:
        """One line of the figures."""
        return (
            f"kills {self.kills} (seed {self.seed}, {self.file_bytes / 1000:.0f} kB state file; "
            f"a forked writer's first write: temp file "
            f"created {self.temp_created_ms:.1f} ms after the fork, renamed "
            f"{self.temp_renamed_ms:.2f} ms later, done at {self.first_write_ms:.1f} ms; "
            f"{self.aimed} kills aimed at the file operations, {self.aim_missed} missed): "
            f"mid-write {self.mid_write} [before temp file {self.before_temp}, "
            f"temp file not yet renamed {self.temp_not_renamed}, after rename "
            f"{self.after_rename}], outside write_state {self.between_writes}; file held old "
            f"{self.old_version}, new {self.new_version}, missing {self.missing}; torn/"
            f"unloadable {self.torn}, quarantined {self.quarantined}, unexpected exits "
            f"{self.unexpected_exits}; writes completed {self.writes_completed} (kills after a "
            f"completed write {self.after_a_write}); stray temp "
            f"files created {self.strays_created}, max present {self.strays_max}, left "
            f"{self.strays_left}, after a clean write {self.strays_after_clean_write}; "
            f"wall {self.wall_s:.1f} s; violations {len(self.violations)}"
        )


def _child(path: Path, payload: dict[str, Any], report_fd: int, version: int) -> None:
    """Write versions ``version``, ``version + 1``, ... until killed; never returns.

    Each call is reported on ``report_fd`` so that the parent knows, after the kill, which
    versions the file may hold: ``W<v>`` before it (writing v), ``C<v> <monotonic time>`` after
    it (v completed). Each record is one ``write`` of less than PIPE_BUF bytes: atomic, so a
    kill leaves it whole or absent."""
    try:
        while True:
            os.write(report_fd, b"W%d\n" % version)
            write_state(path, versioned(payload, version))
            os.write(report_fd, b"C%d %r\n" % (version, time.monotonic()))
            version += 1
    finally:  # any way out of the loop (an exception) is exit 1: never back into the caller
        os._exit(1)


@dataclass(frozen=True)
class Report:
    """What a killed writer reported: the newest version it completed (if none, the one before
    its first) and the one it was writing when killed (0: none)."""

    completed: int
    writing: int


def _fork_writer(path: Path, payload: dict[str, Any], version: int) -> tuple[int, int]:
    """Fork a writer starting at ``version``; returns its pid and the read end of its reports."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        os.close(read_fd)
        _child(path, payload, write_fd, version)
    os.close(write_fd)
    return pid, read_fd


def _collect(read_fd: int, start: int) -> Report:
    """Read a dead writer's reports to the end (the pipe keeps them) and close it."""
    with os.fdopen(read_fd, "rb") as inp:
        lines = inp.read().splitlines()
    completed, writing = start - 1, 0
    for line in lines:
        if line.startswith(b"W"):
            writing = int(line[1:])
        elif line.startswith(b"C"):
            completed, writing = int(line[1:].split()[0]), 0
    return Report(completed, writing)


def _kill(pid: int) -> int:
    """SIGKILL and reap ``pid``; returns the wait status."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    return status


class DirWatch:
    """inotify on a directory (Linux): when a writer creates its temporary file and when it
    renames it away, as the kernel reports them. Blocking on these events costs the parent no
    CPU, so it neither slows the writer on a two-core machine nor misses the sub-millisecond
    span between the two (the file operations on a fast disk)."""

    IN_CREATE = 0x100
    IN_MOVED_FROM = 0x40
    _EVENT = struct.Struct("iIII")  # struct inotify_event, then the name

    def __init__(self, directory: Path, name: str = STATE_NAME) -> None:
        self.pattern = stray_pattern(name)
        libc = ctypes.CDLL(None, use_errno=True)
        self.fd = libc.inotify_init1(os.O_NONBLOCK | os.O_CLOEXEC)
        if self.fd < 0:
            raise OSError(ctypes.get_errno(), "inotify_init1 failed")
        wd = libc.inotify_add_watch(self.fd, os.fsencode(directory),
                                    self.IN_CREATE | self.IN_MOVED_FROM)
        if wd < 0:
            err = ctypes.get_errno()
            os.close(self.fd)
            raise OSError(err, f"inotify_add_watch {directory} failed")
        self._queue: list[tuple[float, int]] = []

    def _read(self, timeout: float) -> None:
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout))
        if not ready:
            return
        now = time.monotonic()
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        off = 0
        while off + self._EVENT.size <= len(data):
            _, mask, _, length = self._EVENT.unpack_from(data, off)
            name = data[off + self._EVENT.size : off + self._EVENT.size + length]
            off += self._EVENT.size + length
            if self.pattern.match(name.rstrip(b"\0").decode(errors="replace")):
                self._queue.append((now, mask))

    def drain(self) -> None:
        """Forget the events so far."""
        self._read(0.0)
        self._queue.clear()

    def wait(self, mask: int, timeout: float) -> float | None:
        """The time of the next temporary-file event in ``mask`` (``None``: none in time)."""
        deadline = time.monotonic() + timeout
        while True:
            while self._queue:
                when, got = self._queue.pop(0)
                if got & mask:
                    return when
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._read(left)

    def close(self) -> None:
        """Stop watching."""
        os.close(self.fd)


@dataclass(frozen=True)
class FirstWrite:
    """Medians over a few forked writers' first write: from the ``fork`` to the creation of
    the temporary file (clean-up and encoding: most of the time), from there to its rename
    (write, ``fsync``, ``os.replace``) and from the fork to ``write_state`` returning (after
    the directory ``fsync``). Copy-on-write faults are included, as in the campaign."""

    create_s: float
    rename_s: float
    done_s: float


def measure_first_write(directory: Path, payload: dict[str, Any], runs: int = 7) -> FirstWrite:
    """Time a few forked writers' first write in a scratch directory."""
    scratch = directory / ".first-write"
    scratch.mkdir()
    watch = DirWatch(scratch)
    creates, renames, dones = [], [], []
    try:
        for _ in range(runs):
            watch.drain()
            t0 = time.monotonic()
            pid, read_fd = _fork_writer(scratch / STATE_NAME, payload, 1)
            first_done = None
            try:
                created = watch.wait(DirWatch.IN_CREATE, 10.0)
                renamed = watch.wait(DirWatch.IN_MOVED_FROM, 10.0)
                deadline, reports = time.monotonic() + 10.0, b""
                while first_done is None and time.monotonic() < deadline:
                    if select.select([read_fd], [], [], max(0.0, deadline - time.monotonic()))[0]:
                        reports += os.read(read_fd, 4096)
                    done = [ln for ln in reports.split(b"\n") if ln.startswith(b"C")]
                    first_done = float(done[0].split()[1]) if done else None
            finally:
                _kill(pid)
                os.close(read_fd)
            if created is not None and renamed is not None and first_done is not None:
                creates.append(created - t0)
                renames.append(renamed - created)
                dones.append(first_done - t0)
            for name in os.listdir(scratch):
                os.unlink(scratch / name)
    finally:
        watch.close()
        shutil.rmtree(scratch)
    if not dones:
        raise RuntimeError("no forked writer completed a timed write within 10 s")
    return FirstWrite(statistics.median(creates), statistics.median(renames),
                      statistics.median(dones))


AIMED_SHARE = 0.6
"""Share of the kills aimed at the file operations (the rest: anywhere in the first writes)."""


def _spin_until(when: float) -> None:
    """Sub-millisecond waits: ``time.sleep`` overshoots them by its wake-up latency."""
    while time.monotonic() < when:
        pass


def run_campaign(
    directory: Path,
    payload: dict[str, Any],
    kills: int,
    seed: int,
    *,
    max_violations: int = 20,
    progress: Callable[[int, CampaignResult], None] | None = None,
) -> CampaignResult:
    """Kill a forked ``write_state`` loop ``kills`` times in ``directory`` (see the module
    docstring) and check the state file after every kill."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / STATE_NAME
    res = CampaignResult(seed=seed)
    start = time.monotonic()
    first = measure_first_write(directory, payload)
    res.temp_created_ms = first.create_s * 1e3
    res.temp_renamed_ms = first.rename_s * 1e3
    res.first_write_ms = first.done_s * 1e3
    rng = random.Random(seed)
    watch = DirWatch(directory)
    completed = 0       # newest version any child completed (0: none yet)
    in_place = 0        # the version the file held after the previous kill

    def violation(text: str) -> None:
        if len(res.violations) < max_violations:
            res.violations.append(f"kill {res.kills}: {text}")

    try:
        for _ in range(kills):
            before = strays(directory)
            # Two draws per kill whatever happens, so that the sequence depends on the seed only.
            aimed = rng.random() < AIMED_SHARE
            u = rng.random()
            watch.drain()
            forked = time.monotonic()
            pid, read_fd = _fork_writer(path, payload, completed + 1)
            try:
                if aimed:
                    # Two thirds from the temporary file's creation to 1.5 times its usual time to
                    # the rename (writing, fsync, os.replace); one third from the rename to half
                    # that time after it (the directory fsync, the return, the next write). The
                    # waits are spun: time.sleep's wake-up latency is of the order of the window.
                    res.aimed += 1
                    timeout = 3.0 * first.done_s + 1.0
                    created = watch.wait(DirWatch.IN_CREATE, timeout)
                    if u < 2.0 / 3.0:
                        start_at, extra = created, 1.5 * first.rename_s * u * 1.5
                    else:
                        renamed = watch.wait(DirWatch.IN_MOVED_FROM, timeout)
                        start_at, extra = renamed, 0.5 * first.rename_s * (u - 2.0 / 3.0) * 3.0
                    if start_at is None:
                        res.aim_missed += 1
                        start_at = time.monotonic()
                    _spin_until(start_at + extra)
                else:  # anywhere from the fork into the second write
                    time.sleep(max(0.0, forked + u * 1.3 * first.done_s - time.monotonic()))
            finally:  # whatever happens here, the child does not outlive its kill
                status = _kill(pid)
            res.kills += 1
            report = _collect(read_fd, completed + 1)
            done, writing = report.completed, report.writing
            res.writes_completed += done - completed
            res.after_a_write += done > completed
            if not (os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL):
                res.unexpected_exits += 1
                violation(f"writer ended by itself (wait status {status})")
            after = strays(directory)
            own = after - before
            res.strays_created += len(own)
            res.strays_max = max(res.strays_max, len(after))

            result = load_state(path)
            loaded: int | None = None
            if result.quarantined is not None:
                res.quarantined += 1
            if result.payload is not None:
                meta = result.payload.get("campaign")
                version = meta.get("version") if isinstance(meta, dict) else None
                if isinstance(version, int) and result.payload == versioned(payload, version):
                    loaded = version
            allowed = {done} | ({writing} if writing else set())
            if result.warning is not None or result.quarantined is not None:
                res.torn += 1
                violation(f"state file not loadable: {result.warning}")
            elif result.payload is None:
                if done or in_place:
                    res.torn += 1
                    violation(f"state file missing although version {max(done, in_place)} "
                              "was complete")
                else:
                    res.missing += 1
            elif loaded is None or loaded not in allowed:
                res.torn += 1
                violation(f"file holds version {loaded} (content checked), expected one of "
                          f"{sorted(allowed)}")
            elif loaded == done:
                res.old_version += 1
            else:
                res.new_version += 1

            if not writing:
                res.between_writes += 1
            else:
                res.mid_write += 1
                if loaded == writing and writing != done:
                    res.after_rename += 1
                elif own:
                    res.temp_not_renamed += 1
                else:
                    res.before_temp += 1
            completed = loaded if loaded is not None else done
            in_place = loaded or 0
            if progress is not None:
                progress(res.kills, res)
        res.strays_left = len(strays(directory))
        write_state(path, versioned(payload, completed + 1))  # one write nobody kills
        res.strays_after_clean_write = len(strays(directory))
        res.file_bytes = path.stat().st_size
        corrupt = sorted(p.name for p in directory.glob(f"{STATE_NAME}.corrupt-*"))
        if corrupt:
            violation(f"quarantined files exist: {corrupt}")
    finally:
        watch.close()
    res.wall_s = time.monotonic() - start
    return res


def main(argv: list[str] | None = None) -> int:
    """Run the campaign and print its summary; exit 1 on a broken promise."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--kills", type=int, default=10_000, metavar="N")
    p.add_argument("--seed", type=int, default=1, metavar="S")
    p.add_argument("--dir", type=Path, metavar="DIR",
                   help="where to write (default: a fresh temporary directory, removed after)")
    p.add_argument("--payload", type=Path, metavar="FILE",
                   help="the payload as a JSON object (default: simulate the real one)")
    p.add_argument("--json", action="store_true", help="the figures as one JSON object")
    args = p.parse_args(argv)
    if args.kills < 1:
        p.error("--kills must be at least 1")
    t0 = time.monotonic()
    if args.payload is not None:
        payload = json.loads(args.payload.read_text())
    else:
        payload = real_calibration_payload_lean()
    payload_s = time.monotonic() - t0
    print(f"payload: real calibration of {len(payload)} wheel(s), "
          f"{len(payload['main']['values'])} buffered maneuvers "
          f"(in {payload_s:.1f} s)", file=sys.stderr)

    def progress(n: int, res: CampaignResult) -> None:
        if n % 1000 == 0:
            print(f"  {n} kills, {len(res.violations)} violations", file=sys.stderr)

    with contextlib.ExitStack() as stack:
        if args.dir is None:
            directory = Path(stack.enter_context(
                tempfile.TemporaryDirectory(prefix="rf-kill-")))
        else:
            directory = args.dir
        res = run_campaign(directory, payload, args.kills, args.seed, progress=progress)
    if args.json:
        print(json.dumps({**asdict(res), "ok": res.ok}, indent=2))
    else:
        print(res.summary())
        for v in res.violations:
            print(f"VIOLATION {v}")
    return 0 if res.ok else 1


if __name__ == "__main__":
    sys.exit(main())
