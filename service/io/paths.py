"""Files the user names: what a command may do to them.

Every command that takes paths runs them through one :class:`PathGuard` before it opens any
output, so that the rules are the same everywhere:

* **An output is never an input.** Opening an output truncates it, so ``replay a.log
  --events a.log`` used to empty the log before it was read (and report "0 frames", exit 0).
  An output that is the same file as an input (the same ``st_dev``/``st_ino`` after following
  symbolic links, so a symlink or a hard link to the input counts too) is refused with one line
  naming both, exit 73, before anything is opened. Two outputs that are the same file are
  refused likewise (one would overwrite the other).
* **An output never replaces a file that is not a regular file.** Outputs written by creating
  a new file and renaming it over the target (the calibration state, a tap file) would put a
  regular file in place of a device, FIFO or socket (as root, ``--save-state /dev/null``
  replaced ``/dev/null`` itself); they accept only a regular file or a new name. Outputs
  written in order into an opened file (events, CSV, logs, figures) also accept a character
  device or a FIFO — ``/dev/stdout``, ``/dev/null``, a pipe to another program — which are
  written to, never replaced; a block device or a socket is refused (writing into a disk
  device destroys it).
* **An output that cannot be created is refused before the work**, not after it: a directory
  named as an output file, or a file in a directory that does not exist (``simulate --truth
  DIR`` used to simulate the whole drive and then end in a traceback).
* **A calibration state named on an offline command line is only read** (see
  :func:`service.io.state_file.load_state`): setting a corrupt file aside is the daemon's
  business, with its own state file.

The checks run once, before the work, so a file swapped in between is not caught; they guard
against mistakes (a wrong argument, a path typed twice), not against an adversary who can
write the directories.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from service.errors import OutputError

__all__ = ["OutputKind", "PathGuard", "describe_mode", "file_identity"]


class OutputKind(Enum):
    """How an output is written, which decides what may already be at its path."""

    STREAM = "stream"
    """Opened and written in order: a regular file, a FIFO or a character device is fine."""
    REPLACE = "replace"
    """A new file renamed over the target: only a regular file may be replaced."""


_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISLNK, "a symbolic link"),
)


def describe_mode(mode: int) -> str:
    """``"a character device"``, ``"a directory"``, ... for an ``st_mode``; ``"a regular
    file"`` for one."""
    if stat.S_ISREG(mode):
        return "a regular file"
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def file_identity(path: Path) -> tuple[int, int] | None:
    """``(st_dev, st_ino)`` of what ``path`` names, symbolic links followed; ``None`` when it
    does not exist or cannot be examined (then it is not the same file as anything)."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


@dataclass
class _Named:
    label: str
    path: Path
    identity: tuple[int, int] | None


@dataclass
class PathGuard:
    """The inputs and outputs of one command run; each :meth:`output` is checked against the
    inputs and the outputs recorded so far, and raises :class:`~service.errors.OutputError`
    (exit 73) when the output would destroy one of them or a file that is not a regular file.

    Record every input first (:meth:`input`), then the outputs, then open them.
    """

    _inputs: list[_Named] = field(default_factory=list)
    _outputs: list[_Named] = field(default_factory=list)

    def input(self, path: Path | None, label: str) -> None:
        """Record an input (``label`` names it in messages: ``"log"``, ``"--config"``);
        ``None`` and paths that do not exist are ignored."""
        if path is None:
            return
        identity = file_identity(path)
        if identity is not None:
            self._inputs.append(_Named(label, Path(path), identity))

    def output(
        self,
        path: Path | None,
        label: str,
        kind: OutputKind = OutputKind.STREAM,
        *,
        may_be: str | None = None,
    ) -> None:
        """Check and record an output (``label``: the option, e.g. ``"--events"``).

        ``may_be`` is the label of the one input this output is allowed to be: a calibration
        state read completely at start-up and replaced atomically at the end (``estimate
        --state F --save-state``); the same file recorded as any other input is still refused.
        Raises OutputError naming the output and, for a clash, the other file.
        """
        if path is None:
            return
        path = Path(path)
        where = f"{label} {path}"
        try:
            st = os.stat(path)
        except (OSError, ValueError):
            st = None  # a new file, or one the open will report on
        if st is None:
            parent = path.parent
            if not parent.is_dir():
                raise OutputError(f"{where}: cannot create (no such directory: {parent})")
        elif stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{where}: cannot create (Is a directory)")
        elif not stat.S_ISREG(st.st_mode):
            what = describe_mode(st.st_mode)
            if kind is OutputKind.REPLACE:
                raise OutputError(
                    f"{where}: is {what}, not a regular file; refusing to replace it")
            if stat.S_ISBLK(st.st_mode) or stat.S_ISSOCK(st.st_mode):
                raise OutputError(f"{where}: is {what}; refusing to write into it")
            # STREAM into a FIFO or a character device: written to, nothing replaced. It cannot
            # be the same file as an input log in a way that loses data, and /dev/null may well
            # be named twice.
            self._outputs.append(_Named(label, path, None))
            return
        identity = None if st is None else (st.st_dev, st.st_ino)
        if identity is not None:
            for other in self._inputs:
                if other.identity == identity and other.label != may_be:
                    raise OutputError(
                        f"{where}: is the same file as the {other.label} {other.path}; "
                        "refusing to overwrite an input")
        resolved = os.path.realpath(path)
        for other in self._outputs:
            same = (identity is not None and other.identity == identity) or (
                os.path.realpath(other.path) == resolved)
            if same:
                raise OutputError(
                    f"{where}: is the same file as the output {other.label} {other.path}; "
                    "one would overwrite the other")
        self._outputs.append(_Named(label, path, identity))

    def output_directory(self, directory: Path | None, label: str,
                         names: tuple[str, ...], suffixes: tuple[str, ...]) -> None:
        """Check an output directory whose files are ``names`` and any name ending in one of
        ``suffixes`` (a report: ``index.md`` and ``*.png``): an input inside it is fine, one of
        those files being an input (by name, symlink or hard link) is not."""
        if directory is None:
            return
        try:
            with os.scandir(directory) as entries:
                present = [e.name for e in entries]
        except OSError:
            return  # not there yet (created later) or not a directory: the writer reports it
        for name in sorted(present):
            if name in names or name.lower().endswith(suffixes):
                self.output(Path(directory) / name, label)


def prepare_output_directory(path: Path, option: str) -> None:
    """An output that is a directory (an events dataset, a map): created with its parents if
    missing, and proved writable before any work, so that a bad name is refused at once.

    Raises:
        OutputError: one line naming ``option`` and ``path`` (exit 73).
    """
    from service.errors import OutputError

    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".roadfriction-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"{option} {path}: {exc.strerror or exc}") from None
