"""Output files whose write errors end the command with one line, not a traceback.

A full disk or a file system gone read-only shows up as an ``OSError`` from ``write``, from the
buffered ``flush``, or only from ``close``; :class:`GuardedOutput` turns each into
:class:`~service.errors.OutputError` (exit 73) naming the output, once. Everything written
before the error stays in the file. Used for every file a command writes in order (``replay``'s
events, series and output log, ``simulate``'s log); paths are checked by
:class:`service.io.paths.PathGuard` before they are opened.
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path
from types import TracebackType
from typing import IO, Any, cast

from service.errors import OutputError

__all__ = ["GuardedOutput", "PartialOutputs", "open_text_output"]


class GuardedOutput:
    """A text file or a python-can writer (``name`` says which output it is, e.g.
    ``"--events ev.jsonl"``); the methods are the wrapped object's."""

    def __init__(self, target: Any, name: str) -> None:
        self._target = target
        self._name = name
        self._failed = False

    def _call(self, method: str, *args: Any) -> Any:
        try:
            return getattr(self._target, method)(*args)
        except OSError as exc:
            if self._failed and method in ("close", "stop"):
                return None  # already reported: closing what is left fails the same way
            self._failed = True
            raise OutputError(f"{self._name}: cannot write ({exc.strerror or exc})") from None

    def write(self, text: str) -> int:
        return int(self._call("write", text))

    def flush(self) -> None:
        self._call("flush")

    def close(self) -> None:
        self._call("close")

    def on_message_received(self, msg: Any) -> None:
        self._call("on_message_received", msg)

    def stop(self) -> None:
        self._call("stop")

    def __enter__(self) -> GuardedOutput:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close (``stop`` for a python-can writer); a close that fails while another error
        is on its way out is not reported over it."""
        method = "stop" if hasattr(self._target, "stop") else "close"
        if exc_type is None:
            self._call(method)
            return
        self._failed = True
        with contextlib.suppress(OutputError, OSError):
            self._call(method)


def open_text_output(path: Path, what: str) -> IO[str]:
    """``path`` opened for writing UTF-8 text (``what``: the option, for messages), as a
    :class:`GuardedOutput`."""
    try:
        stream = path.open("w", encoding="utf-8", newline="")
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot create ({exc.strerror or exc})") from None
    return cast("IO[str]", GuardedOutput(stream, f"{what} {path}"))


class PartialOutputs:
    """The files a command has opened (so emptied) and not finished: on an interrupt or a
    write error they are incomplete, and :meth:`remove` deletes them.

    Only what :meth:`add` recorded after the file was opened is removed, and only a regular
    file (a symbolic link is followed to it): a device or FIFO output (``/dev/null``) is left
    alone, and a file that could not be opened was not touched and stays.
    """

    def __init__(self) -> None:
        self._paths: list[tuple[Path, str]] = []

    def add(self, path: Path, label: str) -> None:
        """``path`` (output ``label``, e.g. ``"--out"``) has been opened for writing."""
        self._paths.append((path, label))

    def finished(self) -> None:
        """The files recorded so far are complete: :meth:`remove` keeps them."""
        self._paths.clear()

    def remove(self) -> list[str]:
        """Delete the recorded files; returns ``"--out drive.log"`` for each one removed."""
        removed = []
        for path, label in self._paths:
            real = os.path.realpath(path)
            try:
                if stat.S_ISREG(os.stat(real).st_mode):
                    os.unlink(real)
                    removed.append(f"{label} {path}")
            except OSError:
                pass  # gone already, or not ours to remove: nothing more to do
        self._paths.clear()
        return removed
