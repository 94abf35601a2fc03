"""Persisted calibration state: crash-safe writing, defensive loading.

File format
-----------
One UTF-8 (in fact pure ASCII) JSON object::

    {
      "schema_version": 1,
      "kind": "roadfriction-calibration",
      "payload": {...},
      "sha256": "<64 lowercase hex digits>"
    }

``payload`` is the caller's JSON object (for the estimator, one
:meth:`service.core.calibration.CalibrationBuffer.to_json_dict` per wheel). ``sha256`` is the
SHA-256 of the payload's *canonical* JSON: ``json.dumps(payload, sort_keys=True,
separators=(",", ":"), ensure_ascii=True, allow_nan=False)`` encoded as ASCII. The checksum is
recomputed from the parsed payload on loading, so the outer layout (indentation, key order) may
change freely; only the payload's content is protected. Non-finite floats (NaN, ±inf) are not
JSON and are refused.

Crash safety
------------
:func:`write_state` never writes the target in place. It writes the complete document to a
fresh temporary file in the *same directory* (``.<name>.XXXXXXXX.tmp``), flushes it and
``fsync``\\ s it, so the new contents are on stable storage before they get a name; then
``os.replace`` renames it onto the target, which POSIX makes atomic: every observer (and the
file system after a crash) sees either the old inode or the new one under that name, never a
mixture. Finally the directory is ``fsync``\\ ed so that the rename itself is durable. A crash
(process kill or power loss) at any point therefore leaves the path holding either the complete
old version or the complete new one; at worst a stray temporary file remains next to it, which
is ignored. The same directory is required because a rename across file systems is not atomic.

Stray temporary files do not accumulate: a writer holds an exclusive ``flock`` on its temporary
file from creation until the rename, and every :func:`write_state` first deletes the
``.<name>.XXXXXXXX.tmp`` siblings it can lock, i.e. those whose writer is gone (the kernel drops
a dead process's locks, SIGKILL included). Without that, every writer killed between creating
and renaming its file left it behind for good (311 and 416 of 1,000 kills in two runs of
``benchmarks/kill_state_writes.py``, ~155 kB each for a full calibration buffer), until the
state directory filled up and no save succeeded any more. A temporary file of a live writer
(another process saving the same state) is left alone; only in the microseconds between its
``mkstemp`` and its ``flock`` could another writer's clean-up take it, and then that write
fails cleanly (:class:`~service.errors.StateError`, the target untouched). Where ``flock`` is
not supported, nothing is deleted.

Loading is the other half of the argument: anything that is not a complete, checksum-valid
document of our kind and version (a file from a non-atomic writer, disk corruption, hand edits,
a newer program version) is reported in a one-line warning and, for the daemon's own state
file only (``set_aside=True``), moved aside to ``<name>.corrupt-<N>`` for inspection; the
caller starts from its factory calibration. :func:`load_state` never raises for bad content.

User files
----------
What is at the path may not be ours (``replay … --state README.md``, ``--save-state
/dev/null``, a path typed wrong), so neither half destroys what it did not write:

* only a regular file is read, set aside or replaced; a directory, device, FIFO or socket is
  reported (:attr:`LoadStatus.NOT_REGULAR`) and left alone, by every caller;
* a file is set aside only when the caller owns it (the daemon and its ``files.state_file``);
  offline commands read the file they are given and never rename it;
* :func:`write_state` replaces only a missing file, an empty one or a document of our ``kind``
  (valid or damaged); a file it cannot read, or one that is something else, is refused
  (:class:`StateRefused`) unless the caller says to replace it (``replace_any``: the
  operator's ``roadfriction run --reset-state``).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import re
import reprlib
import stat
import tempfile
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, NoReturn

from service.errors import StateError
from service.io.input_file import InputFileError, InputProblem, read_input
from service.io.paths import describe_mode

SCHEMA_VERSION = 1
"""Version of the file layout this module writes and reads."""

KIND = "roadfriction-calibration"
"""Value of the ``kind`` field: tells our files apart from any other JSON."""

FILE_MODE = 0o600
"""Calibration state is private to the service's user."""

MAX_STATE_BYTES = 64 * 1024 * 1024
"""A full calibration is ~156 kB; anything over this is not ours (and is not read whole)."""

_short = reprlib.Repr()
_short.maxstring = 40
_short.maxother = 40


class LoadStatus(Enum):
    """What :func:`load_state` found at the path."""

    LOADED = "loaded"
    MISSING = "missing"
    UNREADABLE = "unreadable"
    """A read error (permission, I/O error, a parent that is not a directory): the content
    may well be fine, so it must not be replaced until it has been read."""
    NOT_REGULAR = "not a regular file"
    INVALID = "invalid"


@dataclass(frozen=True)
class LoadResult:
    """Outcome of :func:`load_state`.

    ``payload`` is ``None`` when there is no usable state; ``warning`` is a one-line message
    naming the file and the reason when that is not simply a first start; ``quarantined`` is
    where an invalid file was moved to. ``status`` says what was found; ``problem`` is the
    reason alone (no path: ``"cannot read it (Permission denied)"``) and ``reason`` a short
    token for a status line (``"EACCES"``, ``"not a regular file"``).
    """

    payload: dict[str, Any] | None
    warning: str | None
    quarantined: Path | None
    status: LoadStatus = LoadStatus.LOADED
    problem: str | None = None
    reason: str | None = None


class StateRefused(StateError):
    """:func:`write_state` would have destroyed a file that is not calibration state, or one
    it could not read to tell; nothing was written. ``reason`` is a short token for a status
    line (``"not a regular file"``, ``"not calibration state"``, ``"unreadable: EACCES"``)."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


def errno_name(exc: OSError) -> str:
    """``"EACCES"`` for a permission error, etc.; the class name when there is no errno."""
    if exc.errno is None:
        return type(exc).__name__
    return errno.errorcode.get(exc.errno, f"errno {exc.errno}")


class _Invalid(Exception):
    """Internal: the file's content is not a valid state document (message = reason)."""


def _reject_constant(name: str) -> NoReturn:
    raise ValueError(f"non-finite number {name} is not JSON")


def _canonical(payload: Any) -> str:
    """The canonical JSON the checksum covers; raises TypeError/ValueError if not JSON."""
    return json.dumps(
        payload, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    )


def _digest(canonical: str) -> str:
    return hashlib.sha256(canonical.encode("ascii")).hexdigest()


def _encode(path: Path, payload: dict[str, Any]) -> bytes:
    """The complete file contents for ``payload``; raises StateError if it is not JSON."""
    if not isinstance(payload, dict):
        raise StateError(
            f"cannot write calibration state {path}: payload is a "
            f"{type(payload).__name__}, not a dict"
        )
    try:
        text = _canonical(payload)
        # Normalise through one JSON round trip (tuples become lists, non-string keys become
        # strings) so that the stored payload is exactly what load_state will return and hash.
        normalised = json.loads(text)
        canonical = _canonical(normalised)
    except (TypeError, ValueError, RecursionError) as exc:
        raise StateError(
            f"cannot write calibration state {path}: payload is not JSON-serialisable ({exc})"
        ) from exc
    document = {
        "schema_version": SCHEMA_VERSION,
        "kind": KIND,
        "payload": normalised,
        "sha256": _digest(canonical),
    }
    return (json.dumps(document, indent=2, ensure_ascii=True, allow_nan=False) + "\n").encode(
        "ascii"
    )


def _fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _temporary_pattern(name: str) -> re.Pattern[str]:
    """Names ``tempfile.mkstemp`` gives :func:`write_state`'s temporary files of ``name``:
    ``.<name>.`` + 8 characters of ``[a-z0-9_]`` + ``.tmp`` (not those of another target)."""
    return re.compile(rf"\.{re.escape(name)}\.[a-z0-9_]{{8}}\.tmp")


def remove_stale_temporaries(path: Path) -> int:
    """Delete the temporary files of ``path`` that writers which died left behind; returns how
    many. Best effort: nothing here may make a write fail, so errors (a read-only directory,
    files vanishing) only mean that a file stays.

    A file is stale when an exclusive ``flock`` on it succeeds: a live :func:`write_state`
    holds one until its rename, and the kernel releases a process's locks when it dies. The
    identity check after locking guards against the name having been renamed away (onto the
    target, by its writer) or reused in between.
    """
    path = Path(path)
    pattern = _temporary_pattern(path.name)
    try:
        with os.scandir(path.parent) as entries:
            candidates = [e.path for e in entries if pattern.fullmatch(e.name)]
    except OSError:
        return 0
    removed = 0
    for name in candidates:
        try:
            fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # fails while its writer lives
            opened, current = os.fstat(fd), os.stat(name, follow_symlinks=False)
            if (opened.st_dev, opened.st_ino) == (current.st_dev, current.st_ino):
                os.unlink(name)
                removed += 1
        except OSError:
            pass  # locked by a live writer, locks unsupported, gone, read-only: leave it
        finally:
            os.close(fd)
    return removed


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _os_reason(exc: InputFileError) -> str:
    """``Permission denied``: the OS's words for why an input could not be read."""
    cause = exc.os_error
    return (cause.strerror or str(cause)) if cause is not None else exc.detail


def _errno_token(exc: InputFileError) -> str:
    return errno_name(exc.os_error) if exc.os_error is not None else "EIO"


def _read_regular(path: Path) -> bytes | None:
    """The contents of the regular file ``path``; ``None`` when it is over MAX_STATE_BYTES
    (not ours, and not read whole). Raises InputFileError (missing, not a regular file,
    unreadable)."""
    try:
        return read_input(path, MAX_STATE_BYTES, "calibration state")
    except InputFileError as exc:
        if exc.problem is InputProblem.TOO_LARGE:
            return None
        raise


def _is_ours(data: bytes | None) -> bool:
    """Empty, or a JSON object of our ``kind`` (any version, checksum right or not): a file
    that replacing loses nothing the program did not write itself."""
    if data is None:
        return False
    if not data.strip():
        return True
    try:
        document = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return False
    return isinstance(document, dict) and document.get("kind") == KIND


def check_replaceable(path: Path, *, replace_any: bool = False) -> None:
    """Raise :class:`StateRefused` unless :func:`write_state` may replace ``path``: it does
    not exist, or it is a regular file that is empty or one of our documents (any regular file
    with ``replace_any``). A path that cannot be examined at all (its directory missing) passes:
    the write itself reports that."""
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError:
        return
    where = f"cannot write calibration state {path}"
    if not stat.S_ISREG(st.st_mode):
        raise StateRefused(
            f"{where}: it is {describe_mode(st.st_mode)}, not a regular file; "
            "refusing to replace it", "not a regular file")
    if replace_any:
        return
    try:
        data = _read_regular(path)
    except InputFileError as exc:
        if exc.problem is InputProblem.MISSING:
            return  # gone since the stat: nothing to lose
        if exc.problem is InputProblem.NOT_REGULAR:  # swapped since the stat
            raise StateRefused(f"{where}: it is {describe_mode(exc.mode or 0)}, not a regular "
                               "file; refusing to replace it", "not a regular file") from None
        raise StateRefused(
            f"{where}: cannot read the file there to check that it is calibration state "
            f"({_os_reason(exc)}); refusing to replace it",
            f"unreadable: {_errno_token(exc)}") from exc
    if not _is_ours(data):
        raise StateRefused(
            f"{where}: the file there is not a calibration state document; refusing to "
            "replace it", "not calibration state")


def write_state(path: Path, payload: dict[str, Any], *, replace_any: bool = False) -> None:
    """Atomically replace ``path`` with a state document holding ``payload`` (mode 0o600).

    Only a missing file, an empty one or one of our documents is replaced
    (:func:`check_replaceable`; ``replace_any`` allows any regular file, never a directory,
    device, FIFO or socket), else :class:`StateRefused` and nothing is written.

    Raises :class:`~service.errors.StateError` (chained to the cause) if the payload is not
    JSON-serialisable or any file operation fails; the target is then either untouched or, if
    only the final directory ``fsync`` failed, already holds the complete new version. No
    temporary file is left behind, and those of writers that were killed are removed first
    (:func:`remove_stale_temporaries`; on a full disk that is space the write may need).
    """
    path = Path(path)
    data = _encode(path, payload)  # before touching the disk: a bad payload changes nothing
    check_replaceable(path, replace_any=replace_any)
    directory = path.parent
    remove_stale_temporaries(path)
    tmp_name: str | None = None
    replaced = False
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
        try:
            # Held until the file is renamed (closing drops it): tells remove_stale_temporaries
            # of other writers that this one is alive. Never waited for, and unsupported
            # locking is no reason to fail.
            with contextlib.suppress(OSError):
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            os.fchmod(fd, FILE_MODE)  # mkstemp uses 0o600 already; be explicit
            _write_all(fd, data)
            os.fsync(fd)
            os.replace(tmp_name, path)
            replaced = True  # the temporary name no longer exists
        finally:
            os.close(fd)
        _fsync_directory(directory)
    except OSError as exc:
        if tmp_name is not None and not replaced:
            with contextlib.suppress(OSError):
                os.unlink(tmp_name)
        stage = " (written, but syncing its directory failed)" if replaced else ""
        reason = exc.strerror or str(exc)
        raise StateError(f"cannot write calibration state {path}{stage}: {reason}") from exc


def _parse(data: bytes) -> dict[str, Any]:
    """The payload of a valid state document; raises _Invalid(reason) otherwise."""
    if not data:
        raise _Invalid("file is empty")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _Invalid(f"not UTF-8 text (byte {exc.start})") from None
    try:
        document = json.loads(text, parse_constant=_reject_constant)
    except RecursionError:
        raise _Invalid("not valid JSON (nested too deeply)") from None
    except ValueError as exc:  # json.JSONDecodeError, over-long integers, NaN/Infinity
        raise _Invalid(f"not valid JSON ({exc})") from None
    if not isinstance(document, dict):
        raise _Invalid(f"top level is a JSON {_json_type(document)}, not an object")
    kind = document.get("kind")
    if kind != KIND:
        raise _Invalid(f"kind is {_short.repr(kind)}, expected {KIND!r}")
    version = document.get("schema_version")
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise _Invalid(
            f"unsupported schema_version {_short.repr(version)} "
            f"(this version reads {SCHEMA_VERSION})"
        )
    if "payload" not in document:
        raise _Invalid("no payload")
    checksum = document.get("sha256")
    if not isinstance(checksum, str):
        raise _Invalid("no sha256 checksum")
    payload = document["payload"]
    try:
        canonical = _canonical(payload)
    except (TypeError, ValueError, RecursionError) as exc:  # e.g. 1e999 parsed as inf
        raise _Invalid(f"payload cannot be checksummed ({exc})") from None
    if _digest(canonical) != checksum.lower():
        raise _Invalid("checksum mismatch (content changed or damaged)")
    if not isinstance(payload, dict):
        raise _Invalid(f"payload is a JSON {_json_type(payload)}, not an object")
    return payload


def _json_type(value: Any) -> str:
    if isinstance(value, list):
        return "array"
    if isinstance(value, str):
        return "string"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    return "null" if value is None else type(value).__name__


def _quarantine(path: Path) -> Path:
    """Rename ``path`` to the first free ``<name>.corrupt-<N>``; raises OSError on failure."""
    n = 1
    while True:
        target = path.with_name(f"{path.name}.corrupt-{n}")
        if not os.path.lexists(target):
            os.rename(path, target)
            return target
        n += 1


def load_state(path: Path, *, set_aside: bool = False) -> LoadResult:
    """Read the state document at ``path``; never raises for missing, unreadable or bad files.

    * missing file: ``LoadResult(None, None, None, LoadStatus.MISSING)`` (a first start);
    * not a regular file (a directory, device, FIFO, socket): payload ``None``, a warning, and
      the path left alone — it is never read, renamed or replaced;
    * read error (permission denied, an I/O error, ...): payload ``None`` and a warning; the
      file is left where it is, since its content may well be fine;
    * invalid content (truncated, not JSON, wrong kind, unsupported schema version, checksum
      mismatch, payload not an object, over MAX_STATE_BYTES): payload ``None`` and a warning.
      With ``set_aside`` (only for the file the caller owns: the daemon's state file), the
      file is also moved to ``<name>.corrupt-<N>`` (N the first free integer from 1) so that it
      is kept for inspection and the next :func:`write_state` does not destroy it; without,
      it is left untouched (a file named on an offline command line is only read).
    """
    path = Path(path)

    def failed(status: LoadStatus, problem: str, reason: str, tail: str = "not using it"
               ) -> LoadResult:
        return LoadResult(None, f"{path}: {problem}; {tail}", None, status, problem, reason)

    try:  # never a FIFO (it would block), a device or a directory; at most MAX_STATE_BYTES
        data = _read_regular(path)
    except InputFileError as exc:
        if exc.problem is InputProblem.MISSING:
            return LoadResult(None, None, None, LoadStatus.MISSING)
        if exc.problem is InputProblem.NOT_REGULAR:
            return failed(LoadStatus.NOT_REGULAR, f"calibration state {exc.detail}",
                          "not a regular file", "not using it, and not replacing it")
        return failed(LoadStatus.UNREADABLE,
                      f"cannot read calibration state ({_os_reason(exc)})", _errno_token(exc))
    try:
        if data is None:
            raise _Invalid(f"larger than {MAX_STATE_BYTES // (1024 * 1024)} MiB")
        payload = _parse(data)
    except _Invalid as exc:
        problem = f"invalid calibration state ({str(exc).replace(chr(10), ' ')})"
        if not set_aside:
            return failed(LoadStatus.INVALID, problem, "invalid", "left untouched")
        try:
            moved = _quarantine(path)
        except OSError as move_exc:
            why = move_exc.strerror or str(move_exc)
            return failed(LoadStatus.INVALID, problem, "invalid",
                          f"ignoring it, and could not move it aside ({why})")
        return LoadResult(
            None, f"{path}: {problem}; ignoring it, kept as {moved.name}", moved,
            LoadStatus.INVALID, problem, "invalid",
        )
    return LoadResult(payload, None, None)
