"""Tap cache: designs keyed by the problem they solve (not by solver versions); shipped
defaults used on any installation; a stored design is used only if it is verified against its
problem, and a cache file only if it is ours and not writable by others; a design that cannot be
cached where configured goes to the user's cache, with one warning, once."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, cached_design
from service.config import DifferentiatorConfig
from service.core.ofd import OFDDesign
from service.io import tap_cache
from service.io.tap_cache import TapCache, cache_key, design_key, packaged_designs


def test_key_depends_on_every_input_and_on_nothing_else() -> None:
    base = cache_key(40, 2e-4, 0.04, 1)
    others = {
        cache_key(41, 2e-4, 0.04, 1),
        cache_key(40, 3e-4, 0.04, 1),
        cache_key(40, 2e-4, 0.05, 1),
        cache_key(40, 2e-4, 0.04, 2),
    }
    assert base not in others and len(others) == 4
    assert cache_key(40, 0.0002, 0.04, 1) == base
    # Before the fix the installed cvxpy+Clarabel versions were part of the key.
    design = _default_design()
    assert design_key(dataclasses.replace(design, solver_version="cvxpy-0.1+clarabel-0.1")) \
        == design_key(design) == base


def test_miss_designs_and_stores_then_hits(tmp_path: Path) -> None:
    cfg = DifferentiatorConfig(length=12, second_difference_bound_mps=0.01)
    cache = TapCache(tmp_path / "cache")
    design, source = cache.get_or_design(cfg)
    assert source == "designed"
    again, source2 = cache.get_or_design(cfg)
    assert source2 == "cache" and again == design
    assert len(list((tmp_path / "cache").glob("ofd-*.json"))) == 1


def test_corrupt_cache_file_is_ignored_and_replaced(tmp_path: Path) -> None:
    cfg = DifferentiatorConfig(length=12, second_difference_bound_mps=0.01)
    cache = TapCache(tmp_path)
    cache.get_or_design(cfg)
    (path,) = tmp_path.glob("ofd-*.json")
    path.write_text("{not json")
    design, source = cache.get_or_design(cfg)
    assert source == "designed" and len(design.taps) == 12
    assert json.loads(path.read_text())["format"] == 1


def _unwritable(tmp_path: Path) -> Path:
    """A directory nobody can create, root included: its parent is a regular file."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    return blocker / "sub"


def _no_solve(*args: object) -> OFDDesign:
    raise AssertionError(f"design_ofd{args} called: start-up waited for a convex solve")


def test_unwritable_cache_dir_designs_once_into_the_user_cache(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Before the fix every run designed the filter again and warned "cannot write tap cache".
    user = tmp_path / "xdg"
    monkeypatch.setenv("XDG_CACHE_HOME", str(user))
    cfg = DifferentiatorConfig(length=12, second_difference_bound_mps=0.01)
    with caplog.at_level(logging.WARNING, logger="service.io.tap_cache"):
        design, source = TapCache(_unwritable(tmp_path)).get_or_design(cfg)
    assert source == "designed" and len(design.taps) == 12
    (record,) = caplog.records
    assert record.getMessage().startswith(f"cannot write tap cache {tmp_path / 'file' / 'sub'}: ")
    assert record.getMessage().endswith(f"cached in {user / 'roadfriction'} instead")
    (path,) = (user / "roadfriction").glob("ofd-*.json")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    caplog.clear()
    monkeypatch.setattr(tap_cache, "design_ofd", _no_solve)
    with caplog.at_level(logging.WARNING, logger="service.io.tap_cache"):  # the next run
        again, source = TapCache(_unwritable(tmp_path)).get_or_design(cfg)
    assert source == "cache" and again == design and not caplog.records


def test_nowhere_to_cache_warns_and_still_designs(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(_unwritable(tmp_path)))
    cfg = DifferentiatorConfig(length=12, second_difference_bound_mps=0.01)
    with caplog.at_level(logging.WARNING, logger="service.io.tap_cache"):
        design, source = TapCache(tmp_path / "file" / "cache").get_or_design(cfg)
    assert source == "designed" and len(design.taps) == 12
    (record,) = caplog.records
    assert "every start will design it again" in record.getMessage()
    assert str(tmp_path / "file" / "cache") in record.getMessage()
    assert str(tmp_path / "file" / "sub" / "roadfriction") in record.getMessage()


def test_shipped_default_design_matches_a_fresh_solve() -> None:
    cfg = DifferentiatorConfig()
    shipped = [
        d for d in packaged_designs().values()
        if (d.length, d.d2, d.sigma2, d.delay)
        == (cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2, 1)
    ]
    assert shipped, "service/data/taps.json lacks the default design"
    fresh = cached_design(cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2)
    np.testing.assert_allclose(shipped[0].taps, fresh.taps, atol=1e-6)


# -- a cache file decides the filter: trusted only if ours, private and consistent ----------------


def _default_design() -> OFDDesign:
    """The shipped default design (no solve needed)."""
    cfg = DifferentiatorConfig()
    (design,) = [
        d for d in packaged_designs().values()
        if (d.length, d.d2, d.sigma2, d.delay)
        == (cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2, 1)
    ]
    return design


def _cached(tmp_path: Path) -> tuple[TapCache, Path]:
    cache = TapCache(tmp_path / "cache")
    path = cache.store(_default_design())
    assert path is not None and cache.lookup(DifferentiatorConfig())[1] == "cache"
    return cache, path


def _refused(cache: TapCache, caplog: pytest.LogCaptureFixture, reason: str) -> None:
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="service.io.tap_cache"):
        _, source = cache.lookup(DifferentiatorConfig())
    assert source != "cache"
    (record,) = caplog.records
    assert "ignoring tap cache file" in record.getMessage()
    assert reason in record.getMessage(), record.getMessage()


def _retaps(path: Path, taps: list[float]) -> None:
    """Replace the taps of the one design in a cache file, keeping everything else."""
    doc = json.loads(path.read_text())
    (entry,) = doc["designs"].values()
    entry["taps"] = taps
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize("mode", [0o666, 0o620, 0o602])
def test_cache_file_writable_by_others_is_refused(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, mode: int) -> None:
    # Before the fix such a file (say in a shared cache directory) was used as it was.
    cache, path = _cached(tmp_path)
    path.chmod(mode)
    _refused(cache, caplog, f"writable by group or others (mode {mode:04o})")
    path.chmod(0o644)  # read-only to others is fine
    assert cache.lookup(DifferentiatorConfig())[1] == "cache"


def test_cache_file_of_another_user_is_refused(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    cache, path = _cached(tmp_path)
    if os.geteuid() == 0:
        os.chown(path, 65534, 65534)  # nobody
        owner, me = 65534, 0
    else:  # cannot give a file away: become someone else instead
        owner, me = os.geteuid(), os.geteuid() + 1
        monkeypatch.setattr(os, "geteuid", lambda: me)
    _refused(cache, caplog, f"owned by uid {owner}, not by this user (uid {me}) or root")


def test_symlinked_cache_file_is_refused(tmp_path: Path,
                                         caplog: pytest.LogCaptureFixture) -> None:
    cache, path = _cached(tmp_path)
    elsewhere = tmp_path / "elsewhere.json"
    path.rename(elsewhere)
    path.symlink_to(elsewhere)
    _refused(cache, caplog, "is a symbolic link, not a regular file")


def test_changed_taps_are_refused(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    # Before the fix only the design inputs were checked: any taps of the right length were
    # used, e.g. the plain two-tap difference, which is itself exact on ramps.
    cache, path = _cached(tmp_path)
    taps = list(_default_design().taps)
    _retaps(path, [1.0, -1.0] + [0.0] * (len(taps) - 2))
    _refused(cache, caplog, "taps do not match the recorded figures")
    _retaps(path, [taps[0] + 1e-6, *taps[1:]])  # one tap off in the 6th decimal
    _refused(cache, caplog, "taps are not exact on ramps")
    _retaps(path, taps)
    assert cache.lookup(DifferentiatorConfig())[1] == "cache"


@pytest.mark.parametrize("text", ['{"format": 1, "designs": []}', "[" * 100_000,
                                  '{"format": 1, "designs": {"k": [1]}}', "\xff"])
def test_malformed_cache_file_is_ignored(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                         text: str) -> None:
    # Before the fix a list of designs raised AttributeError and deep nesting RecursionError
    # out of lookup(), so that the daemon could not start.
    cache, path = _cached(tmp_path)
    path.write_text(text, encoding="latin-1")
    _refused(cache, caplog, "")


def test_refused_cache_file_is_replaced_by_the_next_design(tmp_path: Path) -> None:
    cfg = DifferentiatorConfig(length=12, second_difference_bound_mps=0.01)
    cache = TapCache(tmp_path)
    design, _ = cache.get_or_design(cfg)
    (path,) = tmp_path.glob("ofd-*.json")
    path.chmod(0o666)
    again, source = cache.get_or_design(cfg)
    assert source == "designed" and again.taps == pytest.approx(design.taps, abs=1e-9)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert cache.get_or_design(cfg)[1] == "cache"


# -- the shipped designs serve any installation, checked against their problem -----------------


def test_shipped_default_is_used_with_the_installed_solver(tmp_path: Path) -> None:
    # Before the fix the shipped key named cvxpy 1.9.3: with any other cvxpy (1.9.4 is what pip
    # installed here) every fresh install designed the filter at start-up.
    design, source = TapCache(tmp_path / "cache").lookup(DifferentiatorConfig())
    assert source == "package" and design == _default_design()
    assert not (tmp_path / "cache").exists()


def _consistent(taps: tuple[float, ...], like: OFDDesign) -> OFDDesign:
    """``taps`` recorded as the design of ``like``'s problem, every figure recomputed from them
    (so that only a check against the problem itself can tell)."""
    from service.core.ofd import exactness_residual, worst_case_mse

    res_sum, res_ramp = exactness_residual(taps, like.delay)
    return dataclasses.replace(
        like, taps=taps, residual_sum=res_sum, residual_ramp=res_ramp,
        worst_case_mse=worst_case_mse(taps, like.d2, like.sigma2, like.delay))


def _ship(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, design: OFDDesign) -> Path:
    """Make a tap file holding ``design`` the package's shipped one; read-only, as installed."""
    path = tmp_path / "package" / "taps.json"
    path.parent.mkdir()
    tap_cache.save_packaged([design], path)
    path.chmod(0o444)
    monkeypatch.setattr(tap_cache, "PACKAGED_TAPS", path)
    return path


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if not p.is_dir())


@pytest.mark.parametrize("recorded", ["cvxpy-1.5.0+clarabel-0.7.0", "cvxpy-1.9.3+clarabel-0.11.1",
                                      "cvxpy-2.7.1+clarabel-0.99.0", ""])
def test_shipped_design_of_another_solver_is_used_without_a_solve_or_a_write(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch,
        recorded: str) -> None:
    # The attack: the shipped file records one cvxpy/Clarabel, the installation has another
    # (here both are made up: what a fresh pip install resolves next year). Before the fix
    # this designed the filter (here: AssertionError from _no_solve) and wrote it to the cache.
    shipped = _ship(tmp_path, monkeypatch,
                    dataclasses.replace(_default_design(), solver_version=recorded))
    monkeypatch.setattr("service.core.ofd.version", lambda dist: "99.0.0")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(tap_cache, "design_ofd", _no_solve)
    before = {p: p.stat().st_mtime_ns for p in _files(tmp_path)}
    with caplog.at_level(logging.WARNING, logger="service.io.tap_cache"):
        design, source = TapCache(tmp_path / "cache").get_or_design(DifferentiatorConfig())
    assert source == "package" and design.taps == _default_design().taps
    assert design.solver_version == recorded
    assert not caplog.records
    assert {p: p.stat().st_mtime_ns for p in _files(tmp_path)} == before == {
        shipped: before[shipped]}  # nothing written, the shipped file untouched


def _other_problem_taps() -> tuple[float, ...]:
    """The default design's taps for twice its Δ2: exact on ramps, a plausible differentiator,
    25 % above the optimum of the configured problem."""
    d = DifferentiatorConfig()
    return cached_design(d.length, 2 * d.second_difference_bound_mps, d.noise_variance_m2ps2,
                         d.delay_samples).taps


@pytest.mark.parametrize(("damage", "reason"), [
    ("other problem", "taps are not the optimum of their design"),
    ("one tap", "taps are not exact on ramps"),
    ("figures", "taps do not match the recorded figures"),
])
def test_shipped_design_failing_verification_is_ignored_once_and_replaced_in_the_cache(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch,
        damage: str, reason: str) -> None:
    good = _default_design()
    bad = {
        "other problem": _consistent(_other_problem_taps(), good),
        "one tap": dataclasses.replace(good, taps=(good.taps[0] + 1e-6, *good.taps[1:])),
        "figures": dataclasses.replace(good, worst_case_mse=good.worst_case_mse * 0.9),
    }[damage]
    shipped = _ship(tmp_path, monkeypatch, bad)
    content = shipped.read_bytes()
    monkeypatch.setattr(tap_cache, "design_ofd", cached_design)
    with caplog.at_level(logging.WARNING, logger="service.io.tap_cache"):
        design, source = TapCache(tmp_path / "cache").get_or_design(DifferentiatorConfig())
    assert source == "designed"
    np.testing.assert_allclose(design.taps, good.taps, atol=1e-6)
    (record,) = caplog.records
    assert record.getMessage().startswith(f"ignoring the shipped taps {shipped}: {reason}")
    assert shipped.read_bytes() == content  # a shipped design is never rewritten at run time
    assert len(list((tmp_path / "cache").glob("ofd-*.json"))) == 1
    caplog.clear()
    monkeypatch.setattr(tap_cache, "design_ofd", _no_solve)
    with caplog.at_level(logging.WARNING, logger="service.io.tap_cache"):  # the next start
        again, source = TapCache(tmp_path / "cache").get_or_design(DifferentiatorConfig())
    assert source == "cache" and again == design and not caplog.records


def test_cache_entry_for_another_problem_is_refused(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    # Before the fix a cache entry was checked against its own record only: the taps of
    # another problem with figures recomputed from them passed.
    cache, path = _cached(tmp_path)
    doc = json.loads(path.read_text())
    (key,) = doc["designs"]
    doc["designs"][key] = _consistent(_other_problem_taps(), _default_design()).to_json_dict()
    path.write_text(json.dumps(doc))
    _refused(cache, caplog, "taps are not the optimum of their design")


def test_a_design_that_fails_verification_is_used_but_not_cached(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Cached, it would be refused (and designed again) on every start.
    cfg = DifferentiatorConfig(length=41)
    inaccurate = _consistent((*_other_problem_taps(), 0.0), dataclasses.replace(
        _default_design(), length=41))
    monkeypatch.setattr(tap_cache, "design_ofd", lambda *args: inaccurate)
    with caplog.at_level(logging.WARNING, logger="service.io.tap_cache"):
        design, source = TapCache(tmp_path / "cache").get_or_design(cfg)
    assert source == "designed" and design == inaccurate
    (record,) = caplog.records
    assert record.getMessage().startswith("the designed filter is used but not cached: taps are "
                                          "not the optimum")
    assert not (tmp_path / "cache").exists()


FRESH_ENVIRONMENT = """\
import importlib.metadata as md, sys
real = md.version
md.version = lambda dist: "99.0.0" if dist.lower() in ("cvxpy", "clarabel") else real(dist)
sys.modules["cvxpy"] = None  # a convex solve would fail with ImportError
from service.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_fresh_install_starts_the_daemon_without_a_solve_or_a_write(tmp_path: Path) -> None:
    # `roadfriction run` as a process, in an environment whose cvxpy and Clarabel are newer
    # than the ones the shipped taps record and where cvxpy cannot even be imported: it must
    # reach READY on the shipped taps, warn about nothing and write nothing but its state.
    cfg = tmp_path / "config.yaml"
    cfg.write_text(
        f"can:\n  bus: {{interface: virtual, channel: rf-taps-{os.getpid()}}}\n"
        f"files:\n  state_file: {tmp_path / 'state' / 'calibration.json'}\n"
        f"  tap_cache_dir: {tmp_path / 'cache'}\n")
    (tmp_path / "state").mkdir()
    env = dict(os.environ, HOME=str(tmp_path / "home"), XDG_CACHE_HOME=str(tmp_path / "xdg"))
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.run(
        [sys.executable, "-c", FRESH_ENVIRONMENT, "run", "--config", str(cfg),
         "--duration", "0.5"], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "ready:" in proc.stderr and "WARNING" not in proc.stderr, proc.stderr
    assert _files(tmp_path) == [cfg, tmp_path / "state" / "calibration.json"]
