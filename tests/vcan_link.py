"""Whether a real vcan link is here: the gate of every vcan test (``tests/vm/run.sh`` boots a
kernel that has one; the development host's kernel has no CAN at all)."""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Callable
from pathlib import Path

import pytest

CHANNEL = "vcan0"


def vcan_available(channel: str = CHANNEL) -> bool:
    """A raw CAN socket can be created and bound to ``channel``, and the link is up."""
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((channel,))
        flags = int(Path(f"/sys/class/net/{channel}/flags").read_text(), 16)
    except (OSError, ValueError):
        return False
    return bool(flags & 0x1)  # IFF_UP


VCAN_MARKS = [
    pytest.mark.vcan,
    pytest.mark.skipif(
        not vcan_available(), reason="needs a Linux kernel with vcan0 up (run tests/vm/run.sh)"
    ),
]
"""``pytestmark`` of a vcan test module."""


def sayer(request: pytest.FixtureRequest, tag: str) -> Callable[[str], None]:
    """Print a measured figure as ``[tag] text`` on the console, also under ``-q`` and output
    capture (the ``say`` fixtures of the vcan tests)."""
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    capture = request.config.pluginmanager.get_plugin("capturemanager")

    def _say(text: str) -> None:
        if reporter is None:
            return
        with capture.global_and_fixture_disabled() if capture else contextlib.nullcontext():
            reporter.write_line(f"[{tag}] {text}")
    return _say
