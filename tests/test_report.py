"""The replay report: figures and index.md from a hand-built Recording."""

from __future__ import annotations

import math
import re
import sys
import time
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("matplotlib")

from service.errors import UsageError
from service.replay import ManeuverTrace, Recording
from service.report import write_report
from service.report.figures import fit_line, time_origin

PNG = b"\x89PNG\r\n\x1a\n"
T0 = 46408.58
K_TRUE = 30.0
DELTA = -0.001
LINK = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")
CLASSES = ("high", "reduced", "low", "not_available")


def _event(i: int, t_start: float, t_end: float, k: float | None, n: int) -> dict[str, Any]:
    """An events-file object (every key of the contract)."""
    cls = CLASSES[i % len(CLASSES)]
    return {
        "t_start": round(t_start, 6),
        "t_end": round(t_end, 6),
        "wheel": "RL" if i % 2 else "FL",
        "friction_demand": 0.45 + 0.01 * i,
        "k": k,
        "k_trusted": k is not None,
        "k_ref": 31.5,
        "ratio": None if k is None else round(k / 31.5, 6),
        "friction_class": cls,
        "basis": None if cls == "not_available" else "ratio",
        "qualifier": "OK" if i % 3 else "NOT_WITHIN_SPEC",
        "calibration_admitted": i % 2 == 0,
        "n_points": n,
        "unstable": False,
        "end_reason": "released",
    }


def _maneuver(i: int, t_start: float, n: int = 40, with_k: bool = True) -> ManeuverTrace:
    """Points exactly on s = µ/30 − 0.001, µ from −0.05 to −0.5 (braking)."""
    pts = []
    for j in range(n):
        mu = -0.05 - 0.45 * j / (n - 1)
        pts.append((t_start + 0.01 * j, mu, mu / K_TRUE + DELTA))
    k = (K_TRUE + 0.1 * i) if with_k else None
    return ManeuverTrace(_event(i, t_start, t_start + 0.01 * (n - 1), k, n), pts,
                         DELTA if with_k else None)


def make_recording(n_maneuvers: int = 4, n_samples: int = 2000) -> Recording:
    """A synthetic recording: samples at 20 Hz, published frames at 10 Hz with NaNs."""
    rec = Recording(("fl", "fr"), 0.4, 0.94)
    for j in range(n_samples):
        t = T0 + 0.05 * j
        rec.t.append(t)
        rec.v.append(25.0 - 0.001 * j)
        rec.a.append(-2.0 * math.sin(j / 50.0))
    for j in range(n_samples // 2):
        t = T0 + 0.1 * j
        rec.out_t.append(t)
        rec.out_class.append(j // 100 % 5)
        rec.out_qualifier.append(j // 150 % 4)
        rec.out_k.append(math.nan if j % 7 == 0 else 29.0 + (j % 5))
        rec.out_k_star.append(math.nan if j < 50 else 31.5)
    span = 0.05 * n_samples
    for i in range(n_maneuvers):
        t_start = T0 + 1.0 + span * i / max(1, n_maneuvers)
        rec.maneuvers.append(_maneuver(i, t_start, with_k=(i % 4 != 3)))
    return rec


SUMMARY: dict[str, Any] = {
    "files": 1,
    "frames_read": 123456,
    "elapsed_s": 1.234,
    "dropped": {"checksum": 3, "counter": 1},
    "filter_restarts": {},
    "resampling": {},
    "k_star_source": "state",
    "frames_per_s": None,
}


def _links(index: Path) -> list[str]:
    return LINK.findall(index.read_text(encoding="utf-8"))


def _assert_pngs(index: Path) -> list[str]:
    links = _links(index)
    assert links
    for name in links:
        assert "/" not in name and not Path(name).is_absolute()
        p = index.parent / name
        assert p.is_file(), name
        assert p.read_bytes()[:8] == PNG, name
    return links


def _maneuver_rows(text: str) -> list[list[str]]:
    """The body rows of the maneuver table (the one whose header starts with ``#``)."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| # | t_start |"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def test_report_files_and_tables(tmp_path: Path) -> None:
    rec = make_recording(4)
    out = tmp_path / "a" / "b"
    index = write_report(out, rec, SUMMARY, title="my replay")
    assert index == out / "index.md"
    text = index.read_text(encoding="utf-8")
    assert text.startswith("# my replay\n")
    links = _assert_pngs(index)
    assert links == ["mu_slip.png", "slopes.png", "class_timeline.png", "velocity.png"]

    for key in SUMMARY:
        assert f"| {key} |" in text
    assert "| dropped | checksum: 3, counter: 1 |" in text
    assert "| frames_read | 123456 |" in text
    assert "| elapsed_s | 1.234 |" in text

    rows = _maneuver_rows(text)
    assert len(rows) == len(rec.maneuvers)
    for n, (row, m) in enumerate(zip(rows, rec.maneuvers, strict=True), start=1):
        ev = m.event
        (num, t_start, t_end, wheel, demand, k, k_ref, ratio, cls, qual, admitted,
         n_points) = row
        assert num == str(n)
        # seconds after the report's first timestamp, as on the figures' axes
        assert float(t_start) == pytest.approx(ev["t_start"] - time_origin(rec), abs=1e-3)
        assert float(t_end) == pytest.approx(ev["t_end"] - time_origin(rec), abs=1e-3)
        assert wheel == ev["wheel"]
        assert float(demand) == pytest.approx(ev["friction_demand"], abs=1e-3)
        if ev["k"] is None:
            assert k == "–" and ratio == "–"
        else:
            assert float(k) == pytest.approx(ev["k"], abs=0.01)
            assert float(ratio) == pytest.approx(ev["ratio"], abs=1e-3)
        assert float(k_ref) == pytest.approx(31.5)
        assert cls == ev["friction_class"]
        assert qual == ev["qualifier"]
        assert admitted == ("yes" if ev["calibration_admitted"] else "no")
        assert int(n_points) == ev["n_points"]


def test_existing_directory_is_reused(tmp_path: Path) -> None:
    (tmp_path / "index.md").write_text("old", encoding="utf-8")
    index = write_report(tmp_path, make_recording(2, 200), {"x": 1})
    assert index.read_text(encoding="utf-8").startswith("# roadfriction replay")
    _assert_pngs(index)


def test_empty_recording(tmp_path: Path) -> None:
    rec = Recording(("rl", "rr"), 0.4, 0.94)
    index = write_report(tmp_path / "r", rec, {})
    text = index.read_text(encoding="utf-8")
    assert "No maneuvers were recorded." in text
    assert "No RoadFriction frames were published." in text
    assert "No samples were recorded." in text
    _assert_pngs(index)
    assert time_origin(rec) is None


def test_all_nan_and_missing_values(tmp_path: Path) -> None:
    rec = Recording(("fl", "fr"), 0.4, 0.94)
    for j in range(20):
        rec.out_t.append(100.0 + j)
        rec.out_class.append(0)
        rec.out_qualifier.append(1)
        rec.out_k.append(math.nan)
        rec.out_k_star.append(math.nan)
    m = _maneuver(3, 101.0, with_k=False)
    m.points.clear()
    rec.maneuvers.append(m)
    locked = _maneuver(4, 110.0)  # a wheel that locks (−s = 1) and a NaN point
    locked.points.extend([(110.5, -0.3, -1.0), (110.6, math.nan, -0.5)])
    rec.maneuvers.append(locked)
    index = write_report(tmp_path, rec, {"nested": {"a": {"b": 2}}})
    text = index.read_text(encoding="utf-8")
    assert "| nested | a: (b: 2) |" in text
    assert len(_maneuver_rows(text)) == 2
    _assert_pngs(index)


def test_many_maneuvers_split_figures(tmp_path: Path) -> None:
    rec = make_recording(30, 500)
    index = write_report(tmp_path, rec, SUMMARY)
    links = _assert_pngs(index)
    mu = [name for name in links if name.startswith("mu_slip")]
    assert mu == ["mu_slip.png", "mu_slip_2.png", "mu_slip_3.png"]
    assert len(_maneuver_rows(index.read_text(encoding="utf-8"))) == 30


def test_fit_line_follows_the_points() -> None:
    m = _maneuver(0, 10.0)
    line = fit_line(m, 0.4)
    assert line is not None
    x, y = line
    # Magnitudes: −µ from the smallest point (0.05) up to µcut (0.4); −s = −µ/k − δ.
    assert list(y) == pytest.approx([0.05, 0.4])
    assert list(x) == pytest.approx([0.05 / K_TRUE - DELTA, 0.4 / K_TRUE - DELTA])
    assert fit_line(_maneuver(3, 10.0, with_k=False), 0.4) is None


def test_time_origin_and_labels(tmp_path: Path) -> None:
    rec = make_recording(2, 100)
    assert time_origin(rec) == pytest.approx(T0)
    index = write_report(tmp_path, rec, {})
    assert f"{T0:.3f} s" in index.read_text(encoding="utf-8")


def test_missing_matplotlib(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for name in list(sys.modules):
        if name == "matplotlib" or name.startswith("matplotlib."):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(UsageError, match="pip install 'roadfriction\\[plot\\]'"):
        write_report(tmp_path, make_recording(1, 10), {})


def test_target_is_a_file(tmp_path: Path) -> None:
    from service.errors import OutputError

    target = tmp_path / "file"
    target.write_text("x", encoding="utf-8")
    with pytest.raises(OutputError):
        write_report(target, make_recording(1, 10), {})


def test_large_recording_is_fast(tmp_path: Path) -> None:
    rec = make_recording(200, 100_000)
    start = time.perf_counter()
    index = write_report(tmp_path, rec, SUMMARY)
    elapsed = time.perf_counter() - start
    assert len(_maneuver_rows(index.read_text(encoding="utf-8"))) == 200
    assert len([n for n in _links(index) if n.startswith("mu_slip")]) == 17
    # Speed is measured, not asserted (a shared machine): the time is printed only.
    print(f"large report: {elapsed:.2f} s")


def test_import_does_not_load_matplotlib() -> None:
    # The package must not import matplotlib at import time.
    import subprocess

    code = ("import sys, service.report; "
            "sys.exit(1 if 'matplotlib' in sys.modules else 0)")
    repo = Path(__file__).resolve().parents[1]
    assert subprocess.run([sys.executable, "-c", code], check=False, cwd=repo).returncode == 0

