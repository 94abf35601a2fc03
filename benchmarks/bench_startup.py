"""Start-up: ``python -m service run`` from ``Popen`` to ``READY=1``, against the interpreter.

    .venv/bin/python benchmarks/bench_startup.py [--runs 15] [--interface virtual|socketcan]

The daemon is started as systemd starts it (``run --config``, a test ``NOTIFY_SOCKET``, a
watchdog), with cached taps and a saved calibration state (the second start onwards: the
first start of each run writes them, and is reported separately). On a machine without CAN
(``--interface virtual``, the default off the VM) the bus is python-can's in-process virtual
bus, so everything but the socket is the real start-up path. A fresh install is measured too:
each of those starts gets its own empty directory (no tap cache, no state) where the cache
directory cannot be created (a plain file has its name: unwritable even for root), as on a
gateway whose cache cannot be written; what it wrote there is listed. Floors measured in the
same run: ``python -c pass`` and ``python -c "import can, cantools, numpy"`` (the libraries
every start must import). Medians, since this machine is shared.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_vcan  # noqa: E402  (the benchmarks' shared daemon configuration)

PY = sys.executable


NO_ASAMMDF = ("import sys; sys.modules['asammdf'] = None\n"
              "from service.cli import main; sys.exit(main(sys.argv[1:]))")
"""The daemon as on a gateway installed without the ``mf4`` extra: python-can imports asammdf
(and pandas) at ``import can`` whenever it is installed, which the development venv has."""


def to_ready(cfg: Path, tmp: Path, timeout: float = 120.0, no_asammdf: bool = False,
             env: dict[str, str] | None = None) -> float:
    """Seconds from Popen to the READY=1 datagram; the daemon is then stopped (SIGTERM)."""
    path = tmp / "notify.sock"
    path.unlink(missing_ok=True)
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        sock.settimeout(timeout)
        env = dict(os.environ, **(env or {}), NOTIFY_SOCKET=str(path),
                   WATCHDOG_USEC="10000000")
        t0 = time.monotonic()
        argv = [PY, "-c", NO_ASAMMDF] if no_asammdf else [PY, "-m", "service"]
        proc = subprocess.Popen([*argv, "run", "--config", str(cfg)], cwd=REPO,
                                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        try:
            while True:
                msg = sock.recv(4096).decode()
                if "READY=1" in msg:
                    took = time.monotonic() - t0
                    break
        except TimeoutError:
            proc.kill()
            raise SystemExit(f"bench_startup: no READY=1 in {timeout} s: "
                             f"{proc.communicate()[1][-2000:]}") from None
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        if proc.returncode != 0:
            raise SystemExit(f"bench_startup: daemon exited {proc.returncode}: {err[-2000:]}")
    return took


def fresh_start(tmp: Path, channel: str, interface: str) -> tuple[float, list[str]]:
    """READY time of a first start in an empty ``tmp`` where the tap cache cannot be written
    (``cache`` is a plain file), with ``$XDG_CACHE_HOME`` and ``$HOME`` inside ``tmp``; what it
    wrote there besides the state file."""
    tmp.mkdir()
    cfg = bench_vcan.write_config(tmp, channel, interface)
    (tmp / "cache").write_text("not a directory\n")
    before = {p for p in tmp.rglob("*") if p.is_file()}
    took = to_ready(cfg, tmp, env={"XDG_CACHE_HOME": str(tmp / "xdg"), "HOME": str(tmp)})
    state = tmp / "state" / "calibration.json"
    wrote = [str(p.relative_to(tmp)) for p in sorted(tmp.rglob("*"))
             if p.is_file() and p not in before and p != state and p.name != "notify.sock"]
    return took, wrote


def timed(argv: list[str]) -> float:
    t0 = time.monotonic()
    subprocess.run(argv, cwd=REPO, check=True, capture_output=True)
    return time.monotonic() - t0


def main() -> int:
    in_vm = os.environ.get("ROADFRICTION_VM") == "1"
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--interface", default="socketcan" if in_vm else "virtual")
    ap.add_argument("--channel", default="vcan0")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_startup."))
    cfg = bench_vcan.write_config(tmp, args.channel, args.interface)
    first = to_ready(cfg, tmp)  # writes the tap cache and the state file
    ready, lean, bare, libs, fresh = [], [], [], [], []
    fresh_writes: set[str] = set()
    for i in range(args.runs):
        bare.append(timed([PY, "-c", "pass"]))
        libs.append(timed([PY, "-c", "import can, cantools, numpy"]))
        ready.append(to_ready(cfg, tmp))
        lean.append(to_ready(cfg, tmp, no_asammdf=True))
        took, wrote = fresh_start(tmp / f"fresh-{i}", args.channel, args.interface)
        fresh.append(took)
        fresh_writes.update(wrote)
    cache = sorted(p.name for p in (tmp / "cache").glob("*")) if (tmp / "cache").exists() else []
    m_ready, m_lean, m_bare, m_libs = (statistics.median(v) for v in (ready, lean, bare, libs))
    print(f"start-up, {args.interface} bus, {args.runs} runs (medians; min-max):")
    print(f"  first start (no tap cache, no state)   {first:.3f} s")
    print(f"  fresh install, unwritable tap cache    {statistics.median(fresh):.3f} s "
          f"({min(fresh):.3f}-{max(fresh):.3f}); wrote: "
          f"{', '.join(sorted(fresh_writes)) or 'nothing but the state file'}")
    print(f"  Popen -> READY=1, cached taps + state  {m_ready:.3f} s "
          f"({min(ready):.3f}-{max(ready):.3f}) target <= 2 s")
    print(f"  same, without asammdf (a gateway install) {m_lean:.3f} s "
          f"({min(lean):.3f}-{max(lean):.3f})")
    print(f"  python -c pass                         {m_bare:.3f} s")
    print(f"  python -c 'import can, cantools, numpy' {m_libs:.3f} s")
    print(f"  READY / library-import floor           {m_ready / m_libs:.2f}x")
    print(f"  tap cache: {', '.join(cache) or 'none (shipped taps used)'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
