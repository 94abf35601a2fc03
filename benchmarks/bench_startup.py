"""Start-up: ``python -m service run`` from ``Popen`` to ``READY=1``, against the interpreter.

    .venv/bin/python benchmarks/bench_startup.py [--runs 15] [--interface virtual|socketcan]
    .venv/bin/python benchmarks/bench_startup.py --python GATEWAY_VENV/bin/python

``--python``: a gateway install, an interpreter whose environment holds roadfriction installed
as a gateway has it (``pip install .``: no extras, so no asammdf); the daemon and the floors
run with it from a directory outside the checkout, so the installed package is what starts.
Reported then: READY, the daemon's resident memory at READY (``VmRSS``), and what each
package's imports cost at start (``-X importtime`` of one start, own time per package).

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
    return start(cfg, tmp, timeout, no_asammdf, env)[0]


def _rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def start(cfg: Path, tmp: Path, timeout: float = 120.0, no_asammdf: bool = False,
          env: dict[str, str] | None = None, python: str = PY, cwd: Path = REPO,
          importtime: bool = False) -> tuple[float, int, str]:
    """(seconds from Popen to READY=1, resident KiB at READY, the daemon's stderr); the
    daemon is then stopped (SIGTERM)."""
    path = tmp / "notify.sock"
    path.unlink(missing_ok=True)
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        sock.settimeout(timeout)
        env = dict(os.environ, **(env or {}), NOTIFY_SOCKET=str(path),
                   WATCHDOG_USEC="10000000")
        t0 = time.monotonic()
        flags = ["-X", "importtime"] if importtime else []
        argv = ([python, *flags, "-c", NO_ASAMMDF] if no_asammdf
                else [python, *flags, "-m", "service"])
        proc = subprocess.Popen([*argv, "run", "--config", str(cfg)], cwd=cwd,
                                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        try:
            while True:
                msg = sock.recv(4096).decode()
                if "READY=1" in msg:
                    took = time.monotonic() - t0
                    rss = _rss_kib(proc.pid)
                    break
        except TimeoutError:
            proc.kill()
            raise SystemExit(f"bench_startup: no READY=1 in {timeout} s: "
                             f"{proc.communicate()[1][-2000:]}") from None
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        if proc.returncode != 0:
            raise SystemExit(f"bench_startup: daemon exited {proc.returncode}: {err[-2000:]}")
    return took, rss, err


def import_costs(stderr: str, top: int = 12) -> list[tuple[str, float]]:
    """Seconds of a ``-X importtime`` log by distribution-level package (the first component
    of each module's name: ``numpy``, ``cantools``, ``service``...), the costliest first. Self
    times are summed, so each module's own work counts once, under the package it belongs to,
    whichever package imported it."""
    costs: dict[str, float] = {}
    for line in stderr.splitlines():
        if not line.startswith("import time:"):
            continue
        fields = line[len("import time:"):].split("|")
        if len(fields) != 3 or not fields[0].strip().isdigit():
            continue  # the header line
        root = fields[2].strip().split(".")[0]
        costs[root] = costs.get(root, 0.0) + int(fields[0]) / 1e6
    return sorted(costs.items(), key=lambda kv: -kv[1])[:top]


def gateway(python: str, runs: int, channel: str, interface: str) -> int:
    """Start-up and memory of an installed roadfriction (see the module docstring)."""
    tmp = Path(tempfile.mkdtemp(prefix="bench_startup-gateway."))
    outside = tmp / "cwd"
    outside.mkdir()
    where = subprocess.run([python, "-c", "import service, can; print(service.__file__); "
                            "import sys; print('asammdf' in sys.modules)"],
                           cwd=outside, check=True, capture_output=True, text=True).stdout.split()
    if where[0].startswith(str(REPO)):
        raise SystemExit(f"bench_startup: {python} imports the checkout ({where[0]}), "
                         "not an installed roadfriction")
    cfg = bench_vcan.write_config(tmp, channel, interface)
    env = {"XDG_CACHE_HOME": str(tmp / "xdg"), "HOME": str(tmp)}
    first = start(cfg, tmp, env=env, python=python, cwd=outside)
    ready, rss, bare, libs = [], [], [], []
    for _ in range(runs):
        bare.append(timed([python, "-c", "pass"], outside))
        libs.append(timed([python, "-c", "import can, cantools, numpy"], outside))
        took, kib, _ = start(cfg, tmp, env=env, python=python, cwd=outside)
        ready.append(took)
        rss.append(kib)
    _, _, log = start(cfg, tmp, env=env, python=python, cwd=outside, importtime=True)
    costs = import_costs(log)
    m_ready = statistics.median(ready)
    print(f"gateway install ({where[0]}; asammdf imported: {where[1]}), {interface} bus, "
          f"{runs} runs (medians; min-max):")
    print(f"  first start (no state; shipped taps)   {first[0]:.3f} s, "
          f"RSS {first[1] / 1024:.1f} MiB")
    print(f"  Popen -> READY=1                       {m_ready:.3f} s "
          f"({min(ready):.3f}-{max(ready):.3f}) target <= 1 s")
    print(f"  RSS at READY                           {statistics.median(rss) / 1024:.1f} MiB "
          f"({min(rss) / 1024:.1f}-{max(rss) / 1024:.1f})")
    print(f"  python -c pass                         {statistics.median(bare):.3f} s")
    print(f"  python -c 'import can, cantools, numpy' {statistics.median(libs):.3f} s")
    print(f"  READY / library-import floor           {m_ready / statistics.median(libs):.2f}x")
    total = sum(c for _, c in import_costs(log, top=10**6))
    print(f"  imports at start by package, own time (one start with -X importtime: "
          f"{total:.3f} s in all, inflated by the measurement):")
    for name, secs in costs:
        print(f"    {name:<28} {secs:.3f} s")
    return 0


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


def timed(argv: list[str], cwd: Path = REPO) -> float:
    t0 = time.monotonic()
    subprocess.run(argv, cwd=cwd, check=True, capture_output=True)
    return time.monotonic() - t0


def main() -> int:
    in_vm = os.environ.get("ROADFRICTION_VM") == "1"
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--interface", default="socketcan" if in_vm else "virtual")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--python", default=None,
                    help="the interpreter of a gateway install (roadfriction installed, no "
                         "extras): measure it instead of the checkout")
    args = ap.parse_args()
    if args.python is not None:
        return gateway(args.python, args.runs, args.channel, args.interface)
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
