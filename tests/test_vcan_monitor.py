"""``roadfriction monitor`` on a real Linux CAN stack: vcan0 in the test VM
(``bash tests/vm/run.sh``); skipped wherever vcan0 is not up (the host).

``python -m service monitor --config CFG`` runs as a process on vcan0 while candump records
everything on the bus for the whole run and a simulated two-brake drive (dry, then soapy) is
played onto it in real time. The monitor must print each verdict — the classes the same
pipeline gives the frames the kernel delivered — with the frame that would carry it, and it
must send nothing: every frame candump saw is one the player sent. Then SIGINT: exit 130, no
traceback. Measured figures are printed as ``[vcan-monitor] ...`` lines.
"""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pytest
from vcan_link import CHANNEL, VCAN_MARKS, sayer, vcan_available

REPO = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 150.0  # interpreter and imports under TCG take ~20 s
MAX_GAP = "estimator:\n  sampling: {max_gap_s: 0.5}\n"
"""As for the daemon's vcan tests: the Python player is sometimes held up by the emulation."""

pytestmark = VCAN_MARKS
sys.path.insert(0, str(REPO / "benchmarks"))

if vcan_available():  # python-can and the service stack only where the test can run
    import can
    from bench_vcan import play, write_config
    from test_monitor import make_drive, offline_verdicts
    from test_vcan_daemon import read_candump_log


@pytest.fixture(scope="module")
def say(request: pytest.FixtureRequest) -> Callable[[str], None]:
    return sayer(request, "vcan-monitor")


def _wait_caught_up(lines: list[tuple[float, str]], played_at: float,
                    timeout: float = 120.0) -> float:
    """Seconds after ``played_at`` until the monitor has said the wheels went stale and then
    printed nothing for 2 s: it has worked through what the kernel queued (under TCG it can
    lag the player by seconds)."""
    end = played_at + timeout
    while time.monotonic() < end:
        stale = [t for t, x in list(lines) if t >= played_at and "WheelSpeeds (0x0B0) stale" in x]
        if stale and time.monotonic() - lines[-1][0] >= 2.0:
            return lines[-1][0] - played_at
        time.sleep(0.1)
    return time.monotonic() - played_at


def test_monitor_on_vcan_shows_the_verdicts_sends_nothing_and_exits_130(
        tmp_path: Path, say: Callable[[str], None]) -> None:
    if shutil.which("candump") is None:
        pytest.skip("needs candump (can-utils) to record the bus")
    frames = make_drive()
    cfg = write_config(tmp_path, CHANNEL, "socketcan")
    cfg.write_text(cfg.read_text() + MAX_GAP)
    capture = tmp_path / "bus.log"
    with capture.open("w") as fh:
        dump = subprocess.Popen(["candump", "-L", CHANNEL], stdout=fh,
                                stderr=subprocess.DEVNULL)
    lines: list[tuple[float, str]] = []
    started = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "service", "monitor", "--config", str(cfg)],
                            cwd=REPO, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, errors="replace")

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append((time.monotonic(), line.rstrip("\n")))
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        end = started + START_TIMEOUT_S
        while not lines and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.05)
        assert lines and lines[0][1].startswith(f"monitor: listening on socketcan {CHANNEL}"), (
            lines, proc.poll())
        say(f"monitor listening {lines[0][0] - started:.1f} s after the start")
        played, late = play(frames, CHANNEL)
        caught_up = _wait_caught_up(lines, time.monotonic())
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(60)
        reader.join(5)
        stderr = proc.stderr.read() if proc.stderr is not None else ""
    finally:
        if proc.poll() is None:
            proc.kill()
        time.sleep(0.2)
        dump.send_signal(signal.SIGINT)
        dump.wait(10)
    out = [text for _, text in lines]
    say(f"{played} frames played, worst {late * 1e3:.0f} ms late; {len(out)} lines printed; "
        f"caught up {caught_up:.1f} s after the drive; {out[-1]}")
    assert rc == 130, (rc, stderr[-2000:])
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr[-2000:]

    # Nothing sent by the monitor: candump saw exactly the frames the player sent.
    seen = read_candump_log(capture)
    assert Counter((i, d) for _, i, d in seen) == Counter(
        (m.arbitration_id, bytes(m.data)) for m in frames)
    assert not [x for x in seen if x[1] == 0x3E0]
    assert re.fullmatch(rf"monitor: {played} frames in \d+\.\d s \({played} mapped\), "
                        r"\d+ maneuvers, \d+ frames it would have published, 0 sent", out[-1])

    # The verdicts: those of the same pipeline over the frames as the kernel delivered them.
    delivered = [can.Message(timestamp=t, arbitration_id=i, data=d, is_extended_id=False)
                 for t, i, d in seen]
    expected = offline_verdicts(cfg, delivered)
    verdicts = [i for i, x in enumerate(out) if re.search(r"  brake: \w+", x)]
    classes = [re.search(r"brake: (\w+)", out[i])[1] for i in verdicts]  # type: ignore[index]
    say(f"verdicts {classes} (replay of the capture: {expected})")
    assert classes == expected and expected, "\n".join(out)
    for i, cls in zip(verdicts, classes, strict=True):  # the next frame line carries it
        carrier = next(x for x in out[i + 1:] if "would publish" in x)
        assert re.search(rf"  would publish 3E0#[0-9A-F]{{16}}: {cls}, ", carrier), out[i:i + 3]
    assert any("warning: WheelSpeeds (0x0B0) stale" in x for x in out[-5:]), out[-5:]
    assert [x for x in out if "  in: fl " in x], "\n".join(out)
