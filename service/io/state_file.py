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
a newer program version) is reported in a one-line warning and moved aside to
``<name>.corrupt-<N>`` for inspection, and the caller starts from its factory calibration.
:func:`load_state` never raises for bad content.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import reprlib
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from service.errors import StateError

SCHEMA_VERSION = 1
"""Version of the file layout this module writes and reads."""

KIND = "roadfriction-calibration"
"""Value of the ``kind`` field: tells our files apart from any other JSON."""

FILE_MODE = 0o600
"""Calibration state is private to the service's user."""

_short = reprlib.Repr()
_short.maxstring = 40
_short.maxother = 40


@dataclass(frozen=True)
class LoadResult:
    """Outcome of :func:`load_state`.

    ``payload`` is ``None`` when there is no usable state; ``warning`` is a one-line message
    naming the file and the reason when that is not simply a first start; ``quarantined`` is
    where an invalid file was moved to.
    """

    payload: dict[str, Any] | None
    warning: str | None
    quarantined: Path | None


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


def write_state(path: Path, payload: dict[str, Any]) -> None:
    """Atomically replace ``path`` with a state document holding ``payload`` (mode 0o600).

    Raises :class:`~service.errors.StateError` (chained to the cause) if the payload is not
    JSON-serialisable or any file operation fails; the target is then either untouched or, if
    only the final directory ``fsync`` failed, already holds the complete new version. No
    temporary file is left behind, and those of writers that were killed are removed first
    (:func:`remove_stale_temporaries`; on a full disk that is space the write may need).
    """
    path = Path(path)
    data = _encode(path, payload)  # before touching the disk: a bad payload changes nothing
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


def load_state(path: Path) -> LoadResult:
    """Read the state document at ``path``; never raises for missing, unreadable or bad files.

    * missing file: ``LoadResult(None, None, None)`` (a first start is normal);
    * read error (permission denied, a directory, ...): payload ``None`` and a warning; the file
      is left where it is, since its content may well be fine;
    * invalid content (truncated, not JSON, wrong kind, unsupported schema version, checksum
      mismatch, payload not an object): payload ``None``, a warning, and the file moved aside to
      ``<name>.corrupt-<N>`` (N the first free integer from 1) so that it is kept for
      inspection and the next :func:`write_state` does not destroy it.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return LoadResult(None, None, None)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        return LoadResult(
            None, f"{path}: cannot read calibration state ({reason}); not using it", None
        )
    try:
        payload = _parse(data)
    except _Invalid as exc:
        reason = str(exc).replace("\n", " ")
        try:
            moved = _quarantine(path)
        except OSError as move_exc:
            why = move_exc.strerror or str(move_exc)
            return LoadResult(
                None,
                f"{path}: invalid calibration state ({reason}); ignoring it, "
                f"and could not move it aside ({why})",
                None,
            )
        return LoadResult(
            None,
            f"{path}: invalid calibration state ({reason}); ignoring it, kept as {moved.name}",
            moved,
        )
    return LoadResult(payload, None, None)
