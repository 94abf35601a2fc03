"""Tap cache: designs keyed by every input and the solver version; shipped defaults; a cache
file is used only if it is ours, not writable by others, and its taps are the recorded filter."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from conftest import cached_design
from service.config import DifferentiatorConfig
from service.core.ofd import OFDDesign, solver_version
from service.io.tap_cache import TapCache, cache_key, packaged_designs


def test_key_depends_on_every_input() -> None:
    base = cache_key(40, 2e-4, 0.04, 1, "s1")
    others = {
        cache_key(41, 2e-4, 0.04, 1, "s1"),
        cache_key(40, 3e-4, 0.04, 1, "s1"),
        cache_key(40, 2e-4, 0.05, 1, "s1"),
        cache_key(40, 2e-4, 0.04, 2, "s1"),
        cache_key(40, 2e-4, 0.04, 1, "s2"),
    }
    assert base not in others and len(others) == 5
    assert cache_key(40, 0.0002, 0.04, 1, "s1") == base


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


def test_unwritable_cache_dir_still_designs(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cfg = DifferentiatorConfig(length=12, second_difference_bound_mps=0.01)
    design, source = TapCache(blocker / "sub").get_or_design(cfg)
    assert source == "designed" and len(design.taps) == 12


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
    """The shipped default design, keyed for the installed solver (no solve needed)."""
    cfg = DifferentiatorConfig()
    (design,) = [
        d for d in packaged_designs().values()
        if (d.length, d.d2, d.sigma2, d.delay)
        == (cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2, 1)
    ]
    return dataclasses.replace(design, solver_version=solver_version())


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
