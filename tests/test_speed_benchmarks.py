"""The speed benchmarks run at small size and report every row with its floor (``docs/results/
speed.md`` has the figures; none is asserted here: this machine's load moves them by ±30 %)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RAV4 = REPO.parent / "shared" / "data" / "comma2k19-rav4" / "bus0.log.gz"


def _bench(name: str, *args: str) -> dict[str, object]:
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / name), *args, "--json"],
                       capture_output=True, text=True, check=False, cwd=REPO, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert isinstance(out, dict)
    return out


def test_codec_benchmark_rows() -> None:
    """Decode + estimate + encode (thesis car; production car through the daemon's and
    replay's paths) against a bare cantools decode; the RAV4 replay in-process and as a whole
    process against a bare LogReader, when the recording is there."""
    out = _bench("bench_codec.py", "--small")
    memory, production = out["memory"], out["production"]
    assert isinstance(memory, dict) and isinstance(production, dict)
    assert memory["ratio_to_cantools_decode"] > 0 and memory["frames"] > 1000
    assert production["ratio_to_cantools_decode"] > 0 and production["ratio_process_all"] > 0
    assert production["frames"] > 1000
    for key in ("replay", "replay_process"):
        row = out[key]
        if RAV4.exists():
            assert isinstance(row, dict) and row["ratio"] > 0
        else:
            assert row is None


def test_core_benchmark_rows() -> None:
    """One, two and four braked wheels, observer on and off, each with the FIR floor."""
    out = _bench("bench_core.py", "--repeats", "1", "--no-design")
    for name in ("one_braked_wheel", "two_braked_wheels"):
        row = out[name]
        assert isinstance(row, dict) and row["ratio_to_fir"] > 0
    matrix = out["matrix"]
    assert isinstance(matrix, dict)
    assert {f"{n}_braked_{o}" for n in (1, 2, 4) for o in ("observer", "no_observer")} < set(matrix)
