"""Command line: ``roadfriction <command>``; one module per command, as in cantools.

Exit codes: 0 success, 2 usage error, 65 bad input data, 66 nothing to work on (no mapped
frame accepted from the logs: a log of another car, the wrong or the default ``--config``, an
empty log; no sample in a sample CSV; outputs are still written, and a warning names the likely
cause), 69 a service is unreachable (a Dask scheduler, an MQTT broker or its certificate
not trusted), 73 an output file cannot be created or written, 74 standard output cannot be written
(``> /dev/full``, a full disk), 78 bad configuration, 130 interrupted (Ctrl-C, SIGINT), 141
standard output is a pipe whose reader has gone (``| head -1``; quiet, as a program killed by
SIGPIPE).
No traceback reaches the user for bad input: every :class:`service.errors.RoadFrictionError`
becomes ``roadfriction: <message>`` lines on stderr and its exit code.

Ctrl-C (SIGINT) ends every command with exit 130 and no traceback, wherever it lands: while
the command modules are imported, in a command, in its clean-up, while stdout is flushed. The
first SIGINT raises :class:`KeyboardInterrupt` and sets SIGINT to be ignored, so that the
clean-up it starts (closing outputs, ``simulate`` removing its partial log) is not cut short by
a second one. Commands with threads (``demo``) stop and join them before they return.

Text that the standard streams cannot encode (a file name that is not UTF-8, under a strict
``PYTHONIOENCODING``) is written with backslash escapes instead of ending the command.

Standard output and standard error are guarded while a command runs (:func:`main`). A write
or flush of stdout that fails ends the command at once with ``roadfriction: standard output:
cannot write (No space left on device)`` on stderr (exit 74) or, for a closed pipe, silently
(exit 141). stdout is flushed before :func:`main` returns, so the failure is seen here and not
at interpreter shutdown; its file descriptor is then pointed at ``/dev/null`` so that Python's
own flush at exit cannot print "Exception ignored ... BrokenPipeError" either (the pattern the
Python documentation recommends for SIGPIPE). A stderr that cannot be written is given up the
same way (pointed at ``/dev/null``) but does not stop the command: diagnostics are lost, the
work and the exit status are not (the daemon must not die because its log stream did).
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any, TextIO, cast

from service import __version__
from service.errors import EX_INTERRUPTED, EX_IOERR, ConfigError, RoadFrictionError

EXIT_INTERRUPTED = EX_INTERRUPTED
"""Ctrl-C: 128 + SIGINT, as the shell reports a program the signal ended."""

try:  # the command modules import python-can, cantools, numpy: a Ctrl-C may land here
    from service.cli import (
        check_config,
        collect,
        demo,
        design_filter,
        estimate,
        monitor,
        replay,
        road_map,
        run,
        simulate,
    )
except KeyboardInterrupt:
    raise SystemExit(EXIT_INTERRUPTED) from None

COMMANDS = (demo, run, monitor, replay, road_map, collect, simulate, estimate, check_config,
            design_filter)
EXIT_BROKEN_PIPE = 141
"""stdout is a pipe nobody reads any more: 128 + SIGPIPE, as the shell reports ``cat``."""


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every command's subparser."""
    parser = argparse.ArgumentParser(
        prog="roadfriction",
        description="Road peak-friction classification from ABS wheel speeds during braking.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                help="what to do (roadfriction COMMAND --help: its options)")
    for module in COMMANDS:
        module.add_subparser(sub)
    return parser


class StreamError(Exception):
    """Writing to standard output failed (raised by :class:`_GuardedStream`).

    Deliberately not an :class:`OSError`: code that handles its own files' ``OSError`` (an
    output file on a full disk) must not mistake a dead stdout for one of them, and argparse,
    which ignores ``OSError`` while printing help, must not swallow it.
    """

    def __init__(self, name: str, stream: Any, error: OSError) -> None:
        super().__init__(f"{name}: cannot write ({error.strerror or error})")
        self.name = name
        self.stream = stream
        self.error = error

    @property
    def broken_pipe(self) -> bool:
        """The reader of a pipe has gone (EPIPE): nothing to say, nobody to say it to."""
        return isinstance(self.error, BrokenPipeError) or self.error.errno == errno.EPIPE


class _GuardedStream:
    """``sys.stdout`` / ``sys.stderr`` while a command runs.

    With ``fatal``, ``write`` and ``flush`` turn an ``OSError`` into :class:`StreamError`.
    Without, the stream is given up instead: pointed at ``/dev/null`` (:func:`_silence`),
    ``failed`` set, the text counted as written. Everything else is the wrapped stream's.
    """

    def __init__(self, stream: TextIO, name: str, *, fatal: bool) -> None:
        self._stream = stream
        self._name = name
        self._fatal = fatal
        self.failed: OSError | None = None

    @property
    def wrapped(self) -> TextIO:
        """The real stream."""
        return self._stream

    def _failed(self, exc: OSError) -> None:
        if self._fatal:
            raise StreamError(self._name, self._stream, exc) from None
        if self.failed is None:
            self.failed = exc
            _silence(self._stream)

    def write(self, text: str) -> int:
        try:
            try:
                return self._stream.write(text)
            except UnicodeEncodeError:  # TextIOWrapper encodes all before it writes any
                encoding = getattr(self._stream, "encoding", None) or "utf-8"
                safe = text.encode(encoding, "backslashreplace").decode(encoding)
                self._stream.write(safe)
                return len(text)
        except OSError as exc:
            self._failed(exc)
            return len(text)

    def writelines(self, lines: Any) -> None:
        for line in lines:
            self.write(line)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except OSError as exc:
            self._failed(exc)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _silence(stream: Any) -> None:
    """Point ``stream``'s file descriptor at ``/dev/null``: what is still buffered, and
    Python's flush at exit, then go nowhere instead of failing again. Streams without a file
    descriptor (a test's capture buffer) are left alone."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        return
    try:
        os.dup2(devnull, fd)
    except OSError:
        pass
    finally:
        os.close(devnull)


def _stdout_failed(exc: StreamError, stderr: TextIO | None) -> int:
    """Give up stdout, say why on ``stderr`` (not for a closed pipe), return the exit code."""
    _silence(exc.stream)
    if exc.broken_pipe:
        return EXIT_BROKEN_PIPE
    if stderr is not None:
        try:
            print(f"roadfriction: {exc}", file=stderr, flush=True)
        except OSError:  # stderr is dead too: the exit status is all that is left
            _silence(stderr)
    return EX_IOERR


def _run(argv: Sequence[str] | None) -> int:
    """Parse the arguments and run the command; errors become messages and exit codes."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
        # The real stream (the handler outlives this call); logging survives its failures.
        stream=getattr(sys.stderr, "wrapped", sys.stderr),
    )
    try:
        return int(args.func(args))
    except ConfigError as exc:
        for line in exc.problems:
            print(f"roadfriction: {line}", file=sys.stderr)
        return exc.exit_code
    except RoadFrictionError as exc:
        print(f"roadfriction: {exc}", file=sys.stderr)
        return exc.exit_code


def _on_sigint(signum: int, frame: FrameType | None) -> None:
    """The first Ctrl-C: ignore the next ones (the clean-up this starts must run to its end),
    then interrupt the command where it is."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def _interrupted(guards: Sequence[_GuardedStream]) -> int:
    """After Ctrl-C: flush what the command printed (it may fail quietly now), exit 130."""
    for guard in guards:
        try:
            guard.flush()
        except (StreamError, KeyboardInterrupt):
            _silence(guard.wrapped)
    return EXIT_INTERRUPTED


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script and of ``python -m service``.

    Runs the command with stdout and stderr guarded (see the module docstring) and flushes both
    before returning, also when argparse ends the process (``--help``, a usage error). Ctrl-C
    returns 130 (see the module docstring); the SIGINT handler found is put back at the end.
    """
    real_out, real_err = sys.stdout, sys.stderr
    on_main_thread = threading.current_thread() is threading.main_thread()
    previous_sigint = signal.getsignal(signal.SIGINT) if on_main_thread else None
    if on_main_thread and previous_sigint is signal.default_int_handler:
        signal.signal(signal.SIGINT, _on_sigint)
    guards: list[_GuardedStream] = []  # stdout first: flushed first
    if real_out is not None and not isinstance(real_out, _GuardedStream):
        guards.append(_GuardedStream(real_out, "standard output", fatal=True))
        sys.stdout = cast("TextIO", guards[-1])
    if real_err is not None and not isinstance(real_err, _GuardedStream):
        guards.append(_GuardedStream(real_err, "standard error", fatal=False))
        sys.stderr = cast("TextIO", guards[-1])
    try:
        try:
            code = _run(argv)
        except SystemExit:
            for guard in guards:
                guard.flush()
            raise
        for guard in guards:
            guard.flush()
        return code
    except StreamError as exc:
        return _stdout_failed(exc, real_err)
    except KeyboardInterrupt:
        return _interrupted(guards)
    finally:
        sys.stdout, sys.stderr = real_out, real_err
        if on_main_thread and previous_sigint is not None:
            signal.signal(signal.SIGINT, previous_sigint)
