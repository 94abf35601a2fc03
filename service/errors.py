"""Typed exceptions. Each carries the process exit code a command-line front end should use.

Exit codes follow ``sysexits.h``: 64-78 for the conditions named there, 2 for usage errors
(argparse's convention).
"""

from __future__ import annotations

EX_USAGE = 2
EX_DATAERR = 65
EX_NOINPUT = 66
EX_UNAVAILABLE = 69
EX_SOFTWARE = 70
EX_CANTCREAT = 73
EX_IOERR = 74
EX_CONFIG = 78
EX_INTERRUPTED = 130
"""Ctrl-C: 128 + SIGINT, as the shell reports a program the signal ended."""


class RoadFrictionError(Exception):
    """Base class of every error the package raises on purpose."""

    exit_code: int = EX_SOFTWARE


class ConfigError(RoadFrictionError):
    """A configuration file is missing, unreadable or invalid.

    ``problems`` holds one human-readable line per problem, each naming the file and the field
    path (and the line where it is known), e.g. ``config.yaml:12: vehicle.mass_kg: ...``.
    """

    exit_code = EX_CONFIG

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


class FilterDesignError(RoadFrictionError):
    """The differentiator design problem is ill-posed or the solver failed."""

    exit_code = EX_DATAERR


class StateError(RoadFrictionError):
    """A calibration state file could not be written."""

    exit_code = EX_CANTCREAT


class OutputError(RoadFrictionError):
    """An output file (log, events, CSV, report) could not be created or written."""

    exit_code = EX_CANTCREAT


class UsageError(RoadFrictionError):
    """A bad command-line value that argparse cannot check itself."""

    exit_code = EX_USAGE


class NoInputError(RoadFrictionError):
    """The input held nothing the configuration reads: no mapped frame was accepted (a log of
    another car, the wrong ``--config``, an empty log) or no sample at all, so nothing was
    estimated. Raised after the outputs are written; the message names the likely cause."""

    exit_code = EX_NOINPUT


class InputDataError(RoadFrictionError):
    """An input file is not what it claims to be (not a sample file at all, say)."""

    exit_code = EX_DATAERR


class ServiceUnavailableError(RoadFrictionError):
    """A service the command needs is not reachable (a Dask scheduler, an MQTT broker)."""

    exit_code = EX_UNAVAILABLE
