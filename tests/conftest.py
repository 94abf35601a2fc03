"""Shared fixtures: designed taps are solved once per session."""

from __future__ import annotations

import functools
import logging
import os
import signal
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings

from service.config import EstimatorConfig
from service.core.ofd import OFDDesign, design_ofd
from service.core.qualifier import Qualifier

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

FAST = settings(max_examples=200, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
"""Hypothesis settings of the codec property tests (200 examples, no deadline)."""

# In-process commands bind logging to the stream of the test that ran them; a record emitted
# later (a python-can bus collected in another test: "was not properly shut down") would then
# print "--- Logging error ---" with a traceback into whichever test is running, failing its
# "no traceback" check by the garbage collector's timing. Logging's own switch for that:
logging.raiseExceptions = False


@functools.cache
def cached_design(length: int, d2: float, sigma2: float, delay: int = 1) -> OFDDesign:
    """design_ofd, memoised across the test session."""
    return design_ofd(length, d2, sigma2, delay)


def taps_for(cfg: EstimatorConfig) -> tuple[float, ...]:
    """Taps of the configured differentiator."""
    d = cfg.differentiator
    return cached_design(
        d.length, d.second_difference_bound_mps, d.noise_variance_m2ps2, d.delay_samples
    ).taps


@pytest.fixture
def default_config() -> EstimatorConfig:
    return EstimatorConfig()


@pytest.fixture(autouse=True)
def _private_user_cache(tmp_path_factory: pytest.TempPathFactory,
                        monkeypatch: pytest.MonkeyPatch) -> None:
    """A tap cache that cannot be written falls back to the user's cache
    (``$XDG_CACHE_HOME/roadfriction``): each test, and each process it starts, gets its own,
    so that no test writes into the real home directory or sees another test's designs."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("user-cache")))


def daemon_config_file(tmp: Path, cycle_s: float | None = None) -> Path:
    """The shipped configuration on a virtual bus, with its files under ``tmp`` (a reload
    re-reads this file, as the daemon does)."""
    text = ((REPO / "config.yaml").read_text()
            .replace("bus: {interface: socketcan, channel: can0}",
                     f"bus: {{interface: virtual, channel: rf-daemon-{os.getpid()}}}")
            .replace("/var/lib/roadfriction/calibration.json", str(tmp / "state.json"))
            .replace("/var/cache/roadfriction", str(tmp / "cache")))
    if cycle_s is not None:
        text = text.replace("output: {message: RoadFriction}",
                            f"output: {{message: RoadFriction, cycle_time_s: {cycle_s}}}")
    path = tmp / "config.yaml"
    path.write_text(text)
    return path


def default_sigint() -> None:
    """``preexec_fn`` of a child that a test interrupts with SIGINT: the signal as a terminal's
    foreground job has it. A suite started as a background job (``pytest &`` from a script)
    inherits SIGINT ignored, and a command started so rightly keeps ignoring it (the shell's
    convention for background jobs)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def rf_counter(frame: Any) -> int:
    """RoadFrictionCounter of a published frame (bits 8-11, dbc/roadfriction.dbc)."""
    return int(frame.data[1] & 0x0F)


def rf_qualifier(frame: Any) -> Qualifier:
    """FrictionQualifier of a published frame (bits 12-13)."""
    return Qualifier(frame.data[1] >> 4 & 3)


def rf_class(frame: Any) -> int:
    """FrictionClass raw value of a published frame (bits 14-16)."""
    return int((frame.data[1] >> 6 | frame.data[2] << 2) & 7)


def can_os_error(code: int) -> Any:
    """The error python-can's socketcan bus raises for OS error ``code``."""
    import can
    return can.CanOperationError(os.strerror(code), code)
