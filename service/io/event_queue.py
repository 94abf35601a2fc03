"""A bounded, crash-safe queue of events on disk: where live events wait for the broker.

One file per event, ``<sequence>.json`` (12 digits, so that names sort in order), written as the
calibration state is (``service/io/state_file.py``): to a temporary file in the same
directory, ``fsync``\\ ed, renamed onto its name (atomic), the directory ``fsync``\\ ed. A
crash leaves every event either complete under its name or absent (a temporary file, removed
at the next start); a file whose content is not an event (a disk that lied) is removed and
counted. An event leaves the queue only when :meth:`EventQueue.ack` says the broker has it.
At most ``max_events`` wait; beyond, the oldest are dropped and counted (a car parked for
weeks out of coverage must not fill its disk: ``queue_max_events`` files of about 1 KB).
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

SUFFIX = ".json"


def _fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class EventQueue:
    """The queue in directory ``path`` (created with mode 0700 if missing)."""

    def __init__(self, path: Path, max_events: int) -> None:
        self.path = path
        self.max_events = max_events
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        self.dropped = 0
        """Events dropped because the queue was full."""
        self.corrupt = 0
        """Files removed because they held no event."""
        for p in path.iterdir():
            if p.name.startswith(".") and p.name.endswith(".tmp"):
                p.unlink(missing_ok=True)  # a write a crash interrupted: never named
        self._seqs = sorted(int(p.stem) for p in path.glob(f"*{SUFFIX}") if p.stem.isdigit())
        self._next = (self._seqs[-1] + 1) if self._seqs else 0

    def __len__(self) -> int:
        return len(self._seqs)

    @property
    def bytes_used(self) -> int:
        """What the waiting events take on disk, bytes."""
        total = 0
        for seq in self._seqs:
            with contextlib.suppress(FileNotFoundError):
                total += self._file(seq).stat().st_size
        return total

    def _file(self, seq: int) -> Path:
        return self.path / f"{seq:012d}{SUFFIX}"

    def put(self, event: dict[str, Any]) -> int:
        """Append ``event`` durably; returns its sequence number."""
        seq = self._next
        self._next += 1
        data = json.dumps(event, allow_nan=False, sort_keys=True).encode("utf-8")
        tmp = self.path / f".{seq:012d}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, self._file(seq))
        _fsync_directory(self.path)
        self._seqs.append(seq)
        while len(self._seqs) > self.max_events:
            self._file(self._seqs.pop(0)).unlink(missing_ok=True)
            self.dropped += 1
        return seq

    def peek(self) -> tuple[int, dict[str, Any]] | None:
        """The oldest waiting event and its sequence number (``None``: empty)."""
        while self._seqs:
            seq = self._seqs[0]
            try:
                obj = json.loads(self._file(seq).read_bytes())
                if isinstance(obj, dict):
                    return seq, obj
            except FileNotFoundError:
                self._seqs.pop(0)
                continue
            except ValueError:
                pass
            self._file(seq).unlink(missing_ok=True)
            self._seqs.pop(0)
            self.corrupt += 1
        return None

    def ack(self, seq: int) -> None:
        """The broker has event ``seq``: it leaves the queue."""
        self._file(seq).unlink(missing_ok=True)
        if seq in self._seqs:
            self._seqs.remove(seq)
