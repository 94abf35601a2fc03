"""Bounded runs for the no-hang and bounded-memory tests: a regression that hangs fails the
test instead of stopping the suite.

:func:`measured` runs ``roadfriction ARGS`` in a subprocess (exit code, stderr, stdout, peak
RSS and the seconds spent inside ``main``, imports excluded); :func:`time_limit` bounds a block
run in-process.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from conftest import REPO

_MEASURE = """
import resource, sys, time
from service.cli import main
t = time.perf_counter()
rc = main(sys.argv[1:])
print(f"MEASURED {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss} "
      f"{time.perf_counter() - t:.3f}", file=sys.stderr)
sys.exit(rc)
"""


def measured(*args: str | Path, timeout: float = 600) -> tuple[int, list[str], str, int, float]:
    """(exit code, stderr lines, stdout, peak RSS in kB, seconds inside main)."""
    proc = subprocess.run([sys.executable, "-c", _MEASURE, *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, timeout=timeout)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    _, rss, secs = lines[-1].split()
    return proc.returncode, lines[:-1], proc.stdout, int(rss), float(secs)


def baseline_rss(config: Path) -> int:
    """Peak RSS in kB of replaying the 250 kB example log (imports included)."""
    rc, _, _, rss, _ = measured("replay", REPO / "examples" / "two_surfaces.log", "--config",
                                config, "--no-progress")
    assert rc == 0
    return rss


@contextmanager
def time_limit(seconds: float, error: Callable[[str], BaseException] = TimeoutError
               ) -> Iterator[None]:
    """Raise ``error("still running after N s (a hang)")`` in the body when it runs longer
    than ``seconds`` (SIGALRM: the main thread only)."""

    def expired(signum: int, frame: Any) -> None:
        raise error(f"still running after {seconds:g} s (a hang)")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
