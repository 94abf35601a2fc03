"""Every bit the frame path makes of one log, as text: for comparing two builds of the core.

    python tests/bit_dump.py LOG CONFIG > dump.txt

The log is replayed twice through the daemon's pipeline (decoder → estimator → encoder, no
state file): once with the per-sample trace recorded (every grid sample's velocity, its
uncertainty, acceleration, force, slips, µ and k, printed with ``repr``: 17 significant digits,
i.e. exactly) and once without (the estimator then skips idle trackers, its fast path). Each
pass prints every published frame (timestamp, ID, bytes) and every wheel and vehicle event.
The first line names the build that ran (``# core: compiled`` or ``# core: pure Python``);
two builds that print the same text after it computed the same floats.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import can

from service.core import core_build
from service.core.estimator import SampleTrace
from service.io.config_file import load_config
from service.replay import Replayer
from service.startup import build_pipeline


def dump(log: Path, config_path: Path, *, trace: bool) -> list[str]:
    """The lines of one pass (see the module docstring)."""
    config = load_config(config_path)
    pipeline = build_pipeline(config, config_path, use_state=False)
    processor = pipeline.processor
    lines: list[str] = []
    if trace:
        def on_trace(s: SampleTrace) -> None:
            lines.append(f"T {s!r}")

        processor.estimator.trace = on_trace
    replayer = Replayer(processor)

    def emit(msg: can.Message) -> None:
        lines.append(f"F {msg.timestamp!r} {msg.arbitration_id:X} {bytes(msg.data).hex()}")

    with can.LogReader(str(log)) as reader:
        frames = list(reader)
    processor.process_all(frames, emit)
    if frames:
        for msg in processor.tick(frames[-1].timestamp):
            emit(msg)
    for event in [*replayer.result.events, *replayer.result.vehicle_events]:
        lines.append("E " + json.dumps(event, sort_keys=True))
    return lines


def main(argv: list[str]) -> int:
    log, config_path = Path(argv[0]), Path(argv[1])
    print(f"# core: {core_build()}")
    for trace in (True, False):
        print(f"# pass trace={trace}")
        print("\n".join(dump(log, config_path, trace=trace)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
