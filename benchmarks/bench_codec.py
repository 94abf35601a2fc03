"""Speed of the CAN path, against floors measured in the same run.

    .venv/bin/python benchmarks/bench_codec.py [--repeats 7] [--json]

1. In memory: decode + estimate + encode (``FrameProcessor.process``, default configuration:
   project DBC, front-left braking, OFD length 40) over a synthetic drive of ``WheelSpeeds``
   frames; floor: a bare cantools ``Message.decode`` of the same frames. Target ≥ 100,000
   wheel-speed frames/s; the ratio to the floor is reported.
   The same for the production car (``examples/production_car.yaml``: four braked wheels, the
   ground-speed observer, traction verdicts) over a simulated ``production`` drive: every
   frame of its bus (wheel speeds, accelerometer, brake, powertrain, ABS speed) through
   ``FrameProcessor.process`` as the daemon calls it, and through ``process_all`` as replay
   does; floor: a bare cantools decode of the same frames. Target ≤ 3×.
2. ``replay`` of the real Toyota RAV4 minute (``../shared/data/comma2k19-rav4/bus0.log.gz``,
   53,800 frames of a full bus, ``examples/toyota_rav4.yaml``), the way the CLI runs it
   (pipeline start-up with the DBC parse included), with and without writing the output log,
   and with ``--no-filter`` (every frame parsed, not only the mapped IDs the daemon's kernel
   filter would pass); floor: a bare python-can ``LogReader`` pass over the same file. Target
   ≤ 1.5× the floor. And as a whole process: ``roadfriction replay`` of the minute against
   a process that imports the same stack and makes a bare ``LogReader`` pass (target ≤ 1.3×).
   Skipped when the data folder is absent.

``--small`` runs every row on a short drive with one repeat (CI; figures not asserted).

Medians over repeats, floors and candidates interleaved so that machine load hits both alike.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can
import cantools

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from service.can.database import PROJECT_DBC
from service.io.can_log import open_log_writer
from service.io.config_file import load_config
from service.replay import Replayer
from service.startup import build_pipeline
from synthetic_can import frames_from_rows, read_rows

REPO = Path(__file__).resolve().parents[1]
RAV4 = REPO.parent / "shared" / "data" / "comma2k19-rav4"


def _interleaved(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {k: statistics.median(v) for k, v in times.items()}


def bench_memory(repeats: int) -> dict[str, float]:
    """Decode + estimate + encode per wheel-speed frame vs a bare cantools decode."""
    rows = read_rows(REPO / "examples" / "two_surfaces.csv")
    span = rows[-1][0] + 0.01
    drive = [(t + i * span, *w) for i in range(25) for (t, *w) in rows]
    frames = [f for f in frames_from_rows(drive, brake_every=10**9) if f.arbitration_id == 0xB0]
    config = load_config(REPO / "config.yaml")
    db = cantools.database.load_file(str(PROJECT_DBC))
    decode = db.get_message_by_name("WheelSpeeds").decode

    def floor() -> None:
        for f in frames:
            decode(f.data)

    def ours() -> None:
        pipe = build_pipeline(config, REPO / "config.yaml", use_state=False)
        process = pipe.processor.process
        for f in frames:
            process(f)

    med = _interleaved({"cantools_decode": floor, "process": ours}, repeats)
    n = len(frames)
    return {
        "frames": n,
        "cantools_decode_us": med["cantools_decode"] / n * 1e6,
        "process_us": med["process"] / n * 1e6,
        "process_frames_per_s": n / med["process"],
        "ratio_to_cantools_decode": med["process"] / med["cantools_decode"],
    }


def _simulated_frames(program: str, maneuvers: int, seed: int) -> list[can.Message]:
    """The frames of a simulated drive, in memory (the simulator's own frame path)."""
    from service.sim.drive import SimulationConfig, Simulator
    from service.sim.scenario import build_program

    frames: list[can.Message] = []
    Simulator(build_program(program, maneuvers, seed), seed, SimulationConfig()).run(frames.append)
    return frames


def bench_production(repeats: int, maneuvers: int = 20) -> dict[str, float]:
    """Decode + estimate + encode per frame of the production car's bus vs a bare cantools
    decode of the same frames: the daemon's ``process`` per frame and replay's ``process_all``."""
    cfg_path = REPO / "examples" / "production_car.yaml"
    config = load_config(cfg_path)
    frames = _simulated_frames("production", maneuvers, 1)
    db = cantools.database.load_file(str(PROJECT_DBC))
    decoders = {m.frame_id: m.decode for m in db.messages}
    pairs = [(decoders[f.arbitration_id], f.data) for f in frames]

    def floor() -> None:
        for decode, data in pairs:
            decode(data)

    def daemon_path() -> None:
        pipe = build_pipeline(config, cfg_path, use_state=False)
        process = pipe.processor.process
        for f in frames:
            process(f)

    def replay_path() -> None:
        pipe = build_pipeline(config, cfg_path, use_state=False)
        pipe.processor.process_all(frames)

    med = _interleaved({"cantools_decode": floor, "process": daemon_path,
                        "process_all": replay_path}, repeats)
    n = len(frames)
    return {
        "frames": n,
        "cantools_decode_us": med["cantools_decode"] / n * 1e6,
        "process_us": med["process"] / n * 1e6,
        "process_all_us": med["process_all"] / n * 1e6,
        "ratio_to_cantools_decode": med["process"] / med["cantools_decode"],
        "ratio_process_all": med["process_all"] / med["cantools_decode"],
    }


FLOOR_PROCESS = """
import sys
import can, cantools, numpy, pydantic, yaml
import service.startup, service.replay
for _ in can.LogReader(sys.argv[1]):
    pass
"""
"""The whole-process floor: the same imports as ``roadfriction replay``, a bare LogReader pass."""


def bench_replay_process(repeats: int) -> dict[str, float] | None:
    """The RAV4 minute as whole processes: ``roadfriction replay`` vs the floor process."""
    log = RAV4 / "bus0.log.gz"
    if not log.exists():
        return None
    cfg_path = REPO / "examples" / "toyota_rav4.yaml"

    def proc(args: list[str]) -> Callable[[], None]:
        def run() -> None:
            # From outside the checkout: the interpreter's installed (or PYTHONPATH) build runs.
            subprocess.run(args, check=True, stdout=subprocess.DEVNULL, cwd=tempfile.gettempdir())
        return run

    med = _interleaved({
        "floor": proc([sys.executable, "-c", FLOOR_PROCESS, str(log)]),
        "replay": proc([sys.executable, "-m", "service", "replay", str(log), "--config",
                        str(cfg_path), "--json", "--no-progress"]),
    }, repeats)
    return {"floor_s": med["floor"], "replay_s": med["replay"],
            "ratio": med["replay"] / med["floor"]}


def bench_replay(repeats: int) -> dict[str, float] | None:
    """The RAV4 minute: replay vs a bare LogReader pass."""
    log = RAV4 / "bus0.log.gz"
    if not log.exists():
        return None
    cfg_path = REPO / "examples" / "toyota_rav4.yaml"
    config = load_config(cfg_path)
    tmp = Path(tempfile.mkdtemp())

    def floor() -> None:
        for _ in can.LogReader(str(log)):
            pass

    def replay(output: bool, filter_ids: bool = True) -> Callable[[], None]:
        def run() -> None:
            pipe = build_pipeline(config, cfg_path, use_state=False)
            writer = open_log_writer(tmp / "out.log") if output else None
            try:
                Replayer(pipe.processor, output_log=writer, filter_ids=filter_ids).run([log])
            finally:
                if writer is not None:
                    writer.stop()
        return run

    med = _interleaved(
        {
            "logreader": floor,
            "replay": replay(False),
            "replay_output_log": replay(True),
            "replay_no_filter": replay(True, filter_ids=False),
        },
        repeats,
    )
    return {
        "logreader_s": med["logreader"],
        "replay_s": med["replay"],
        "replay_output_log_s": med["replay_output_log"],
        "replay_no_filter_s": med["replay_no_filter"],
        "ratio": med["replay"] / med["logreader"],
        "ratio_output_log": med["replay_output_log"] / med["logreader"],
        "ratio_no_filter": med["replay_no_filter"] / med["logreader"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--small", action="store_true",
                        help="one repeat of each row, a short production drive (CI)")
    args = parser.parse_args()
    repeats = 1 if args.small else args.repeats
    result: dict[str, dict[str, float] | None] = {"memory": bench_memory(repeats),
              "production": bench_production(repeats, 3 if args.small else 20),
              "replay": bench_replay(repeats),
              "replay_process": bench_replay_process(repeats)}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    m, p = result["memory"], result["production"]
    assert m is not None and p is not None
    print(f"decode+estimate+encode: {m['process_us']:.2f} µs/frame = "
          f"{m['process_frames_per_s']:,.0f} wheel-speed frames/s (target ≥ 100,000); "
          f"bare cantools decode {m['cantools_decode_us']:.2f} µs/frame; "
          f"ratio {m['ratio_to_cantools_decode']:.2f}× ({m['frames']:,} frames)")

    print(f"production car (four braked wheels, observer, traction): process "
          f"{p['process_us']:.2f} µs/frame, process_all {p['process_all_us']:.2f} µs/frame; "
          f"bare cantools decode {p['cantools_decode_us']:.2f} µs/frame; ratio "
          f"{p['ratio_to_cantools_decode']:.2f}× (process_all {p['ratio_process_all']:.2f}×; "
          f"target ≤ 3×; {p['frames']:,} frames)")
    r = result["replay"]
    if r is None:
        print(f"replay: skipped ({RAV4} not found)")
    else:
        print(f"replay of bus0.log.gz (pipeline start-up included): {r['replay_s']:.3f} s vs "
              f"LogReader {r['logreader_s']:.3f} s = {r['ratio']:.2f}× (target ≤ 1.5×); "
              f"with --output-log {r['replay_output_log_s']:.3f} s = "
              f"{r['ratio_output_log']:.2f}×; --output-log --no-filter (every frame parsed) "
              f"{r['replay_no_filter_s']:.3f} s = {r['ratio_no_filter']:.2f}×")
    w = result["replay_process"]
    if w is not None:
        print(f"replay of bus0.log.gz as a whole process: {w['replay_s']:.3f} s vs a process "
              f"importing the same stack with a bare LogReader pass {w['floor_s']:.3f} s = "
              f"{w['ratio']:.2f}× (target ≤ 1.3×)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
